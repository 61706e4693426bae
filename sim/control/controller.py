"""ContactAdaptiveController: observer + tool compensation + Eqs. (4)-(9) + impedance, per tick.

One :meth:`ContactAdaptiveController.update` per 1 ms tick:

1. τ_ext from the momentum observer on τ_J (:class:`~sim.control.estimator.MomentumObserver`),
   F_ext^E = least-squares wrench of τ_ext, mapped with J_C: *at X_C, in X_B* (equivalent to the
   paper's flange wrench moved to X_C, see estimator's docstring).
2. F_ext^T from the F/T reading minus the drill's weight, *at X_C, in X_B*.
3. F_H = F_ext^E − LPF(F_ext^T), Eq. (7), *at X_C, in X_B*. LPF: the same first-order low-pass
   (bandwidth K_O) that the observer puts on F_ext^E, so that a contact on the tool (which both
   see) cancels in F_H during transients too; without it a step of F_ext^T would leak into x_d
   (≈ F/(K_O·K_f1·dt) of permanent drift per step). ``match_observer_filter=False`` disables it.
4. x_c = x_p ⊕ (x_d + x_q), ẋ_c = ẋ_p + ẋ_d + ẋ_q  (Eqs. (5), (6), (7), (8)), see adaptive.py.
5. τ of the Cartesian impedance at X_C towards (x_c, ẋ_c), Eq. (4), see impedance.py.

``mode="impedance"`` is the baseline of the paper's Fig. 6: the estimators still run (their
wrenches are reported), x_d = x_q = 0 and x_c = x_p; ``kf_B`` is ignored. With F_H = F_T = 0 the
adaptive mode gives bit-identical torques to the impedance mode.

ControlOutput (all in X_B): tau (7,) N·m; x_c Pose of X_C; v_c (6,) = ẋ_c; x_d, x_q, E = x_c − x_p
(6,) [m, rad] (rotation vectors, E = x_d + x_q); F_ext_E, F_ext_T, F_H (6,) wrenches at X_C;
tau_ext (7,) the observer's estimate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.control.adaptive import AdaptiveConfig, AdaptiveLaw
from sim.control.estimator import (
    FirstOrderFilter,
    MomentumObserver,
    Reading,
    ToolCompensator,
    ToolParams,
    WrenchMap,
)
from sim.control.impedance import CartesianImpedance, ImpedanceConfig, rotvec_to_quat
from sim.control.state import Pose, RobotState

Vec = NDArray[np.float64]
Mode = Literal["adaptive", "impedance"]


class ControllerConfig(BaseModel):
    """Everything the controller needs; the paper's values as defaults."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    impedance: ImpedanceConfig = ImpedanceConfig()
    adaptive: AdaptiveConfig = AdaptiveConfig()
    tool: ToolParams = ToolParams()
    ft_reading: Reading = "tool_on_sensor"
    observer_gain: float = Field(100.0, gt=0, description="K_O of the momentum observer [rad/s]")
    wrench_refresh_every: int = Field(10, ge=1, description="ticks between (J Jᵀ)⁻¹J refreshes")
    match_observer_filter: bool = True
    tool_inertial: bool = Field(False, description="also remove the drill's m·a from F_ext^T")
    mode: Mode = "adaptive"

    @model_validator(mode="after")
    def _consistent(self) -> ControllerConfig:
        if abs(self.impedance.dt - self.adaptive.dt) > 1e-12:
            raise ValueError("impedance.dt and adaptive.dt differ")
        if self.observer_gain * self.impedance.dt >= 1.0:
            raise ValueError("observer_gain·dt must be < 1")
        return self


@dataclass(frozen=True, slots=True)
class ControlOutput:
    """One tick of the controller (see module docstring for frames and reference points)."""

    tau: Vec
    x_c: Pose
    v_c: Vec
    x_d: Vec
    x_q: Vec
    E: Vec
    F_ext_E: Vec
    F_ext_T: Vec
    F_H: Vec
    tau_ext: Vec


class ContactAdaptiveController:
    """The paper's controller (Fig. 2) as one object; ``mode`` switches to plain impedance."""

    def __init__(self, config: ControllerConfig | None = None) -> None:
        self.config = cfg = config if config is not None else ControllerConfig()
        dt = cfg.impedance.dt
        self.observer = MomentumObserver(cfg.observer_gain, dt)
        self.wrench_map = WrenchMap(cfg.wrench_refresh_every)
        self.tool = ToolCompensator(cfg.tool, reading=cfg.ft_reading, dt=dt)
        self.law = AdaptiveLaw(cfg.adaptive)
        self.impedance = CartesianImpedance(cfg.impedance)
        self._ft_filter = FirstOrderFilter(6, cfg.observer_gain, dt)
        self._match = cfg.match_observer_filter
        self._inertial = cfg.tool_inertial
        self._mode: Mode = cfg.mode
        self._F_E = np.zeros(6)
        self._F_T = np.zeros(6)
        self._F_H = np.zeros(6)
        self._p_c = np.zeros(3)
        self._q_p = np.zeros(4)
        self._q_phi = np.zeros(4)
        self._q_c = np.zeros(4)
        self._R_c = np.zeros(9)
        self._v_c = np.zeros(6)
        self._zeros6 = np.zeros(6)
        self._ready = False

    # ---- mode and reset --------------------------------------------------------------------
    @property
    def mode(self) -> Mode:
        return self._mode

    @mode.setter
    def mode(self, mode: Mode) -> None:
        """Switch between "adaptive" and "impedance"; clears x_d and x_q (a fresh start)."""
        if mode not in ("adaptive", "impedance"):
            raise ValueError(f"unknown mode {mode!r}")
        if mode != self._mode:
            self.law.reset()
        self._mode = mode

    def reset(self, state: RobotState) -> None:
        """Start from ``state``: observer p0, caches, integrals, rate limiter, posture."""
        self.observer.reset(state.M, state.dq)
        self.wrench_map.reset(state.J_C)
        self.tool.reset()
        self._ft_filter.reset()
        self.law.reset()
        self.impedance.reset(state)
        self._ready = True

    # ---- per tick --------------------------------------------------------------------------
    def update(
        self,
        state: RobotState,
        x_p: Pose,
        v_p: Vec | None = None,
        kf_B: Vec | None = None,
    ) -> ControlOutput:
        """One tick: planned pose x_p of X_C (and twist v_p, None = 0), K_f^B (6, 6) (None = 0)."""
        if not self._ready:
            self.reset(state)
        X_C = state.X_C
        # 1. F_ext^E from the joint torques (at X_C, in X_B)
        tau_ext = self.observer.update(state.tau_J, state.M, state.dq, state.bias)
        F_E = self.wrench_map.map(state.J_C, tau_ext, self._F_E)
        # 2. F_ext^T from the F/T sensor (at X_C, in X_B)
        a_com = self.tool.com_acceleration(state.X_T, X_C, state.v_C) if self._inertial else None
        F_T = self.tool.external_at(state.ft_T, state.X_T, X_C.p, a_com, self._F_T)
        # 3. F_H = F_ext^E − F_ext^T   # Eq. (7)
        F_H = self._F_H
        if self._match:
            np.subtract(F_E, self._ft_filter.update(F_T), out=F_H)
        else:
            np.subtract(F_E, F_T, out=F_H)
        # 4. x_c = x_p + x_d + x_q   # Eqs. (5)-(8)
        mujoco.mju_mat2Quat(self._q_p, x_p.R.ravel())
        if self._mode == "adaptive":
            law = self.law
            off = law.update(F_H, F_T, kf_B)
            np.add(x_p.p, off[:3], out=self._p_c)
            a, b, c = off[3:].tolist()
            if a == 0.0 and b == 0.0 and c == 0.0:
                q_c = self._q_p
                R_c = x_p.R.copy()
            else:
                rotvec_to_quat(off[3:], self._q_phi)
                mujoco.mju_mulQuat(self._q_c, self._q_phi, self._q_p)  # R_c = Exp(φ) R_p
                q_c = self._q_c
                mujoco.mju_quat2Mat(self._R_c, q_c)
                R_c = self._R_c.reshape(3, 3).copy()
            p_c = self._p_c
            v_c: Vec | None = law.v_offset
            if v_p is not None:
                v_c = np.add(law.v_offset, v_p, out=self._v_c)
            x_d, x_q = law.offset_parts()
            E = off.copy()
        else:
            p_c, q_c, R_c = x_p.p, self._q_p, x_p.R.copy()
            v_c = v_p
            x_d, x_q, E = np.zeros(6), np.zeros(6), np.zeros(6)
        # 5. impedance, Eq. (4)
        tau = self.impedance.torque(state, p_c, q_c, v_c)
        return ControlOutput(
            tau=tau.copy(),
            x_c=Pose(p=p_c.copy(), R=R_c),
            v_c=self._zeros6.copy() if v_c is None else v_c.copy(),
            x_d=x_d,
            x_q=x_q,
            E=E,
            F_ext_E=F_E.copy(),
            F_ext_T=F_T.copy(),
            F_H=F_H.copy(),
            tau_ext=tau_ext.copy(),
        )
