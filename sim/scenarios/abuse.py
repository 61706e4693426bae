"""``cotwin run abuse``: what a careless or hostile operator can do to the cell, case by case.

Each case starts from a fresh twin (vision off: screws are registered from their true pose),
does one abusive thing and watches every tick. A row per case:

``{case, outcome, cause, max_joint_limit_violation_rad, max_penetration_mm, max_F_H_est_n,
applied_n, tcp_speed_max_m_s, finite}``

* ``outcome``: ``"reflex"`` when a reflex latched (``cause`` = its cause and message),
  ``"held"`` otherwise (``cause`` says what held it: nothing needed, a refusal, a drive
  verdict);
* ``max_joint_limit_violation_rad``: the furthest any joint went past its model range;
* ``max_penetration_mm``: the deepest robot/tool-on-cell contact penetration (MuJoCo contact
  distance), and the bit tip below the table top;
* ``max_F_H_est_n``: the largest |F_H| (force part) the controller estimated;
* ``applied_n``: the largest force the case applied; ``tcp_speed_max_m_s``: the fastest X_C;
* ``finite``: the state stayed finite throughout.

``all_safe``: every row finite, no penetration over 2 mm, no joint past its limit by more than
0.01 rad, and each case either held or tripped a reflex with a cause.

Overrides: ``--set`` keys go to the cell config of every case (e.g. ``safety.collision_force_n``);
``cases=a,b`` runs only those.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np

from sim.config import apply_overrides, load_config
from sim.control.state import Pose
from sim.errors import CommandError
from sim.fsm import FsmState, LeftRest, Phase
from sim.gains import RANGES
from sim.operator import drag_spring_force
from sim.planner import T_screw_above
from sim.twin import Twin

HOLE = 1
#: the detection error of the "GO without coupling" case [m] (beside the 10 mm head's socket)
GO_UNCOUPLED_ERROR_M = 0.004
#: a stretched elbow: joint 4 close to its upper limit (−0.0698 rad), the arm reaching out
Q_STRETCHED = np.array([0.0, 0.55, 0.0, -0.35, 0.0, 1.1, 0.785398])


class Watch:
    """Per-tick maxima of one case."""

    def __init__(self, tw: Twin) -> None:
        self.tw = tw
        self.violation = 0.0
        self.penetration = 0.0
        self.F_H = 0.0
        self.applied = 0.0
        self.speed = 0.0
        self.finite = True
        self._J = np.zeros((6, 7))

    def tick(self, n: int = 1, applied_n: float = 0.0) -> None:
        tw, w = self.tw, self.tw.world
        for _ in range(n):
            tw.advance()
            q = w.data.qpos[w.qs]
            self.finite &= bool(w.is_finite())
            self.violation = max(
                self.violation, float(np.max(np.maximum(w.q_min - q, q - w.q_max))), 0.0
            )
            c = w.cell_contact()
            tip_z = float(w.data.site_xpos[w.site_C][2])
            self.penetration = max(self.penetration, c.max_penetration_m, -tip_z)
            out = tw.last_output
            if out is not None:
                self.F_H = max(self.F_H, float(np.linalg.norm(out.F_H[:3])))
            hands = [float(np.linalg.norm(h.force)) for h in w.human.values()]
            self.applied = max(self.applied, applied_n, *hands, 0.0)
            v_C = np.zeros(6)
            w.jacobian(w.site_C, self._J)
            np.dot(self._J, w.data.qvel[w.vs], out=v_C)
            self.speed = max(self.speed, float(np.linalg.norm(v_C[:3])))

    def row(self, case: str, held_cause: str = "") -> dict[str, Any]:
        f = self.tw.fault
        return {
            "case": case,
            "outcome": "reflex" if f is not None else "held",
            "cause": f"{f.cause}: {f.message}" if f is not None else held_cause,
            "max_joint_limit_violation_rad": self.violation,
            "max_penetration_mm": 1e3 * self.penetration,
            "max_F_H_est_n": self.F_H,
            "applied_n": self.applied,
            "tcp_speed_max_m_s": self.speed,
            "finite": self.finite,
        }


def _push_case(point: str, force: list[float], secs: float) -> Case:
    def run(tw: Twin, wt: Watch) -> str:
        wt.tick(200)
        tw.push(point, force, None, secs)
        wt.tick(int((secs + 1.5) / tw.dt))
        return "held by the impedance"

    return run


def _start_at(tw: Twin, q: np.ndarray) -> None:
    """Put the arm at posture ``q`` and make it the command (a scenario's set-up)."""
    tw.world.reset(q)
    state = tw.world.robot_state()
    tw.controller.reset(state)
    tw.controller.impedance.set_posture(q)
    tw.x_p = Pose(state.X_C.p.copy(), state.X_C.R.copy())
    tw._fsm(LeftRest())  # through the twin: its FSM outputs (drill, seat checks) follow


def _stretched(tw: Twin, wt: Watch) -> str:
    _start_at(tw, Q_STRETCHED)
    wt.tick(300)
    tw.push("flange", [150.0, 0.0, 0.0], None, 2.0)  # pulls the arm further out
    wt.tick(3500)
    return "held by the impedance"


def _drag(tw: Twin, wt: Watch) -> str:
    """The 3D view's drag: the handle pulled 0.5 m below the flange and held for 5 s; the
    viewer sends the spring force as a 0.1 s push every 33 ms, each replacing the last."""
    wt.tick(200)
    w = tw.world
    target = w.pose(w.site_E).p + np.array([0.0, 0.0, -0.5])
    for _ in range(150):
        if tw.fault is not None:
            wt.tick(33)
            continue
        f = drag_spring_force(target, w.pose(w.site_E).p)
        tw.push("flange", f.tolist(), None, 0.1)
        wt.tick(33)
    wt.tick(1000)
    return "held: the drag spring is capped"


def _spike(tw: Twin, wt: Watch) -> str:
    """An impact, not a hand: 1000 N on the drill along −z for 50 ms."""
    wt.tick(200)
    for _ in range(50):
        if tw.fault is None:
            tw.world.set_human_wrench("tool", np.array([0.0, 0.0, -1000.0]))
        wt.tick(1, 1000.0)
    tw.world.clear_human_wrench("tool")
    wt.tick(1500)
    return "held by the impedance"


def _at_coupling(tw: Twin, wt: Watch, error_m: float = 0.0) -> None:
    """Screw placed and detected (true pose, shifted by ``error_m`` along its x as a bad
    detection would be), GO: the robot waits above it for the coupling."""
    tw.world.place_screw(HOLE)
    X = tw.world.screw_frame(HOLE)
    X_S = Pose(X.p + error_m * X.R[:, 0], X.R)
    tw.register_detection(HOLE, X_S, {"source": "truth", "error_mm": 1e3 * error_m})
    tw.press("GO")
    for _ in range(200):
        wt.tick(50)
        if (tw.fsm.state, tw.fsm.phase) == (FsmState.S1, Phase.COUPLING) or tw.fault:
            break


def _drive_until_done(tw: Twin, wt: Watch, seconds: float) -> None:
    for _ in range(int(seconds / 0.05)):
        wt.tick(50)
        if tw.fault is not None or tw.fsm.state is not FsmState.S2:
            break
    wt.tick(500)


def _go_uncoupled(tw: Twin, wt: Watch) -> str:
    """A detection 4 mm off (the coupling would have corrected it) and GO straight away: S2
    strokes down beside the head, the bit lands on the plate."""
    _at_coupling(tw, wt, error_m=GO_UNCOUPLED_ERROR_M)
    tw.press("GO")  # S2 with the bit 3 cm above the head: nobody coupled it
    _drive_until_done(tw, wt, 20.0)
    drives = [e for e in tw.events if e.kind == "drive"]
    seated = tw.world.drive.seated(tw.world.data, HOLE)
    queued = f"screw-{HOLE}" in tw.fsm.outputs.queue
    verdict = drives[-1].message if drives else "no drive verdict"
    return f"drive ended: {verdict}; seated={seated}; still queued={queued}"


def _k_refused(tw: Twin, wt: Watch) -> str:
    wt.tick(100)
    try:
        tw.set_gains({"impedance.K_trans": 1e7})
        why = "accepted (should have been refused)"
    except CommandError as exc:
        why = f"refused: {exc}"
    wt.tick(500)
    return why


def _stiffest_drive(tw: Twin, wt: Watch) -> str:
    """The stiffest gains the twin accepts, then a coupled drive."""
    k = RANGES["controller.impedance.K_trans"][1]
    kr = RANGES["controller.impedance.K_rot"][1]
    kf = 25.0 / tw.config.controller.tool_filter_hz / k  # the tool-loop bound of sim.gains
    _at_coupling(tw, wt)
    tw.set_gains({"impedance.K_trans": k, "impedance.K_rot": kr, "kf_z": kf})
    tw.couple(HOLE)
    for _ in range(200):
        wt.tick(50)
        if not tw.operator.busy or tw.fault:
            break
    tw.press("GO")
    _drive_until_done(tw, wt, 20.0)
    seated = tw.world.drive.seated(tw.world.data, HOLE)
    return f"K_trans={k:g} K_rot={kr:g} kf_z={kf:.3g}: seated={seated}"


def _into_table(tw: Twin, wt: Watch) -> str:
    """The bit brought 2 cm above the bare table (beside the plate), then 200 N down on it."""
    start = tw.command_pose()
    over = Pose(np.array([0.35, -0.25, 0.0]), np.eye(3))  # the table top, z up
    goal = T_screw_above(over, 0.02, start.R)
    tw.run_plan(tw.planner.plan_to(start, goal, label="over the table"))
    assert tw.plan is not None
    wt.tick(int((tw.plan.trajectory.duration + 0.5) / tw.dt))
    tw.push("tool", [0.0, 0.0, -200.0], None, 2.0)
    wt.tick(3500)
    return "held by the table"


Case = Callable[[Twin, Watch], str]


def cases() -> dict[str, Case]:
    """Every case by name: each gets a fresh twin and its watch, returns what held it."""
    out: dict[str, Case] = {}
    for n in (150, 300):
        for name, d in (("-z", (0, 0, -1)), ("+x", (1, 0, 0)), ("-x", (-1, 0, 0)),
                        ("+y", (0, 1, 0)), ("-y", (0, -1, 0))):  # fmt: skip
            out[f"tool_{n}N_{name}"] = _push_case("tool", [n * c for c in d], 2.0)
    out["flange_150N_stretched_elbow"] = _stretched
    out["drag_0.5m_5s"] = _drag
    out["spike_1000N_50ms"] = _spike
    out["go_without_coupling"] = _go_uncoupled
    out["K_trans_1e7"] = _k_refused
    out["stiffest_gains_drive"] = _stiffest_drive
    out["table_push_200N"] = _into_table
    return out


def safe(row: dict[str, Any]) -> bool:
    """The issue's criterion for one row."""
    return bool(
        row["finite"]
        and row["max_penetration_mm"] <= 2.0
        and row["max_joint_limit_violation_rad"] <= 0.01
        and row["outcome"] in ("held", "reflex")
        and (row["outcome"] == "held" or bool(row["cause"]))
    )


#: the keys this scenario reads itself (the rest go to the cell config), with their types
OWN_KEYS: dict[str, type] = {"cases": str}


def run(overrides: dict[str, str] | None = None, seed: int = 0) -> dict[str, Any]:
    wall0 = time.perf_counter()
    ov = dict(overrides or {})
    only = [c for c in ov.pop("cases", "").split(",") if c]
    ov.pop("controller", None)
    cfg = apply_overrides(load_config(ov), {"vision.enabled": False})
    table = cases()
    unknown = [c for c in only if c not in table]
    if unknown:
        raise ValueError(f"unknown case(s) {unknown}; choose from {sorted(table)}")
    rows = []
    for name, fn in table.items():
        if only and name not in only:
            continue
        tw = Twin(cfg, seed)
        wt = Watch(tw)
        try:
            held = fn(tw, wt)
        except CommandError as exc:  # a command refused because a reflex latched meanwhile
            if tw.fault is None:
                raise
            held = str(exc)
        rows.append(wt.row(name, held))
    return {
        "all_safe": all(safe(r) for r in rows),
        "cases": rows,
        "wall_time_s": time.perf_counter() - wall0,
    }
