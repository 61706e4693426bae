"""The hex bit in the socket: engagement, the hex lock, and cam-out with its cause.

The socket is real geometry (floor + rim, models/screw.xml): an aligned bit drops into it and
its walls hold it laterally (clearance (5.8 − 5.0)/2 = 0.4 mm; the rim edges guide an offset bit
in when the holder is compliant). Engaged when the bit tip is inside the socket (at least
``insert_engage_m`` below the head top), on the axis within ``lateral_tol_m`` (≤ the clearance),
parallel within ``angle_tol_deg``, and pressed with at least ``engage_force_n``. While engaged,
the hex flanks lock the spindle's angle to the screw's: a MuJoCo tendon equality on
``rotor + spindle - turn`` (:func:`add_hex_couplings`), stiff and solved implicitly, so a screw
with its real inertia (6e-8 kg m^2) stays stable at 1 kHz. Its constraint force is the torque the
bit transmits (sim.screw.wrench).

Cam-out (each one recorded in ``cam_outs`` with its cause). A hex key fully in its socket has
flanks parallel to the axis: torque does not push it out, it rounds the socket above
``strip_torque_nm`` ("strip"). Less than ``full_engage_m`` deep it bears on the chamfered ends and
holds ``cam_base_nm + cam_gain_m * F_axial`` ("shallow"). Tilted beyond ``angle_tol_deg``
("tilt") or drawn out of the socket ("lifted") under torque with the drill on, it cams out too.
It can re-engage only after 60 deg of relative rotation (hex symmetry). The per-tick logic is
compiled (:func:`sim.kernels.screw.hex_engagement`); this module configures and records it.

Units SI: lengths [m], angles [rad] (tolerance in deg), torques [N m], forces [N].
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from sim.kernels.screw import CAUSES, EV_CAM_OUT, EV_ENGAGED, HEX_FIELDS
from sim.screw.config import DrillConfig, ScrewConfig
from sim.screw.state import CamOut


def add_hex_couplings(spec: mujoco.MjSpec, n_screws: int) -> None:
    """The bit-screw hex lock of each screw (call after attaching the drill and the screws):
    a fixed tendon ``s<i>_hex`` = drill_rotor + spindle − s<i>_turn [rad] (the bit's angle
    relative to the screw's) and an equality ``s<i>_hex_lock`` holding it at the value it had
    when the bit engaged; inactive until ScrewDrive engages it. Stiff (solref 2 ms, 2 steps)."""
    for i in range(n_screws):
        t = spec.add_tendon()
        t.name = f"s{i}_hex"
        t.wrap_joint("drill_rotor", 1.0)
        t.wrap_joint("spindle", 1.0)
        t.wrap_joint(f"s{i}_turn", -1.0)
        eq = spec.add_equality()
        eq.name = f"s{i}_hex_lock"
        eq.type = mujoco.mjtEq.mjEQ_TENDON
        eq.name1 = f"s{i}_hex"
        eq.active = False
        eq.data[:5] = [0.0, 0.0, 0.0, 0.0, 0.0]
        eq.solref = [0.002, 1.0]
        eq.solimp = [0.99, 0.999, 0.001, 0.5, 2.0]


class HexEngagement:
    """The hex lock's configuration for the compiled pass (:func:`sim.kernels.screw.
    hex_engagement`, run by ``ScrewDrive.apply`` for the screws near the bit) and the record
    of what it did: engagements, releases and cam-outs with their causes."""

    def __init__(self, drill: DrillConfig, screw: ScrewConfig) -> None:
        self.cfg = drill
        cos_tol = math.cos(math.radians(drill.angle_tol_deg))
        values = {
            "lateral_tol": drill.lateral_tol_m, "cos_tol": cos_tol,
            "insert_engage": drill.insert_engage_m, "engage_force": drill.engage_force_n,
            "full_engage": drill.full_engage_m, "cam_base": drill.cam_base_nm,
            "cam_gain": drill.cam_gain_m, "strip": drill.strip_torque_nm,
            "far": drill.insert_engage_m + 1e-3, "rundown": screw.rundown_torque_nm,
            "rundown_load": screw.rundown_load_m, "seat_friction": screw.seat_friction_m,
        }  # fmt: skip
        #: the kernel's configuration, in HEX_FIELDS order
        self.kernel_cfg = np.array([values[f] for f in HEX_FIELDS])
        self.cam_out_count = 0
        # (kind, screw index) of the latest engagements and cam-outs, for read-out; bounded, as
        # nothing drains it and a ratcheting bit adds one every few ms
        self.events: deque[tuple[str, int]] = deque(maxlen=64)
        #: every cam-out with its cause (bounded like ``events``)
        self.cam_outs: deque[CamOut] = deque(maxlen=256)

    def record(self, rows: np.ndarray, n: int, t: float) -> None:
        """The kernel's event rows rows[:n] (EV_SIZE each) at time t [s]: into ``events``,
        and each cam-out into ``cam_outs`` and ``cam_out_count``."""
        for r in rows[:n].tolist():
            k, code = int(r[0]), int(r[1])
            if code == EV_ENGAGED:
                self.events.append(("engaged", k))
            elif code == EV_CAM_OUT:
                self.cam_out_count += 1
                self.events.append(("cam_out", k))
                self.cam_outs.append(CamOut(t, k, CAUSES[int(r[2])], r[3], r[4], r[5], r[6]))
            else:
                self.events.append(("disengaged", k))
