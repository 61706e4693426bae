"""``cotwin run screw-physics``: the thread, clutch and cam-out model on a test rig.

The rig (models/screw_rig.xml) holds the drill's spindle on a vertical slide above one hole and
presses it down with a known axial force (its weight is compensated), so the screw model is
measured without the arm or a controller in the loop. Three trials, each from a fresh rig:

1. push alone: 150 N for 0.5 s with the drill off → ``self_locking``, ``coupling_error_mm``;
2. run-down under 30 N with the drill on, to seating and clutch slip → ``advance_per_rev_mm``,
   ``rundown_torque_nm``, ``seated``, ``seat_depth_mm``, ``clutch_slip_torque_nm`` (the torque
   the slipping clutch holds) and ``peak_torque_nm`` (the seating transient: the spindle's inertia
   drives the screw past the clutch setting for a few ms, as on a real hard joint);
3. low axial force (2 N) on a nearly seated screw → ``cam_out``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import mujoco
import numpy as np

from sim.screw import DrillConfig, ScrewConfig, ScrewDrive, ScrewState
from sim.world import MODELS, add_screw, quiet_compile


class ScrewRig:
    """One hole, one screw, the spindle on a slide pushed with a held axial force [N]."""

    def __init__(self, screw: ScrewConfig | None = None, drill: DrillConfig | None = None) -> None:
        self.screw_cfg = screw or ScrewConfig()
        spec = mujoco.MjSpec.from_file(str(MODELS / "screw_rig.xml"))
        add_screw(spec, spec.site("hole_0"), 0, self.screw_cfg)
        self.model = quiet_compile(spec)
        self.data = mujoco.MjData(self.model)
        self.drive = ScrewDrive(self.model, 1, self.screw_cfg, drill or DrillConfig())
        j = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_JOINT, "rig_z")
        self.rig_v = int(self.model.jnt_dofadr[j])
        rig_body = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_BODY, "rig")
        self.weight = float(self.model.body_subtreemass[rig_body]) * 9.81
        self.axial_force = 0.0
        mujoco.mj_forward(self.model, self.data)

    def place(self, depth_m: float | None = None) -> None:
        self.drive.place(self.data, 0, depth_m)
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        m, d = self.model, self.data
        for _ in range(n):
            mujoco.mj_step1(m, d)
            d.qfrc_applied[:] = 0.0
            d.xfrc_applied[:] = 0.0
            d.qfrc_applied[self.rig_v] = self.weight - self.axial_force
            self.drive.apply(d, d.qfrc_applied)
            mujoco.mj_step2(m, d)
            self.drive.measure(d)

    @property
    def state(self) -> ScrewState:
        return self.drive.screw_state(self.data, 0)


def run(overrides: dict[str, str] | None = None, seed: int = 0) -> dict[str, Any]:
    del overrides, seed  # the rig is deterministic; its parameters are the config defaults
    wall0 = time.perf_counter()
    sim_time = 0.0
    cfg = ScrewConfig()

    # 1. Push alone, drill off.
    rig = ScrewRig()
    rig.place()
    rig.axial_force = 150.0
    rig.step(100)
    d0 = rig.state.depth_m
    err = 0.0
    for _ in range(500):
        rig.step()
        err = max(err, abs(rig.state.coupling_error_m))
    push_advance = rig.state.depth_m - d0
    sim_time += rig.data.time

    # 2. Run-down to seating and clutch slip.
    rig = ScrewRig()
    rig.place()
    rig.axial_force = 30.0
    rig.step(200)
    rig.drive.on = True
    samples: list[tuple[float, float, float]] = []  # depth, turn, coupling torque
    seated_at: float | None = None
    slipping: list[float] = []  # coupling torque while the clutch slips on the seated screw
    rig.drive.peak_torque = 0.0
    for _ in range(20000):
        rig.step()
        s = rig.state
        if not s.seated:
            samples.append((s.depth_m, s.angle_rad, s.torque_nm))
            continue
        if seated_at is None:
            seated_at = s.depth_m
        if rig.drive.clutch_slipping:
            slipping.append(abs(s.torque_nm))
            if len(slipping) >= 500:
                break
    peak = rig.drive.peak_torque
    # The clutch's holding torque: the last 300 ms of slipping, after the seating transient.
    slip_torque = float(np.mean(slipping[-300:])) if slipping else 0.0
    arr = np.array(samples)
    steady = arr[len(arr) // 4 : (3 * len(arr)) // 4]
    advance = (steady[-1, 0] - steady[0, 0]) / ((steady[-1, 1] - steady[0, 1]) / (2 * math.pi))
    rundown = float(np.mean(np.abs(steady[:, 2])))
    sim_time += rig.data.time

    # 3. Low axial force on a nearly seated screw: the bit cams out when the torque rises.
    rig = ScrewRig()
    rig.place(cfg.length_m - 0.0005)
    rig.axial_force = 2.0
    rig.step(200)
    rig.drive.on = True
    rig.step(2000)
    cam_out = rig.drive.cam_out_count > 0
    sim_time += rig.data.time

    return {
        "advance_per_rev_mm": float(advance * 1e3),
        "self_locking": bool(abs(push_advance) < 1e-5),
        "push_advance_mm": float(push_advance * 1e3),
        "rundown_torque_nm": rundown,
        "seated": seated_at is not None,
        "seat_depth_mm": float((seated_at or 0.0) * 1e3),
        "screw_length_mm": cfg.length_m * 1e3,
        "clutch_slip_torque_nm": slip_torque,
        "peak_torque_nm": float(peak),
        "clutch_setting_nm": DrillConfig().clutch_torque_nm,
        "cam_out": bool(cam_out),
        "coupling_error_mm": float(err * 1e3),
        "sim_time_s": float(sim_time),
        "wall_time_s": time.perf_counter() - wall0,
    }
