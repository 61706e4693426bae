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
It can re-engage only after 60 deg of relative rotation (hex symmetry).

Units SI: lengths [m], angles [rad] (tolerance in deg), torques [N m], forces [N].
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from sim.control.state import norm3
from sim.screw.config import DrillConfig
from sim.screw.state import CamOut, ScrewSlot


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
    """Engages and releases the hex lock of each screw and records the cam-outs."""

    def __init__(self, model: mujoco.MjModel, drill: DrillConfig) -> None:
        self.m = model
        self.cfg = drill
        self.cos_tol = math.cos(math.radians(drill.angle_tol_deg))
        self.cam_out_count = 0
        # (kind, screw index) of the latest engagements and cam-outs, for read-out; bounded, as
        # nothing drains it and a ratcheting bit adds one every few ms
        self.events: deque[tuple[str, int]] = deque(maxlen=64)
        #: every cam-out with its cause (bounded like ``events``)
        self.cam_outs: deque[CamOut] = deque(maxlen=256)

    def update(
        self,
        data: mujoco.MjData,
        k: int,
        s: ScrewSlot,
        tip: np.ndarray,
        bit_axis: np.ndarray,
        spindle: float,
        drill_on: bool,
    ) -> None:
        """One tick of screw ``k``: engage, keep or lose the hex lock (``s.engaged``), from the
        bit tip's position ``tip`` and axis ``bit_axis`` (world), the spindle angle [rad] and
        the torque the lock transmitted last step (``s.torque``). Sets ``s.lateral``."""
        dc = self.cfg
        m = self.m
        R = data.site_xmat[s.head_site].reshape(3, 3)
        z_out = R[:, 2]
        rel = tip - data.site_xpos[s.head_site]
        along = float(rel @ z_out)
        s.lateral = norm3(rel - along * z_out)
        tilt_cos = float(-bit_axis @ z_out)
        tilted = tilt_cos < self.cos_tol
        aligned = s.lateral <= dc.lateral_tol_m and not tilted
        insertion = -along  # how deep the bit tip is in the socket [m]
        inserted = insertion >= dc.insert_engage_m
        rel_angle = spindle - float(data.qpos[s.turn_q])
        lost: str | None = None
        if not s.engaged:
            rearm = not s.slipped or abs(rel_angle - s.slip_ref) >= math.pi / 3.0
            if aligned and inserted and s.axial >= dc.engage_force_n and rearm:
                s.engaged, s.slipped = True, False
                # lock rotor + spindle - turn at its present value
                t = s.tendon
                data.eq_active[s.eq] = 1
                m.eq_data[s.eq, 0] = float(data.ten_length[t] - m.tendon_length0[t])
                self.events.append(("engaged", k))
        elif tilted:
            lost = "tilt"
        elif insertion < 0.5 * dc.insert_engage_m:
            lost = "lifted"
        if not s.engaged:
            return
        tau = s.torque  # transmitted last step (measure)
        if lost is None:
            # Hex flanks are parallel to the axis: a fully inserted key transmits torque
            # without pushing itself out (it rounds the socket at the strip torque); a
            # shallow one bears on the flanks' chamfered ends, which cam it out unless the
            # axial force holds it in.
            if insertion < dc.full_engage_m:
                if abs(tau) > dc.cam_base_nm + dc.cam_gain_m * max(s.axial, 0.0):
                    lost = "shallow"
            elif abs(tau) > dc.strip_torque_nm:
                lost = "strip"
        if lost is None:
            return
        s.engaged = False
        data.eq_active[s.eq] = 0
        # a bit drawn off a screw with the drill off is a release, not a cam-out
        camming = drill_on and abs(tau) > 0.5 * dc.cam_base_nm
        if camming or lost in ("shallow", "strip"):
            s.slipped, s.slip_ref = True, rel_angle
            self.cam_out_count += 1
            self.events.append(("cam_out", k))
            self.cam_outs.append(
                CamOut(
                    float(data.time), k, lost, float(tau), float(s.axial),
                    float(insertion), math.degrees(math.acos(min(1.0, tilt_cos))),
                )
            )  # fmt: skip
        else:
            self.events.append(("disengaged", k))
