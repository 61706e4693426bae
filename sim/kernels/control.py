"""Compiled per-tick bodies of the controller (:mod:`sim.control`): the rotations it needs (as
MuJoCo computes them), the Cartesian impedance of Eq. (4), the contact-adaptive law of
Eqs. (7)-(8) and the command of Eqs. (5)-(6).

Rotations: ``mat2quat`` follows ``mju_mat2Quat`` (Shepperd's branch on the largest component,
then normalised), ``quat2rotvec`` ``mju_quat2Vel`` with dt = 1 (axis·angle the short way round,
|angle| ≤ π), ``rotvec2mat`` the exponential map through ``mju_quat2Mat``;
tests/sim/test_kernels.py checks each against MuJoCo's. R (3, 3) columns = axes; quaternions
[w, x, y, z]. Frames: everything in X_B. Shapes: q, dq, τ (7,); J (6, 7).

A kernel calls only kernels of its own module: numba's on-disk cache does not see a change in
another module's function that a cached kernel inlined.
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
