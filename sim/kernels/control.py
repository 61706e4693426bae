"""Compiled per-tick bodies of the controller (:mod:`sim.control`): momentum observer,
wrench map, tool compensation, low-pass, Eq. (7)'s F_H, the adaptive law of Eqs. (7)-(8), the
command of Eqs. (5)-(6) and the Cartesian impedance of Eq. (4).

Frames: everything in X_B; wrenches [force N; moment N·m], F_ext^E about X_E, F_ext^T about
X_E and X_C (the 12-vector F12). Shapes: q, dq, τ (7,); M (7, 7); J (6, 7); P (6, 7).
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernels import jit as _jit
from sim.kernels.rotation import mat2quat, quat2rotvec, rotvec2mat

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
def matvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out ← A x."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc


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
    matvec(P, y, F_E)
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


# --------------------------------------------------------------------------------------------
# Cartesian impedance (sim.control.impedance)
# --------------------------------------------------------------------------------------------


@_jit
def impedance_torque(
    R: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    R_c: np.ndarray,
    p_c: np.ndarray,
    v_c: np.ndarray,
    KDn: np.ndarray,
    eev: np.ndarray,
    RRc: np.ndarray,
    qerr: np.ndarray,
    lag: np.ndarray,
    F: np.ndarray,
    q_ns: np.ndarray,
    q: np.ndarray,
    dq: np.ndarray,
    J: np.ndarray,
    B: np.ndarray,
    bias: np.ndarray,
    g: np.ndarray,
    u_last: np.ndarray,
    dtau: float,
    tau_max: np.ndarray,
    tau: np.ndarray,
) -> None:
    """CartesianImpedance.torque, Eq. (4): e = [p − p_c; Log(R R_cᵀ)], eev = [e; v − v_c],
    F = −[K_d | D_d] eev (KDn), τ = J_Cᵀ F + N (K_ns (q_ns − q) − D_ns q̇) + bias (the
    nullspace rows of B: K_ns Nᵀ, −D_ns Nᵀ), then the rate limit of u = τ − g against u_last
    (‖u − u_last‖ > dtau: each component clipped to ±dtau) and the clip to ±tau_max; u_last ←
    τ − g. lag ← −e (x_c − x)."""
    for i in range(3):
        for j in range(3):
            RRc[i, j] = R[i, 0] * R_c[j, 0] + R[i, 1] * R_c[j, 1] + R[i, 2] * R_c[j, 2]
    mat2quat(RRc, qerr)
    quat2rotvec(qerr, eev[3:6])
    for i in range(3):
        eev[i] = p[i] - p_c[i]
    for i in range(6):
        lag[i] = -eev[i]
        eev[6 + i] = v[i] - v_c[i]
    matvec(KDn, eev, F)
    n = tau.shape[0]
    for i in range(n):
        acc = 0.0
        for k in range(6):
            acc += F[k] * J[k, i]
        for j in range(n):
            acc += (q_ns[j] - q[j]) * B[6 + j, i] + dq[j] * B[6 + n + j, i]
        tau[i] = acc + bias[i]
    dd = 0.0
    for i in range(n):
        d = (tau[i] - g[i]) - u_last[i]
        dd += d * d
    if math.sqrt(dd) > dtau:
        for i in range(n):
            d = (tau[i] - g[i]) - u_last[i]
            if d > dtau:
                d = dtau
            elif d < -dtau:
                d = -dtau
            tau[i] = (u_last[i] + d) + g[i]
    for i in range(n):  # a NaN stays NaN (the reflexes report it)
        if tau[i] > tau_max[i]:
            tau[i] = tau_max[i]
        elif tau[i] < -tau_max[i]:
            tau[i] = -tau_max[i]
        u_last[i] = tau[i] - g[i]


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
    r = np.empty(3)
    for i in range(3):
        r[i] = p_T[i] + R_T[i, 0] * com_T[0] + R_T[i, 1] * com_T[1] + R_T[i, 2] * com_T[2] - p_C[i]
    w0, w1, w2 = v_C[3], v_C[4], v_C[5]
    v0 = v_C[0] + (w1 * r[2] - w2 * r[1])
    v1 = v_C[1] + (w2 * r[0] - w0 * r[2])
    v2 = v_C[2] + (w0 * r[1] - w1 * r[0])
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


# --------------------------------------------------------------------------------------------
# the contact-adaptive law (sim.control.adaptive)
# --------------------------------------------------------------------------------------------

#: :func:`adaptive_update`'s parameters (a float array built once by AdaptiveLaw), in order
ADAPTIVE_PARAMS = (
    "db_f", "db_m", "db_f2", "db_m2", "gf", "gm", "cap_f", "cap_m", "ik1_t", "ik1_r", "ik2_t",
    "ik2_r", "inv_dt", "k3dt", "k3", "k4", "c_f2", "c_m2", "leak", "leak_lin", "leak_ang",
    "human", "tool",
)  # fmt: skip


@_jit
def relax(xq_int: np.ndarray, leak: float, leak_lin: float, leak_ang: float) -> None:
    """x_q_int ← (1 − λ) x_q_int, λ = min(leak, leak_lin / |x_q_int,lin|, leak_ang /
    |x_q_int,ang|): the leak of the tool integral without contact, capped in speed."""
    nl = math.sqrt(xq_int[0] ** 2 + xq_int[1] ** 2 + xq_int[2] ** 2)
    na = math.sqrt(xq_int[3] ** 2 + xq_int[4] ** 2 + xq_int[5] ** 2)
    if nl == 0.0 and na == 0.0:
        return
    lam = leak
    if nl * lam > leak_lin:
        lam = leak_lin / nl
    if na * lam > leak_ang:
        lam = leak_ang / na
    if lam != 0.0:
        for i in range(6):
            xq_int[i] *= 1.0 - lam


@_jit
def adaptive_update(
    F_H: np.ndarray,
    F_T: np.ndarray,
    kf_B: np.ndarray,
    has_kf: bool,
    guide: float,
    par: np.ndarray,
    xd_int: np.ndarray,
    xq_int: np.ndarray,
    O: np.ndarray,
    v_off: np.ndarray,
    kF: np.ndarray,
    sc: np.ndarray,
    x_d: np.ndarray,
    x_q: np.ndarray,
    E: np.ndarray,
) -> None:
    """AdaptiveLaw.update, Eqs. (7)-(8), one tick (see sim.control.adaptive for the reading of
    the gains). par: :data:`ADAPTIVE_PARAMS`; O (2, 6): [this tick's increment F_H/K_f1;
    F_H/K_f2], both deadbanded and saturated; sc ← [sf, sm, moved, in_contact]; writes x_d, x_q,
    E = x_d + x_q, v_off = ẋ_d + ẋ_q."""
    db_f, db_m, db_f2, db_m2 = par[0], par[1], par[2], par[3]
    moving = False
    sc[2] = 0.0
    if par[21] != 0.0:  # Eq. (7)
        ff = F_H[0] * F_H[0] + F_H[1] * F_H[1] + F_H[2] * F_H[2]
        mm = F_H[3] * F_H[3] + F_H[4] * F_H[4] + F_H[5] * F_H[5]
        if ff <= db_f2 and mm <= db_m2:  # inside the deadband: x_d holds
            sc[0] = sc[1] = 0.0
            for i in range(6):
                O[0, i] = 0.0
                x_d[i] = xd_int[i]
        else:
            moving = True
            sc[2] = 1.0
            nf, nm = math.sqrt(ff), math.sqrt(mm)
            # deadband, then saturation: the effective magnitude min(|f| − db, f_max)
            ef = min(nf - db_f, par[4]) if nf > db_f else 0.0
            em = min(nm - db_m, par[5]) if nm > db_m else 0.0
            sf = ef / nf if nf > 0.0 else 0.0
            sm = em / nm if nm > 0.0 else 0.0
            sc[0], sc[1] = sf, sm
            # the integral follows at most guide_speed_max / guide_rate_max
            si_f = guide * min(ef, par[6]) / nf if nf > 0.0 else 0.0
            si_m = guide * min(em, par[7]) / nm if nm > 0.0 else 0.0
            s_inc = (si_f * par[8], si_m * par[9])
            s_prop = (sf * par[10], sm * par[11])
            for i in range(6):
                h = i // 3
                O[0, i] = F_H[i] * s_inc[h]  # F_H / K_f1
                O[1, i] = F_H[i] * s_prop[h]  # F_H / K_f2
                xd_int[i] += O[0, i]  # x_d_int ← x_d_int + F_H / K_f1
                x_d[i] = O[1, i] + xd_int[i]  # x_d = x_d_int + F_H / K_f2
                v_off[i] = O[0, i] * par[12]  # ẋ_d = F_H / (K_f1 dt)
    else:
        for i in range(6):
            x_d[i] = 0.0
    if par[22] != 0.0 and has_kf:  # Eq. (8)
        matvec(kf_B, F_T, kF)
        for i in range(6):
            xq_int[i] += kF[i] * par[13]  # x_q_int += K_f3 F dt
        in_contact = (
            F_T[0] * F_T[0] + F_T[1] * F_T[1] + F_T[2] * F_T[2] >= par[16]
            or F_T[3] * F_T[3] + F_T[4] * F_T[4] + F_T[5] * F_T[5] >= par[17]
        )
        sc[3] = 1.0 if in_contact else 0.0
        if not in_contact and par[18] != 0.0:
            relax(xq_int, par[18], par[19], par[20])  # relaxation without contact
        for i in range(6):
            x_q[i] = xq_int[i] + kF[i] if par[15] == 1.0 else kF[i] * par[15] + xq_int[i]
            if moving:
                v_off[i] += kF[i] * par[14]  # + ẋ_q = K_f3 F
            else:
                v_off[i] = kF[i] * par[14]
    else:  # K_f = 0 everywhere (or tool term off): only the relaxation of the integral
        sc[3] = 0.0
        if par[18] != 0.0:
            relax(xq_int, par[18], par[19], par[20])
        for i in range(6):
            x_q[i] = xq_int[i]
            if not moving:
                v_off[i] = 0.0
    for i in range(6):
        E[i] = x_d[i] + x_q[i]


@_jit
def command_pose(
    p_p: np.ndarray,
    R_p: np.ndarray,
    E: np.ndarray,
    v_off: np.ndarray,
    v_p: np.ndarray,
    q_phi: np.ndarray,
    R_phi: np.ndarray,
    p_c: np.ndarray,
    R_c: np.ndarray,
    v_c: np.ndarray,
) -> None:
    """Eqs. (5)-(6) composed on the plan: p_c = p_p + E_lin, R_c = Exp(E_ang) R_p, ẋ_c = ẋ_p +
    v_off (v_p: the plan's twist, zeros when it has none)."""
    for i in range(3):
        p_c[i] = p_p[i] + E[i]
    a, b, c = E[3], E[4], E[5]
    if a * a + b * b + c * c == 0.0:
        for i in range(3):
            for j in range(3):
                R_c[i, j] = R_p[i, j]
    else:
        rotvec2mat(a, b, c, q_phi, R_phi)
        for i in range(3):
            for j in range(3):
                R_c[i, j] = (
                    R_phi[i, 0] * R_p[0, j] + R_phi[i, 1] * R_p[1, j] + R_phi[i, 2] * R_p[2, j]
                )
    for i in range(6):
        v_c[i] = v_off[i] + v_p[i]
