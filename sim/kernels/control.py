"""Compiled per-tick bodies of the controller (:mod:`sim.control`): the rotations it needs (as
MuJoCo computes them), the Cartesian impedance of Eq. (4), the estimators (momentum observer,
wrench map, tool compensation, Eq. (7)'s F_H), the contact-adaptive law of Eqs. (7)-(8) and its
anti-windup, the command of Eqs. (5)-(6), and :func:`controller_step`, which runs them all in
the order of ``ContactAdaptiveController.update`` as one call a tick (a call into compiled code
costs about as much as the arithmetic of one of these kernels). That call takes the controller's
persistent arrays as one workspace (:data:`W_FIELDS`, views bound once by the controller):
numba's dispatcher costs about 77 ns per argument, and some forty arrays as arguments cost more
than the fusing saved.

Rotations: ``mat2quat`` follows ``mju_mat2Quat`` (Shepperd's branch on the largest component,
then normalised), ``quat2rotvec`` ``mju_quat2Vel`` with dt = 1 (axis·angle the short way round,
|angle| ≤ π), ``rotvec2mat`` the exponential map through ``mju_quat2Mat``;
tests/sim/test_kernels.py checks each against MuJoCo's. R (3, 3) columns = axes; quaternions
[w, x, y, z]. Frames: everything in X_B. Shapes: q, dq, τ (7,); J (6, 7).

A kernel calls only kernels of its own module: numba's on-disk cache does not see a change in
another module's function that a cached kernel inlined. Hence one module for everything the
fused tick calls, longer than the others.
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernels import jit as _jit


@_jit
def mat2quat(R: np.ndarray, q: np.ndarray) -> None:
    """q ← the unit quaternion of R (3, 3) (MuJoCo's ``mju_mat2Quat``)."""
    tr = R[0, 0] + R[1, 1] + R[2, 2]
    if tr > 0.0:
        q[0] = 0.5 * math.sqrt(1.0 + tr)
        q[1] = 0.25 * (R[2, 1] - R[1, 2]) / q[0]
        q[2] = 0.25 * (R[0, 2] - R[2, 0]) / q[0]
        q[3] = 0.25 * (R[1, 0] - R[0, 1]) / q[0]
    elif R[0, 0] > R[1, 1] and R[0, 0] > R[2, 2]:
        q[1] = 0.5 * math.sqrt(1.0 + R[0, 0] - R[1, 1] - R[2, 2])
        q[0] = 0.25 * (R[2, 1] - R[1, 2]) / q[1]
        q[2] = 0.25 * (R[0, 1] + R[1, 0]) / q[1]
        q[3] = 0.25 * (R[0, 2] + R[2, 0]) / q[1]
    elif R[1, 1] > R[2, 2]:
        q[2] = 0.5 * math.sqrt(1.0 - R[0, 0] + R[1, 1] - R[2, 2])
        q[0] = 0.25 * (R[0, 2] - R[2, 0]) / q[2]
        q[1] = 0.25 * (R[0, 1] + R[1, 0]) / q[2]
        q[3] = 0.25 * (R[1, 2] + R[2, 1]) / q[2]
    else:
        q[3] = 0.5 * math.sqrt(1.0 - R[0, 0] - R[1, 1] + R[2, 2])
        q[0] = 0.25 * (R[1, 0] - R[0, 1]) / q[3]
        q[1] = 0.25 * (R[0, 2] + R[2, 0]) / q[3]
        q[2] = 0.25 * (R[1, 2] + R[2, 1]) / q[3]
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    if n < 1e-15:
        q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
    else:
        q[0] /= n
        q[1] /= n
        q[2] /= n
        q[3] /= n


@_jit
def quat2rotvec(q: np.ndarray, out: np.ndarray) -> None:
    """out (3,) ← the rotation vector of q, the short way round (MuJoCo's ``mju_quat2Vel``,
    dt = 1)."""
    x, y, z = q[1], q[2], q[3]
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-15:
        x, y, z = 1.0, 0.0, 0.0
    else:
        x, y, z = x / s, y / s, z / s
    angle = 2.0 * math.atan2(s, q[0])
    if angle > math.pi:
        angle -= 2.0 * math.pi
    out[0], out[1], out[2] = x * angle, y * angle, z * angle


@_jit
def rotvec2mat(a: float, b: float, c: float, q: np.ndarray, R: np.ndarray) -> None:
    """R (3, 3) ← Exp([a, b, c]) through the quaternion q (4,) (MuJoCo's ``mju_quat2Mat``)."""
    th = math.sqrt(a * a + b * b + c * c)
    if th == 0.0:
        q[0], q[1], q[2], q[3] = 1.0, 0.0, 0.0, 0.0
    else:
        sh = math.sin(0.5 * th) / th
        q[0], q[1], q[2], q[3] = math.cos(0.5 * th), sh * a, sh * b, sh * c
    w, x, y, z = q[0], q[1], q[2], q[3]
    ww, xx, yy, zz = w * w, x * x, y * y, z * z
    R[0, 0] = ww + xx - yy - zz
    R[1, 1] = ww - xx + yy - zz
    R[2, 2] = ww - xx - yy + zz
    R[0, 1] = 2.0 * (x * y - w * z)
    R[0, 2] = 2.0 * (x * z + w * y)
    R[1, 0] = 2.0 * (x * y + w * z)
    R[1, 2] = 2.0 * (y * z - w * x)
    R[2, 0] = 2.0 * (x * z - w * y)
    R[2, 1] = 2.0 * (y * z + w * x)


@_jit
def matvec(A: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """out ← A x."""
    for i in range(A.shape[0]):
        acc = 0.0
        for j in range(A.shape[1]):
            acc += A[i, j] * x[j]
        out[i] = acc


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


@_jit
def hold_human(
    lag: np.ndarray,
    inc: np.ndarray,
    lag_lin: float,
    lag_rot: float,
    inv_dt: float,
    xd_int: np.ndarray,
    x_d: np.ndarray,
    v_off: np.ndarray,
    corr: np.ndarray,
) -> bool:
    """AdaptiveLaw.hold_human, the anti-windup: for the linear and the angular half of the
    tracking lag x_c − x (``lag``, 6,) longer than its limit, the part of this tick's human
    increment ``inc`` along the lag's direction u, (inc·u) u, when it grows the lag (inc·u > 0),
    is the correction ``corr`` (6,; 0 elsewhere). It is taken off x_d_int and x_d, and
    corr / dt off ẋ_d (``v_off``). Returns whether there was any."""
    held = False
    for h in range(2):
        o = 3 * h
        lim = lag_lin if h == 0 else lag_rot
        e0, e1, e2 = lag[o], lag[o + 1], lag[o + 2]
        n = math.sqrt(e0 * e0 + e1 * e1 + e2 * e2)
        corr[o] = corr[o + 1] = corr[o + 2] = 0.0
        if n <= lim:
            continue
        u0, u1, u2 = e0 / n, e1 / n, e2 / n
        along = inc[o] * u0 + inc[o + 1] * u1 + inc[o + 2] * u2
        if along > 0.0:
            held = True
            corr[o], corr[o + 1], corr[o + 2] = along * u0, along * u1, along * u2
    if held:
        for i in range(6):
            xd_int[i] -= corr[i]
            x_d[i] -= corr[i]
            v_off[i] += corr[i] * -inv_dt
    return held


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


#: :func:`guide_scale`'s band in the tick: full guiding below half of a joint's speed limit, none
#: from 90 % of it
GUIDE_START, GUIDE_STOP = 0.5, 0.9


@_jit
def guide_scale(dq: np.ndarray, dq_max: np.ndarray, start: float, stop: float) -> float:
    """sim.safety.guide_scale: 1 while max_i |q̇_i|/dq_max_i ≤ start, falling linearly to 0 at
    stop."""
    r = 0.0
    for i in range(dq.shape[0]):
        x = abs(dq[i]) / dq_max[i]
        if math.isnan(x):  # a NaN speed is the fastest: no guiding
            return 0.0
        r = max(r, x)
    if r <= start:
        return 1.0
    return max(0.0, (stop - r) / (stop - start))


@_jit
def damped_wrench_map(
    J: np.ndarray,
    reg: float,
    eps: float,
    lam_max: float,
    scale: np.ndarray,
    P: np.ndarray,
) -> float:
    """WrenchMap.refresh: P (6, 7) ← U diag(σ / (σ² + λ² + reg)) Vᵀ diag(scale) from the thin
    SVD J (6, 7) = U Σ Vᵀ, λ² = (1 − (σ_min/eps)²) lam_max² when σ_min < eps, else 0 (the
    damped least-squares inverse of Jᵀ, Maciejewski & Klein 1988). Returns σ_min."""
    U, sv, Vt = np.linalg.svd(J, full_matrices=False)
    m = sv.shape[0]
    s_min = sv[m - 1]
    lam2 = (1.0 - (s_min / eps) ** 2) * lam_max * lam_max if s_min < eps else 0.0
    for r in range(P.shape[0]):
        for c in range(P.shape[1]):
            acc = 0.0
            for i in range(m):
                acc += U[r, i] * (sv[i] / (sv[i] * sv[i] + lam2 + reg)) * Vt[i, c]
            P[r, c] = acc * scale[c]
    return float(s_min)


@_jit
def impedance_refresh(
    M: np.ndarray,
    J: np.ndarray,
    reg: float,
    zsk: np.ndarray,
    K_ns: float,
    D_ns: float,
    Lam: np.ndarray,
    D: np.ndarray,
    N: np.ndarray,
    KDn: np.ndarray,
    B: np.ndarray,
) -> None:
    """CartesianImpedance.refresh, from M (7, 7) and J = J_C (6, 7): X = M⁻¹ Jᵀ; the task-space
    inertia Λ = (J X)⁻¹ and Λ^½ from one symmetric eigendecomposition of J X (eigenvalues
    below ``reg`` raised to it, so Λ stays bounded near singularities); D_d = T + Tᵀ with
    T = Λ^½ diag(zsk), zsk = ζ K^½ (the damping factorisation); the dynamically consistent
    nullspace projector N = I − Jᵀ Λ J M⁻¹ (7, 7). Writes Λ, D, N, KDn[:, 6:] = −D_d and
    B[6:13] = K_ns Nᵀ, B[13:20] = −D_ns Nᵀ in place."""
    X = np.linalg.solve(M, np.ascontiguousarray(J.T))
    Li = J @ X
    w, V = np.linalg.eigh(0.5 * (Li + Li.T))
    n6 = w.shape[0]
    for i in range(n6):
        w[i] = max(w[i], reg)
    S = np.empty((n6, n6))  # Λ^½
    for r in range(n6):
        for c in range(n6):
            a = 0.0
            b = 0.0
            for i in range(n6):
                p = V[r, i] * V[c, i]
                a += p / w[i]
                b += p / math.sqrt(w[i])
            Lam[r, c] = a
            S[r, c] = b
    for r in range(n6):
        for c in range(n6):
            D[r, c] = S[r, c] * zsk[c] + S[c, r] * zsk[r]  # T + Tᵀ, T = Λ^½ diag(zsk)
            KDn[r, 6 + c] = -D[r, c]
    JbarT = Lam @ X.T
    JtJb = J.T @ JbarT
    n = N.shape[0]
    for r in range(n):
        for c in range(n):
            N[r, c] = (1.0 if r == c else 0.0) - JtJb[r, c]
    for r in range(n):
        for c in range(n):
            B[6 + r, c] = N[c, r] * K_ns
            B[6 + n + r, c] = N[c, r] * -D_ns


#: :func:`controller_step`'s output (one array a tick): where each ControlOutput field starts
OUT_TAU, OUT_P_C, OUT_R_C, OUT_V_C, OUT_X_D, OUT_X_Q, OUT_E = 0, 7, 10, 19, 25, 31, 37
OUT_F_E, OUT_F_T, OUT_F_H, OUT_SIZE = 43, 49, 55, 61

#: The controller's workspace: every array its tick keeps from one tick to the next (state,
#: caches refreshed every N ticks, gains, work buffers), float64 at fixed offsets in one array.
#: sim.control.controller binds each of its parts' attributes to its slot (views), so the tick
#: passes one array instead of some forty. (name, shape, whose attribute).
W_FIELDS: tuple[tuple[str, tuple[int, ...], str], ...] = (
    ("y", (7,), "observer._y"), ("M_prev", (7, 7), "observer._M_prev"),
    ("dq_prev", (7,), "observer._dq_prev"), ("c", (7,), "observer._c"),
    ("P", (6, 7), "wrench_map.P"),
    ("tare", (6,), "tool._tare"), ("S12", (12, 6), "tool._S12"), ("F12T", (12,), "tool._F12T"),
    ("F12B", (12,), "tool._F12B"),
    ("lpf", (12,), "_ft_filter.y"), ("alpha", (12,), "_ft_filter.alpha"),
    ("par", (23,), "law._par"),
    ("xd_int", (6,), "law._xd_int"), ("xq_int", (6,), "law._xq_int"), ("O", (2, 6), "law._O"),
    ("v_off", (6,), "law._v_offset"), ("kF", (6,), "law._kF"), ("sc", (4,), "law._sc"),
    ("lag_lim", (2,), "_lag_lim"), ("corr", (6,), "_corr"), ("q_phi", (4,), "_q_phi"),
    ("R_phi", (3, 3), "_R_phi"),
    ("KDn", (6, 12), "impedance._KDn"), ("eev", (12,), "impedance._eev"),
    ("RRc", (3, 3), "impedance._RRc"), ("qerr", (4,), "impedance._qerr"),
    ("lag", (6,), "impedance._lag"), ("F", (6,), "impedance._F"),
    ("q_ns", (7,), "impedance._q_ns"), ("B", (20, 7), "impedance._B"),
    ("u_last", (7,), "impedance._u_last"), ("tau_max", (7,), "impedance._tau_max"),
    ("com", (3,), "tool._com"), ("v_prev", (3,), "tool._v_prev"), ("acc", (3,), "tool._acc.y"),
    ("acc_alpha", (3,), "tool._acc.alpha"), ("grav", (3,), "tool.gravity"),
    ("dq_guide", (7,), "guide_dq_max"),
)  # fmt: skip


def _offsets() -> dict[str, int]:
    out, o = {}, 0
    for name, shape, _ in W_FIELDS:
        out[name] = o
        o += math.prod(shape)
    out["size"] = o
    return out


#: where each W_FIELDS slot starts in the workspace, by name ("size": its length)
W_OFFSETS = _offsets()
W_SIZE = W_OFFSETS["size"]
# one constant per slot, each by its name: the kernel's slices are compiled in (this module's
# source is the cache key, so a change of the layout recompiles it)
_o = W_OFFSETS
W_Y, W_M_PREV, W_DQ_PREV, W_C = _o["y"], _o["M_prev"], _o["dq_prev"], _o["c"]
W_P, W_TARE, W_S12, W_F12T, W_F12B = _o["P"], _o["tare"], _o["S12"], _o["F12T"], _o["F12B"]
W_LPF, W_ALPHA, W_PAR, W_XD, W_XQ = _o["lpf"], _o["alpha"], _o["par"], _o["xd_int"], _o["xq_int"]
W_O, W_VOFF, W_KF, W_SC = _o["O"], _o["v_off"], _o["kF"], _o["sc"]
W_LAGLIM, W_CORR, W_QPHI, W_RPHI = _o["lag_lim"], _o["corr"], _o["q_phi"], _o["R_phi"]
W_KDN, W_EEV, W_RRC, W_QERR, W_LAG = _o["KDn"], _o["eev"], _o["RRc"], _o["qerr"], _o["lag"]
W_F, W_QNS, W_B, W_ULAST, W_TAUMAX = _o["F"], _o["q_ns"], _o["B"], _o["u_last"], _o["tau_max"]
W_COM, W_VPREV, W_ACC, W_ACCA, W_GRAV = (
    _o["com"],
    _o["v_prev"],
    _o["acc"],
    _o["acc_alpha"],
    _o["grav"],
)
W_DQG = _o["dq_guide"]


@_jit
def controller_step(
    tau_J: np.ndarray,
    M: np.ndarray,
    dq: np.ndarray,
    bias: np.ndarray,
    ft_T: np.ndarray,
    R_T: np.ndarray,
    R: np.ndarray,
    p: np.ndarray,
    v: np.ndarray,
    q: np.ndarray,
    J_C: np.ndarray,
    g: np.ndarray,
    W: np.ndarray,
    dt: float,
    G: np.ndarray,
    gv: np.ndarray,
    p_T: np.ndarray,
    inertial: bool,
    started: bool,
    est_mode: int,
    adaptive: bool,
    kf_B: np.ndarray,
    has_kf: bool,
    guide: float,
    p_p: np.ndarray,
    R_p: np.ndarray,
    v_p: np.ndarray,
    dtau: float,
    out: np.ndarray,
) -> None:
    """One tick of ContactAdaptiveController.update, steps 1-5 (the controller's module
    docstring gives them in full), into ``out`` (OUT_SIZE,) at the OUT_* offsets:

    1-3. :func:`estimate`: the observer, F_ext^E, F_ext^T about X_E and X_C, their low-pass
       ``lpf`` (12,) and F_H (Eq. (7));
    4. ``adaptive``: :func:`adaptive_update` with F_H and the low-passed F_ext^T about X_C
       (lpf[6:]), the anti-windup :func:`hold_human` on the last tick's lag when the human
       term moved (also off E), :func:`command_pose`: x_c = x_p ⊕ E, ẋ_c = ẋ_p + ẋ_d + ẋ_q.
       Not adaptive (the impedance baseline): x_c = x_p, ẋ_c = ẋ_p, x_d = x_q = E = 0;
    5. :func:`impedance_torque` towards (x_c, ẋ_c), Eq. (4), which also sets ``lag`` ← x_c − x.

    The measurement (τ_J … g) is the tick's RobotState; ``W`` (W_SIZE,) the controller's
    workspace (:data:`W_FIELDS`); G, gv the tool's gravity terms: with ``inertial`` the kernel
    writes gv itself first (:func:`tool_gravity_inertial` with the tool's COM, its last velocity
    and its filtered acceleration from W, X_T's origin ``p_T``; ``started`` False on the first
    tick after a reset), else the caller's; v_p the plan's twist (zeros for none); kf_B (6, 6)
    K_f^B with ``has_kf`` False for K_f = 0. The human term's factor is ``guide`` times
    :func:`guide_scale` of q̇ against the speed limits in W (``dq_guide``; inf: no scaling)."""
    y, dq_prev, c = W[W_Y : W_Y + 7], W[W_DQ_PREV : W_DQ_PREV + 7], W[W_C : W_C + 7]
    M_prev = W[W_M_PREV : W_M_PREV + 49].reshape((7, 7))
    P = W[W_P : W_P + 42].reshape((6, 7))
    tare, S12 = W[W_TARE : W_TARE + 6], W[W_S12 : W_S12 + 72].reshape((12, 6))
    F12T, F12B = W[W_F12T : W_F12T + 12], W[W_F12B : W_F12B + 12]
    lpf, alpha = W[W_LPF : W_LPF + 12], W[W_ALPHA : W_ALPHA + 12]
    par, O = W[W_PAR : W_PAR + 23], W[W_O : W_O + 12].reshape((2, 6))
    xd_int, xq_int = W[W_XD : W_XD + 6], W[W_XQ : W_XQ + 6]
    v_off, kF, sc = W[W_VOFF : W_VOFF + 6], W[W_KF : W_KF + 6], W[W_SC : W_SC + 4]
    lag_lim, corr = W[W_LAGLIM : W_LAGLIM + 2], W[W_CORR : W_CORR + 6]
    q_phi, R_phi = W[W_QPHI : W_QPHI + 4], W[W_RPHI : W_RPHI + 9].reshape((3, 3))
    KDn, eev = W[W_KDN : W_KDN + 72].reshape((6, 12)), W[W_EEV : W_EEV + 12]
    RRc, qerr = W[W_RRC : W_RRC + 9].reshape((3, 3)), W[W_QERR : W_QERR + 4]
    lag, F, q_ns = W[W_LAG : W_LAG + 6], W[W_F : W_F + 6], W[W_QNS : W_QNS + 7]
    B, u_last = W[W_B : W_B + 140].reshape((20, 7)), W[W_ULAST : W_ULAST + 7]
    tau_max = W[W_TAUMAX : W_TAUMAX + 7]
    com, v_prev, acc = W[W_COM : W_COM + 3], W[W_VPREV : W_VPREV + 3], W[W_ACC : W_ACC + 3]
    acc_alpha, grav = W[W_ACCA : W_ACCA + 3], W[W_GRAV : W_GRAV + 3]
    dq_guide = W[W_DQG : W_DQG + 7]
    tau = out[OUT_TAU:OUT_P_C]
    p_c = out[OUT_P_C:OUT_R_C]
    R_c = out[OUT_R_C:OUT_V_C].reshape((3, 3))
    v_c = out[OUT_V_C:OUT_X_D]
    x_d = out[OUT_X_D:OUT_X_Q]
    x_q = out[OUT_X_Q:OUT_E]
    E = out[OUT_E:OUT_F_E]
    F_E = out[OUT_F_E:OUT_F_T]
    F_T = out[OUT_F_T:OUT_F_H]
    F_H = out[OUT_F_H:OUT_SIZE]
    if inertial:  # gv ← R_Tᵀ (g − a_com), the tool's COM acceleration of this tick
        tool_gravity_inertial(v, p_T, R_T, com, p, v_prev, started, dt, acc, acc_alpha, grav, gv)
    estimate(
        y, M_prev, dq_prev, tau_J, M, dq, bias, c, dt, P, ft_T, tare, S12, G, gv, R_T, F12T,
        F12B, lpf, alpha, est_mode, F_E, F_T, F_H,
    )  # fmt: skip
    if adaptive:
        g_scale = guide * guide_scale(dq, dq_guide, GUIDE_START, GUIDE_STOP)
        adaptive_update(
            F_H, lpf[6:12], kf_B, has_kf, g_scale, par, xd_int, xq_int, O, v_off, kF, sc, x_d,
            x_q, E,
        )  # fmt: skip
        if sc[2] != 0.0 and hold_human(
            lag, O[0], lag_lim[0], lag_lim[1], par[12], xd_int, x_d, v_off, corr
        ):
            for i in range(6):
                E[i] -= corr[i]
        command_pose(p_p, R_p, E, v_off, v_p, q_phi, R_phi, p_c, R_c, v_c)
    else:
        for i in range(3):
            p_c[i] = p_p[i]
            for j in range(3):
                R_c[i, j] = R_p[i, j]
        for i in range(6):
            v_c[i] = v_p[i]
            x_d[i] = x_q[i] = E[i] = 0.0
    impedance_torque(
        R, p, v, R_c, p_c, v_c, KDn, eev, RRc, qerr, lag, F, q_ns, q, dq, J_C, B, bias, g,
        u_last, dtau, tau_max, tau,
    )  # fmt: skip
