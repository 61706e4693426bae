"""The twin: :class:`Twin`, the whole cell, as its hosts (server, CLI, scenarios) drive it.

``Twin.step(n)`` advances n control ticks (1 ms each, the model's dt) and returns an immutable
:class:`~sim.snapshot.Snapshot`. No threads, no I/O, no web: the server paces it, scenarios run
it as fast as the CPU allows. The tick itself, and the order of its parts, is documented once in
:mod:`sim.twin_core`; here are the commands (validated here, once: ``CommandError`` for bad
values, ``ConflictError`` when the cell's state forbids them) and the read-out. ``Twin``
implements the hosts' port, :class:`sim.port.TwinPort`.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping, Sequence
from typing import TYPE_CHECKING, ClassVar, Literal

import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import JsonValue, ValidationError

from sim.config import TOOL_KEY, TOOL_REFUSAL, CellConfig, apply_overrides
from sim.control.state import Pose
from sim.control.tool import ToolParams
from sim.errors import CommandError, ConflictError
from sim.fsm import (
    Button,
    ButtonPressed,
    LeftRest,
)
from sim.gains import check_gains, range_text
from sim.operator import PUSH_MAX_N, PUSH_MAX_NM, PUSH_MAX_S
from sim.planner import Plan, Target
from sim.port import MjArrays, TwinPort
from sim.safety import Reflex
from sim.snapshot import (
    DrillRecord,
    FsmRecord,
    RobotRecord,
    ScrewRecord,
    Snapshot,
    WrenchesAtE,
)
from sim.so3 import pose7, quat_angle, quat_from_matrix
from sim.twin_core import TwinCore

if TYPE_CHECKING:
    from sim.runs.record import Recording

#: the cause of the ``ignored`` event of a GO/REST that a reset dropped before its decision
RESET_CAUSE = "the twin was reset before it decided"


def _vec(x: np.ndarray) -> tuple[float, ...]:
    return tuple(float(v) for v in x)


class Twin(TwinCore):
    """The whole cell, stepped by the caller. See ``sim.twin_core`` for the tick."""

    #: called with each new Twin at the end of its construction (``sim.runs.record``)
    on_create: ClassVar[list[Callable[[Twin], None]]] = []

    def __init__(self, config: CellConfig | None = None, seed: int = 0) -> None:
        self.config = config or CellConfig()
        if self.config.controller.tool != ToolParams():
            raise ValueError(TOOL_REFUSAL.format(key=TOOL_KEY))
        check_gains(self.config.controller, self.config.planner.kf_S)
        self._configured = self.config  # what reset() returns to (live gain changes undone)
        self.seed = seed
        #: called with the twin after each tick (a recorder); kept across ``reset``
        self.observers: list[Callable[[Twin], None]] = []
        self._build(seed)
        for hook in list(Twin.on_create):
            hook(self)

    def reset(self, seed: int | None = None) -> None:
        """A fresh cell with the configured gains (live changes undone); every fault cleared.
        A GO/REST pressed but not decided yet (paused, or pressed in the same tick) is dropped:
        the new cell's first events say so, an ``ignored`` event per press (its ``cmd_id``,
        cause :data:`RESET_CAUSE`), so that whoever sent it learns its outcome."""
        dropped = [ev for ev in self._pending if isinstance(ev, ButtonPressed)]
        self.seed = self.seed if seed is None else seed
        self.config = self._configured
        self._build(self.seed)
        for ev in dropped:
            link = {"cmd_id": ev.cmd_id} if ev.cmd_id is not None else {}
            msg = f"{type(ev).__name__} ignored: {RESET_CAUSE}"
            self._event("ignored", msg, {**link, "cause": RESET_CAUSE, "button": ev.button.value})

    def estop(self, source: str = "api") -> None:
        """The emergency stop: trips the ``estop`` reflex at once (drill off, arm braked)."""
        if self.fault is not None:
            return  # already stopped: the first cause stays
        self._trip(Reflex("estop", f"emergency stop ({source})", self.world.t))

    def press(self, button: str, source: str = "api", cmd_id: str | None = None) -> None:
        """Queue a GO/REST press for the FSM (decided at the next tick: an ``fsm`` event if it
        acts, an ``ignored`` one with its cause if not; both carry ``cmd_id`` when given)."""
        b = button.upper()
        if b not in ("GO", "REST"):
            raise CommandError(f"button must be GO or REST, got {button!r}", "button")
        if source not in ("vision", "gui", "api"):
            raise CommandError(f"source must be vision, gui or api, got {source!r}", "source")
        self._refuse_if_latched()
        if b == "REST" and self.fsm.at_rest and not self._near_rest():
            self._pending.append(LeftRest())  # hand-guided away: REST must plan home
        self._pending.append(ButtonPressed(Button(b), source, cmd_id))

    def _near_rest(self) -> bool:
        X = self.world.pose(self.world.site_C)
        p_r = np.asarray(self._rest["rest_position"])
        q_r = np.asarray(self._rest["rest_quat_wxyz"])
        ang = quat_angle(quat_from_matrix(X.R), q_r)
        return bool(np.linalg.norm(X.p - p_r) <= self.REST_TOL_M and ang <= self.REST_TOL_RAD)

    def place_screw(self, hole: int | None = None, xy: tuple[float, float] | None = None) -> int:
        """The simulated operator places (and mates, and holds) a screw; returns the hole."""
        if (hole is None) == (xy is None):
            raise CommandError("give exactly one of hole or xy", "hole")
        if hole is None:
            assert xy is not None
            d = [
                np.hypot(*(self.world.hole_frame(i).p[:2] - np.asarray(xy)))
                for i in range(self.world.n_holes)
            ]
            hole = int(np.argmin(d))
            if d[hole] > 0.01:
                raise CommandError(f"no threaded hole within 10 mm of {tuple(xy)}", "xy")
        self._check_hole(hole)
        if self.world.drive.screws[hole].placed or any(
            getattr(a, "hole", None) == hole for a in self.operator.queue
        ):
            raise ConflictError(f"hole {hole} already has a screw", "hole")
        self.operator.place_screw(hole)
        return hole

    def push(
        self,
        point: str,
        force: Sequence[float] | NDArray[np.float64],
        torque: Sequence[float] | NDArray[np.float64] | None = None,
        duration_s: float = 1.0,
    ) -> None:
        """The simulated hand pushes at ``point`` with ``force`` [N] and ``torque`` [N·m] (X_B)
        for ``duration_s`` [s]; the bounds are the operator's (``sim.operator.PUSH_MAX_*``)."""
        if point not in ("flange", "tool"):
            raise CommandError(f"point must be 'flange' or 'tool', got {point!r}", "point")
        f = np.asarray(force, float)
        tq = np.zeros(3) if torque is None else np.asarray(torque, float)
        if (
            f.shape != (3,)
            or tq.shape != (3,)
            or not (np.isfinite(f).all() and np.isfinite(tq).all())
        ):
            raise CommandError("force and torque must be 3 finite numbers each", "force")
        if math.hypot(*f) > PUSH_MAX_N:  # hypot: no overflow on a huge input
            raise CommandError(f"a hand pushes with at most {PUSH_MAX_N:g} N", "force")
        if math.hypot(*tq) > PUSH_MAX_NM:
            raise CommandError(f"a hand twists with at most {PUSH_MAX_NM:g} N·m", "torque")
        if not 0 < duration_s <= PUSH_MAX_S:
            raise CommandError(f"duration_s must be in (0, {PUSH_MAX_S:g}]", "duration_s")
        self._refuse_if_latched()
        pt: Literal["flange", "tool"] = "flange" if point == "flange" else "tool"
        self.operator.push(pt, f, tq, duration_s)  # replaces that point's push: no queue

    def couple(self, hole: int | None = None) -> int:
        """The simulated operator couples the bit with a screw by touch (paper, step 4): pushes
        the robot at X_E until the bit sits in the socket, then lets go. ``hole`` None: the
        screw the FSM waits at. Returns the hole."""
        if hole is None:
            sid = self.fsm_out.screw_id
            if sid is None or sid not in self._hole_of:
                raise ConflictError("no screw to couple with: give a hole", "hole")
            hole = self._hole_of[sid]
        self._check_hole(hole)
        if not self.world.drive.screws[hole].placed:
            raise ConflictError(f"hole {hole} has no screw", "hole")
        if self.operator.busy:
            raise ConflictError("the operator is busy (placing, pressing or pushing)")
        self._refuse_if_latched()
        self.operator.couple(hole)
        return hole

    def set_gains(self, changes: Mapping[str, JsonValue]) -> dict[str, JsonValue]:
        """Change controller (and planner) gains live: dotted keys under ``controller.`` (the
        prefix may be left out), ``planner.*`` or an alias (``kf_z``); validated, all or nothing."""
        from sim.config import ALIASES

        def full(key: str) -> str:  # bare keys are the controller's; aliases and planner as is
            if key in ALIASES or key.startswith(("controller.", "planner.")):
                return key
            return f"controller.{key}"

        try:
            new = apply_overrides(self.config, {full(k): v for k, v in changes.items()})
        except ValidationError as exc:  # pydantic: the first error's location, dotted
            err = exc.errors(include_url=False)[0]
            loc = ".".join(str(p) for p in err["loc"])
            msg = f"{loc} = {err.get('input')!r}: {err['msg']}"
            allowed = range_text(loc)
            if allowed:
                msg += f" (stable range: {allowed})"
            raise CommandError(msg, loc or None) from exc
        except CommandError:  # GainRangeError names its key and range
            raise
        except ValueError as exc:  # apply_overrides: an unknown key
            raise CommandError(str(exc)) from exc
        start = self._x_c_now()  # x_c = x_p ⊕ x_d ⊕ x_q: where the new plan starts
        self.config = new
        self.controller = self._make_controller()
        self.controller.reset(self.world.robot_state())
        self.planner = self._make_planner()
        self._refold(start)
        self._event("config", "controller gains changed", {"changes": changes})
        return new.controller.model_dump(mode="json")

    def _refold(self, start: Pose) -> None:
        """After a gain change: the adaptive offsets x_d, x_q (reset with the new controller)
        folded into the command as a new plan does, so that x_c does not jump. The active plan,
        if any, goes on from ``start`` to its goal under the new gains (the S2 stroke with the
        new K_f^S; the FSM's ``seq`` kept, so that its end still counts)."""
        self.x_p = start
        self.v_p = np.zeros(6)
        plan = self.plan
        if plan is None:
            return
        stroke = plan.target is Target.SCREW_BOTTOM
        kf_S = None
        if plan.compliant:
            kf_S = np.array(self.planner.config.kf_S) if stroke else plan.kf_S
        self.plan = self.planner.plan_to(
            start,
            plan.trajectory.goal,
            label=plan.label,
            kf_S=kf_S,
            X_S=plan.X_S,
            limits=self.planner.config.insert_limits if stroke else None,
            target=plan.target,
            screw_id=plan.screw_id,
            seq=plan.seq,
        )
        self.plan_t0 = self.world.t

    @property
    def n_holes(self) -> int:
        """Threaded holes in the plate (``hole`` is 0 .. n_holes − 1)."""
        return self.world.n_holes

    def mj_model(self) -> mujoco.MjModel:
        """A copy of the MuJoCo model (the 3D view's geometry)."""
        return copy.deepcopy(self.world.model)

    def mj_arrays(self) -> MjArrays:
        """Copies of qpos, qvel and the mocap poses (the 3D view's state)."""
        d = self.world.data
        return MjArrays(d.qpos.copy(), d.qvel.copy(), d.mocap_pos.copy(), d.mocap_quat.copy())

    def record(self, recording: Recording) -> None:
        """Sample this twin into ``recording`` after each tick from now on."""
        recording.attach(self)

    def stop_recording(self, recording: Recording) -> None:
        if recording in self.observers:
            self.observers.remove(recording)

    def get_gains(self) -> dict[str, JsonValue]:
        """The gains in force, as JSON: the config's ``controller`` and ``planner`` sections
        (the dotted keys :meth:`set_gains` accepts)."""
        return {
            "controller": self.config.controller.model_dump(mode="json"),
            "planner": self.config.planner.model_dump(mode="json"),
        }

    def run_plan(self, plan: Plan) -> None:
        """Scripted motion (scenarios, tests): follow ``plan`` from now, outside the FSM (a
        ``compliant`` plan applies its K_f^B, Eq. 9). The adaptive integrals are folded in."""
        self.controller.law.reset()
        self.plan = plan
        self.plan_t0 = self.world.t
        self._plan_done_sent = True  # the FSM does not own this trajectory
        self.manual = True

    def command_pose(self) -> Pose:
        """The pose the controller commands now (x_c = x_p ⊕ x_d ⊕ x_q), where plans start."""
        return self._x_c_now()

    def set_mode(self, mode: str) -> None:
        if mode not in ("adaptive", "impedance"):
            raise CommandError(
                f"controller mode must be adaptive or impedance, got {mode!r}", "mode"
            )
        self.controller.mode = mode  # type: ignore[assignment]

    def step(self, n: int = 1) -> Snapshot:
        """Advance n ticks of 1 ms and return the snapshot after the last."""
        self.advance(n)
        return self.snapshot()

    def advance(self, n: int = 1) -> None:
        """Advance n ticks without building a snapshot (headless runs)."""
        observers = self.observers
        for _ in range(n):
            self._tick_once()
            for obs in observers:
                obs(self)
        self._snapshot = None

    def snapshot(self) -> Snapshot:
        if self._snapshot is not None:
            return self._snapshot
        w = self.world
        # read-only kinematics: never robot_state(), which draws the sensors' noise (a snapshot
        # would then change the run: the live server takes one per published frame)
        q, X_C = w.data.qpos[w.qs], w.pose(w.site_C)
        out = self.last_output
        fo = self.fsm.outputs
        zeros = (0.0,) * 6
        dr = w.drill_state()
        states = w.screw_states()
        screws = tuple(
            ScrewRecord(
                hole=s.index,
                id=f"screw-{s.index}",
                placed=s.placed,
                depth_mm=s.depth_m * 1e3,
                angle_rad=s.angle_rad,
                engaged=s.engaged,
                seated=s.seated,
                torque_nm=s.torque_nm,
                axial_force_n=s.axial_force_n,
            )
            for s in states
            if s.placed
        )
        results = self.screw_results.record(
            ((s.index, s.depth_m) for s in states if s.placed), self.controller.tool_filter_hz
        )
        path: tuple[tuple[float, ...], ...] = ()
        if self.plan is not None:
            tr = self.plan.trajectory
            path = tuple(_vec(tr.sample(tr.duration * k / 20).pose.p) for k in range(21))
        snap = Snapshot(
            sim_time_s=w.t,
            fsm=FsmRecord(
                state=str(fo.state),
                phase=str(fo.phase),
                instruction=fo.instruction,
                current_screw=fo.screw_id,
                queue=fo.queue,
            ),
            robot=RobotRecord(
                q=_vec(q),
                x=pose7(X_C),
                x_c=pose7(out.x_c) if out else pose7(X_C),
                x_p=pose7(self.x_p),
                E=_vec(out.E) if out else zeros,
                x_d=_vec(out.x_d) if out else zeros,
                x_q=_vec(out.x_q) if out else zeros,
                tau=_vec(out.tau) if out else (0.0,) * 7,
            ),
            wrenches=WrenchesAtE(
                F_ext_T_at_E=_vec(out.F_ext_T) if out else zeros,
                F_ext_E_at_E=_vec(out.F_ext_E) if out else zeros,
                F_H_at_E=_vec(out.F_H) if out else zeros,
            ),
            drill=DrillRecord(
                on=dr.on,
                speed_rpm=dr.speed_rpm,
                motor_torque_nm=dr.motor_torque_nm,
                clutch_slipping=dr.clutch_slipping,
                engaged_screw=dr.engaged_screw,
                cam_out_count=dr.cam_out_count,
            ),
            screws=screws,
            vision=self.perception.status(),
            events=tuple(self.events[-20:]),
            fault=self.fault,
            controller_mode=self.controller.mode,
            planned_path=path,
            screw_results=results,
        )
        self._snapshot = snap
        return snap


def as_port(twin: Twin) -> TwinPort:
    """The twin as its hosts see it (mypy checks here that Twin implements the port)."""
    return twin
