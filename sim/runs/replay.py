"""A recorded run played back: the cell's MuJoCo state at any recorded time (no physics).

``Replay(blob)`` reads a :mod:`sim.runs.record` blob, rebuilds the run's model from the world
config it was recorded with (``meta["world"]``: the same holes, screws and drill) and, for a
time ``t`` [s of sim time], :meth:`Replay.apply` writes the sample at or before ``t`` into an
``MjData`` of that model (``qpos``, and the operator's mocap bodies) and runs ``mj_forward``:
the pose of every body is then the recorded one, not a re-simulation. :meth:`Replay.readout`
gives the recorded figures of that sample (FSM state, F_ext^T, screw depth, drill) for a
display. A blob from before the full state was recorded (no ``qpos``), or one whose model no
longer has the recorded number of coordinates, is refused with :class:`ReplayError`.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
from pydantic import ValidationError

from sim.runs.record import load, read_npz


class ReplayError(ValueError):
    """The recording cannot be replayed (why is the message)."""


#: the columns :meth:`Replay.readout` shows
_READOUT = ("t", "fsm_state", "F_ext_T.z", "F_H.x", "F_H.y", "F_H.z", "screw.depth_mm",
            "drill.on", "drill.speed_rpm", "fault")  # fmt: skip


class Replay:
    """The recorded states of one run, and the model they belong to."""

    def __init__(self, blob: bytes) -> None:
        try:
            self._load(blob)
        except ReplayError:
            raise
        except (ValidationError, ValueError, KeyError, IndexError, OSError) as exc:
            msg = f"this recording cannot be replayed: {type(exc).__name__}: {exc}"
            raise ReplayError(msg[:300]) from exc

    def _load(self, blob: bytes) -> None:
        from sim.world_model import WorldConfig, build_model

        cols, meta = load(blob)
        z = read_npz(blob, ("qpos", "mocap"))
        if "qpos" not in z or not meta.get("world"):
            raise ReplayError("this recording has no 3D state (recorded before replay existed)")
        self.qpos = np.asarray(z["qpos"], dtype=float)
        self.mocap = np.asarray(z["mocap"], dtype=float)
        missing = [c for c in _READOUT if c not in cols]
        if missing:
            raise ReplayError(f"this recording lacks the columns {', '.join(missing)}")
        self.t = np.asarray(cols["t"], dtype=float)
        if self.t.size == 0 or self.qpos.ndim != 2 or self.qpos.shape[0] != self.t.size:
            raise ReplayError("this recording has no samples to replay")
        if self.mocap.ndim != 3 or self.mocap.shape[0] != self.t.size or self.mocap.shape[2] != 7:
            raise ReplayError("this recording's operator poses do not match its samples")
        self.columns = cols
        self.fsm_states: list[str] = list(meta.get("fsm_states", []))
        self.rate_hz = float(meta.get("rate_hz", 0.0))
        self.world = WorldConfig.model_validate(meta["world"])
        self.model, _holes = build_model(self.world)
        if self.model.nq != self.qpos.shape[1] or self.model.nmocap != self.mocap.shape[1]:
            raise ReplayError(
                f"the recorded state has {self.qpos.shape[1]} coordinates, the model built from "
                f"its config {self.model.nq}: recorded with another version of the cell"
            )

    @property
    def t0(self) -> float:
        return float(self.t[0])

    @property
    def duration(self) -> float:
        """Recorded span [s]: last sample's time minus the first's."""
        return float(self.t[-1] - self.t[0])

    def index(self, t: float) -> int:
        """The sample at or before sim time ``t`` (clamped to the recording)."""
        i = int(np.searchsorted(self.t, t + 1e-9, side="right")) - 1
        return min(max(i, 0), self.t.size - 1)

    def apply(self, data: mujoco.MjData, t: float) -> int:
        """Write the state recorded at ``t`` into ``data`` (of :attr:`model`) and forward it;
        the sample's index."""
        i = self.index(t)
        data.qpos[:] = self.qpos[i]
        data.qvel[:] = 0.0
        if self.model.nmocap:
            data.mocap_pos[:] = self.mocap[i, :, :3]
            data.mocap_quat[:] = self.mocap[i, :, 3:]
        mujoco.mj_forward(self.model, data)
        return i

    def readout(self, i: int) -> dict[str, Any]:
        """The recorded figures of sample ``i`` (NaN: not recorded then, e.g. no screw)."""
        c = self.columns
        k = int(c["fsm_state"][i])
        return {
            "t": float(c["t"][i]),
            "fsm_state": self.fsm_states[k] if 0 <= k < len(self.fsm_states) else "?",
            "F_ext_T_z": float(c["F_ext_T.z"][i]),
            "F_H_norm": float(np.linalg.norm([c["F_H.x"][i], c["F_H.y"][i], c["F_H.z"][i]])),
            "screw_depth_mm": float(c["screw.depth_mm"][i]),
            "drill_on": bool(c["drill.on"][i]),
            "drill_speed_rpm": float(c["drill.speed_rpm"][i]),
            "fault": bool(c["fault"][i]),
        }
