"""``cotwin run two-screws``: the paper's Fig. 7, the whole framework, headless.

The simulated operator follows the GUI as a person would: places screw 1 (mating + 3 s hold),
waits for "remove your hand", presses BUTTON_GO on the virtual button board; while the robot goes
to the screw (S1) places screw 2; when the robot waits at the screw, couples the bit with the
screw by pushing the robot (the controller's human term), presses GO (S2: drill, stroke along
the axis, compliant K_f); when the screw is in and the robot has backed off, presses GO for the
next screw, and so on; the last screw sends the robot to rest (S3).

``--set rest_in=S1`` or ``rest_in=S2`` also presses REST (on the GUI, instantly) once while the
robot is in that state on screw 1 (moving to it / with the screw half-driven); once at rest the
operator presses GO again and the cell resumes (S1 to the same screw, coupling, S2 drives it on).
The second screw is placed after that trial.

Summary: ``success``, ``seed``, ``fsm_trace``, ``screws`` (per screw: ``seated``,
``peak_force_z_raw_n`` / ``peak_force_z_n`` (F_ext^T along the screw axis in S2: the 1 kHz
peak / through the filter named in ``ft_filter``), ``cam_outs`` with causes, ``final_force_z_n``,
``detection_error_mm``, ``normal_error_deg``, ``skeleton_error_mm``, ``human_correction_mm``),
``force_curve_similarity`` (0..1: Pearson correlation of the two S2 force curves, resampled on
the normalised S2 time, clipped at 0), ``over_damage_limit`` (a raw 1 kHz peak above the limit),
``cam_outs_per_screw``, ``failure`` (why, if not success),
``rest_at_rest`` (the REST trial reached the rest pose), ``min_clearance_m`` (bit tip above the
plate outside S2), ``collision_ticks`` (ticks with the robot or drill touching table or plate).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from sim.config import load_config
from sim.fsm import FsmState, Phase
from sim.kernels.cell import geom_pair_contacts
from sim.scenarios.signals import FT_FILTER_HZ, FT_FILTER_NAME, lowpass_alpha
from sim.twin import Twin

HOLES = (1, 4)
TIME_LIMIT_S = 90.0


def _similarity(a: np.ndarray, b: np.ndarray) -> float:
    if len(a) < 10 or len(b) < 10:
        return 0.0
    x = np.linspace(0.0, 1.0, 200)
    fa = np.interp(x, np.linspace(0.0, 1.0, len(a)), a)
    fb = np.interp(x, np.linspace(0.0, 1.0, len(b)), b)
    if fa.std() < 1e-9 or fb.std() < 1e-9:
        return 0.0
    return max(0.0, float(np.corrcoef(fa, fb)[0, 1]))


#: the keys this scenario reads itself (the rest go to the cell config), with their types
OWN_KEYS: dict[str, type] = {"rest_in": str}


def run(overrides: dict[str, str] | None = None, seed: int = 0) -> dict[str, Any]:
    wall0 = time.perf_counter()
    ov = dict(overrides or {})
    rest_in = ov.pop("rest_in", None)
    if rest_in not in (None, "S1", "S2"):
        raise ValueError(f"rest_in must be S1 or S2, got {rest_in!r}")
    cfg = load_config(ov)
    tw = Twin(cfg, seed)
    w, op = tw.world, tw.operator
    dt = tw.dt
    alpha = lowpass_alpha(dt, FT_FILTER_HZ)
    curves: dict[int, list[float]] = {h: [] for h in HOLES}
    raw_peak: dict[int, float] = {h: 0.0 for h in HOLES}
    raw_peak_i: dict[int, int] = {h: 0 for h in HOLES}  # sample of the raw peak in the S2 curve
    f_filt = 0.0
    coupled: set[int] = set()
    detected: dict[int, dict[str, Any]] = {}
    placed_second = False
    rest_done = rest_in is None
    rest_reached = False
    failure: str | None = None
    min_clear = np.inf
    collisions = 0
    m = w.model
    env_geom = np.zeros(m.ngeom, dtype=bool)  # the table and the plate
    env_geom[[m.geom("table").id, m.geom("plate_g").id]] = True
    d = w.data
    tip = d.site_xpos[w.site_C]  # a view: the bit tip as MuJoCo moves it
    hole0 = w.hole_frame(HOLES[0])  # the plate does not move
    p0, z0 = hole0.p, hole0.R[:, 2].copy()
    hole_of = {f"screw-{h}": h for h in HOLES}
    # each screw's axis z of X_S: its joints slide along and turn about it, so it keeps the
    # plate's orientation (taken once, at the first tick it is needed)
    axis: dict[int, np.ndarray] = {}
    z_none = np.array([0, 0, 1.0])
    everything = np.ones(m.ngeom, dtype=bool)
    no_idx = np.zeros(0, dtype=np.int64)  # geom_pair_contacts: count only

    op.place_screw(HOLES[0])
    n_max = int(TIME_LIMIT_S / dt)
    for _ in range(n_max):
        tw.advance()
        fo = tw.fsm_out  # the twin's FSM outputs, rebuilt only when an event changes them
        for det in tw.perception.detections:
            detected.setdefault(det["hole"], det)
        cur = hole_of.get(fo.screw_id or "")
        # S2 force curve of the current screw
        out = tw.last_output
        if out is not None and fo.state is FsmState.S2 and fo.phase is Phase.DRIVING:
            if cur is not None and cur not in axis:
                axis[cur] = w.screw_frame(cur).R[:, 2].copy()
            z = axis[cur] if cur is not None else z_none
            f_raw = float(out.F_ext_T[:3].dot(z))
            f_filt += alpha * (f_raw - f_filt)
            if cur is not None:
                curves[cur].append(f_filt)
                if f_raw > raw_peak[cur]:
                    raw_peak[cur], raw_peak_i[cur] = f_raw, len(curves[cur]) - 1
        # clearance of the bit tip above the plate outside S2 (no collision on the way)
        if fo.state is not FsmState.S2:
            min_clear = min(min_clear, float((tip - p0).dot(z0)))
        if d.ncon:  # contacts of anything with the table or plate (robot, drill)
            con = d.contact  # (geom1, geom2: MuJoCo's binding sizes them by ncon)
            collisions += geom_pair_contacts(con.geom1, con.geom2, env_geom, everything, no_idx)
        if tw.fault:
            failure = f"reflex: {tw.fault.cause}: {tw.fault.message}"
            break
        # -- an emergency REST from the GUI (instant, unlike the 1 s dwell of the marker) ------
        if not rest_done and fo.state.value == rest_in and cur == HOLES[0]:
            driving = fo.phase is Phase.DRIVING and w.drive.screws[HOLES[0]].engaged
            moving = fo.phase is Phase.MOVING and fo.state is FsmState.S1
            if (rest_in == "S1" and moving) or (rest_in == "S2" and driving):
                # halfway: S1 some time into the move, S2 with the screw half-driven
                depth = float(w.data.qpos[w.drive.screws[HOLES[0]].depth_q])
                half = cfg.world.screw.length_m / 2
                if rest_in == "S1" or depth > half:
                    tw.press("REST", source="gui")
                    rest_done = True
                    continue
        if op.busy:
            continue
        # -- the operator reads the GUI and acts --------------------------------------------
        if fo.state is FsmState.IDLE and fo.at_rest and rest_done and rest_in and not rest_reached:
            rest_reached = True
            coupled.discard(HOLES[0])
        if fo.state is FsmState.IDLE and fo.queue:
            op.press("GO")
            if not placed_second and rest_done:
                placed_second = True
                op.place_screw(HOLES[1])
            continue
        if fo.state is FsmState.S1 and fo.phase is Phase.COUPLING and cur is not None:
            if cur not in coupled:
                coupled.add(cur)
                op.couple(cur)
            else:
                op.press("GO")
            continue
        if fo.state is FsmState.IDLE and fo.at_rest and not fo.queue and len(tw.fsm.seated) == 2:
            break
    else:
        failure = failure or f"not finished within {TIME_LIMIT_S} s of simulated time"

    seated = [bool(w.drive.seated(w.data, h)) for h in HOLES]
    screws = []
    for h in HOLES:
        c = np.asarray(curves[h])
        det = detected.get(h, {})
        screws.append(
            {
                "hole": h,
                "seated": bool(w.drive.seated(w.data, h)),
                "peak_force_z_raw_n": raw_peak[h] if c.size else None,
                "peak_force_z_n": float(c.max()) if c.size else None,
                "peak_raw_t_s": raw_peak_i[h] * dt if c.size else None,
                "peak_filtered_t_s": float(np.argmax(c)) * dt if c.size else None,
                "s2_duration_s": c.size * dt,
                "cam_outs": sum(1 for co in w.drive.cam_outs if co.screw == h),
                "cam_out_causes": sorted({co.cause for co in w.drive.cam_outs if co.screw == h}),
                "final_force_z_n": float(c[-200:].mean()) if c.size else None,
                "detection_error_mm": det.get("detection_error_mm"),
                "normal_error_deg": det.get("normal_error_deg"),
                "skeleton_error_mm": det.get("skeleton_error_mm"),
                "human_correction_mm": 1e3 * op.log.corrections[h]
                if h in op.log.corrections
                else None,
            }
        )
    peaks = [raw_peak[h] for h in HOLES]  # raw 1 kHz, as the sensor sees it
    over = any(p > cfg.damage_limit_n for p in peaks)
    if failure is None and not all(seated):
        failure = f"screws not seated: {[h for h, s in zip(HOLES, seated, strict=True) if not s]}"
    if failure is None and collisions:
        failure = f"the robot touched the table or plate ({collisions} ticks)"
    if failure is None and over:
        failure = "axial force over the damage limit"
    if failure is None and op.log.couple_failures:
        failure = f"coupling failed on holes {op.log.couple_failures}"
    if failure is None and rest_in and not rest_reached:
        failure = "REST did not reach the rest pose"
    return {
        "success": failure is None,
        "seed": seed,
        "failure": failure,
        "fsm_trace": tw.fsm.trace,
        "screws": screws,
        "force_curve_similarity": _similarity(
            np.asarray(curves[HOLES[0]]), np.asarray(curves[HOLES[1]])
        ),
        "over_damage_limit": over,
        "rest_in": rest_in,
        "rest_at_rest": rest_reached if rest_in else None,
        "min_clearance_m": float(min_clear),
        "collision_ticks": collisions,
        "cam_outs": w.drive.cam_out_count,
        "cam_outs_per_screw": w.drive.cam_out_count / len(HOLES),
        "ft_filter": FT_FILTER_NAME,
        "reflex": None if tw.fault is None else tw.fault.to_dict(),
        "reflex_margins": tw.reflexes.margins(),
        "events": [e.message for e in tw.events if e.kind in ("fsm", "ignored", "fault")][-40:],
        "sim_time_s": w.t,
        "wall_time_s": time.perf_counter() - wall0,
    }
