"""The cell in MuJoCo: loads and assembles the model, resolves ids once, steps at 1 ms.

Assembly (MjSpec, ``sim.world_model``): models/cell.xml + panda.xml + drill.xml + a screw.xml at
every hole; the plate tilt and the hole grid come from :class:`WorldConfig`.

Frames: X_B = MuJoCo world (robot base at the origin, table top z = 0); X_E flange, X_T F/T sensor
(tool side), X_C = ``tcp`` the bit tip; X_S of screw i = site ``s<i>_head_site`` (z out of the
plate). Poses are :class:`~sim.control.state.Pose` (p [m], R columns = axes, in X_B).

A tick (:meth:`World.step`): ``mj_step1`` (kinematics, M, bias, contacts at the current state) →
the caller reads :meth:`tick_state` (or :meth:`robot_state`, a sample to keep) and sets the arm
torque → :meth:`World.step` adds the human wrench, the screw/drill torques and the joints'
residual Coulomb friction, then ``mj_step2``.

Joint torque sensors: tau_J = the torque the link side receives (actuator − residual friction +
passive damping − rotor inertia · q̈), as on the Panda, whose sensors sit after the gearbox.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray

from sim.collisions import robot_on_cell
from sim.control.impedance import PANDA_TAU_MAX
from sim.control.state import Pose, RobotState, cross3
from sim.ft_sensor import FtSensor
from sim.kernels.cell import (
    S_BIAS,
    S_DQ,
    S_FT,
    S_GRAV,
    S_J_C,
    S_J_E,
    S_M,
    S_Q,
    S_TAU_CMD,
    S_TAU_J,
    S_V_C,
    S_X_C,
    S_X_E,
    S_X_T,
    STATE_SIZE,
    all_finite,
    gather_state,
    joint_drive,
    joint_torque_sensors,
)
from sim.kernels.safety import clip_torque
from sim.safety import NO_CONTACT, CellContact
from sim.screw import (
    DrillState,
    ScrewDrive,
    ScrewState,
)
from sim.world_model import MODELS as MODELS
from sim.world_model import TableConfig as TableConfig
from sim.world_model import WorldConfig as WorldConfig
from sim.world_model import add_screw as add_screw
from sim.world_model import build_model
from sim.world_model import quiet_compile as quiet_compile

N_ARM = 7
#: the Panda's joint torque limits [N·m] (one home: ``sim.control.impedance.PANDA_TAU_MAX``)
TAU_MAX = np.array(PANDA_TAU_MAX)
#: "ready" pose: bit pointing down, tip ~0.35 m above the table, in front of the robot.
Q_HOME = np.array([0.0, -0.25, 0.0, -2.25, 0.0, 2.0, 0.785398])
TouchPoint = Literal["flange", "tool"]
_V = NDArray[np.float64]
#: the RobotState fields q … ft_T as views of one measurement (World._views)
StateViews = tuple[_V, _V, _V, _V, _V, _V, _V, Pose, Pose, Pose, _V, _V, _V, _V]


@dataclass(frozen=True, slots=True)
class HumanWrench:
    """A wrench the operator applies at a touch point, in X_B [N, N m]."""

    point: TouchPoint
    force: np.ndarray
    torque: np.ndarray


class World:
    """The cell's physics. No threads, no I/O: the caller steps it."""

    def __init__(self, config: WorldConfig | None = None, seed: int = 0) -> None:
        self.config = config or WorldConfig()
        self.model, self.n_holes = build_model(self.config)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        self.rng = np.random.default_rng(seed)
        # the sensor's own stream: its bias and noise do not shift the other random draws
        self.ft_sensor = FtSensor(self.config.ft_sensor, np.random.default_rng([seed, 0xF7]))
        self.tau_rng = np.random.default_rng([seed, 0x7A])
        self.ft_saturated = False  # of the latest measurement (robot_state, tick_state)
        m = self.model
        name = mujoco.mj_name2id
        jids = [name(m, mujoco.mjtObj.mjOBJ_JOINT, f"joint{i + 1}") for i in range(N_ARM)]
        self.qadr = np.array([m.jnt_qposadr[j] for j in jids])
        self.vadr = np.array([m.jnt_dofadr[j] for j in jids])
        # Arm dofs are contiguous: slices are views, not copies.
        assert np.all(np.diff(self.qadr) == 1) and np.all(np.diff(self.vadr) == 1)
        self.qs = slice(int(self.qadr[0]), int(self.qadr[0]) + N_ARM)
        self.vs = slice(int(self.vadr[0]), int(self.vadr[0]) + N_ARM)
        self.act = np.array(
            [name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, f"tau{i + 1}") for i in range(N_ARM)]
        )
        assert np.all(np.diff(self.act) == 1)
        self.acts = slice(int(self.act[0]), int(self.act[0]) + N_ARM)

        def site(n: str) -> int:
            return int(name(m, mujoco.mjtObj.mjOBJ_SITE, n))

        self.site_E, self.site_T, self.site_C = site("X_E"), site("X_T"), site("tcp")
        self.touch_site = {"flange": site("touch_flange"), "tool": site("touch_tool")}
        self.touch_body = {k: int(m.site_bodyid[v]) for k, v in self.touch_site.items()}
        #: joint ranges of the model (panda.xml) [rad]: the one source of the position limits
        self.q_min = m.jnt_range[jids, 0].copy()
        self.q_max = m.jnt_range[jids, 1].copy()
        self.hole_sites = [site(f"hole_{i}") for i in range(self.n_holes)]
        self.screw_sites = [site(f"s{i}_head_site") for i in range(self.n_holes)]
        self.camera_id = name(m, mujoco.mjtObj.mjOBJ_CAMERA, "d435i")
        self.hand_mocap = int(m.body_mocapid[name(m, mujoco.mjtObj.mjOBJ_BODY, "operator_hand")])
        self.torso_mocap = int(m.body_mocapid[name(m, mujoco.mjtObj.mjOBJ_BODY, "operator_torso")])
        f_id = name(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_force")
        t_id = name(m, mujoco.mjtObj.mjOBJ_SENSOR, "ft_torque")
        self.ft_f = slice(int(m.sensor_adr[f_id]), int(m.sensor_adr[f_id]) + 3)
        self.ft_t = slice(int(m.sensor_adr[t_id]), int(m.sensor_adr[t_id]) + 3)
        self.armature = m.dof_armature[self.vs].copy()
        self.coulomb = np.asarray(self.config.joint_coulomb_nm, dtype=float)
        drill_body = name(m, mujoco.mjtObj.mjOBJ_BODY, "drill")
        #: what lies beyond the F/T sensor (drill housing + spindle): mass and COM in X_T
        self.tool_mass = float(m.body_subtreemass[drill_body])
        self.drive = ScrewDrive(m, self.n_holes, self.config.screw, self.config.drill)
        self._drill_body = drill_body
        # Collision classes for the reflex: robot/tool geoms = the subtree of link0 (arm, F/T,
        # drill, bit); cell geoms = every other colliding geom but the screws' own.
        link0 = name(m, mujoco.mjtObj.mjOBJ_BODY, "link0")
        in_robot = np.zeros(m.nbody, dtype=bool)
        for b in range(m.nbody):
            a = b
            while a > 0 and a != link0:
                a = int(m.body_parentid[a])
            in_robot[b] = a == link0
        screw_geoms = {g for s in self.drive.screws for g in s.geoms}
        self._robot_geom = in_robot[m.geom_bodyid]
        self._cell_geom = ~self._robot_geom
        for g in screw_geoms:
            self._cell_geom[g] = False
        self._cforce = np.zeros(6)
        self._cell_hits = np.zeros(16, dtype=np.int64)  # robot-on-cell contacts (cell_contact)
        # Preallocated work arrays.
        self._M = np.zeros((m.nv, m.nv))
        self._tau_cmd = np.zeros(N_ARM)
        self._tau_J = np.zeros(N_ARM)
        # g(q): the robot's centre of mass, its Jacobian (3, nv) and mass [kg] (gather_state)
        self._jac_com = np.zeros((3, m.nv))
        self._link0 = link0
        self._robot_mass = float(m.body_subtreemass[link0])
        # (3,) [m/s²]: MjModel's own array, or zeros where the model disables gravity
        no_g = m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_GRAVITY
        self._gravity = np.zeros(3) if no_g else m.opt.gravity
        self.finite = True  # of the latest measurement (robot_state, tick_state): qpos, qvel
        self.human: dict[TouchPoint, HumanWrench] = {}
        self._dirty_applied = True
        self._bind_views()
        self.reset()

    def _bind_views(self) -> None:
        """Views into MjData taken once (its buffers never move): the per-tick path indexes
        none of MuJoCo's arrays anew. Also the blocks of torque-sensor noise (one draw per
        ``NOISE_BLOCK`` ticks; the same values, in the same order, as one draw per tick)."""
        d, m = self.data, self.model
        self._v_q = d.qpos[self.qs]
        self._v_dq = d.qvel[self.vs]
        self._v_qpos = d.qpos
        self._v_qvel = d.qvel
        self._v_bias = d.qfrc_bias[self.vs]
        self._v_M = self._M[self.vs, self.vs]
        self._v_ctrl = d.ctrl[self.acts]
        self._v_act = d.qfrc_actuator[self.vs]
        self._v_passive = d.qfrc_passive[self.vs]
        self._v_qacc = d.qacc[self.vs]
        self._v_qfrc = d.qfrc_applied
        self._v_xfrc = d.xfrc_applied
        arm_sites = (self.site_E, self.site_T, self.site_C)
        #: (6, nv): rows 0-2 linear, 3-5 angular; mj_jacSite writes both halves in place
        self._J6 = np.zeros((6, m.nv))
        self._J6_arm = self._J6[:, self.vs]
        # the measurement's (_measure): the Jacobians of X_E and X_C (with their halves), the
        # MjData site arrays, the sites whose poses it reads, and a zero noise row
        self._J6_E, self._J6_C = np.zeros((6, m.nv)), np.zeros((6, m.nv))
        self._J6_halves = (self._J6_E[:3], self._J6_E[3:], self._J6_C[:3], self._J6_C[3:])
        self._site_xpos, self._site_xmat = d.site_xpos, d.site_xmat
        self._state_sites = np.array(arm_sites, dtype=np.int64)
        self._no_noise = np.zeros(N_ARM)
        self._noisy = self.config.torque_sensor_noise_nm > 0  # (the config is frozen)
        # the F/T sensor's: MjData's sensor array, where its force and torque start, on or off
        self._v0 = self.vs.start
        self._sensordata = d.sensordata
        self._ft_f0, self._ft_t0 = self.ft_f.start, self.ft_t.start
        self._ft_on = self.config.ft_sensor.enabled
        self._no_ft_noise = np.zeros(6)
        self._noise_block = np.zeros((0, N_ARM))
        self._noise_k = self.NOISE_BLOCK
        self._tick_s = np.zeros(STATE_SIZE)  # tick_state's measurement, its views, its state
        self._tick_views = self._views(self._tick_s)
        self._tick_state = RobotState(*self._tick_views, 0.0, False)

    # ------------------------------------------------------------------ state
    def reset(self, q: np.ndarray | None = None) -> None:
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qs] = Q_HOME if q is None else q
        for i in range(self.n_holes):
            self.drive.remove(self.data, i)
        self.drive.on = False
        self.human = {}
        self._tau_cmd[:] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.set_arm_torque(self.data.qfrc_bias[self.vs])  # hold against gravity
        self._tau_J[:] = self._tau_cmd
        mujoco.mj_step1(self.model, self.data)

    @property
    def tau_cmd(self) -> np.ndarray:
        """The commanded link-side torque of this tick after the limits (7,) [N m] (a view)."""
        return self._tau_cmd

    @property
    def t(self) -> float:
        return float(self.data.time)

    def tool_com_T(self) -> np.ndarray:
        """Centre of mass of drill + spindle in X_T [m] (current spindle angle)."""
        d = self.data
        com = d.subtree_com[self._drill_body]
        R = d.site_xmat[self.site_T].reshape(3, 3)
        return np.asarray(R.T @ (com - d.site_xpos[self.site_T]))

    def pose(self, site_id: int) -> Pose:
        d = self.data
        return Pose(d.site_xpos[site_id].copy(), d.site_xmat[site_id].reshape(3, 3).copy())

    def site_velocity(self, site_id: int) -> np.ndarray:
        """Linear velocity (3,) [m/s] in X_B of a site now (``mj_objectVelocity``, every dof
        that moves it): the true motion, e.g. what a hand on the robot feels. Reads the state
        only; unlike :meth:`robot_state` it draws no sensor noise (the run stays the same)."""
        v6 = np.empty(6)
        mujoco.mj_objectVelocity(self.model, self.data, mujoco.mjtObj.mjOBJ_SITE, site_id, v6, 0)
        return v6[3:]

    def site_id(self, name: str) -> int:
        i = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_SITE, name)
        if i < 0:
            raise KeyError(f"no site named {name!r}")
        return int(i)

    def jacobian(self, site_id: int, out: np.ndarray) -> np.ndarray:
        """Geometric Jacobian (6, 7) of a site in X_B, [linear; angular], arm columns."""
        J6 = self._J6
        mujoco.mj_jacSite(self.model, self.data, J6[:3], J6[3:], site_id)
        np.copyto(out, self._J6_arm)
        return out

    #: torque-sensor noise samples drawn at once [ticks]
    NOISE_BLOCK = 1024

    def _tau_noise(self) -> np.ndarray:
        """The next (7,) sample of the joint-torque noise: σ·z, z standard normal. Drawn in
        blocks; numpy's normal(0, σ) is 0 + σ·z from the same stream, so the values are the
        ones a per-tick draw gives."""
        if self._noise_k >= self.NOISE_BLOCK:
            z = self.tau_rng.standard_normal((self.NOISE_BLOCK, N_ARM))
            self._noise_block = z * self.config.torque_sensor_noise_nm
            self._noise_k = 0
        row: NDArray[np.float64] = self._noise_block[self._noise_k]
        self._noise_k += 1
        return row

    def _measure(self, s: np.ndarray) -> bool:
        """Fill ``s`` (STATE_SIZE,) with this tick's measurement at the S_* offsets
        (:func:`sim.kernels.cell.gather_state`, reading MuJoCo through views bound once,
        :meth:`_bind_views`), v_C = J_C q̇ included; returns the F/T saturation flag and keeps it
        in :attr:`ft_saturated`, and whether qpos and qvel are all finite in :attr:`finite`."""
        m, d = self.model, self.data
        mujoco.mj_fullM(m, d, self._M)
        mujoco.mj_jacSubtreeCom(m, d, self._jac_com, self._link0)  # for g(q)
        jEp, jEr, jCp, jCr = self._J6_halves
        mujoco.mj_jacSite(m, d, jEp, jEr, self.site_E)
        mujoco.mj_jacSite(m, d, jCp, jCr, self.site_C)
        ft, ft_on = self.ft_sensor, self._ft_on  # F/T: range, saturation, bias, noise
        noisy = self._noisy
        flags = gather_state(
            self._v_q, self._v_dq, self._tau_J, self._tau_noise() if noisy else self._no_noise,
            noisy, self._tau_cmd, self._v_M, self.armature, self._v_bias, self._jac_com,
            self._robot_mass, self._gravity, self._site_xpos, self._site_xmat,
            self._state_sites, self._J6_E, self._J6_C,
            self._v0, self._sensordata, self._ft_f0, self._ft_t0, ft_on, ft.bias,
            ft.next_noise() if ft_on else self._no_ft_noise, ft.range, self._v_qpos,
            self._v_qvel, s,
        )  # fmt: skip
        self.finite = flags < 2
        self.ft_saturated = sat = flags & 1 == 1
        return sat

    @staticmethod
    def _views(s: np.ndarray) -> StateViews:
        """The RobotState fields q … ft_T as views of one measurement ``s``."""
        return (
            s[S_Q : S_Q + 7],
            s[S_DQ : S_DQ + 7],
            s[S_TAU_J : S_TAU_J + 7],
            s[S_TAU_CMD : S_TAU_CMD + 7],
            s[S_M : S_M + 49].reshape(7, 7),
            s[S_BIAS : S_BIAS + 7],
            s[S_GRAV : S_GRAV + 7],
            Pose(s[S_X_E : S_X_E + 3], s[S_X_E + 3 : S_X_E + 12].reshape(3, 3)),
            Pose(s[S_X_T : S_X_T + 3], s[S_X_T + 3 : S_X_T + 12].reshape(3, 3)),
            Pose(s[S_X_C : S_X_C + 3], s[S_X_C + 3 : S_X_C + 12].reshape(3, 3)),
            s[S_J_E : S_J_E + 42].reshape(6, 7),
            s[S_J_C : S_J_C + 42].reshape(6, 7),
            s[S_V_C : S_V_C + 6],
            s[S_FT : S_FT + 6],
        )

    def robot_state(self) -> RobotState:
        """What the controller measures this tick (valid after mj_step1, i.e. between steps).

        Every array of the returned state is new (the state is an immutable sample that may be
        kept): views of one new array that :meth:`_measure` fills."""
        s = np.empty(STATE_SIZE)
        views = self._views(s)
        sat = self._measure(s)
        return RobotState(*views, float(self.data.time), sat)

    def tick_state(self) -> RobotState:
        """:meth:`robot_state` (the same measurement, the same draws of sensor noise) into the
        world's own buffer: one RobotState whose arrays are views bound once; the next
        ``tick_state`` call overwrites them and its ``t`` and ``ft_saturated``. For the tick
        (:meth:`sim.twin_core.TwinCore._tick_once`), whose consumers copy what they keep: it
        saves building the state's 14 views (16 slices, 7 reshapes, 3 Poses) and the frozen
        dataclass every tick. Anything that keeps a state calls :meth:`robot_state`."""
        st = self._tick_state
        sat = self._measure(self._tick_s)
        object.__setattr__(st, "t", float(self.data.time))  # frozen for its other users
        object.__setattr__(st, "ft_saturated", sat)
        return st

    # ------------------------------------------------------------------ inputs
    def set_arm_torque(self, tau: np.ndarray) -> None:
        """Commanded link-side torques [N m] for the next step (clipped to the Panda's limits)."""
        clip_torque(tau, TAU_MAX, self._tau_cmd)

    def set_human_wrench(
        self, point: TouchPoint, force: np.ndarray, torque: np.ndarray | None = None
    ) -> None:
        """The wrench a hand applies at ``point`` (X_B): replaces that point's previous one."""
        self.human[point] = HumanWrench(
            point, np.asarray(force, float), np.zeros(3) if torque is None else np.asarray(torque)
        )

    def clear_human_wrench(self, point: TouchPoint | None = None) -> None:
        """Let go at ``point`` (None: everywhere)."""
        if point is None:
            self.human.clear()
        else:
            self.human.pop(point, None)

    def place_screw(self, index: int, depth_m: float | None = None) -> None:
        if not 0 <= index < self.n_holes:
            raise ValueError(f"hole must be in 0..{self.n_holes - 1}, got {index}")
        self.drive.place(self.data, index, depth_m)
        mujoco.mj_step1(self.model, self.data)

    def set_drill(self, on: bool) -> None:
        self.drive.on = bool(on)

    # ------------------------------------------------------------------ stepping
    def step(self) -> None:
        """Finish this tick with the commanded torque, then start the next (mj_step2, mj_step1)."""
        m, d = self.model, self.data
        qfrc, xfrc = self._v_qfrc, self._v_xfrc
        if self._dirty_applied:  # only what was written last tick needs clearing
            qfrc.fill(0.0)
            xfrc.fill(0.0)
        self._dirty_applied = bool(self.human) or self.drive.any_placed
        for h in self.human.values():
            # Cartesian (at the body's COM), so that the F/T sensor sees a hand on the drill:
            # MuJoCo's force sensors ignore generalized forces.
            b = self.touch_body[h.point]
            lever = d.site_xpos[self.touch_site[h.point]] - d.xipos[b]
            xfrc[b, :3] += h.force
            xfrc[b, 3:] += h.torque + cross3(lever, h.force)
        n = self.drive.substeps(d)  # > 1: the bit hits a screw fast (sim.screw.impact)
        if n == 1 and not self.drive.impact.changed:
            self._substep()
            return
        held, dt = (qfrc.copy(), xfrc.copy()), m.opt.timestep
        m.opt.timestep = dt / n
        try:
            mujoco.mj_step1(m, d)  # this tick's rows with the substeps' solref and step
            for _ in range(n):
                qfrc[:], xfrc[:] = held
                self._substep()
        finally:
            m.opt.timestep = dt

    def _substep(self) -> None:
        m, d = self.model, self.data
        self.drive.apply(d, self._v_qfrc)
        # residual Coulomb friction on the motor side (smoothed over 0.02 rad/s)
        joint_drive(self._v_dq, self.coulomb, self._tau_cmd, self._v_ctrl)
        mujoco.mj_step2(m, d)
        self.drive.measure(d)
        # Link-side torque the joint sensors read for this step: actuator + passive − A q̈.
        joint_torque_sensors(self._v_act, self._v_passive, self.armature, self._v_qacc, self._tau_J)
        mujoco.mj_step1(m, d)

    # ------------------------------------------------------------------ read-out
    def screw_states(self) -> list[ScrewState]:
        return [self.drive.screw_state(self.data, i) for i in range(self.n_holes)]

    def drill_state(self) -> DrillState:
        return self.drive.drill_state(self.data)

    def screw_frame(self, index: int) -> Pose:
        """Ground-truth X_S of screw ``index`` (head top centre, z out of the plate)."""
        return self.pose(self.screw_sites[index])

    def hole_frame(self, index: int) -> Pose:
        return self.pose(self.hole_sites[index])

    def cell_contact(self) -> CellContact:
        """The hardest robot/tool-on-cell contact now (:func:`sim.collisions.robot_on_cell`)."""
        n = self.data.ncon
        if n == 0:
            return NO_CONTACT  # (most ticks away from the plate)
        if n > self._cell_hits.shape[0]:  # room for every contact (robot_on_cell's contract)
            self._cell_hits = np.zeros(n, dtype=np.int64)
        return robot_on_cell(
            self.model, self.data, self._robot_geom, self._cell_geom, self._cforce, self._cell_hits
        )

    def is_finite(self) -> bool:
        return bool(all_finite(self._v_qpos, self._v_qvel))
