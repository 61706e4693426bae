"""Drill motor and slipping clutch (torques [N m], speeds [rad/s] relative to the housing).

Motor torque ``tau_m = tau_stall * (u - omega_r / omega_0)`` (DC motor line, u = 1 while the
trigger is on, after a soft-start ramp) on the drive train ``drill_rotor`` (motor rotor inertia
reflected through the gearbox). It is a MuJoCo actuator (gain + affine velocity bias), so its
speed term is implicit. The clutch couples the rotor to the spindle (chuck + bit) by Coulomb
friction on the spindle hinge, ``frictionloss = tau_clutch``: MuJoCo bounds the torque it
transmits and the spindle slips against it when the load needs more. The slip is measured
(spindle speed relative to the rotor), never inferred from the motor line.
"""

from __future__ import annotations

import math

import mujoco

from sim.screw.config import DrillConfig

TWO_PI = 2.0 * math.pi


class DrillMotor:
    """The trigger, the motor line and the clutch of the drill in ``model`` (joints
    ``drill_rotor`` and ``spindle``, actuator ``drill_motor``); configures the model once."""

    def __init__(self, model: mujoco.MjModel, drill: DrillConfig) -> None:
        self.cfg = drill
        J = mujoco.mjtObj.mjOBJ_JOINT
        sp = mujoco.mj_name2id(model, J, "spindle")
        ro = mujoco.mj_name2id(model, J, "drill_rotor")
        self.spindle_q = int(model.jnt_qposadr[sp])  # relative to the rotor: the clutch's slip
        self.spindle_v = int(model.jnt_dofadr[sp])
        self.rotor_q = int(model.jnt_qposadr[ro])
        self.rotor_v = int(model.jnt_dofadr[ro])
        self.actuator = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, "drill_motor")
        self.omega0 = drill.no_load_speed_rpm * TWO_PI / 60.0
        model.actuator_gainprm[self.actuator, 0] = drill.stall_torque_nm
        model.actuator_biasprm[self.actuator, :3] = (
            0.0,
            0.0,
            -drill.stall_torque_nm / self.omega0,
        )
        model.actuator_forcelimited[self.actuator] = 0
        model.dof_frictionloss[self.spindle_v] = drill.clutch_torque_nm  # the clutch
        self.on = False  # the trigger
        self._was_on = False
        self.on_since = 0.0
        self.motor_torque = 0.0
        self.clutch_slipping = False

    def apply(self, data: mujoco.MjData) -> None:
        """Set this tick's trigger command and read the motor torque and the clutch slip."""
        dc = self.cfg
        if self.on and not self._was_on:
            self.on_since = float(data.time)
        self._was_on = self.on
        if self.on:
            ramp = dc.trigger_ramp_s
            u = 1.0 if ramp <= 0 else min(1.0, (float(data.time) - self.on_since) / ramp)
        else:
            u = 0.0
        data.ctrl[self.actuator] = u
        qvel = data.qvel
        self.motor_torque = dc.stall_torque_nm * (u - float(qvel[self.rotor_v]) / self.omega0)
        # measured: the spindle turning against the rotor through the clutch
        self.clutch_slipping = abs(float(qvel[self.spindle_v])) > dc.slip_speed_rad_s

    def spindle_angle(self, data: mujoco.MjData) -> float:
        """The spindle's (bit's) angle relative to the housing [rad]: rotor + clutch slip."""
        return float(data.qpos[self.rotor_q] + data.qpos[self.spindle_q])

    def spindle_speed(self, data: mujoco.MjData) -> float:
        """[rad/s] relative to the housing."""
        return float(data.qvel[self.rotor_v] + data.qvel[self.spindle_v])
