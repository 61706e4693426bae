"""Telemetry of a run, sampled at a fixed rate into columns (numpy), saved as one ``.npz`` blob.

``Recording(rate_hz=100)`` is a Twin observer (``Twin.observers``): every ``1/rate_hz`` of sim
time it appends one sample of each column below; :func:`recording` attaches one to every Twin
built inside a ``with`` block (a scenario builds its own). The blob holds each column as a
float64 array of shape (N,) (:data:`COLUMNS`, in order, with units), the FSM state as an index
into ``fsm_states``, and the twin's events as JSON. Frames: X_B (the robot base); poses are
position [m] + quaternion (w, x, y, z); wrenches are about X_E (the flange), in X_B, as the
controller gives them; ``E = x_c − x_p`` and ``x_d``, ``x_q`` are [m ×3, rad ×3] (rotation
vectors).

Beside the columns, the blob keeps the cell's whole MuJoCo state at each sample for a replay in
the 3D view (:mod:`sim.runs.replay`): ``qpos`` (N, nq) and ``mocap`` (N, nmocap, 7: position
[m] + quaternion (w, x, y, z) of the operator's hand and torso), with the world config the
model is built from (``meta["world"]``) and ``meta["nq"]``.
"""

from __future__ import annotations

import contextlib
import io
import json
import threading
from collections.abc import Callable, Iterable, Iterator
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from sim.twin import Twin

_AX6 = ("x", "y", "z", "rx", "ry", "rz")
_POSE = ("x", "y", "z", "qw", "qx", "qy", "qz")


def _group(name: str, axes: tuple[str, ...], units: tuple[str, ...]) -> list[tuple[str, str]]:
    return [(f"{name}.{a}", u) for a, u in zip(axes, units, strict=True)]


_M3R3 = ("m",) * 3 + ("rad",) * 3
_N3NM3 = ("N",) * 3 + ("N·m",) * 3
_POSE_U = ("m",) * 3 + ("1",) * 4

#: (column, unit), in the order of the blob and of the CSV
COLUMNS: tuple[tuple[str, str], ...] = tuple(
    [("t", "s")]
    + [(f"q.{j}", "rad") for j in range(7)]
    + [(f"dq.{j}", "rad/s") for j in range(7)]
    + [(f"tau.{j}", "N·m") for j in range(7)]
    + _group("X_C", _POSE, _POSE_U)
    + _group("x_c", _POSE, _POSE_U)
    + _group("x_p", _POSE, _POSE_U)
    + _group("x_d", _AX6, _M3R3)
    + _group("x_q", _AX6, _M3R3)
    + _group("E", _AX6, _M3R3)
    + _group("F_ext_T", _AX6, _N3NM3)
    + _group("F_ext_E", _AX6, _N3NM3)
    + _group("F_H", _AX6, _N3NM3)
    + [
        ("fsm_state", "index"),
        ("drill.on", "1"),
        ("drill.speed_rpm", "rpm"),
        ("drill.motor_torque_nm", "N·m"),
        ("drill.cam_out_count", "1"),
        ("screw.depth_mm", "mm"),
        ("screw.axial_force_n", "N"),
        ("screw.torque_nm", "N·m"),
        ("fault", "1"),
    ]
)
NAMES = tuple(c for c, _ in COLUMNS)


def _quat(R: np.ndarray) -> np.ndarray:
    import mujoco

    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.ascontiguousarray(R).ravel())
    return q


class Recording:
    """Samples a Twin every ``1/rate_hz`` of sim time; ``to_npz()`` gives the blob."""

    def __init__(self, rate_hz: float = 100.0, max_samples: int | None = None) -> None:
        if not 1.0 <= rate_hz <= 1000.0:
            raise ValueError(f"record rate must be in 1..1000 Hz, got {rate_hz}")
        self.rate_hz = rate_hz
        #: at most this many samples (None: no limit); then ``ended`` is "limit"
        self.max_samples = max_samples
        #: why sampling stopped by itself: "limit", or "reset" (the twin's time went back)
        self.ended: str | None = None
        self._last_t = -1.0
        self.rows: list[np.ndarray] = []
        self.qpos: list[np.ndarray] = []
        self.mocap: list[np.ndarray] = []
        self.world: dict[str, Any] | None = None
        self.fsm_states: list[str] = []
        self.events: list[dict[str, Any]] = []
        self._next_t = 0.0
        self._twin: Twin | None = None

    def attach(self, twin: Twin) -> None:
        """Record ``twin`` from now on (a later Twin replaces an earlier one)."""
        self._twin = twin
        self._next_t = twin.world.t
        if not self.rows:  # the state recorded is the first twin's (a later one ends it)
            self.world = twin.world.config.model_dump(mode="json")
        twin.observers.append(self)

    def __call__(self, twin: Twin) -> None:
        t = twin.world.t
        if self.ended is not None:
            return
        if t < self._last_t:  # a reset: this recording is of the run before it
            self.ended = "reset"
            return
        self._last_t = t
        if t + 1e-9 < self._next_t:
            return
        if self.max_samples is not None and len(self.rows) >= self.max_samples:
            self.ended = "limit"
            return
        self._next_t += 1.0 / self.rate_hz
        self.rows.append(self._sample(twin, t))
        d = twin.world.data
        self.qpos.append(d.qpos.copy())
        self.mocap.append(np.hstack([d.mocap_pos, d.mocap_quat]))

    def _sample(self, twin: Twin, t: float) -> np.ndarray:
        # read-only: never ``robot_state()``, which draws sensor noise (it would change the run)
        w = twin.world
        d = w.data
        X_C = w.pose(w.site_C)
        out = twin.last_output
        state = str(twin.fsm.outputs.state)
        if state not in self.fsm_states:
            self.fsm_states.append(state)
        dr = w.drill_state()
        screw = next((s for s in w.screw_states() if s.placed and s.engaged), None)
        z6 = np.zeros(6)
        pose = out.x_c if out is not None else X_C  # (out.x_c is a property: read once)
        x_c = np.r_[pose.p, _quat(pose.R)]
        parts = [
            [t],
            d.qpos[w.qs],
            d.qvel[w.vs],
            out.tau if out is not None else np.zeros(7),
            X_C.p,
            _quat(X_C.R),
            x_c,
            twin.x_p.p,
            _quat(twin.x_p.R),
            out.x_d if out is not None else z6,
            out.x_q if out is not None else z6,
            out.E if out is not None else z6,
            out.F_ext_T if out is not None else z6,
            out.F_ext_E if out is not None else z6,
            out.F_H if out is not None else z6,
            [
                self.fsm_states.index(state),
                float(dr.on),
                dr.speed_rpm,
                dr.motor_torque_nm,
                dr.cam_out_count,
                screw.depth_m * 1e3 if screw else np.nan,
                screw.axial_force_n if screw else np.nan,
                screw.torque_nm if screw else np.nan,
                float(twin.fault is not None),
            ],
        ]
        return np.concatenate([np.asarray(p, dtype=float).ravel() for p in parts])

    def finish(self) -> None:
        """Take the attached twin's events (call once, at the end of the run)."""
        if self._twin is not None:
            self.events = [e.to_dict() for e in self._twin.events]

    def columns(self) -> dict[str, np.ndarray]:
        data = np.vstack(self.rows) if self.rows else np.zeros((0, len(COLUMNS)))
        return {name: data[:, i].copy() for i, name in enumerate(NAMES)}

    def to_npz(self) -> bytes:
        buf = io.BytesIO()
        meta = {
            "rate_hz": self.rate_hz,
            "columns": [list(c) for c in COLUMNS],
            "fsm_states": self.fsm_states,
            "events": self.events,
            "world": self.world,
            "nq": int(self.qpos[0].size) if self.qpos else 0,
        }
        arrays: dict[str, Any] = {"meta": np.array(json.dumps(meta, default=float))}
        arrays.update(self.columns())
        if self.qpos:
            arrays["qpos"] = np.vstack(self.qpos)
            arrays["mocap"] = np.stack(self.mocap)
        np.savez_compressed(buf, **arrays)
        return buf.getvalue()


#: ``np.load`` parses each array's header with ``ast.literal_eval``, which failed with
#: "SystemError: AST constructor recursion depth mismatch" (CPython 3.11.7; cf. CPython
#: gh-106905) when two threads parsed at once: seen on the server, which reads two runs'
#: recordings on two threads for one Compare. Every read of a recording holds this lock.
_NPZ_LOCK = threading.Lock()


def read_npz(blob: bytes, names: Iterable[str] | None = None) -> dict[str, np.ndarray]:
    """The arrays of an ``.npz`` blob (of ``names``, those it has; None: all), under the lock."""
    with _NPZ_LOCK, np.load(io.BytesIO(blob), allow_pickle=False) as z:
        keys = z.files if names is None else [n for n in names if n in z.files]
        return {k: z[k] for k in keys}


def load(blob: bytes) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """``(columns, meta)`` from a blob of :meth:`Recording.to_npz` (KeyError: no meta)."""
    cols = read_npz(blob, ("meta", *NAMES))
    meta = json.loads(str(cols.pop("meta")))
    return cols, meta


@contextlib.contextmanager
def every_twin(attach: Callable[[Twin], None]) -> Iterator[None]:
    """Call ``attach(twin)`` for every Twin built inside the block (``Twin.on_create``)."""
    from sim.twin import Twin

    Twin.on_create.append(attach)
    try:
        yield
    finally:
        Twin.on_create.remove(attach)


@contextlib.contextmanager
def recording(rate_hz: float = 100.0) -> Iterator[Recording]:
    """Record the Twins built inside the block: the first one's run (a later twin, whose time
    starts again, ends the recording: ``ended = "reset"``)."""
    rec = Recording(rate_hz)
    try:
        with every_twin(rec.attach):
            yield rec
    finally:
        rec.finish()
