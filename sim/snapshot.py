"""What the twin shows at one instant: :class:`Snapshot`, typed, frozen, nested records.

Frames (``sim.control.state``): X_B the base (= MuJoCo world), X_E the flange, X_C the bit tip
(the controlled point). Units are SI unless a field's name says otherwise (``_mm``, ``_rpm``,
``_deg``). A pose is 7 numbers: position p (3) [m] then the unit quaternion w x y z (4) of the
frame's rotation, both in X_B. A wrench is [force (3) N; torque (3) N·m].

:meth:`Snapshot.to_dict` flattens it into the JSON object the server publishes (the telemetry
message of ``server.protocol``, whose keys are those of the page): records stay the server's
business of naming, the wire's keys do not change with them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

from sim.safety import Reflex
from sim.screw_results import EMPTY as NO_RESULTS
from sim.screw_results import ScrewResultsRecord

#: p (3) [m] + quaternion w x y z (4), in X_B
Pose7 = tuple[float, ...]
#: a 6-vector: [linear (3); angular (3)]
Vec6 = tuple[float, ...]
Point3 = tuple[float, ...]


@dataclass(frozen=True)
class TwinEvent:
    """One thing that happened: sim time ``t`` [s], ``kind``, a sentence, the kind's fields;
    ``seq`` increases per twin since its last reset (clients de-duplicate on it)."""

    t: float
    kind: str
    message: str
    data: dict[str, Any] = field(default_factory=dict)
    seq: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {"seq": self.seq, "t": self.t, "kind": self.kind, "message": self.message,
                **self.data}  # fmt: skip


@dataclass(frozen=True, slots=True)
class FsmRecord:
    """The screwing FSM's outputs (``sim.fsm``)."""

    state: str  #: IDLE, S1, S2, S3 or FAULT
    phase: str  #: the state's phase (e.g. ``driving``)
    instruction: str  #: the sentence the GUI shows the operator
    current_screw: str | None  #: ``screw-<hole>`` being handled, if any
    queue: tuple[str, ...]  #: detected screws waiting, in order


@dataclass(frozen=True, slots=True)
class RobotRecord:
    """The arm: measured, planned and commanded. Poses are of X_C (the bit tip) in X_B."""

    q: tuple[float, ...]  #: joint positions (7,) [rad]
    x: Pose7  #: measured pose of X_C
    x_c: Pose7  #: commanded pose x_c = x_p ⊕ x_d ⊕ x_q (Eq. 5)
    x_p: Pose7  #: planned pose (the trajectory's sample)
    E: Vec6  #: x_c − x_p = x_d + x_q [m ×3, rad ×3] (rotation vector), in X_B
    x_d: Vec6  #: the human-guided offset (Eq. 6) [m ×3, rad ×3], in X_B
    x_q: Vec6  #: the tool-contact offset (Eq. 8) [m ×3, rad ×3], in X_B
    tau: tuple[float, ...]  #: commanded joint torques (7,) [N·m]


@dataclass(frozen=True, slots=True)
class WrenchesAtE:
    """The controller's wrench estimates, about X_E (the flange), resolved in X_B."""

    F_ext_T_at_E: Vec6  #: from the F/T sensor, the drill's weight removed
    F_ext_E_at_E: Vec6  #: from the joint torques (momentum observer)
    F_H_at_E: Vec6  #: the human's, F_H = F_ext^E − LPF(F_ext^T) (Eq. 7)


@dataclass(frozen=True, slots=True)
class DrillRecord:
    on: bool
    speed_rpm: float  #: spindle speed [rpm]
    motor_torque_nm: float  #: motor torque [N·m]
    clutch_slipping: bool
    engaged_screw: int | None  #: hole of the screw the bit drives, if any
    cam_out_count: int  #: cam-outs since the reset


@dataclass(frozen=True, slots=True)
class ScrewRecord:
    hole: int
    id: str  #: ``screw-<hole>``
    placed: bool
    depth_mm: float  #: thread depth [mm]
    angle_rad: float  #: turned angle [rad]
    engaged: bool
    seated: bool
    torque_nm: float  #: thread torque [N·m]
    axial_force_n: float  #: axial force on the screw [N]


@dataclass(frozen=True, slots=True)
class DetectionRecord:
    """A screw the vision located (``sim.perception``)."""

    position: Point3  #: the detected screw origin X_S in X_B [m]
    normal: Point3  #: the detected screw axis z_S in X_B (unit)
    skeleton_error_mm: float  #: hand-held estimate vs truth [mm]
    detection_error_mm: float  #: detection vs truth [mm]
    normal_error_deg: float  #: detected axis vs truth [deg]
    hole: int
    t: float  #: sim time of the detection [s]


@dataclass(frozen=True, slots=True)
class VisionRecord:
    hold_state: str  #: idle, holding, ...
    hold_countdown_s: float | None  #: time left of the hold that triggers detection [s]
    hold_progress: float  #: 0..1 of that hold
    waiting_for_camera: bool
    detections: tuple[DetectionRecord, ...]  #: the last six
    last_error: str | None
    buttons: Mapping[str, float]  #: virtual button press progress 0..1
    markers: Mapping[str, Point3]  #: virtual button markers in X_B [m]


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything a client shows, at one instant (see the module docstring for frames)."""

    sim_time_s: float  #: sim time [s]
    fsm: FsmRecord
    robot: RobotRecord
    wrenches: WrenchesAtE
    drill: DrillRecord
    screws: tuple[ScrewRecord, ...]  #: the placed screws
    vision: VisionRecord
    events: tuple[TwinEvent, ...]  #: the last 20
    fault: Reflex | None  #: the latched reflex: cause, message, t, values
    controller_mode: Literal["adaptive", "impedance"]
    planned_path: tuple[Point3, ...]  #: 21 points of the active plan in X_B [m]
    #: per-screw results, accumulated every tick (``sim.screw_results``; not in ``to_dict``:
    #: the server serves them at GET /api/screws/results)
    screw_results: ScrewResultsRecord = NO_RESULTS

    def to_dict(self) -> dict[str, Any]:
        """The published JSON object (flat keys: the page's; see the module docstring)."""
        fsm, robot, w, v = self.fsm, self.robot, self.wrenches, self.vision
        return {
            "sim_time_s": self.sim_time_s,
            "fsm_state": fsm.state,
            "fsm_phase": fsm.phase,
            "instruction": fsm.instruction,
            "current_screw": fsm.current_screw,
            "queue": fsm.queue,
            "q": robot.q,
            "x": robot.x,
            "x_c": robot.x_c,
            "x_p": robot.x_p,
            "E": robot.E,
            "x_d": robot.x_d,
            "x_q": robot.x_q,
            "F_ext_T": w.F_ext_T_at_E,
            "F_ext_E": w.F_ext_E_at_E,
            "F_H": w.F_H_at_E,
            "tau": robot.tau,
            "drill": asdict(self.drill),
            "screws": tuple(asdict(s) for s in self.screws),
            "vision": {
                "hold_state": v.hold_state,
                "hold_countdown_s": v.hold_countdown_s,
                "hold_progress": v.hold_progress,
                "waiting_for_camera": v.waiting_for_camera,
                "detections": [asdict(d) for d in v.detections],
                "last_error": v.last_error,
                "buttons": dict(v.buttons),
                "markers": dict(v.markers),
            },
            "events": tuple(e.to_dict() for e in self.events),
            "fault": None if self.fault is None else self.fault.to_dict(),
            "controller_mode": self.controller_mode,
            "planned_path": self.planned_path,
        }


def blank(sim_time_s: float = 0.0) -> Snapshot:
    """A snapshot of nothing: zero pose and wrenches, no screw, no plan (for stand-in twins)."""
    pose = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
    zeros = (0.0,) * 6
    return Snapshot(
        sim_time_s=sim_time_s,
        fsm=FsmRecord("IDLE", "waiting", "", None, ()),
        robot=RobotRecord((0.0,) * 7, pose, pose, pose, zeros, zeros, zeros, (0.0,) * 7),
        wrenches=WrenchesAtE(zeros, zeros, zeros),
        drill=DrillRecord(False, 0.0, 0.0, False, None, 0),
        screws=(),
        vision=VisionRecord("idle", None, 0.0, False, (), None, {}, {}),
        events=(),
        fault=None,
        controller_mode="adaptive",
        planned_path=(),
    )
