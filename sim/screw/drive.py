"""ScrewDrive: the drill and the screws' state-dependent physics, called by sim.world a tick.

What MuJoCo computes by itself (models/screw.xml, models/drill.xml): the bit tip resting on the
screw head (a real contact, so the F/T sensor and the joint torques see the axial force), the
thread as a joint equality ``depth = p/(2 pi) * turn`` (the screw advances only by turning), the
thread friction as the hinge's ``frictionloss``, the spindle's rigid-body dynamics and the
reaction of the motor torque on the drill housing.

What this module adds each tick (SI units), with the concepts in their own modules:

- the drill motor and the slipping clutch (sim.screw.clutch);
- the bit's engagement, hex lock and cam-out (sim.screw.engagement);
- the net signed bit-on-screw wrench and the constraint reactions (sim.screw.wrench);
- substeps, with stiff bit-socket contacts, while the bit hits a screw fast (sim.screw.impact);
- **thread friction**: run-down torque ``T0 + mu_r * F_axial`` written into the hinge's
  frictionloss (MuJoCo keeps it implicit and stable). Self-locking: an axial push reflects only
  ``F p / (2 pi)`` onto the hinge (0.024 N m at 150 N), below the friction;
- **seating**: at depth = L the head bears on the plate: the depth joint's limit (implicit)
  stops it, and its force is the clamp force F_c (measured from the constraint, one step old).
  Turning further needs ``(p/2pi + seat_friction_m) * F_c`` (thread lead + head and thread
  friction, the torque-tension relation of a bolt), so the screw tightens until the clutch
  slips;
- **the hex lock's reaction**: the lock acts in joint space, so its reaction would land on the
  drill housing through the hinges; a torque on the housing, equal to the one the spindle
  receives (from the previous step), puts it back where it belongs: the screw resists the bit,
  the housing feels the motor's reaction, and so do the F/T sensor and the arm.
"""

from __future__ import annotations

import math
from collections import deque

import mujoco
import numpy as np

from sim.kernels.screw import EV_SIZE, screw_heads, screw_hex
from sim.screw.clutch import TWO_PI, DrillMotor
from sim.screw.config import DrillConfig, ScrewConfig
from sim.screw.engagement import HexEngagement
from sim.screw.impact import ImpactSubsteps
from sim.screw.state import CamOut, DrillState, ScrewSlot, ScrewState, ScrewTable
from sim.screw.wrench import BitScrewWrench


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
        self.motor = DrillMotor(model, drill)
        self.rotor_v = self.motor.rotor_v
        spindle_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "spindle")
        self.housing_body = int(model.body_parentid[model.body_parentid[spindle_body]])
        self.tcp = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, "tcp")
        bit_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "bit_tip")
        J = mujoco.mjtObj.mjOBJ_JOINT
        #: every screw's drive state, one row each (the slots view it, the kernels write it)
        self.table = ScrewTable(n_screws)
        self.screws: list[ScrewSlot] = []
        for i in range(n_screws):
            dj = mujoco.mj_name2id(model, J, f"s{i}_depth")
            tj = mujoco.mj_name2id(model, J, f"s{i}_turn")
            self.screws.append(
                ScrewSlot(
                    table=self.table,
                    k=i,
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
        self.wrench = BitScrewWrench(model, self.screws, self.table, bit_geom, spindle_body)
        self.hex = HexEngagement(drill, screw)
        #: substeps of a fast bit impact (the stepping loops run them; see sim.screw.impact)
        self.impact = ImpactSubsteps(
            model, self.screws, self.table, self.wrench.head_sites, bit_geom, self.tcp
        )
        self._along = np.zeros(n_screws)  # the bit tip above each head [m] (apply)
        self._along_min = 0.0  # and the lowest of them

        def ids(name: str) -> np.ndarray:  # one address of every screw (nscrew,) int64
            return np.array([getattr(s, name) for s in self.screws], dtype=np.int64)

        self._turn_q, self._turn_v, self._tendon, self._eq = map(
            ids, ("turn_q", "turn_v", "tendon", "eq")
        )
        self._visit = np.zeros(n_screws, dtype=np.int64)  # screws the hex lock looks at (apply)
        self._events = np.zeros((n_screws, EV_SIZE))  # apply's engagements and losses
        self._near = False  # the bit was near a screw at the last apply (its hex lock looked)
        # model arrays the kernel writes or reads, as views bound once (their buffers stay)
        self._frictionloss = model.dof_frictionloss
        self._tendon_length0 = model.tendon_length0
        self._eq_data = model.eq_data
        # MuJoCo regularises a joint equality with the *sum* of the two dofs' inverse weights
        # at qpos0, ignoring the polynomial coefficient; the light hinge (1/I = 1.7e7 for the
        # real 6e-8 kg m^2) would then make the thread as soft as a rubber band. Its true share
        # in this constraint is c^2/I (c = p/2pi), so the hinge's weight is scaled by c^2: the
        # regulariser matches the row's real inverse mass and the coupling error stays small.
        for s in self.screws:
            model.dof_invweight0[s.turn_v] *= self.c**2
        self.any_placed = False

    # ------------------------------------------------------------------ delegated state
    @property
    def on(self) -> bool:
        """The drill's trigger."""
        return self.motor.on

    @on.setter
    def on(self, value: bool) -> None:
        self.motor.on = value

    @property
    def on_since(self) -> float:
        return self.motor.on_since

    @property
    def motor_torque(self) -> float:
        return self.motor.motor_torque

    @property
    def clutch_slipping(self) -> bool:
        return self.motor.clutch_slipping

    @property
    def cam_out_count(self) -> int:
        return self.hex.cam_out_count

    @property
    def events(self) -> deque[tuple[str, int]]:
        return self.hex.events

    @property
    def cam_outs(self) -> deque[CamOut]:
        return self.hex.cam_outs

    @property
    def peak_torque(self) -> float:
        """Largest torque a hex lock has transmitted [N m] (settable, e.g. reset to 0)."""
        return self.wrench.peak_torque

    @peak_torque.setter
    def peak_torque(self, value: float) -> None:
        self.wrench.peak_torque = value

    # ------------------------------------------------------------------ set-up
    def place(self, data: mujoco.MjData, index: int, depth_m: float | None = None) -> None:
        """Put screw ``index`` in its hole, already mated ``depth_m`` deep (operator's turns)."""
        s = self.screws[index]
        depth = self.cfg.mated_depth_m if depth_m is None else depth_m
        data.qpos[s.depth_q] = depth
        data.qpos[s.turn_q] = depth / self.c
        data.qvel[s.depth_v] = 0.0
        data.qvel[s.turn_v] = 0.0
        s.placed, s.engaged, s.slipped = True, False, False
        s.lateral = math.nan  # computed when asked, until the bit nears
        self.wrench.clear(index)
        data.eq_active[s.eq] = 0
        self.any_placed = True
        self._set_visible(index, True)

    def remove(self, data: mujoco.MjData, index: int) -> None:
        s = self.screws[index]
        s.placed = s.engaged = False
        s.lateral = math.nan  # no bit on it now: computed from the geometry when asked
        self.wrench.clear(index)
        data.eq_active[s.eq] = 0
        self.any_placed = any(x.placed for x in self.screws)
        if not self.any_placed:  # no screw left to hold a hex lock's reaction on the housing
            self.wrench.release_housing()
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
        return self.motor.spindle_angle(data)

    def spindle_speed(self, data: mujoco.MjData) -> float:
        """[rad/s] relative to the housing."""
        return self.motor.spindle_speed(data)

    # ------------------------------------------------------------------ per tick
    def apply(self, data: mujoco.MjData, qfrc: np.ndarray) -> None:
        """Set this tick's trigger, thread friction and bit engagement (after mj_step1).

        With a screw placed, compiled (sim.kernels.screw): the bit tip's height above each
        head and every placed screw's thread friction, which grows with the load on the flanks
        (the bit's push during run-down, the clamp force of the seated head + head friction
        once seated) (:func:`~sim.kernels.screw.screw_heads`); then, only while the bit is
        within 1 mm of engaging a screw (the margin dwarfs any rounding) or one is engaged,
        the hex lock (sim.screw.engagement) of those (:func:`~sim.kernels.screw.screw_hex`).
        The hex lock's reaction torque on the housing goes into ``data.xfrc_applied`` (so
        MuJoCo's force/torque sensors see it); ``qfrc`` (the caller's generalized forces,
        zeroed before the tick) gets nothing today. The caller zeroes both before the tick.
        """
        del qfrc
        self.motor.apply(data)
        if not self.any_placed:
            return
        t, mo = self.table, self.motor
        cfg, heads, visit = self.hex.kernel_cfg, self.wrench.head_sites, self._visit
        xpos, xmat = data.site_xpos, data.site_xmat
        self._along_min, n = screw_heads(
            xpos, xmat, self.tcp, heads, self._turn_v, t.placed, t.engaged, t.axial, t.clamp,
            self._along, cfg, self._frictionloss, visit,
        )  # fmt: skip
        if not n and not self._near:
            return  # the bit away from every screw, as at the last tick: nothing to look at
        self._near = n > 0  # (with n = 0 the pass below just forgets the offsets it set)
        n_ev = screw_hex(
            visit, n, xpos, xmat, self.tcp, data.qpos, mo.rotor_q, mo.spindle_q, heads,
            self._turn_q, self._tendon, self._eq, t.placed, t.engaged, t.slipped, t.slip_ref,
            t.torque, t.axial, t.lateral, cfg, mo.on, data.ten_length, self._tendon_length0,
            data.eq_active, self._eq_data, data.xfrc_applied, self.housing_body,
            self.wrench.housing_torque, self._events,
        )  # fmt: skip
        if n_ev:
            self.hex.record(self._events, n_ev, float(data.time))

    def substeps(self, data: mujoco.MjData) -> int:
        """Physics substeps for this tick (sim.screw.impact), after mj_step1; 1 unless the bit
        approaches a placed screw fast. Looks only at screws whose head the bit was within
        2 cm of at the last ``apply`` (one tick old: 5 mm at 5 m/s)."""
        imp = self.impact
        if not imp.stiff and (not self.any_placed or self._along_min > 0.02):
            imp.changed = False
            return 1
        return imp.plan(data, self._along, 0.02)

    def measure(self, data: mujoco.MjData) -> None:
        """Read the bit-screw contact forces; call right after mj_step2, while ``efc_force``
        still belongs to this step's contacts (after mj_step1 the rows are rebuilt). With no
        screw placed (their geoms do not collide) and nothing left from the last call, there is
        nothing to read: the common tick between screws skips both passes."""
        if not self.any_placed and self.wrench.idle:
            return
        self.wrench.measure(data, self.any_placed)

    def joint_reaction_axial(self, data: mujoco.MjData, index: int) -> float:
        """The bit's axial force on screw ``index`` [N] from the screw's joint equation (checks);
        see BitScrewWrench.joint_reaction_axial."""
        return self.wrench.joint_reaction_axial(data, index)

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
            axial_force_n=s.axial if s.placed else 0.0,
            coupling_error_m=depth - self.c * turn,
            lateral_offset_m=self._lateral(data, s) if math.isnan(s.lateral) else s.lateral,
        )

    def _lateral(self, data: mujoco.MjData, s: ScrewSlot) -> float:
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
