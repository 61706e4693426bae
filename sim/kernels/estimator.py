"""Compiled per-tick bodies of the estimators (:mod:`sim.control.estimator`,
:mod:`sim.control.tool`): momentum observer, wrench map, tool compensation, low-pass and
Eq. (7)'s F_H, as :meth:`sim.control.controller.ContactAdaptiveController.update` runs them.

Frames: everything in X_B; wrenches [force N; moment N·m], F_ext^E about X_E, F_ext^T about
X_E and X_C (the 12-vector F12). Shapes: q, dq, τ (7,); M (7, 7); P (6, 7).

A kernel calls only kernels of its own module: numba's on-disk cache does not see a change in
another module's function that a cached kernel inlined.
"""

from __future__ import annotations

import numpy as np

from sim.kernels import jit as _jit

# --------------------------------------------------------------------------------------------
# estimators (sim.control.estimator, sim.control.tool)
# --------------------------------------------------------------------------------------------


@_jit
def observer_step(
    y: np.ndarray,
    M_prev: np.ndarray,
    dq_prev: np.ndarray,
    tau_J: np.ndarray,
    M: np.ndarray,
    dq: np.ndarray,
    bias: np.ndarray,
    c: np.ndarray,
    dt: float,
) -> None:
    """Momentum observer, one tick (MomentumObserver.step): y ← M_{k−1}(q̇_k − q̇_{k−1}) +
    c ⊙ y − dt (τ_J − bias), y = τ_ext / K_O, c = 1 − K_O dt; then M_prev ← M, dq_prev ← q̇."""
    n = y.shape[0]
    for i in range(n):
        acc = 0.0
        for j in range(n):
            acc += M_prev[i, j] * (dq[j] - dq_prev[j])
        y[i] = acc + c[i] * y[i] + (tau_J[i] - bias[i]) * -dt
    for i in range(n):
        dq_prev[i] = dq[i]
        for j in range(n):
            M_prev[i, j] = M[i, j]


@_jit
def tool_two(
    ft_T: np.ndarray,
    tare: np.ndarray,
    S12: np.ndarray,
    G: np.ndarray,
    gv: np.ndarray,
    R: np.ndarray,
    F12T: np.ndarray,
    F12B: np.ndarray,
) -> None:
    """ToolCompensator.external_two: F12T ← S12 (ft_T − tare) − G gv (12,) in X_T, then every
    3-block rotated into X_B: F12B[3k:3k+3] ← R F12T[3k:3k+3]. (gv: R_TB[2] with G = Ad A g_z
    for gravity along z, else R_TBᵀ (g − a) with G = Ad A.)"""
    for i in range(12):
        acc = 0.0
        for j in range(6):
            acc += S12[i, j] * (ft_T[j] - tare[j])
        g = 0.0
        for j in range(3):
            g += G[i, j] * gv[j]
        F12T[i] = acc - g
    for k in range(4):
        o = 3 * k
        for i in range(3):
            F12B[o + i] = R[i, 0] * F12T[o] + R[i, 1] * F12T[o + 1] + R[i, 2] * F12T[o + 2]


@_jit
def lowpass(y: np.ndarray, x: np.ndarray, alpha: np.ndarray) -> None:
    """FirstOrderFilter.update: y ← y + α ⊙ (x − y)."""
    for i in range(y.shape[0]):
        y[i] += alpha[i] * (x[i] - y[i])


@_jit
def estimate(
    y: np.ndarray,
    M_prev: np.ndarray,
    dq_prev: np.ndarray,
    tau_J: np.ndarray,
    M: np.ndarray,
    dq: np.ndarray,
    bias: np.ndarray,
    c: np.ndarray,
    dt: float,
    P: np.ndarray,
    ft_T: np.ndarray,
    tare: np.ndarray,
    S12: np.ndarray,
    G: np.ndarray,
    gv: np.ndarray,
    R_T: np.ndarray,
    F12T: np.ndarray,
    F12B: np.ndarray,
    lpf: np.ndarray,
    alpha: np.ndarray,
    mode: int,
    F_E: np.ndarray,
    F_T: np.ndarray,
    F_H: np.ndarray,
) -> None:
    """Steps 1-3 of ContactAdaptiveController.update: the observer, F_ext^E = P y, F_ext^T
    about X_E and X_C (F12B), its low-pass (lpf, 12,) and F_H = F_ext^E − F_T', Eq. (7).
    mode 0: F_T' = F_ext^T unfiltered; 1: F_T' = LPF before this tick's sample (F/T one tick
    ahead); 2: F_T' = LPF with this tick's sample (the default)."""
    observer_step(y, M_prev, dq_prev, tau_J, M, dq, bias, c, dt)
    for i in range(P.shape[0]):  # F_ext^E = P y
        acc = 0.0
        for j in range(P.shape[1]):
            acc += P[i, j] * y[j]
        F_E[i] = acc
    tool_two(ft_T, tare, S12, G, gv, R_T, F12T, F12B)
    for i in range(6):
        F_T[i] = F12B[i]
    if mode == 1:
        for i in range(6):
            F_H[i] = F_E[i] - lpf[i]
        lowpass(lpf, F12B, alpha)
    else:
        lowpass(lpf, F12B, alpha)
        for i in range(6):
            F_H[i] = F_E[i] - (lpf[i] if mode == 2 else F12B[i])


@_jit
def tool_gravity_inertial(
    v_C: np.ndarray,
    p_T: np.ndarray,
    R_T: np.ndarray,
    com_T: np.ndarray,
    p_C: np.ndarray,
    v_prev: np.ndarray,
    started: bool,
    dt: float,
    acc: np.ndarray,
    alpha: np.ndarray,
    g: np.ndarray,
    gv: np.ndarray,
) -> None:
    """ToolCompensator.com_acceleration and the inertial gravity term, one tick:
    v_com = v_C,lin + ω × (p_T + R_T com_T − p_C); acc ← LPF((v_com − v_prev) / dt) (acc stays
    as it is on the first tick, ``started`` False); v_prev ← v_com; gv ← R_Tᵀ (g − acc)."""
    r0 = p_T[0] + R_T[0, 0] * com_T[0] + R_T[0, 1] * com_T[1] + R_T[0, 2] * com_T[2] - p_C[0]
    r1 = p_T[1] + R_T[1, 0] * com_T[0] + R_T[1, 1] * com_T[1] + R_T[1, 2] * com_T[2] - p_C[1]
    r2 = p_T[2] + R_T[2, 0] * com_T[0] + R_T[2, 1] * com_T[1] + R_T[2, 2] * com_T[2] - p_C[2]
    w0, w1, w2 = v_C[3], v_C[4], v_C[5]
    v0 = v_C[0] + (w1 * r2 - w2 * r1)
    v1 = v_C[1] + (w2 * r0 - w0 * r2)
    v2 = v_C[2] + (w0 * r1 - w1 * r0)
    if started:
        a0 = (v0 - v_prev[0]) / dt
        a1 = (v1 - v_prev[1]) / dt
        a2 = (v2 - v_prev[2]) / dt
        acc[0] += alpha[0] * (a0 - acc[0])
        acc[1] += alpha[1] * (a1 - acc[1])
        acc[2] += alpha[2] * (a2 - acc[2])
    v_prev[0], v_prev[1], v_prev[2] = v0, v1, v2
    for j in range(3):
        gv[j] = (
            R_T[0, j] * (g[0] - acc[0]) + R_T[1, j] * (g[1] - acc[1]) + R_T[2, j] * (g[2] - acc[2])
        )
