"""The contact-adaptive law of the paper, Eqs. (4)-(9): the commanded pose x_c of the impedance.

All 6-vectors [linear (3); angular (3)] are resolved in X_B and describe the controlled point
X_C (bit tip): x_c, x_p, x_d, x_q are poses/offsets of X_C. Reference points of the wrenches
given to :meth:`AdaptiveLaw.update`:
  * F_H about X_E (flange), as Eq. (7) is formed in the paper (F_ext^T "transformed to X_E").
    A sideways push on the robot then translates the command and does not also tilt it, which it
    would do with the moment r × f of the same push taken about the bit tip.
  * F_ext^T about X_C (where the screw touches the bit): a push along the bit is a pure force.

    x_c = x_p + x_d + x_q                                                          # Eq. (5)
    ẋ_c = ẋ_p + ẋ_d + ẋ_q,  ẋ_p given by the caller (None = 0, as the paper does)   # Eq. (6)

Human term, Eq. (7), driven by F_H = F_ext^E − F_ext^T (deadbanded, see below). Reading of
PAPER_NOTES: K_f1 acts as a damping read per control tick and K_f2 as a stiffness:

    x_d_int ← x_d_int + F_H / K_f1            (each tick; ẋ_d = F_H / (K_f1 dt))
    x_d     = x_d_int + F_H / K_f2

  K_f1 [N/m per tick] ≙ a damping K_f1·dt (100 N·s/m, 2 N·m·s/rad with the paper's values);
  K_f2 [N/m, N·m/rad]. x_d_int is kept when the human lets go: the robot stays where it was
  pushed (the proportional part vanishes with F_H). Deadband: |f_H| ≤ deadband_force and
  |m_H| ≤ deadband_torque give no motion at all, above it the magnitude is shrunk by the
  deadband (continuous): estimator noise and model error of the joint-torque observer
  (≈ 1 N, 0.1 N·m on a Panda) must not make the robot creep, since any constant bias would be
  integrated into x_d for ever.

  Bounded hand guiding (cotwin, not in the paper): above the deadband the force magnitude
  that enters Eq. (7) is saturated at ``guide_force_max`` / ``guide_torque_max`` (a push harder
  than that, or an estimate blown up near a singularity, is not integrated beyond it), and the
  speed at which x_d_int follows the human is capped at ``guide_speed_max`` [m/s] and
  ``guide_rate_max`` [rad/s]: 0.25 m/s is ISO 10218-1's reduced speed for hand guiding and
  teaching. With K_f1 = 1e5 the cap is reached at 25 N (25 N / 100 N·s/m).
  Anti-windup (:meth:`AdaptiveLaw.hold_human`): when the robot cannot follow the command (a
  singularity, a joint limit, an obstacle) and the tracking error x_c − x exceeds
  ``guide_lag_max`` / ``guide_lag_rot_max``, the integral stops growing in the direction of that
  error: the human pulls the robot, not an ever further command. The controller's tick scales
  the integral down near a singularity, by ``guide_scale`` (1 unless a caller sets it) times
  sim.safety.guide_scale of the joint speeds against ``ContactAdaptiveController.guide_dq_max``
  (the twin sets its reflexes' limits there).

Tool term, Eq. (8), driven by F_ext^T (force ON the tool, so the screw pushing the bit back
moves the command back), with K_f3 = kf3_scale·K_f and K_f4 = kf4_scale·K_f (the paper: both 1):

    x_q_int ← x_q_int + K_f3 F_ext^T dt       ((m/s)/N for K_f3 with this ·dt reading)
    x_q     = x_q_int + K_f4 F_ext^T          (m/N)
    ẋ_q     = K_f3 F_ext^T

  K_f (6, 6) is K_f^B of Eq. (9), compliant only where it is > 0. (The controller hands this
  law a low-passed F_ext^T, see controller.py: the proportional term would otherwise close a fast
  loop of gain K_d·K_f4 through the stiff contact.) The integral only ever backs
  the command off while the tool is pushed; it comes back through a relaxation: while
  |f_T| < contact_force and |m_T| < contact_torque (no contact) x_q_int decays as
  exp(−t/relax_time), at most relax_speed [m/s] / relax_rate [rad/s]. The paper says x_q
  "become zero" without contact; without the leak the integral of a finished stroke would stay
  as a permanent offset of the free-space pose. In contact the leak moves the command back
  towards x_p only while the force is below the threshold, so on a seated screw the force
  settles near contact_force: the "minimum force that maintains the contact".

Orientation: the angular parts of x_d, x_q are rotation vectors in X_B composed onto the plan,
about X_C: R_c = Exp(φ_d + φ_q) R_p, p_c = p_p + x_d,lin + x_q,lin (``sim.so3.oplus``).

Trajectory changes: x_d_int and x_q_int live in X_B and stay across trajectories. A planner
that starts a new trajectory from the current command x_c should call :meth:`fold_into` (which
returns x_p ⊕ integrals and clears them) or :meth:`reset_human` / :meth:`reset_tool`.
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from sim.control.state import Pose
from sim.kernels.control import ADAPTIVE_PARAMS, adaptive_update, hold_human
from sim.so3 import oplus

Vec = NDArray[np.float64]

PAPER_KF_S = (0.0, 0.0, 0.003, 0.0, 0.0, 0.0)  # m/N ×3, rad/(N·m) ×3, in X_S


class AdaptiveConfig(BaseModel):
    """Gains of Eqs. (7)-(8) (paper's values as defaults) and the interpretation parameters."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    K_f1_trans: float = Field(1e5, gt=0, description="Eq. (7) per-tick damping [N/m]")
    K_f1_rot: float = Field(2e3, gt=0, description="Eq. (7) per-tick damping [N·m/rad]")
    K_f2_trans: float = Field(5e3, gt=0, description="Eq. (7) stiffness [N/m]")
    K_f2_rot: float = Field(2e2, gt=0, description="Eq. (7) stiffness [N·m/rad]")
    kf3_scale: float = Field(1.0, ge=0, description="K_f3 = kf3_scale·K_f [(m/s)/N per m/N]")
    kf4_scale: float = Field(1.0, ge=0, description="K_f4 = kf4_scale·K_f [-]")
    deadband_force: float = Field(1.5, ge=0, description="|f_H| deadband [N]")
    deadband_torque: float = Field(0.15, ge=0, description="|m_H| deadband [N·m]")
    contact_force: float = Field(1.0, ge=0, description="|f_T| below it: no contact [N]")
    contact_torque: float = Field(0.1, ge=0, description="|m_T| below it: no contact [N·m]")
    relax_time: float | None = Field(
        0.5, gt=0, description="time constant of the x_q_int leak without contact [s]; None: off"
    )
    relax_speed: float = Field(0.02, gt=0, description="speed cap of the leak [m/s]")
    relax_rate: float = Field(0.2, gt=0, description="angular-rate cap of the leak [rad/s]")
    guide_force_max: float = Field(
        60.0, gt=0, le=300, description="|f_H| saturation for Eq. (7) [N] (above the deadband)"
    )
    guide_torque_max: float = Field(
        6.0, gt=0, le=30, description="|m_H| saturation for Eq. (7) [N·m] (above the deadband)"
    )
    guide_speed_max: float = Field(
        0.25, gt=0, le=1.0, description="cap on |ẋ_d| of the integrated human term [m/s]"
    )
    guide_rate_max: float = Field(
        1.0, gt=0, le=2.5, description="cap on the angular rate of the human term [rad/s]"
    )
    guide_lag_max: float = Field(
        0.05, gt=0, le=0.5, description="tracking error beyond which x_d_int stops growing [m]"
    )
    guide_lag_rot_max: float = Field(
        0.2, gt=0, le=1.0, description="rotational tracking error of the anti-windup [rad]"
    )
    human_enabled: bool = True
    tool_enabled: bool = True


def kf_to_base(kf_S: Vec, R_S_B: Vec) -> Vec:
    """Eq. (9): K_f^B = R diag(kf_S) Rᵀ, R = blockdiag(R_S^B, R_S^B); (6,) -> (6, 6)."""
    kf = np.asarray(kf_S, dtype=float)
    if kf.shape != (6,) or np.any(kf < 0):
        raise ValueError("kf_S must be 6 non-negative numbers")
    R6 = np.zeros((6, 6))
    R6[:3, :3] = R_S_B
    R6[3:, 3:] = R_S_B
    return cast("NDArray[np.float64]", (R6 * kf) @ R6.T)


class AdaptiveLaw:
    """State of Eqs. (7)-(8): the integrals x_d_int and x_q_int, one :meth:`update` per tick.

    :meth:`update` returns *new* arrays (x_d, x_q, x_d + x_q) each tick, so they can be handed
    out without copying; :attr:`v_offset` (ẋ_d + ẋ_q) is an internal buffer.
    """

    def __init__(self, config: AdaptiveConfig | None = None, *, dt: float) -> None:
        """``dt``: the control period [s], the model's (``World.dt``, models/cell.xml)."""
        self.config = cfg = config if config is not None else AdaptiveConfig()
        self.dt = self._dt = dt
        self._ik1_t, self._ik1_r = 1.0 / cfg.K_f1_trans, 1.0 / cfg.K_f1_rot
        self._ik2_t, self._ik2_r = 1.0 / cfg.K_f2_trans, 1.0 / cfg.K_f2_rot
        self._inv_dt = 1.0 / dt
        self._k3dt = cfg.kf3_scale * dt
        self._k3 = cfg.kf3_scale
        self._k4 = cfg.kf4_scale
        self._db_f, self._db_m = cfg.deadband_force, cfg.deadband_torque
        self._db_f2, self._db_m2 = cfg.deadband_force**2, cfg.deadband_torque**2
        self._c_f2, self._c_m2 = cfg.contact_force**2, cfg.contact_torque**2
        self._decay = 1.0 if cfg.relax_time is None else math.exp(-dt / cfg.relax_time)
        self._leak = 1.0 - self._decay  # fraction of x_q_int removed per tick without contact
        self._leak_lin = cfg.relax_speed * dt  # [m per tick]
        self._leak_ang = cfg.relax_rate * dt  # [rad per tick]
        self._gf, self._gm = cfg.guide_force_max, cfg.guide_torque_max
        self._cap_f = cfg.guide_speed_max * dt * cfg.K_f1_trans  # force at the speed cap
        self._cap_m = cfg.guide_rate_max * dt * cfg.K_f1_rot
        self._lag_lin, self._lag_rot = cfg.guide_lag_max, cfg.guide_lag_rot_max
        #: factor on the integrated human term (1: unrestricted); the controller's compiled
        #: tick multiplies it by the joint-speed scale (sim.safety.guide_scale)
        self.guide_scale = 1.0
        self._human = cfg.human_enabled
        self._tool = cfg.tool_enabled
        # state
        self._xd_int = np.zeros(6)
        self._xq_int = np.zeros(6)
        self._x_d = np.zeros(6)
        self._x_q = np.zeros(6)
        self._v_offset = np.zeros(6)
        # work buffer: O = [F_H / K_f1 ; F_H / K_f2], deadbanded and saturated
        self._O = np.zeros((2, 6))
        self._O_inc = self._O[0]  # this tick's human increment (zero inside the deadband)
        self._O_prop = self._O[1]
        self._kF = np.zeros(6)
        self._sc = np.zeros(4)  # [sf, sm, moved, in_contact] of the last update
        self._zero66 = np.zeros((6, 6))
        values = {
            "db_f": self._db_f, "db_m": self._db_m, "db_f2": self._db_f2, "db_m2": self._db_m2,
            "gf": self._gf, "gm": self._gm, "cap_f": self._cap_f, "cap_m": self._cap_m,
            "ik1_t": self._ik1_t, "ik1_r": self._ik1_r, "ik2_t": self._ik2_t,
            "ik2_r": self._ik2_r, "inv_dt": self._inv_dt, "k3dt": self._k3dt, "k3": self._k3,
            "k4": self._k4, "c_f2": self._c_f2, "c_m2": self._c_m2, "leak": self._leak,
            "leak_lin": self._leak_lin, "leak_ang": self._leak_ang,
            "human": float(self._human), "tool": float(self._tool),
        }  # fmt: skip
        self._par = np.array([values[k] for k in ADAPTIVE_PARAMS])

    # ---- state access ---------------------------------------------------------------------
    def reset(self) -> None:
        self.reset_human()
        self.reset_tool()

    def reset_human(self) -> None:
        """Forget the human's integrated offset x_d_int (see also :meth:`fold_into`)."""
        self._xd_int[:] = 0.0
        self._x_d = np.zeros(6)
        self._v_offset[:] = 0.0

    def reset_tool(self) -> None:
        """Forget the tool term's integral x_q_int."""
        self._xq_int[:] = 0.0
        self._x_q = np.zeros(6)
        self._v_offset[:] = 0.0

    @property
    def x_d_int(self) -> Vec:
        """Integrated human offset (6,) [m, rad] in X_B: what stays when the human lets go."""
        return self._xd_int.copy()

    @x_d_int.setter
    def x_d_int(self, value: Vec) -> None:
        self._xd_int[:] = value

    @property
    def x_q_int(self) -> Vec:
        """Integral part of the tool term (6,) [m, rad] in X_B."""
        return self._xq_int.copy()

    @x_q_int.setter
    def x_q_int(self, value: Vec) -> None:
        self._xq_int[:] = value

    @property
    def x_d(self) -> Vec:
        """x_d of the last tick (6,)."""
        return self._x_d.copy()

    @property
    def x_q(self) -> Vec:
        """x_q of the last tick (6,)."""
        return self._x_q.copy()

    @property
    def v_offset(self) -> Vec:
        """ẋ_d + ẋ_q of the last tick (6,) (internal buffer), Eq. (6) without ẋ_p."""
        return self._v_offset

    @property
    def deadband_scale(self) -> tuple[float, float]:
        """(force, torque) factors the deadband applied to F_H on the last tick (0 = inside)."""
        return float(self._sc[0]), float(self._sc[1])

    def fold_into(self, x_p: Pose, human: bool = True, tool: bool = True) -> Pose:
        """Return x_p ⊕ (x_d_int [+ x_q_int]) and clear the folded integral(s).

        For a planner that starts the next trajectory from where the robot was left (pushed by
        the human, backed off by the screw): plan from the returned pose, so that the offset is
        not applied twice. The proportional parts (F/K_f2, K_f4 F) are not folded.
        """
        off = np.zeros(6)
        if human:
            off += self._xd_int
        if tool:
            off += self._xq_int
        folded = oplus(x_p, off)
        if human:
            self.reset_human()
        if tool:
            self.reset_tool()
        return folded

    def hold_human(self, lag: Vec) -> Vec | None:
        """Anti-windup: take back this tick's human increment along the tracking lag
        x_c − x (6,) [m, rad] where the lag exceeds its limit and the increment grows it.
        Returns the correction (6,) taken off x_d_int (and so off x_d and E), or None.
        Call after :meth:`update` (:func:`sim.kernels.control.hold_human`; the controller's
        fused tick calls the same kernel)."""
        if not self._moved:
            return None  # inside the deadband: no increment to take back
        corr = np.zeros(6)
        lag = np.ascontiguousarray(lag, dtype=float)
        self._x_d = self._x_d.copy()  # the kernel corrects it in place: not the array handed out
        held = hold_human(
            lag, self._O_inc, self._lag_lin, self._lag_rot, self._inv_dt, self._xd_int,
            self._x_d, self._v_offset, corr,
        )  # fmt: skip
        return corr if held else None

    # ---- per tick --------------------------------------------------------------------------
    def update(self, F_H: Vec, F_T: Vec, kf_B: Vec | None) -> tuple[Vec, Vec, Vec]:
        """Advance one tick; returns new arrays (x_d, x_q, x_d + x_q), each (6,) [m, rad].

        F_H (6,): human wrench about X_E; F_T (6,): tool wrench about X_C; both in X_B.
        kf_B (6, 6): K_f^B of Eq. (9) (None: K_f = 0 everywhere, the cheaper path).
        One compiled pass (:func:`sim.kernels.control.adaptive_update`).
        """
        x_d, x_q, E = np.empty(6), np.empty(6), np.empty(6)
        adaptive_update(
            F_H, F_T, self._zero66 if kf_B is None else kf_B, kf_B is not None,
            self.guide_scale, self._par, self._xd_int, self._xq_int, self._O, self._v_offset,
            self._kF, self._sc, x_d, x_q, E,
        )  # fmt: skip
        self._x_d, self._x_q = x_d, x_q
        return x_d, x_q, E

    @property
    def _moved(self) -> bool:
        """The human term added an increment on the last update."""
        return bool(self._sc[2] != 0.0)

    @property
    def in_contact(self) -> bool:
        """The tool wrench was above the contact thresholds on the last update (Eq. (8) on)."""
        return bool(self._sc[3] != 0.0)
