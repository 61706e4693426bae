"""The twin's core: world + estimator/controller + planner + FSM + vision + operator, one tick.

``Twin.step(n)`` advances n control ticks and returns an immutable :class:`Snapshot`. No
threads, no I/O, no web: the server paces it, scenarios run it as fast as the CPU allows.

Per tick (order matters, documented once here):
1. measure: ``World.tick_state()`` (after mj_step1 of the previous tick);
2. plan: sample the active trajectory → x_p, ẋ_p; K_f^B while the plan is compliant
   (``Plan.compliant``: the planner gives it to the S2 stroke only);
3. control: ``ContactAdaptiveController.update`` → τ (impedance at X_C, Eqs. 4-9);
4. operator and perception: the simulated human acts, vision turns what the camera and the
   skeleton tracker see into FSM events (screw detected, virtual button pressed);
5. FSM bookkeeping: trajectory ends, screw seated (drill clutch slipping on an engaged screw,
   from the drill and screw state), button presses from GUI/API queued by ``press``;
   The S2 attempt's outcome (``sim.outcome``): seated only at depth; else not coupled, cam out
   or stalled, and the screw stays queued;
6. reflexes (``sim.safety``, one place): the tick's measurement and commanded torque are
   checked against every threshold; a reflex latches a fault (drill off, operator lets go, FSM
   ``FAULT``, one event) and from then on the arm is braked in joint space with gravity
   compensation until :meth:`Twin.recover`; then physics: ``World.step()``.

Before the limits, a soft joint-limit torque (``sim.safety.joint_limit_torque``) is projected
into the impedance's nullspace. The F/T reading saturates at the sensor's range (sim.ft_sensor).

New plans start from the current command x_c = x_p ⊕ x_d ⊕ x_q (the adaptive integrals are
folded into the new plan's start, so nothing jumps and nothing is counted twice). The S2 stroke
and retract go along the screw axis *from where the bit is* (after the human's coupling), not from
the detected screw origin, which carries the vision error.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np

from sim.config import CellConfig
from sim.control.controller import ContactAdaptiveController, ControllerConfig, ControlOutput
from sim.control.state import Pose
from sim.control.tool import ToolParams
from sim.errors import CommandError, ConflictError
from sim.fsm import (
    ButtonPressed,
    DriveFailed,
    Event,
    Fault,
    FsmState,
    Phase,
    Recover,
    ScrewDetected,
    ScrewingFsm,
    ScrewSeated,
    TrajectoryDone,
)
from sim.operator import Operator
from sim.outcome import DriveMonitor
from sim.perception import Perception
from sim.planner import InteractionPlanner, Plan, PlannerConfig, PlanRequest, Target
from sim.safety import Reflex, ReflexMonitor
from sim.screw import SeatDetector
from sim.screw_results import ScrewResults
from sim.snapshot import (
    Snapshot,
    TwinEvent,
)
from sim.so3 import quat_from_matrix
from sim.world import TAU_MAX, World


class TwinCore:
    """The cell's state and its tick (see the module docstring); :class:`sim.twin.Twin` adds the
    commands and the read-out. Everything here is built by ``_build`` (and again on reset)."""

    MAX_EVENTS = 200

    #: the start-up tare begins at this tick (the controller has settled at home by then)
    TARE_START = 50
    #: distance from T_rest beyond which the robot no longer counts as at rest [m, rad]
    REST_TOL_M, REST_TOL_RAD = 0.005, 0.02

    config: CellConfig  # the config in force (set by Twin; live gain changes replace it)

    def _build(self, seed: int) -> None:
        cfg = self.config
        self.world = World(cfg.world, seed)
        self.dt = self.world.dt
        self.tool = ToolParams(mass_kg=self.world.tool_mass, com_T=tuple(self.world.tool_com_T()))
        self._ft_tare = np.zeros(6)
        self.controller = self._make_controller()
        state = self.world.robot_state()
        # the cell's start-up tare: the F/T readings of ticks TARE_START.. (robot held still at
        # home, nothing on the tool) are averaged, then their offset is taken off every reading
        self._tare_buf: list[np.ndarray] | None = [] if cfg.controller.ft_tare_samples else None
        home = state.X_C
        rest_q = quat_from_matrix(home.R)
        self._rest = {"rest_position": tuple(home.p), "rest_quat_wxyz": tuple(rest_q)}
        self.planner = self._make_planner()
        self.fsm = ScrewingFsm(cfg.fsm, at_rest=True)
        self.fsm_out = self.fsm.outputs
        self.operator = Operator(self.world, cfg.operator, seed)
        self.perception = Perception(self.world, self.operator, cfg.vision, seed)
        self.controller.reset(state)
        self.x_p = Pose(home.p.copy(), home.R.copy())
        self.v_p = np.zeros(6)
        self.plan: Plan | None = None
        self.plan_t0 = 0.0
        self._plan_done_sent = True
        self.events: list[TwinEvent] = []
        self._event_seq = 0
        self.fault: Reflex | None = None
        w = self.world
        self.reflexes = ReflexMonitor(
            cfg.safety, w.q_min, w.q_max, TAU_MAX, w.ft_sensor.range, self.dt
        )
        self._brake_q = np.zeros(7)
        self._still_since = 0.0
        self._pending: list[Event] = []
        self.seat_detector = SeatDetector(self.dt)
        self.drive_monitor = DriveMonitor(cfg.drive, self.dt)
        self.screw_results = ScrewResults()  # per-screw results, per tick (sim.screw_results)
        self._drive_screw: str | None = None
        self._hole_of: dict[str, int] = {}
        self._last_good_qpos = self.world.data.qpos.copy()
        self._tick = 0
        self._snapshot: Snapshot | None = None
        self.manual = False  # scenarios: the plan is theirs, not the FSM's
        self.last_output: ControlOutput | None = None

    def _make_controller(self) -> ContactAdaptiveController:
        """The configured controller, with the drill's mass properties from the model (the
        config's ``controller.tool`` is refused: ``sim.config.TOOL_REFUSAL``)."""
        data = {**self.config.controller.model_dump(), "tool": self.tool.model_dump()}
        ctrl = ContactAdaptiveController(ControllerConfig.model_validate(data), dt=self.dt)
        ctrl.tool.tare = self._ft_tare.copy()  # the start-up tare survives gain changes
        # hand guiding slows down as the joints near their speed limits (singularities)
        ctrl.guide_dq_max[:] = self.config.safety.dq_max
        return ctrl

    def _make_planner(self) -> InteractionPlanner:
        """The configured planner; T_rest is the robot's start pose (its home)."""
        data = {**self.config.planner.model_dump(), **self._rest}
        return InteractionPlanner(PlannerConfig.model_validate(data))

    def _check_hole(self, hole: int) -> None:
        if not 0 <= hole < self.world.n_holes:
            raise CommandError(f"hole must be in 0..{self.world.n_holes - 1}, got {hole}", "hole")

    def _refuse_if_latched(self) -> None:
        if self.fault is not None:
            raise ConflictError(
                f"reflex stop ({self.fault.cause}: {self.fault.message}): recover first"
            )

    def recover(self) -> None:
        """Clear a latched reflex: the controller restarts from where the robot is (x_p = x),
        the FSM waits in IDLE (not at rest: REST plans home). Refused when nothing is latched."""
        if self.fault is None:
            raise ConflictError("no reflex to recover from")
        state = self.world.robot_state()
        cause = self.fault.cause
        self.fault = None
        self.reflexes.reset(state.q)
        self.controller.reset(state)
        self.x_p = Pose(state.X_C.p.copy(), state.X_C.R.copy())
        self.v_p = np.zeros(6)
        self.plan = None
        self.last_output = None
        self._event("recover", f"recovered from {cause}", {"cause": cause})
        self._fsm(Recover())

    def _event(self, kind: str, message: str, data: dict[str, Any] | None = None) -> None:
        self._snapshot = None  # something happened: the next snapshot shows it, even paused
        self._event_seq += 1
        self.events.append(TwinEvent(self.world.t, kind, message, data or {}, self._event_seq))
        if len(self.events) > self.MAX_EVENTS:
            del self.events[: -self.MAX_EVENTS]

    def _x_c_now(self) -> Pose:
        if self.last_output is None:
            return self.x_p
        x_c = self.last_output.x_c  # a property: built once here
        return Pose(x_c.p.copy(), x_c.R.copy())

    def _fsm(self, ev: Event) -> None:
        rec = self.fsm.handle(ev, self.world.t)
        cmd_id = ev.cmd_id if isinstance(ev, ButtonPressed) else None  # the host's command
        link = {"cmd_id": cmd_id} if cmd_id is not None else {}
        if rec.changed:
            self._event(
                "fsm",
                f"{rec.from_state}/{rec.from_phase} → {rec.to_state}/{rec.to_phase}: {rec.cause}",
                {"state": str(rec.to_state), "screw": rec.screw_id, **link},
            )
        elif not rec.accepted:
            data = {**link, "cause": rec.cause} if link else None
            self._event("ignored", f"{type(ev).__name__} ignored: {rec.cause}", data)
        if rec.request is not None:
            self._start_plan(rec.request)
        out = self.fsm_out = self.fsm.outputs  # cached: the FSM changes only on events
        self.world.set_drill(out.drill_on)

    def _start_plan(self, req: PlanRequest) -> None:
        start = self._x_c_now()
        self.controller.law.reset()
        X_S = req.X_S
        if X_S is not None and req.target in (Target.SCREW_BOTTOM, Target.RETRACT):
            # along the screw axis from where the bit is now (after the human's coupling)
            z = X_S.R[:, 2]
            along = float((start.p - X_S.p) @ z)
            X_S = Pose(start.p - along * z, X_S.R)
            req = PlanRequest(req.target, req.seq, req.label, req.screw_id, X_S)
        self.manual = False
        self.plan = self.planner.plan(req, start)
        self.plan_t0 = self.world.t
        self._plan_done_sent = False
        self.x_p = start
        self._event(
            "plan",
            f"{req.label}: {self.plan.trajectory.duration:.2f} s",
            {"target": str(req.target), "seq": req.seq},
        )

    def register_detection(self, hole: int, X_S: Pose, info: dict[str, Any]) -> None:
        sid = f"screw-{hole}"
        self._hole_of[sid] = hole
        self._event("vision", f"screw detected at hole {hole}", {"screw": sid, **info})
        self._fsm(ScrewDetected(sid, X_S))

    def _tick_once(self) -> None:
        w = self.world
        t = w.t
        state = w.tick_state()
        if self.fault is None and not w.finite:  # (of the measurement: qpos, qvel)
            self._trip(Reflex("non_finite", "physics diverged (non-finite state)", t))
            state = w.tick_state()
        if self.fault is not None:
            self._brake(state)
            return
        if self._tare_buf is not None and self._tick >= self.TARE_START:
            self._tare(state)
        plan = self.plan
        kf_B = None
        if plan is not None:
            s = plan.trajectory.sample(t - self.plan_t0)
            self.x_p, self.v_p = s.pose, s.v
            if plan.compliant:
                kf_B = plan.kf_B
            if not self._plan_done_sent and plan.trajectory.done(t - self.plan_t0):
                self._plan_done_sent = True
                self._pending.append(TrajectoryDone(plan.seq))
        out = self.controller.update(state, self.x_p, self.v_p if plan is not None else None, kf_B)
        self.last_output = out
        # soft joint limits in the task's nullspace, the torque limits, the reflexes
        reflex = self.reflexes.guard(
            t, state.q, state.dq, out.tau, self.controller.impedance.N, state.J_E, state.v_C,
            state.ft_T, state.ft_saturated, w.cell_contact(), w.tau_cmd,
        )  # fmt: skip
        if reflex is not None:
            self._trip(reflex)
            self._brake(w.tick_state())
            return
        self._sense_and_decide(t)
        self._physics_step()

    def _tare(self, state: Any) -> None:
        """Collect one reading for the start-up tare; at the last, tare the sensor. Skipped
        (no tare) when something moves the robot or touches the tool meanwhile."""
        buf = self._tare_buf
        assert buf is not None
        if self.operator.pushes or self.plan is not None or np.abs(state.dq).max() > 1e-3:
            self._tare_buf = None  # not still: the cell keeps the sensor untared
            return
        buf.append(state.ft_T.copy())
        if len(buf) >= self.config.controller.ft_tare_samples:
            self._ft_tare = self.controller.tool.tare_from(np.array(buf), state.X_T.R)
            self._tare_buf = None
            self._event("tare", "F/T sensor tared", {"tare": [float(v) for v in self._ft_tare]})

    def _physics_step(self) -> None:
        w = self.world
        w.step()
        self._tick += 1
        if self._tick % 100 == 0 and w.is_finite():
            self._last_good_qpos = w.data.qpos.copy()

    def _check_seated(self) -> None:
        out = self.fsm_out
        if out.state is not FsmState.S2 or out.phase is not Phase.DRIVING or out.screw_id is None:
            self.seat_detector.reset()
            self._drive_screw = None
            if self.screw_results.driving is not None:  # left driving without a verdict
                self.screw_results.interrupt(self.world.t)
            return
        hole = self._hole_of.get(out.screw_id)
        if hole is None:
            return
        drive = self.world.drive
        sc = drive.screws[hole]
        results = self.screw_results
        if self._drive_screw != out.screw_id:  # a new S2 attempt
            self._drive_screw = out.screw_id
            self.drive_monitor.start(drive.cam_out_count)
            results.start(out.screw_id, hole, self.world.t, drive.cam_out_count)
        # From the drill and screw state: clutch slipping, or the screw stalled under the drill;
        # seated only at depth, else the attempt ends with its cause (sim.outcome).
        depth = float(self.world.data.qpos[sc.depth_q])
        if self.last_output is not None:  # this tick's F_ext^T, raw and the law's low-pass
            lpf = self.controller.ft_filtered_tool
            results.tick(self.last_output.F_ext_T, lpf, drive.cam_out_count)
        fired = self.seat_detector.update(depth, drive.on, sc.engaged, drive.clutch_slipping)
        verdict = self.drive_monitor.update(
            depth,
            drive.cfg.length_m,
            drive.seated(self.world.data, hole),
            sc.engaged,
            drive.cam_out_count,
            self._plan_done_sent and self.plan is not None,
            fired,
        )
        if verdict is None:
            return
        self.seat_detector.reset()
        self._drive_screw = None
        results.end(self.world.t, verdict.seated, verdict.cause)
        if verdict.seated:
            self._pending.append(ScrewSeated(out.screw_id))
        else:
            self._event(
                "drive", f"{out.screw_id}: {verdict.cause}: {verdict.message}",
                {"screw": out.screw_id, "cause": verdict.cause},
            )  # fmt: skip
            self._pending.append(DriveFailed(out.screw_id, verdict.cause))

    def _trip(self, reflex: Reflex) -> None:
        """Latch a reflex: (state restored if it went non-finite), drill off, the operator lets
        go, no plan, FSM FAULT, one event. The arm is braked from the next tick on."""
        w = self.world
        if reflex.cause == "non_finite" or not w.is_finite():
            w.data.qpos[:] = self._last_good_qpos
            w.data.qvel[:] = 0.0
            mujoco.mj_forward(w.model, w.data)
            mujoco.mj_step1(w.model, w.data)
        w.set_drill(False)
        self.operator.release()
        self.plan = None
        self.fault = reflex
        self._brake_q[:] = w.data.qpos[w.qs]
        self._still_since = w.t
        self._event("fault", f"reflex: {reflex.message}", {"cause": reflex.cause,
                    "values": reflex.values})  # fmt: skip
        self._fsm(Fault(f"{reflex.cause}: {reflex.message}"))

    def _brake(self, state: Any) -> None:
        """The stopped arm: joint-space damping with gravity compensation, then a hold where it
        came to rest: τ = g(q) − M (2ω q̇ + ω² (q − q_hold)), ω = brake_omega (ωT ≪ 1). q_hold
        follows q while the arm still moves (no spring-back), then stays."""
        cfg = self.reflexes.cfg
        w = self.world
        if not (np.isfinite(state.q).all() and np.isfinite(state.dq).all()):
            w.set_arm_torque(np.zeros(7))
            self._physics_step()
            return
        if np.abs(state.dq).max() > 0.05:
            self._brake_q[:] = state.q
            self._still_since = w.t
        auto = cfg.auto_recover_s
        if auto is not None and w.t - self._still_since >= auto:
            self._event("recover", f"automatic recovery after {auto:g} s at rest")
            self.recover()
            return
        om = cfg.brake_omega
        acc = 2.0 * om * state.dq + om * om * (state.q - self._brake_q)
        tau = state.gravity - state.M @ acc
        # the estimators keep running (F_ext^E, F_ext^T, F_H stay live readings while braked);
        # the command is where the arm is, and the torque reported is the brake's
        here = Pose(state.X_C.p.copy(), state.X_C.R.copy())
        out = self.controller.update(state, here, None, None)
        self.last_output = out._replace(tau=tau, x_c=here, x_d=np.zeros(6), x_q=np.zeros(6),
                                        E=np.zeros(6), v_c=np.zeros(6))  # fmt: skip
        w.set_arm_torque(tau)
        self._sense_and_decide(w.t)
        self._physics_step()

    def _sense_and_decide(self, t: float) -> None:
        """The operator acts, vision reports, the S2 outcome is judged, the FSM takes it all."""
        self.operator.update(t, self.dt)
        for ev in self.perception.update(t):
            self._pending.append(ev) if not isinstance(ev, tuple) else self.register_detection(*ev)
        self._check_seated()
        if self._pending:
            pending, self._pending = self._pending, []
            for e in pending:
                self._fsm(e)
