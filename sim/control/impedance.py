"""Cartesian impedance controller of the Panda at the controlled point X_C (bit tip), Eq. (3)/(4).

Control law (all vectors resolved in X_B = world, 6-vectors [linear; angular]):

    e   = [p − p_c ; Log(R R_cᵀ)]                   pose error of X_C w.r.t. the command (6,)
    F   = −K_d e − D_d (v − v_c)                     task wrench at X_C [N, N·m]    # Eq. (4)
    τ   = J_Cᵀ F + N (K_ns (q_ns − q) − D_ns q̇) + bias                              (7,) [N·m]
    N   = I − J_Cᵀ J̄ᵀ,   J̄ = M⁻¹ J_Cᵀ Λ,   Λ = (J_C M⁻¹ J_Cᵀ)⁻¹

* ``bias`` = C(q, q̇) q̇ + g(q) is given by the caller (the real Panda compensates g itself; in
  the twin the controller adds the full bias, i.e. gravity *and* Coriolis).
* Orientation error: quaternion of R R_cᵀ, turned into an exact rotation vector (axis·angle)
  the short way round (|angle| ≤ π, i.e. q and −q give the same error), in X_B.
* K_d = diag(K_trans·I3, K_rot·I3) [N/m, N·m/rad]. D_d by the *factorisation design*
  (Albu-Schäffer et al. 2003): D_d = ζ (Λ^½ K_d^½ + K_d^½ Λ^½), Λ^½ the symmetric square root
  (from one eigendecomposition of J M⁻¹ Jᵀ, which also gives Λ). For Λ diagonal this is
  D_ii = 2 ζ sqrt(Λ_ii K_ii), i.e. critical damping per axis at ζ = 1.
  Λ, Λ^½, D_d and the nullspace projector N are *cached* and refreshed every
  ``refresh_every`` ticks (default 20 ticks = 20 ms at 1 kHz; the Panda moves ≤ 0.05 rad per
  joint in that time): the arm's inertia changes slowly against that, and this keeps the
  per-tick cost to a few matrix-vector products (a refresh costs ≈ 20 µs).
* Nullspace posture term through the dynamically consistent projector N (τ_ns produces no
  acceleration of X_C: J M⁻¹ N τ0 = 0).
* Saturation like libfranka: the *user* torque u = τ − g(q) (what the Panda receives; it adds
  gravity itself) is rate limited to ``dtau_max`` [N·m/s] against the last tick's user torque
  (stateful); then the total τ is clipped to the joint torque limits ``tau_max`` [N·m].

Shapes: q, dq, tau (7,), J (6, 7), M (7, 7). Quaternions are MuJoCo's [w, x, y, z].
"""

from __future__ import annotations

import math
from typing import cast

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim.control.state import RobotState
from sim.kernels.control import impedance_refresh, impedance_torque

Vec = NDArray[np.float64]

N_JOINTS = 7

PANDA_TAU_MAX = (87.0, 87.0, 87.0, 87.0, 12.0, 12.0, 12.0)
PANDA_DTAU_MAX = 1000.0  # N·m/s


# --------------------------------------------------------------------------------------------
# configuration
# --------------------------------------------------------------------------------------------


class ImpedanceConfig(BaseModel):
    """Gains and limits of the Cartesian impedance (paper's values as defaults, SI units)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    K_trans: float = Field(1000.0, gt=0, description="translational stiffness K_d [N/m]")
    K_rot: float = Field(30.0, gt=0, description="rotational stiffness K_d [N·m/rad]")
    damping_ratio: float = Field(1.0, gt=0, description="ζ of the factorisation design [-]")
    K_ns: float = Field(10.0, ge=0, description="nullspace posture stiffness [N·m/rad]")
    D_ns: float = Field(3.0, ge=0, description="nullspace joint damping [N·m·s/rad]")
    q_ns: tuple[float, ...] | None = Field(
        None, description="nullspace posture (7,) [rad]; None: the q at reset()"
    )
    tau_max: tuple[float, ...] = Field(PANDA_TAU_MAX, description="joint torque limits [N·m]")
    dtau_max: float = Field(PANDA_DTAU_MAX, gt=0, description="torque-rate limit [N·m/s]")
    refresh_every: int = Field(20, ge=1, description="ticks between Λ / D_d / N refreshes")
    lambda_reg: float = Field(
        1e-2,
        gt=0,
        description="floor on the eigenvalues of J M⁻¹ Jᵀ [1/kg] (singularities): Λ ≤ 100 kg;"
        " the Panda's effective masses at X_C are 0.6-3 kg and 8e-3-0.1 kg·m² (1/Λ ≥ 0.3), so"
        " only a near-singular direction is floored. 1e-6 (Λ up to 1e6 kg) let a 20 N push at"
        " the flange drive the stretched arm into a joint-speed reflex (cotwin run abuse)",
    )

    @field_validator("tau_max")
    @classmethod
    def _check_tau_max(cls, v: tuple[float, ...]) -> tuple[float, ...]:
        if len(v) != N_JOINTS or any(not (x > 0) for x in v):
            raise ValueError(f"tau_max must be {N_JOINTS} positive numbers, got {v}")
        return v

    @field_validator("q_ns")
    @classmethod
    def _check_q_ns(cls, v: tuple[float, ...] | None) -> tuple[float, ...] | None:
        if v is not None and (len(v) != N_JOINTS or not all(math.isfinite(x) for x in v)):
            raise ValueError(f"q_ns must be {N_JOINTS} finite numbers, got {v}")
        return v

    @property
    def stiffness(self) -> Vec:
        """diag(K_d) (6,) [N/m ×3, N·m/rad ×3]."""
        return np.array([self.K_trans] * 3 + [self.K_rot] * 3)


def damping_factorisation(Lam: Vec, k_diag: Vec, zeta: float) -> Vec:
    """D_d = ζ (Λ^½ K^½ + K^½ Λ^½) for K = diag(k_diag); symmetric positive definite (6, 6)."""
    w, V = np.linalg.eigh(0.5 * (Lam + Lam.T))
    S = (V * np.sqrt(np.maximum(w, 0.0))) @ V.T
    sk = np.sqrt(k_diag)
    return cast("NDArray[np.float64]", zeta * (S * sk[None, :] + sk[:, None] * S))


# --------------------------------------------------------------------------------------------
# controller
# --------------------------------------------------------------------------------------------


class CartesianImpedance:
    """Stateful Cartesian impedance at X_C: one :meth:`torque` call per 1 ms tick."""

    def __init__(self, config: ImpedanceConfig | None = None, *, dt: float) -> None:
        """``dt``: the control period [s], the model's (``World.dt``, models/cell.xml)."""
        self.config = cfg = config if config is not None else ImpedanceConfig()
        self.dt = dt
        n = N_JOINTS
        self._N_refresh = cfg.refresh_every
        self._k = cfg.stiffness
        self._zsk = cfg.damping_ratio * np.sqrt(self._k)
        self._tau_max = np.array(cfg.tau_max)
        self._dtau = cfg.dtau_max * dt
        self._q_ns = np.zeros(n) if cfg.q_ns is None else np.array(cfg.q_ns)
        # cached dynamics (refreshed every N ticks)
        self.Lambda = np.eye(6)
        self.D = np.eye(6)
        self.N = np.eye(n)
        self._KDn = np.zeros((6, 12))  # −[K_d | D_d]:  F = KDn @ [e; v − v_c]
        self._KDn[:, :6] = -np.diag(self._k)
        # u = Fᵀ J_C + [q_ns − q; q̇]ᵀ B[6:], B = [(J_C, unused); K_ns Nᵀ; −D_ns Nᵀ] (20, 7)
        self._B = np.zeros((6 + 2 * n, n))
        self._F = np.zeros(6)
        # work buffers (no allocation per tick)
        self._eev = np.zeros(12)
        self._RRc = np.zeros((3, 3))
        self._qerr = np.zeros(4)
        self._lag = np.zeros(6)
        self._u_last = np.zeros(n)
        self._zero6 = np.zeros(6)
        self._tick = 0

    # ---- state -----------------------------------------------------------------------------
    def reset(self, state: RobotState, tau_prev: Vec | None = None) -> None:
        """Start from ``state``: posture target (if not configured) and rate-limiter memory.

        The rate limiter remembers the *user* torque u = τ − g; it starts at 0 like libfranka's
        torque interface, or at ``tau_prev − g`` when a previous command is handed over.
        """
        if self.config.q_ns is None:
            self._q_ns[:] = state.q
        if tau_prev is None:
            self._u_last[:] = 0.0
        else:
            np.subtract(tau_prev, state.gravity, out=self._u_last)
        self.refresh(state.M, state.J_C)
        self._tick = 1  # the next refresh is due refresh_every ticks from now

    @property
    def q_ns(self) -> Vec:
        return self._q_ns.copy()

    def set_posture(self, q_ns: Vec) -> None:
        """Change the nullspace posture target (7,) [rad]."""
        self._q_ns[:] = q_ns

    def refresh(self, M: Vec, J: Vec) -> None:
        """Recompute Λ, D_d (factorisation design) and the dynamically consistent projector N,
        in place (one compiled call, :func:`sim.kernels.control.impedance_refresh`)."""
        cfg = self.config
        impedance_refresh(
            M, J, cfg.lambda_reg, self._zsk, float(cfg.K_ns), float(cfg.D_ns), self.Lambda,
            self.D, self.N, self._KDn, self._B,
        )  # fmt: skip

    # ---- per tick --------------------------------------------------------------------------
    def refresh_if_due(self, M: Vec, J: Vec) -> None:
        """Once a tick, before the torque: :meth:`refresh` every ``refresh_every`` ticks."""
        if self._tick % self._N_refresh == 0:
            self.refresh(M, J)
        self._tick += 1

    def torque(self, state: RobotState, p_c: Vec, R_c: Vec, v_c: Vec | None) -> Vec:
        """Joint torque (7,) [N·m] pulling X_C to the command (p_c (3,), R_c (3, 3), v_c (6,)).

        ``v_c`` None means a zero commanded twist. Returns a new array.
        """
        self.refresh_if_due(state.M, state.J_C)
        X = state.X_C
        tau = np.empty(N_JOINTS)
        impedance_torque(
            X.R, X.p, state.v_C, R_c, p_c, self._zero6 if v_c is None else v_c, self._KDn,
            self._eev, self._RRc, self._qerr, self._lag, self._F, self._q_ns, state.q, state.dq,
            state.J_C, self._B, state.bias, state.gravity, self._u_last, self._dtau,
            self._tau_max, tau,
        )  # fmt: skip
        return tau

    @property
    def last_wrench(self) -> Vec:
        """The task wrench F = −K_d e − D_d (v − v_c) of the last tick (6,) at X_C, in X_B."""
        return self._F.copy()

    @property
    def lag(self) -> Vec:
        """x_c − x of the last tick (6,) [m, rad]: −e, kept current in place (a view)."""
        return self._lag

    @property
    def last_error(self) -> Vec:
        """The pose error e = [p − p_c; Log(R R_cᵀ)] of the last tick (6,)."""
        return self._eev[:6].copy()
