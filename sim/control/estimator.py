"""External wrenches of the paper: F_ext^E from the joint torques, F_ext^T from the F/T sensor.

Frames (PAPER_NOTES): X_B base (= world), X_E flange, X_T F/T sensor, X_C bit tip. Wrenches are
6-vectors [force (3) N; moment (3) N·m]; "at P, in X_A" means the moment is taken about point P
and both parts are resolved in X_A.

Momentum observer (De Luca et al.), Eq. (1): M q̈ + C q̇ + g = τ_J + τ_ext, p = M q̇,
ṗ = τ_J + Cᵀq̇ − g + τ_ext with Cᵀq̇ = Ṁq̇ − Cq̇, so

    r = K_O (p − p0 − ∫ (τ_J + Ṁ q̇ − bias + r) dt),      bias = C q̇ + g.

Discretised per tick (dt): Ṁq̇·dt ≈ (M_k − M_{k−1}) q̇_k, i.e. the integral accumulates
(M_k q̇_k − M_{k−1} q̇_k) + dt (τ_J − bias + r_{k−1}). In continuous time r is a first-order
low-pass of τ_ext with bandwidth K_O [rad/s] (default 100 rad/s ≈ 16 Hz, 95 % of a step after
3/K_O = 30 ms); discretely r_k ≈ (1 − K_O dt) r_{k−1} + K_O dt τ_ext. τ_J is the *measured*
joint torque, never the simulator's contact forces.

Wrench from τ_ext: least squares F_ext^E = (J_E J_Eᵀ)⁻¹ J_E τ_ext (a solve, never a pinv), the
flange wrench about X_E in X_B. :class:`WrenchMap` caches the (6, 7) map and refreshes it every
N ticks (default 20). Mapping with J_C instead gives the same wrench about X_C (J_C = T J_E with
T invertible, so the least-squares solutions satisfy F_E = Tᵀ F_C exactly).

Tool compensation (F_ext^T from the F/T reading, the drill's weight removed): ``sim.control.tool``.

Human wrench, Eq. (7): F_H = F_ext^E − F_ext^T, both at the same point and in the same frame.
"""

from __future__ import annotations

from typing import cast

import mujoco
import numpy as np
from numpy.typing import NDArray

from sim.control.state import Pose
from sim.kernels.control import damped_wrench_map, lowpass, observer_step

Vec = NDArray[np.float64]

_dot, _sub, _add, _copyto = np.dot, np.subtract, np.add, np.copyto


# --------------------------------------------------------------------------------------------
# wrench transforms
# --------------------------------------------------------------------------------------------


def _cross(a: Vec, b: Vec) -> Vec:
    out = np.empty(3)
    mujoco.mju_cross(out, np.ascontiguousarray(a, dtype=float), np.ascontiguousarray(b, float))
    return out


def shift_wrench(F: Vec, p_from: Vec, p_to: Vec) -> Vec:
    """Same wrench, moment taken about ``p_to``: m_to = m_from + (p_from − p_to) × f."""
    out = np.array(F, dtype=float)
    out[3:] += _cross(np.subtract(p_from, p_to), out[:3])
    return out


def rotate_wrench(F: Vec, R: Vec) -> Vec:
    """Resolve a wrench in another frame: [R f; R m], R (3, 3) from source to target axes."""
    F = np.asarray(F, dtype=float)
    return np.concatenate((R @ F[:3], R @ F[3:]))


def wrench_to_base(F_A: Vec, X_A: Pose, p_ref: Vec) -> Vec:
    """A wrench given in X_A at X_A's origin -> in X_B at ``p_ref`` (e.g. X_E.p or X_C.p)."""
    return shift_wrench(rotate_wrench(F_A, X_A.R), X_A.p, p_ref)


def human_wrench(F_ext_E: Vec, F_ext_T: Vec) -> Vec:
    """Eq. (7): F_H = F_ext^E − F_ext^T (both at the same point, resolved in the same frame)."""
    return np.subtract(F_ext_E, F_ext_T)


def wrench_from_joint_torques(J: Vec, tau_ext: Vec) -> Vec:
    """Least-squares wrench F (6,) with Jᵀ F ≈ τ_ext: F = (J Jᵀ)⁻¹ J τ_ext (solve, no pinv)."""
    return np.asarray(np.linalg.solve(J @ J.T, J @ tau_ext), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# momentum observer
# --------------------------------------------------------------------------------------------


class MomentumObserver:
    """Generalized-momentum observer of τ_ext (7,) [N·m] from τ_J, M, q̇ and bias.

    ``K_O`` [rad/s] scalar or (7,): bandwidth of the first-order response; K_O·dt must be < 1.

    Implementation: with y = p − p0 − ∫(…) = r / K_O, the discrete recursion above becomes
    y_k = M_{k−1}(q̇_k − q̇_{k−1}) + (1 − K_O dt) y_{k−1} − dt (τ_J − bias)_k (p_k cancels out
    algebraically), a handful of small vector operations per tick. :meth:`step` returns y,
    :meth:`update` τ_ext = K_O y.
    """

    def __init__(self, K_O: float | Vec = 100.0, dt: float = 0.001, n: int = 7) -> None:
        K = np.broadcast_to(np.asarray(K_O, dtype=float), (n,)).copy()
        if np.any(K <= 0) or np.any(K * dt >= 1.0):
            raise ValueError(f"observer gain K_O must be in (0, 1/dt), got {K_O}")
        self.K_O = K
        self.dt = dt
        self._c = 1.0 - K * dt
        self._M_prev = np.zeros((n, n))
        self._dq_prev = np.zeros(n)
        self._y = np.zeros(n)
        self._ready = False

    def reset(self, M: Vec, dq: Vec) -> None:
        """p0 = M q̇ of the first sample; r = 0."""
        np.copyto(self._M_prev, M)
        np.copyto(self._dq_prev, dq)
        self._y[:] = 0.0
        self._ready = True

    def step(self, tau_J: Vec, M: Vec, dq: Vec, bias: Vec) -> Vec:
        """One tick; returns y = τ_ext / K_O (internal buffer, valid until the next call)."""
        if not self._ready:
            self.reset(M, dq)
            return self._y
        observer_step(self._y, self._M_prev, self._dq_prev, tau_J, M, dq, bias, self._c, self.dt)
        return self._y

    def update(self, tau_J: Vec, M: Vec, dq: Vec, bias: Vec) -> Vec:
        """One tick; returns τ_ext (7,) [N·m] as a new array."""
        return cast("NDArray[np.float64]", self.step(tau_J, M, dq, bias) * self.K_O)

    @property
    def tau_ext(self) -> Vec:
        """The current estimate τ_ext (7,) [N·m] (a new array)."""
        return cast("NDArray[np.float64]", self._y * self.K_O)


class WrenchMap:
    """Least-squares map τ (7,) -> F (6,) = (J Jᵀ)⁻¹ J (scale ⊙ τ), refreshed every N ticks.

    ``scale`` (7,) folds the observer gain in (map y = τ_ext / K_O directly); ``phase`` shifts
    the refresh ticks so that they do not fall on the impedance's refresh.
    """

    def __init__(
        self,
        refresh_every: int = 20,
        reg: float = 1e-12,
        phase: int = 0,
        scale: float | Vec = 1.0,
        sv_threshold: float = 0.01,
        damping_max: float = 0.01,
    ) -> None:
        if refresh_every < 1:
            raise ValueError("refresh_every must be >= 1")
        self.refresh_every = refresh_every
        self.reg = reg
        self.sv_threshold = sv_threshold
        self.damping_max = damping_max
        self.sigma_min = 0.0  # of J at the last refresh
        self.phase = phase % refresh_every
        self.scale = np.broadcast_to(np.asarray(scale, dtype=float), (7,)).copy()
        self.P = np.zeros((6, 7))
        self._tick = 0

    def refresh(self, J: Vec) -> None:
        """P = (J Jᵀ)⁻¹ J, damped near singularities (numerical filtering, Maciejewski &
        Klein 1988): P = U diag(σ / (σ² + λ²)) Vᵀ from J = U Σ Vᵀ, with λ² = (1 − (σ_min/ε)²)
        λ_max² when σ_min < ε (ε = ``sv_threshold``), else 0. A wrench along a direction the
        joints cannot resolve is estimated small instead of blown up by 1/σ_min."""
        self.sigma_min = float(
            damped_wrench_map(
                J, self.reg, self.sv_threshold, self.damping_max, self.scale, self.P
            )  # in place: the controller's workspace slot
        )

    def reset(self, J: Vec) -> None:
        self.refresh(J)
        self._tick = 1 + self.phase

    def map(self, J: Vec, tau: Vec) -> Vec:
        """F (6,) as a new array (J: the Jacobian of the point the wrench is wanted at)."""
        return cast("NDArray[np.float64]", _dot(self.current(J), tau))

    def current(self, J: Vec) -> Vec:
        """The map P (6, 7) for this tick: refreshed from ``J`` when due (one call a tick)."""
        if self._tick % self.refresh_every == 0:
            self.refresh(J)
        self._tick += 1
        return self.P


class FirstOrderFilter:
    """y ← y + α (x − y), α = K·dt: the discrete response of the momentum observer.

    ``bandwidth`` K [rad/s] is a scalar or one value per element (n,).
    """

    def __init__(self, n: int, bandwidth: float | Vec, dt: float) -> None:
        a = np.broadcast_to(np.asarray(bandwidth, dtype=float) * dt, (n,)).copy()
        if not np.all((a > 0.0) & (a <= 1.0)):
            raise ValueError("bandwidth·dt must be in (0, 1]")
        self.alpha: Vec = a  # (n,)
        self.y = np.zeros(n)

    def reset(self, x: Vec | None = None) -> None:
        self.y[:] = 0.0 if x is None else x

    def update(self, x: Vec) -> Vec:
        """Returns the filtered value (internal buffer)."""
        lowpass(self.y, x, self.alpha)
        return self.y
