"""``cotwin run insert``: the paper's Fig. 6 trial, S2 (insert_screw) alone.

The bit is coupled with a screw (placed in hole 1, mated 2 mm), then the robot is commanded
``stroke`` (0.15 m, as in the paper) along the screw axis with the drill running, under either
the contact-adaptive controller (K_f z on the screw axis) or the plain impedance controller
(K_f = 0, the paper's "stiff K_f" baseline). Runs on the real :class:`~sim.twin.Twin`, vision
off (the screw frame is the true one: this trial is about the controller, not the detection).

Summary keys: controller, kf_z, peak_force_z_n / final_force_z_n (F_ext^T along the screw axis,
what the paper plots; final = mean of the last 0.5 s), peak_contact_force_n (ground truth of
the bit-head contact, for reference), screw_seated, time_to_seat_s (from the stroke start),
screw_depth_mm, over_damage_limit, damage_limit_n, curve (t, F_z, E_z samples at 100 Hz).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sim.config import apply_overrides, load_config
from sim.planner import T_screw_above, T_screw_bottom, Target
from sim.twin import Twin

HOLE = 1


def _settle(tw: Twin, seconds: float) -> None:
    tw.step(int(seconds / tw.dt))


def run(overrides: dict[str, str] | None = None, seed: int = 0) -> dict[str, Any]:
    wall0 = time.perf_counter()
    ov = dict(overrides or {})
    mode = ov.pop("controller", "adaptive")
    if mode not in ("adaptive", "impedance"):
        raise ValueError(f"--controller must be adaptive or impedance, got {mode!r}")
    tail_s = float(ov.pop("tail_s", "3.0"))
    cfg = apply_overrides(load_config(ov), {"vision.enabled": False})
    tw = Twin(cfg, seed)
    w = tw.world
    w.place_screw(HOLE)
    X_S = w.screw_frame(HOLE)
    pl = tw.planner
    # 1. go above the screw, then down until the bit rests in the socket (the coupling)
    start = tw._x_c_now()
    tw.plan = pl.plan_to(start, T_screw_above(X_S, 0.01, start.R), label="approach")
    tw.plan_t0, tw._plan_done_sent = w.t, True
    _settle(tw, tw.plan.trajectory.duration + 0.3)
    start = tw._x_c_now()
    tw.plan = pl.plan_to(
        start, T_screw_above(X_S, -0.0015, start.R), label="couple", limits=pl.config.insert_limits
    )
    tw.plan_t0 = w.t
    _settle(tw, tw.plan.trajectory.duration + 0.5)
    coupled = w.drive.screws[HOLE].engaged
    # 2. S2: drill on, stroke along the axis
    tw.set_mode(mode)
    kf_S = np.array(cfg.planner.kf_S) if mode == "adaptive" else np.zeros(6)
    start = tw._x_c_now()
    tw.controller.law.reset()
    goal = T_screw_bottom(X_S, cfg.planner.stroke_m, start.R)
    tw.plan = pl.plan_to(
        start,
        goal,
        label="insert",
        kf_S=kf_S,
        X_S=X_S,
        limits=pl.config.insert_limits,
        target=Target.SCREW_BOTTOM,
    )
    tw.plan_t0 = t_stroke = w.t
    w.set_drill(True)
    z = X_S.R[:, 2]
    curve: list[tuple[float, float, float]] = []
    peak, peak_contact = 0.0, 0.0
    seated_t: float | None = None
    duration = tw.plan.trajectory.duration + tail_s
    n = int(duration / tw.dt)
    forces = np.zeros(n)
    kf_B = tw.plan.kf_B
    for i in range(n):
        # The paper's S2 keeps K_f on the axis for the whole stroke (FSM-free here).
        s = tw.plan.trajectory.sample(w.t - tw.plan_t0)
        state = w.robot_state()
        out = tw.controller.update(state, s.pose, s.v, kf_B if mode == "adaptive" else None)
        tw._last = out
        w.set_arm_torque(out.tau)
        w.step()
        f = float(out.F_ext_T[:3] @ z)  # the screw pushing the bit back along its axis (>0)
        forces[i] = f
        peak = max(peak, f)
        sc = w.drive.screws[HOLE]
        peak_contact = max(peak_contact, sc.axial)
        if seated_t is None and w.drive.seated(w.data, HOLE):
            seated_t = w.t - t_stroke
        if i % 10 == 0:
            curve.append((round(w.t - t_stroke, 3), round(f, 3), round(float(out.E[:3] @ z), 6)))
        if not w.is_finite():
            raise RuntimeError("simulation diverged during the insert trial")
    w.set_drill(False)
    final = float(np.mean(forces[-500:]))
    st = w.drive.screw_state(w.data, HOLE)
    return {
        "controller": mode,
        "kf_z": float(kf_S[2]),
        "peak_force_z_n": float(peak),
        "final_force_z_n": final,
        "peak_contact_force_n": float(peak_contact),
        "screw_seated": bool(st.seated),
        "time_to_seat_s": seated_t,
        "screw_depth_mm": st.depth_m * 1e3,
        "coupled_before_stroke": bool(coupled),
        "over_damage_limit": bool(peak > cfg.damage_limit_n),
        "damage_limit_n": cfg.damage_limit_n,
        "stroke_m": cfg.planner.stroke_m,
        "stroke_duration_s": tw.plan.trajectory.duration,
        "cam_outs": w.drive.cam_out_count,
        "curve": curve,
        "sim_time_s": w.t,
        "wall_time_s": time.perf_counter() - wall0,
    }
