"""Screw, bit and drill physics that depend on state; sim.world calls :class:`ScrewDrive` a tick.

What MuJoCo computes by itself (models/screw.xml, models/drill.xml): the bit tip resting on the
screw head (a real contact, so the F/T sensor and the joint torques see the axial force), the
thread as a joint equality ``depth = p/(2 pi) * turn`` (the screw advances only by turning), the
thread friction as the hinge's ``frictionloss``, the spindle's rigid-body dynamics and the
reaction of the motor torque on the drill housing.

What this module adds each tick (all in SI units, frames named in each function):

- **Drill motor + clutch.** Spindle torque ``tau_m = tau_stall * (u - omega / omega_0)`` (DC motor
  line, u = 1 while the trigger is on), clipped at the clutch setting ``tau_clutch``: when the
  motor would give more than the clutch transmits, the clutch slips and the spindle gets
  ``tau_clutch``. It is a MuJoCo actuator (gain + affine velocity bias, forcerange = clutch), so
  the speed term is integrated implicitly: with an explicit speed term the light spindle
  (2e-4 kg m^2) would ring at the step rate.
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
  at least ``engage_force_n``. While engaged, bit and screw are coupled by a stiff torsional
  spring-damper (the hex flanks) acting as a Cartesian torque pair on the spindle and the screw
  bodies, so the reaction reaches the drill housing, the F/T sensor and the arm.
- **Cam-out** (each one recorded in ``cam_outs`` with its cause). A hex key fully in its socket
  has flanks parallel to the axis: torque does not push it out, it rounds the socket above
  ``strip_torque_nm`` ("strip"). Less than ``full_engage_m`` deep it bears on the chamfered ends
  and holds ``cam_base_nm + cam_gain_m * F_axial`` ("shallow"). Tilted beyond ``angle_tol_deg``
  ("tilt") or drawn out of the socket ("lifted") under torque with the drill on, it cams out
  too. It can re-engage only after 60 deg of relative rotation (hex symmetry).
- **Thread friction.** Run-down torque ``T0 + mu_r * F_axial`` written into the hinge's
  frictionloss (MuJoCo keeps it implicit and stable). Self-locking: an axial push reflects only
  ``F p / (2 pi)`` onto the hinge (0.024 N m at 150 N), below the friction.
- **Seating.** Once the head seats (depth = shank length L) the joint clamps: further turning
  needs ``k_seat * (turn - turn_seat)`` (steep tightening torque), applied on the hinge.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import mujoco
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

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
    seat_stiffness_nm_per_rad: float = Field(
        6.0, gt=0, le=500, description="tightening torque rise after seating [N m/rad]"
    )
    seat_damping: float = Field(0.02, ge=0, description="[N m s/rad] after seating")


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
    coupling_stiffness: float = Field(30.0, gt=0, le=200, description="hex flanks [N m/rad]")
    coupling_damping: float = Field(0.05, ge=0, le=0.2, description="[N m s/rad]")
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
    placed: bool = False
    engaged: bool = False
    offset: float = 0.0  # spindle - screw angle at engagement [rad]
    slip_ref: float = 0.0  # relative angle at the last cam-out [rad]
    slipped: bool = False
    torque: float = 0.0
    axial: float = 0.0
    lateral: float = 1.0
    in_contact: bool = False
    #: net wrench of the bit on the screw, world axes, torque about the head site [N, N m]
    wrench: np.ndarray = field(default_factory=lambda: np.zeros(6))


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
        self.spindle_q = int(model.jnt_qposadr[sp])
        self.spindle_v = int(model.jnt_dofadr[sp])
        self.spindle_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "spindle")
        self.motor = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "drill_motor")
        self.omega0 = drill.no_load_speed_rpm * TWO_PI / 60.0
        model.actuator_gainprm[self.motor, 0] = drill.stall_torque_nm
        model.actuator_biasprm[self.motor, :3] = (0.0, 0.0, -drill.stall_torque_nm / self.omega0)
        model.actuator_forcerange[self.motor] = (-drill.clutch_torque_nm, drill.clutch_torque_nm)
        model.actuator_forcelimited[self.motor] = 1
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
                )
            )
        self._geom_screw = {g: k for k, s in enumerate(self.screws) for g in s.geoms}
        # MuJoCo regularises a joint equality with the *sum* of the two dofs' inverse weights,
        # ignoring the polynomial coefficient; the light hinge (1/5e-4 = 2000) then makes the
        # thread soft (0.6 mm under 150 N). Its true share in this constraint is
        # (p/2pi)^2 / I ~ 5e-5, so the hinge's weight is set to the slide's (about 1): the
        # coupling error drops to micrometres and the friction row (self-locking) stiffens too.
        for s in self.screws:
            model.dof_invweight0[s.turn_v] = model.dof_invweight0[s.depth_v]
        self.on = False  # the trigger
        self._was_on = False
        self.on_since = 0.0
        self.motor_torque = 0.0
        self.clutch_slipping = False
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
        s.placed, s.engaged, s.slipped, s.torque = True, False, False, 0.0
        self.any_placed = True
        self._set_visible(index, True)

    def remove(self, data: mujoco.MjData, index: int) -> None:
        s = self.screws[index]
        s.placed = s.engaged = False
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

    # ------------------------------------------------------------------ per tick
    def apply(self, data: mujoco.MjData, qfrc: np.ndarray) -> None:
        """Compute this tick's drill/screw torques (after mj_step1).

        Cartesian torques go into ``data.xfrc_applied`` (so MuJoCo's force/torque sensors see
        them, which they don't for generalized forces); the seating torque, on the screw's own
        hinge, is added to ``qfrc``. The caller zeroes both before the tick.
        """
        dc, sc = self.drill_cfg, self.cfg
        m = self.m
        omega = float(data.qvel[self.spindle_v])
        # Drill motor along its speed-torque line, clutch-limited (the actuator does the maths;
        # here only the trigger and the read-out).
        if self.on and not self._was_on:
            self.on_since = float(data.time)
        self._was_on = self.on
        if self.on:
            ramp = dc.trigger_ramp_s
            u = 1.0 if ramp <= 0 else min(1.0, (float(data.time) - self.on_since) / ramp)
        else:
            u = 0.0
        data.ctrl[self.motor] = u
        demand = dc.stall_torque_nm * (u - omega / self.omega0)
        self.clutch_slipping = self.on and demand > dc.clutch_torque_nm
        self.motor_torque = min(max(demand, -dc.clutch_torque_nm), dc.clutch_torque_nm)

        if not self.any_placed:
            return
        axial = self._axial
        tip = data.site_xpos[self.tcp]
        bit_axis = data.site_xmat[self.tcp].reshape(3, 3)[:, 2]
        cos_tol = math.cos(math.radians(dc.angle_tol_deg))
        for k, s in enumerate(self.screws):
            if not s.placed:
                continue
            R = data.site_xmat[s.head_site].reshape(3, 3)
            z_out = R[:, 2]
            rel = tip - data.site_xpos[s.head_site]
            along = float(rel @ z_out)
            s.lateral = float(np.linalg.norm(rel - along * z_out))
            s.axial = axial.get(k, 0.0)
            # Thread friction grows with axial load (Coulomb on the flanks); once seated the clamp
            # preload adds head and thread friction of ~90 % of the tightening torque, so a
            # tightened screw holds (it does not unwind when the drill lets go).
            over = float(data.qpos[s.turn_q]) - sc.length_m / self.c
            preload = 0.9 * sc.seat_stiffness_nm_per_rad * over if over > 0.0 else 0.0
            m.dof_frictionloss[s.turn_v] = (
                sc.rundown_torque_nm + sc.rundown_load_m * max(s.axial, 0.0) + preload
            )
            tilt_cos = float(-bit_axis @ z_out)
            tilted = tilt_cos < cos_tol
            aligned = s.lateral <= dc.lateral_tol_m and not tilted
            insertion = -along  # how deep the bit tip is in the socket [m]
            inserted = insertion >= dc.insert_engage_m
            rel_angle = float(data.qpos[self.spindle_q] - data.qpos[s.turn_q])
            lost: str | None = None
            if not s.engaged:
                rearm = not s.slipped or abs(rel_angle - s.slip_ref) >= math.pi / 3.0
                if aligned and inserted and s.axial >= dc.engage_force_n and rearm:
                    s.engaged, s.slipped, s.offset = True, False, rel_angle
                    self.events.append(("engaged", k))
            elif tilted:
                lost = "tilt"
            elif insertion < 0.5 * dc.insert_engage_m:
                lost = "lifted"
            tau = 0.0
            if s.engaged:
                d_omega = omega - float(data.qvel[s.turn_v])
                tau = dc.coupling_stiffness * (rel_angle - s.offset) + dc.coupling_damping * d_omega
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
                    tau = 0.0
            s.torque = tau
            if tau != 0.0:
                # Torque pair about the screw axis (into the hole = -z_out): the screw gets +tau,
                # the spindle body -tau; the spindle's reaction reaches the housing and F/T sensor.
                torque = -tau * z_out
                data.xfrc_applied[s.body, 3:] += torque
                data.xfrc_applied[self.spindle_body, 3:] -= torque
                self.peak_torque = max(self.peak_torque, abs(tau))
            # Seated: the clamped joint resists further turning steeply.
            if over > 0.0:
                qfrc[s.turn_v] -= sc.seat_stiffness_nm_per_rad * over + sc.seat_damping * float(
                    data.qvel[s.turn_v]
                )

    def measure(self, data: mujoco.MjData) -> None:
        """Read the bit-screw contact forces; call right after mj_step2, while ``efc_force``
        still belongs to this step's contacts (after mj_step1 the rows are rebuilt)."""
        self._axial = self._contact_wrenches(data)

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
        a sum of magnitudes). Returns {screw index: axial force}.
        """
        out: dict[int, float] = {}
        f6 = self._f6
        bit = self.bit_geom
        touching: set[int] = set()
        for s in self.screws:
            s.wrench[:] = 0.0
        for i in range(data.ncon):
            con = data.contact[i]
            g1, g2 = int(con.geom1), int(con.geom2)
            if bit not in (g1, g2):
                continue
            other = g2 if g1 == bit else g1
            k = self._geom_screw.get(other)
            if k is None:
                continue
            mujoco.mj_contactForce(self.m, data, i, f6)
            frame = con.frame.reshape(3, 3)  # rows: normal, tangent 1, tangent 2 (world)
            f_world = frame.T @ f6[:3]
            if other == g1:  # the screw is geom1: it receives the opposite force
                f_world = -f_world
            s = self.screws[k]
            lever = con.pos - data.site_xpos[s.head_site]
            s.wrench[:3] += f_world
            s.wrench[3:] += np.cross(lever, f_world)
            if f6[0] > 0.0:
                touching.add(k)
        for k, s in enumerate(self.screws):
            s.in_contact = k in touching
            if s.placed:
                z_in = -data.site_xmat[s.head_site].reshape(3, 3)[:, 2]
                out[k] = float(s.wrench[:3] @ z_in)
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
            lateral_offset_m=s.lateral,
        )

    def drill_state(self, data: mujoco.MjData) -> DrillState:
        eng = next((k for k, s in enumerate(self.screws) if s.engaged), None)
        return DrillState(
            on=self.on,
            speed_rpm=float(data.qvel[self.spindle_v]) * 60.0 / TWO_PI,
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
