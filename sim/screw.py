"""Screw, bit and drill physics that depend on state; sim.world calls :class:`ScrewDrive` a tick.

What MuJoCo computes by itself (models/screw.xml, models/drill.xml): the bit tip resting on the
screw head (a real contact, so the F/T sensor and the joint torques see the axial force), the
thread as a joint equality ``depth = p/(2 pi) * turn`` (the screw advances only by turning), the
thread friction as the hinge's ``frictionloss``, the spindle's rigid-body dynamics and the
reaction of the motor torque on the drill housing.

What this module adds each tick (all in SI units, frames named in each function):

- **Drill motor + clutch.** Motor torque ``tau_m = tau_stall * (u - omega_r / omega_0)`` (DC
  motor line, u = 1 while the trigger is on) on the drive train ``drill_rotor`` (motor rotor
  inertia reflected through the gearbox). The clutch couples the rotor to the spindle (chuck +
  bit) by Coulomb friction on the spindle hinge, ``frictionloss = tau_clutch``: MuJoCo bounds
  the torque it transmits and the spindle slips against it when the load needs more. The
  slip is measured (spindle speed relative to the rotor), never inferred from the motor line.
  The motor is a MuJoCo actuator (gain + affine velocity bias), so its speed term is implicit.
- **Axial force.** The net signed wrench of the bit on each screw, from MuJoCo's contact forces
  (``mj_contactForce`` rotated to world, summed with the sign of the body that receives it);
  the axial force is its component along the insertion axis (−z of X_S). It is the one figure
  thread friction, engagement, cam-out and the scenarios use; ``joint_reaction_axial`` infers
  the same force from the screw's joint equation, for checks. The bit-socket contacts are
  frictionless (condim 1): the hex flanks' torque is the coupling below, and an off-axis bit
  would otherwise be dragged by the turning floor into a corner of the socket and wedge there.
- **Engagement (bit in the socket).** The socket is real geometry (floor + rim, models/screw.xml):
  an aligned bit drops into it and its walls hold it laterally (clearance (5.8 − 5.0)/2 =
  0.4 mm; the rim edges guide an offset bit in when the holder is compliant). Engaged when the
  bit tip is inside the socket (at least ``insert_engage_m`` below the head top), on the axis
  within ``lateral_tol_m`` (≤ the clearance), parallel within ``angle_tol_deg``, and pressed with
  at least ``engage_force_n``. While engaged, the hex flanks lock the spindle's angle to the
  screw's: a MuJoCo tendon equality on ``rotor + spindle - turn`` (add_hex_couplings), stiff and
  solved implicitly, so a screw with its real inertia (6e-8 kg m^2) stays stable at 1 kHz. Its
  constraint force is the torque the bit transmits (``torque_nm``). The equality acts in joint
  space, so its reaction would land on the drill housing through the hinges; a torque on the
  housing, equal to the one the spindle receives (from the previous step), puts it back where it
  belongs: the screw resists the bit, the housing feels the motor's reaction, and so do the F/T
  sensor and the arm.
- **Cam-out** (each one recorded in ``cam_outs`` with its cause). A hex key fully in its socket
  has flanks parallel to the axis: torque does not push it out, it rounds the socket above
  ``strip_torque_nm`` ("strip"). Less than ``full_engage_m`` deep it bears on the chamfered ends
  and holds ``cam_base_nm + cam_gain_m * F_axial`` ("shallow"). Tilted beyond ``angle_tol_deg``
  ("tilt") or drawn out of the socket ("lifted") under torque with the drill on, it cams out
  too. It can re-engage only after 60 deg of relative rotation (hex symmetry).
- **Thread friction.** Run-down torque ``T0 + mu_r * F_axial`` written into the hinge's
  frictionloss (MuJoCo keeps it implicit and stable). Self-locking: an axial push reflects only
  ``F p / (2 pi)`` onto the hinge (0.024 N m at 150 N), below the friction.
- **Seating.** At depth = L the head bears on the plate: the depth joint's limit (implicit) stops
  it, and its force is the clamp force F_c (measured from the constraint, one step old). Turning
  further needs ``(p/2pi + seat_friction_m) * F_c`` (thread lead + head and thread friction,
  the torque-tension relation of a bolt), so the screw tightens until the clutch slips.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim.control.state import cross3

TWO_PI = 2.0 * math.pi


class ScrewConfig(BaseModel):
    """An M6 socket-head cap screw in a threaded hole (defaults: M6x20, coarse pitch)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    pitch_m: float = Field(1.0e-3, gt=0, le=5e-3, description="thread pitch (M6 coarse 1.0 mm)")
    length_m: float = Field(0.020, gt=0.004, le=0.06, description="shank length L [m]")
    mated_depth_m: float = Field(
        0.002, ge=0, le=0.01, description="depth after the operator's initial thread mating"
    )
    socket_depth_m: float = Field(
        3.0e-3,
        ge=1.0e-3,
        le=3.0e-3,
        description="hex socket depth (3 mm; less: a shallow or fouled socket) [m]",
    )
    rundown_torque_nm: float = Field(0.15, ge=0, le=5, description="thread friction T0 [N m]")
    rundown_load_m: float = Field(
        0.0015, ge=0, le=0.01, description="extra thread friction per newton of axial load [m]"
    )
    seat_friction_m: float = Field(
        1.0e-3,
        ge=0,
        le=0.01,
        description="head + thread friction torque per newton of clamp force, seated [m] "
        "(nut factor K = 0.2: K d - p/2pi = 1.04e-3 m for M6)",
    )


class DrillConfig(BaseModel):
    """Electric drill (1.3 kg) on low gear with an adjustable clutch and a 5 mm hex bit."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    no_load_speed_rpm: float = Field(400.0, gt=0, le=3000)
    stall_torque_nm: float = Field(5.0, gt=0, le=10.0)
    clutch_torque_nm: float = Field(1.2, gt=0, le=10.0, description="clutch setting [N m]")
    lateral_tol_m: float = Field(
        0.4e-3,
        gt=0,
        le=0.4e-3,
        description="bit-in-socket offset; at most the clearance (5.8 - 5.0 mm) / 2 [m]",
    )
    angle_tol_deg: float = Field(5.0, gt=0, le=20, description="bit axis vs screw axis")
    engage_force_n: float = Field(1.0, ge=0, le=50)
    slip_speed_rad_s: float = Field(
        0.5, gt=0, le=10, description="spindle speed relative to the rotor read as clutch slip"
    )
    insert_engage_m: float = Field(1.0e-3, gt=0, le=3e-3, description="bit depth in socket")
    trigger_ramp_s: float = Field(0.3, ge=0, le=3, description="soft start of the trigger")
    full_engage_m: float = Field(
        1.5e-3, gt=0, le=3e-3, description="bit depth in the socket for full flank contact [m]"
    )
    cam_base_nm: float = Field(
        0.8, ge=0, le=10, description="shallow engagement: torque held at zero axial force"
    )
    cam_gain_m: float = Field(
        0.2, ge=0, le=1.0, description="shallow engagement: cam-out torque per newton [m]"
    )
    strip_torque_nm: float = Field(
        20.0, gt=0, le=100, description="fully engaged hex: torque that rounds the socket"
    )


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


@dataclass(frozen=True, slots=True)
class ScrewState:
    """Per screw, per tick. depth from first thread engagement [m], angle of the hinge [rad]."""

    index: int
    placed: bool
    depth_m: float
    angle_rad: float
    engaged: bool
    seated: bool
    torque_nm: float
    axial_force_n: float
    coupling_error_m: float
    lateral_offset_m: float


@dataclass(frozen=True, slots=True)
class CamOut:
    """One cam-out: the bit left the socket (or slipped in it) while transmitting torque.

    cause: "shallow" (bit less than ``full_engage_m`` deep, torque above what the axial force
    holds), "tilt" (bit axis beyond ``angle_tol_deg`` under torque), "lifted" (bit pulled out of
    the socket under torque), "strip" (fully engaged, torque above ``strip_torque_nm``).
    """

    t: float
    screw: int
    cause: str
    torque_nm: float
    axial_force_n: float
    insertion_m: float
    tilt_deg: float


@dataclass(frozen=True, slots=True)
class DrillState:
    on: bool
    speed_rpm: float
    motor_torque_nm: float
    clutch_slipping: bool
    engaged_screw: int | None
    cam_out_count: int


@dataclass(slots=True)
class _Screw:
    """MuJoCo addresses of one screw, resolved once, plus its mutable drive state."""

    body: int
    head_site: int
    geoms: tuple[int, ...]  # collision geoms: socket floor and rim
    depth_q: int
    turn_q: int
    depth_v: int
    turn_v: int
    depth_jnt: int
    tendon: int  # rotor + spindle - turn [rad]
    eq: int  # the hex lock: tendon equality, active while engaged
    placed: bool = False
    engaged: bool = False
    clamp: float = 0.0  # clamp force of the seated head on the plate [N]
    slip_ref: float = 0.0  # relative angle at the last cam-out [rad]
    slipped: bool = False
    torque: float = 0.0
    axial: float = 0.0
    lateral: float = 1.0
    in_contact: bool = False
    #: net wrench of the bit on the screw, world axes, torque about the head site [N, N m]
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))


_EQ = int(mujoco.mjtConstraint.mjCNSTR_EQUALITY)
_LIM = int(mujoco.mjtConstraint.mjCNSTR_LIMIT_JOINT)


class ScrewDrive:
    """Drill motor, clutch, bit engagement and the screws' state-dependent torques.

    Resolves every MuJoCo id once at construction (screws named ``s<i>_*`` by sim.world).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        n_screws: int,
        screw: ScrewConfig,
        drill: DrillConfig,
    ) -> None:
        self.m = model
        self.cfg = screw
        self.drill_cfg = drill
        self.c = screw.pitch_m / TWO_PI  # depth per radian [m/rad]
        J = mujoco.mjtObj.mjOBJ_JOINT
        sp = mujoco.mj_name2id(model, J, "spindle")
        ro = mujoco.mj_name2id(model, J, "drill_rotor")
        self.spindle_q = int(model.jnt_qposadr[sp])  # relative to the rotor: the clutch's slip
        self.spindle_v = int(model.jnt_dofadr[sp])
        self.rotor_q = int(model.jnt_qposadr[ro])
        self.rotor_v = int(model.jnt_dofadr[ro])
        self.spindle_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "spindle")
        self.housing_body = int(model.body_parentid[model.body_parentid[self.spindle_body]])
        self.motor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "drill_motor")
        self.omega0 = drill.no_load_speed_rpm * TWO_PI / 60.0
        model.actuator_gainprm[self.motor, 0] = drill.stall_torque_nm
        model.actuator_biasprm[self.motor, :3] = (0.0, 0.0, -drill.stall_torque_nm / self.omega0)
        model.actuator_forcelimited[self.motor] = 0
        model.dof_frictionloss[self.spindle_v] = drill.clutch_torque_nm  # the clutch
        self.tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        self.bit_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "bit_tip")
        self.screws: list[_Screw] = []
        for i in range(n_screws):
            dj = mujoco.mj_name2id(model, J, f"s{i}_depth")
            tj = mujoco.mj_name2id(model, J, f"s{i}_turn")
            self.screws.append(
                _Screw(
                    body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"s{i}_body"),
                    head_site=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"s{i}_head_site"),
                    geoms=tuple(
                        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"s{i}_{g}")
                        for g in ("socket_floor", "rim_xp", "rim_xn", "rim_yp", "rim_yn")
                    ),
                    depth_q=int(model.jnt_qposadr[dj]),
                    turn_q=int(model.jnt_qposadr[tj]),
                    depth_v=int(model.jnt_dofadr[dj]),
                    turn_v=int(model.jnt_dofadr[tj]),
                    depth_jnt=int(dj),
                    tendon=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_TENDON, f"s{i}_hex"),
                    eq=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_EQUALITY, f"s{i}_hex_lock"),
                )
            )
        self._geom_screw = {g: k for k, s in enumerate(self.screws) for g in s.geoms}
        # id -> screw index (−1: none), for the vectorised per-tick reads of contacts and rows
        self._screw_of_geom = np.full(model.ngeom, -1, dtype=np.int64)
        for g, k in self._geom_screw.items():
            self._screw_of_geom[g] = k
        self._screw_of_eq = np.full(max(model.neq, 1), -1, dtype=np.int64)
        self._screw_of_jnt = np.full(max(model.njnt, 1), -1, dtype=np.int64)
        for k, s in enumerate(self.screws):
            self._screw_of_eq[s.eq] = k
            self._screw_of_jnt[s.depth_jnt] = k
        self._head_sites = np.array([s.head_site for s in self.screws], dtype=np.int64)
        dj = [s.depth_jnt for s in self.screws] or [0]
        margin = float(model.jnt_margin[dj].max()) + 1e-6
        self._depth_inside = (
            float(model.jnt_range[dj, 0].max()) + margin,
            float(model.jnt_range[dj, 1].min()) - margin,
        )
        self._touched: list[int] = []  # screws whose wrench is non-zero (the last measure)
        self._rel = np.zeros((n_screws, 3))  # work buffers of apply
        self._z = np.zeros((n_screws, 3))
        self._along = np.zeros(n_screws)
        # MuJoCo regularises a joint equality with the *sum* of the two dofs' inverse weights
        # at qpos0, ignoring the polynomial coefficient; the light hinge (1/I = 1.7e7 for the
        # real 6e-8 kg m^2) would then make the thread as soft as a rubber band. Its true share
        # in this constraint is c^2/I (c = p/2pi), so the hinge's weight is scaled by c^2: the
        # regulariser matches the row's real inverse mass and the coupling error stays small.
        for s in self.screws:
            model.dof_invweight0[s.turn_v] *= self.c**2
        self.on = False  # the trigger
        self._was_on = False
        self.on_since = 0.0
        self.motor_torque = 0.0
        self.clutch_slipping = False
        self._housing_torque = np.zeros(3)  # the hex lock's reaction put back (see module doc)
        self.cam_out_count = 0
        self.peak_torque = 0.0
        # (kind, screw index) of the latest engagements and cam-outs, for read-out; bounded, as
        # nothing drains it and a ratcheting bit adds one every few ms
        self.events: deque[tuple[str, int]] = deque(maxlen=64)
        #: every cam-out with its cause (bounded like ``events``)
        self.cam_outs: deque[CamOut] = deque(maxlen=256)
        self._f6 = np.zeros(6)
        self._axial: dict[int, float] = {}
        self._work_nv: np.ndarray | None = None
        self.any_placed = False

    # ------------------------------------------------------------------ set-up
    def place(self, data: mujoco.MjData, index: int, depth_m: float | None = None) -> None:
        """Put screw ``index`` in its hole, already mated ``depth_m`` deep (operator's turns)."""
        s = self.screws[index]
        depth = self.cfg.mated_depth_m if depth_m is None else depth_m
        data.qpos[s.depth_q] = depth
        data.qpos[s.turn_q] = depth / self.c
        data.qvel[s.depth_v] = 0.0
        data.qvel[s.turn_v] = 0.0
        s.placed, s.engaged, s.slipped, s.torque, s.clamp = True, False, False, 0.0, 0.0
        data.eq_active[s.eq] = 0
        self.any_placed = True
        self._set_visible(index, True)

    def remove(self, data: mujoco.MjData, index: int) -> None:
        s = self.screws[index]
        s.placed = s.engaged = False
        s.torque = s.clamp = 0.0
        data.eq_active[s.eq] = 0
        self.any_placed = any(x.placed for x in self.screws)
        data.qpos[s.depth_q] = 0.0
        data.qpos[s.turn_q] = 0.0
        self._set_visible(index, False)

    def _set_visible(self, index: int, on: bool) -> None:
        s = self.screws[index]
        m = self.m
        for g in range(m.ngeom):
            if m.geom_bodyid[g] == s.body and g not in s.geoms:
                m.geom_rgba[g, 3] = 1.0 if on else 0.0
        for g in s.geoms:
            m.geom_contype[g] = 1 if on else 0
            m.geom_conaffinity[g] = 2 if on else 0

    def seated(self, data: mujoco.MjData, index: int) -> bool:
        s = self.screws[index]
        return bool(s.placed and data.qpos[s.depth_q] >= self.cfg.length_m - 2e-5)

    def spindle_angle(self, data: mujoco.MjData) -> float:
        """The spindle's (bit's) angle relative to the housing [rad]: rotor + clutch slip."""
        return float(data.qpos[self.rotor_q] + data.qpos[self.spindle_q])

    def spindle_speed(self, data: mujoco.MjData) -> float:
        """[rad/s] relative to the housing."""
        return float(data.qvel[self.rotor_v] + data.qvel[self.spindle_v])

    # ------------------------------------------------------------------ per tick
    def apply(self, data: mujoco.MjData, qfrc: np.ndarray) -> None:
        """Set this tick's trigger, thread friction and bit engagement (after mj_step1).

        The hex lock's reaction torque on the housing goes into ``data.xfrc_applied`` (so
        MuJoCo's force/torque sensors see it); ``qfrc`` (the caller's generalized forces, zeroed
        before the tick) gets nothing today. The caller zeroes both before the tick.
        """
        del qfrc
        dc, sc = self.drill_cfg, self.cfg
        m = self.m
        if self.on and not self._was_on:
            self.on_since = float(data.time)
        self._was_on = self.on
        if self.on:
            ramp = dc.trigger_ramp_s
            u = 1.0 if ramp <= 0 else min(1.0, (float(data.time) - self.on_since) / ramp)
        else:
            u = 0.0
        data.ctrl[self.motor] = u
        self.motor_torque = dc.stall_torque_nm * (u - float(data.qvel[self.rotor_v]) / self.omega0)
        # measured: the spindle turning against the rotor through the clutch
        self.clutch_slipping = abs(float(data.qvel[self.spindle_v])) > dc.slip_speed_rad_s

        if not self.any_placed:
            return
        axial = self._axial
        tip = data.site_xpos[self.tcp]
        bit_axis = data.site_xmat[self.tcp].reshape(3, 3)[:, 2]
        cos_tol = math.cos(math.radians(dc.angle_tol_deg))
        spindle = self.spindle_angle(data)
        # The bit far above a screw's head can engage nothing there: one vectorised pass over
        # the screws finds them (along = (tip − head)·z_out), and only the others are treated
        # one by one. The 1 mm margin dwarfs any rounding difference between the two passes.
        rel_all, z_all, along_all = self._rel, self._z, self._along
        np.take(data.site_xpos, self._head_sites, axis=0, out=rel_all)
        np.subtract(tip, rel_all, out=rel_all)
        np.take(data.site_xmat[:, 2::3], self._head_sites, axis=0, out=z_all)  # z of each R
        np.einsum("ij,ij->i", rel_all, z_all, out=along_all)
        far = (along_all > dc.insert_engage_m + 1e-3).tolist()
        fl = m.dof_frictionloss
        any_engaged = False
        for k, s in enumerate(self.screws):
            if not s.placed:
                continue
            s.axial = axial.get(k, 0.0)
            # Thread friction grows with the load on the flanks: the bit's push during run-down,
            # the clamp force of the seated head (+ head friction) once seated.
            fl[s.turn_v] = (
                sc.rundown_torque_nm
                + sc.rundown_load_m * max(s.axial, 0.0)
                + sc.seat_friction_m * s.clamp
            )
            if far[k] and not s.engaged:
                s.lateral = math.nan  # read-out only: screw_state computes it when asked
                continue
            R = data.site_xmat[s.head_site].reshape(3, 3)
            z_out = R[:, 2]
            rel = tip - data.site_xpos[s.head_site]
            along = float(rel @ z_out)
            s.lateral = float(np.linalg.norm(rel - along * z_out))
            tilt_cos = float(-bit_axis @ z_out)
            tilted = tilt_cos < cos_tol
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
            if s.engaged:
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
                if lost is not None:
                    s.engaged = False
                    data.eq_active[s.eq] = 0
                    # a bit drawn off a screw with the drill off is a release, not a cam-out
                    camming = self.on and abs(tau) > 0.5 * dc.cam_base_nm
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
            any_engaged |= s.engaged
        if any_engaged:
            data.xfrc_applied[self.housing_body, 3:] += self._housing_torque

    def measure(self, data: mujoco.MjData) -> None:
        """Read the bit-screw contact forces; call right after mj_step2, while ``efc_force``
        still belongs to this step's contacts (after mj_step1 the rows are rebuilt)."""
        self._axial = self._contact_wrenches(data)
        self._constraint_forces(data)

    def _constraint_forces(self, data: mujoco.MjData) -> None:
        """Per screw, from this step's constraint rows: the torque the hex lock transmits
        (``torque``, + = tightening) and the clamp force of the seat limit (``clamp``, N).
        Rows are matched to screws through id lookups (one vectorised pass, no search)."""
        self._housing_torque[:] = 0.0
        if not self.any_placed:
            return  # no screw: no row to read (the common case between screws)
        for s in self.screws:
            if s.placed:
                s.torque, s.clamp = 0.0, 0.0
        n = data.nefc
        types, ids, force = data.efc_type[:n], data.efc_id[:n], data.efc_force[:n]
        screws = self.screws
        if any(s.engaged for s in screws):
            axis = data.xmat[self.spindle_body].reshape(3, 3)[:, 2]
            rows = np.flatnonzero(types == _EQ)
            for r, k in zip(rows.tolist(), self._screw_of_eq[ids[rows]].tolist(), strict=True):
                if k < 0 or not screws[k].engaged:
                    continue  # a thread equality, or an idle lock
                s = screws[k]
                f = float(force[r])  # on the tendon rotor + spindle - turn
                s.torque = -f  # the turn dof receives -f
                # the spindle receives +f about its axis; the hinges put -f on the housing,
                # which the housing must not feel (the screw, not the housing, resists the bit)
                self._housing_torque += f * axis
                self.peak_torque = max(self.peak_torque, abs(f))
        # MuJoCo makes a joint-limit row only within jnt_margin of the range (or past it):
        # none can belong to a placed screw whose depth is 1 µm further inside
        lo, hi = self._depth_inside
        if not any(s.placed and not lo < data.qpos[s.depth_q] < hi for s in screws):
            return
        rows = np.flatnonzero(types == _LIM)
        for r, k in zip(rows.tolist(), self._screw_of_jnt[ids[rows]].tolist(), strict=True):
            if k >= 0 and screws[k].placed:
                screws[k].clamp = abs(float(force[r]))

    def _contact_wrenches(self, data: mujoco.MjData) -> dict[int, float]:
        """Net signed wrench of the bit on each screw, from MuJoCo's contact forces.

        For every contact between ``bit_tip`` and a screw geom, ``mj_contactForce`` gives the
        force in the contact frame (rows of ``contact.frame``: normal from geom1 to geom2, then
        two tangents, world axes); it is the force geom1 exerts on geom2, so it is rotated to
        world and taken with + when the screw is geom2, − when it is geom1, then summed. The
        result is the net force [N] and torque about the head site [N m] on the screw, in world
        (``_Screw.wrench``), and the axial force [N] = net force along the screw's insertion axis
        (−z of X_S, into the hole): signed, > 0 pushing the screw in, < 0 pulling it out. Rim
        contacts that push sideways or upward cancel instead of adding (the axial force is *not*
        a sum of magnitudes). Returns {screw index: axial force} (0 for a placed screw the bit
        does not touch). The bit-screw contacts are found with one vectorised pass.
        """
        out: dict[int, float] = {}
        f6 = self._f6
        bit = self.bit_geom
        screws = self.screws
        for k in self._touched:
            screws[k].wrench[:] = 0.0
            screws[k].in_contact = False
        touched: list[int] = []
        n = data.ncon
        if n:
            con = data.contact
            g1, g2 = con.geom1[:n], con.geom2[:n]
            other = np.where(g1 == bit, g2, np.where(g2 == bit, g1, -1))
            k_of = np.where(other >= 0, self._screw_of_geom[np.maximum(other, 0)], -1)
            for i in np.flatnonzero(k_of >= 0).tolist():
                k = int(k_of[i])
                mujoco.mj_contactForce(self.m, data, i, f6)
                frame = con.frame[i].reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
                f_world = frame.T @ f6[:3]
                if int(other[i]) == int(g1[i]):  # the screw is geom1: it receives the opposite
                    f_world = -f_world
                s = screws[k]
                lever = con.pos[i] - data.site_xpos[s.head_site]
                s.wrench[:3] += f_world
                s.wrench[3:] += cross3(lever, f_world)
                if k not in touched:
                    touched.append(k)
                if f6[0] > 0.0:
                    s.in_contact = True
        self._touched = touched
        for k, s in enumerate(screws):
            if s.placed:
                if k in touched:
                    z_in = -data.site_xmat[s.head_site].reshape(3, 3)[:, 2]
                    out[k] = float(s.wrench[:3] @ z_in)
                else:
                    out[k] = 0.0
        return out

    def joint_reaction_axial(self, data: mujoco.MjData, index: int) -> float:
        """The axial force of the bit on screw ``index`` [N] inferred from the screw's own joint
        equation instead of the contacts: along the depth slide (= insertion axis),
        ``(M q̈ + bias − applied)[depth] − (J^T f)[depth]`` over every constraint row that is not
        a contact (the thread equality, the seating limit). Equals :meth:`_contact_wrenches`'s
        axial force when that one is right (sign, frame, summing). Call after mj_step2.
        """
        m = self.m
        s = self.screws[index]
        if self._work_nv is None or self._work_nv.shape[0] != m.nv:
            self._work_nv = np.zeros(m.nv)
        Ma = self._work_nv
        mujoco.mj_mulM(m, data, Ma, data.qacc)
        nefc = data.nefc
        f = data.efc_force[:nefc].copy()
        contact_types = (
            mujoco.mjtConstraint.mjCNSTR_CONTACT_FRICTIONLESS,
            mujoco.mjtConstraint.mjCNSTR_CONTACT_PYRAMIDAL,
            mujoco.mjtConstraint.mjCNSTR_CONTACT_ELLIPTIC,
        )
        f[np.isin(data.efc_type[:nefc], [int(c) for c in contact_types])] = 0.0
        jtf = np.zeros(m.nv)
        if nefc:
            mujoco.mj_mulJacTVec(m, data, jtf, f)
        d = s.depth_v
        return float(
            Ma[d] + data.qfrc_bias[d] - data.qfrc_applied[d] - data.qfrc_passive[d] - jtf[d]
        )

    # ------------------------------------------------------------------ read-out
    def screw_state(self, data: mujoco.MjData, index: int) -> ScrewState:
        s = self.screws[index]
        depth = float(data.qpos[s.depth_q])
        turn = float(data.qpos[s.turn_q])
        return ScrewState(
            index=index,
            placed=s.placed,
            depth_m=depth,
            angle_rad=turn,
            engaged=s.engaged,
            seated=self.seated(data, index),
            torque_nm=s.torque,
            axial_force_n=self._axial.get(index, 0.0) if s.placed else 0.0,
            coupling_error_m=depth - self.c * turn,
            lateral_offset_m=self._lateral(data, s) if math.isnan(s.lateral) else s.lateral,
        )

    def _lateral(self, data: mujoco.MjData, s: _Screw) -> float:
        """Distance [m] of the bit tip from the screw's axis now."""
        z_out = data.site_xmat[s.head_site].reshape(3, 3)[:, 2]
        rel = data.site_xpos[self.tcp] - data.site_xpos[s.head_site]
        return float(np.linalg.norm(rel - float(rel @ z_out) * z_out))

    def drill_state(self, data: mujoco.MjData) -> DrillState:
        eng = next((k for k, s in enumerate(self.screws) if s.engaged), None)
        return DrillState(
            on=self.on,
            speed_rpm=self.spindle_speed(data) * 60.0 / TWO_PI,
            motor_torque_nm=self.motor_torque,
            clutch_slipping=self.clutch_slipping,
            engaged_screw=eng,
            cam_out_count=self.cam_out_count,
        )


class SeatDetector:
    """Tells that the screw has seated from what the cell can sense, not from a timer.

    Either the drill's clutch slips while the bit is engaged for ``slip_s``, or the screw has
    stalled (advanced less than ``stall_m`` over ``window_s``) with the drill running after the
    bit has driven it (engaged, and 0.5 mm of advance since the drill started): a seated screw
    that makes the bit ratchet out of the socket stalls too. Feed it once a tick with the
    screw's depth.
    """

    def __init__(
        self, dt: float, slip_s: float = 0.05, window_s: float = 0.2, stall_m: float = 1e-4
    ) -> None:
        self.dt = dt
        self.slip_ticks = max(1, round(slip_s / dt))
        self.window = max(2, round(window_s / dt))
        self.stall_m = stall_m
        self.min_advance_m = 5e-4
        self.reset()

    def reset(self) -> None:
        self._slip = 0
        self._engaged_once = False
        self._along: list[float] = []
        self._start: float | None = None

    def update(self, depth_m: float, drill_on: bool, engaged: bool, clutch_slipping: bool) -> bool:
        """``depth_m``: the screw's depth in its hole [m]."""
        if not drill_on:
            self._slip = 0
            self._along.clear()
            return False
        if self._start is None:
            self._start = depth_m
        # "has driven it": engaged, and the screw advanced since the drill started (a drill
        # spinning up below the run-down torque does not count as a stall)
        self._engaged_once |= engaged and depth_m - self._start > self.min_advance_m
        self._slip = self._slip + 1 if (clutch_slipping and engaged) else 0
        self._along.append(depth_m)
        if len(self._along) > self.window:
            del self._along[0]
        stalled = (
            self._engaged_once
            and len(self._along) == self.window
            and abs(self._along[0] - self._along[-1]) < self.stall_m
        )
        return self._slip >= self.slip_ticks or stalled
