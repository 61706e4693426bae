"""Compiled per-tick reads of the cell (:mod:`sim.world`, :mod:`sim.screw`): MuJoCo state
checks and small gathers over MjData arrays. Positions [m], in X_B.
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernels import jit as _jit


@_jit
def all_finite(a: np.ndarray, b: np.ndarray) -> bool:
    """Every element of a and b is finite (qpos and qvel: the physics has not diverged)."""
    for i in range(a.shape[0]):
        if not math.isfinite(a[i]):
            return False
    for i in range(b.shape[0]):  # noqa: SIM110 (a generator does not compile)
        if not math.isfinite(b[i]):
            return False
    return True


@_jit
def ft_sample(
    w: np.ndarray, bias: np.ndarray, noise: np.ndarray, r: np.ndarray, y: np.ndarray
) -> bool:
    """One F/T reading (sim.ft_sensor): y ← w + bias + noise, clipped to ±r; True when an axis
    is at or beyond its range (the sensor's saturation flag)."""
    saturated = False
    for i in range(y.shape[0]):
        v = (w[i] + bias[i]) + noise[i]
        if not abs(v) < r[i]:
            saturated = True
            if v > r[i]:
                v = r[i]
            elif v < -r[i]:
                v = -r[i]
        y[i] = v
    return saturated


#: where :func:`gather_state` puts each measurement in its output (offsets into a float64
#: array of STATE_SIZE): q, q̇, τ_J, τ_cmd (7 each), the link-side M (7 × 7), bias, g (7
#: each); the poses of X_E, X_T, X_C (p (3) then R (3 × 3), row-major: 12 each); J_E, J_C
#: (6 × 7 each); v_C (6); the F/T reading ft_T (6)
S_Q, S_DQ, S_TAU_J, S_TAU_CMD, S_M, S_BIAS, S_GRAV = 0, 7, 14, 21, 28, 77, 84
S_X_E, S_X_T, S_X_C = 91, 103, 115
S_J_E, S_J_C, S_V_C, S_FT = 127, 169, 211, 217
STATE_SIZE = 223


@_jit
def gather_state(
    q: np.ndarray,
    dq: np.ndarray,
    tau_J: np.ndarray,
    noise: np.ndarray,
    noisy: bool,
    tau_cmd: np.ndarray,
    M: np.ndarray,
    armature: np.ndarray,
    bias: np.ndarray,
    jac_com: np.ndarray,
    mass: float,
    gravity: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    sites: np.ndarray,
    J6_E: np.ndarray,
    J6_C: np.ndarray,
    v0: int,
    sensordata: np.ndarray,
    ft_f: int,
    ft_t: int,
    ft_on: bool,
    ft_bias: np.ndarray,
    ft_noise: np.ndarray,
    ft_range: np.ndarray,
    qpos: np.ndarray,
    qvel: np.ndarray,
    out: np.ndarray,
) -> int:
    """One tick's measurement into ``out`` (STATE_SIZE,) at the S_* offsets, for
    :meth:`sim.world.World._measure` to view as a RobotState: q, q̇, τ_J (+ ``noise`` when
    ``noisy``), τ_cmd; the link-side M = (arm block of the full M) − diag(armature); bias;
    g(q) = −m Jᵀ g⃗ on the arm's dofs, from the Jacobian ``jac_com`` (3, nv) of the robot's
    centre of mass (``mj_jacSubtreeCom`` of its root, mass ``mass`` [kg]) and MuJoCo's gravity
    g⃗ (3,): the sum over the robot's bodies of J_bᵀ m_b g⃗ (no other body moves with an arm
    joint), which is the bias with q̇ = 0, without the velocity terms;
    the poses of ``sites`` (X_E, X_T, X_C) from site_xpos (nsite, 3) / site_xmat (nsite, 9);
    J_E and J_C, the arm columns v0..v0+7 of the (6, nv) site Jacobians [linear; angular];
    v_C = J_C q̇, the twist of X_C (6,) [m/s; rad/s].

    ft_T: the F/T reading, from MuJoCo's force and torque sensors at ``sensordata[ft_f:+3]``
    and ``[ft_t:+3]``, negated (MuJoCo gives the sensor's wrench on the tool, the sensor reads
    the tool's on it), then with ``ft_on`` :func:`ft_sample` (+ bias + noise, clipped to the
    range); without, the wrench as it is.

    Returns flags: 1 the F/T sample is saturated, 2 an element of qpos or qvel (the whole
    MjData's) is not finite (the physics diverged)."""
    for i in range(7):
        out[S_Q + i] = q[i]
        out[S_DQ + i] = dq[i]
        out[S_TAU_J + i] = tau_J[i] + noise[i] if noisy else tau_J[i]
        out[S_TAU_CMD + i] = tau_cmd[i]
        out[S_BIAS + i] = bias[i]
        v = v0 + i
        out[S_GRAV + i] = -mass * (
            jac_com[0, v] * gravity[0] + jac_com[1, v] * gravity[1] + jac_com[2, v] * gravity[2]
        )
        for j in range(7):
            out[S_M + 7 * i + j] = M[i, j] - armature[i] if i == j else M[i, j]
    o = S_X_E  # X_E, X_T, X_C follow one another
    for k in range(3):
        s = sites[k]
        for i in range(3):
            out[o + i] = site_xpos[s, i]
        for i in range(9):
            out[o + 3 + i] = site_xmat[s, i]
        o += 12
    for r in range(6):
        for j in range(7):
            out[S_J_E + 7 * r + j] = J6_E[r, v0 + j]
            out[S_J_C + 7 * r + j] = J6_C[r, v0 + j]
    for r in range(6):
        acc = 0.0
        for j in range(7):
            acc += J6_C[r, v0 + j] * dq[j]
        out[S_V_C + r] = acc
    y = out[S_FT : S_FT + 6]  # the wrench, then the reading in place (ft_sample reads each
    for i in range(3):  # element before it writes it)
        y[i] = -sensordata[ft_f + i]
        y[3 + i] = -sensordata[ft_t + i]
    flags = 0 if all_finite(qpos, qvel) else 2
    if ft_on and ft_sample(y, ft_bias, ft_noise, ft_range, y):
        flags |= 1
    return flags


@_jit
def joint_drive(
    dq: np.ndarray,
    coulomb: np.ndarray,
    tau_cmd: np.ndarray,
    ctrl: np.ndarray,
) -> None:
    """ctrl ← τ_cmd − coulomb ⊙ tanh(50 q̇): the command less the joints' residual Coulomb
    friction on the motor side, smoothed over 0.02 rad/s [N·m]."""
    for i in range(dq.shape[0]):
        ctrl[i] = tau_cmd[i] - coulomb[i] * math.tanh(dq[i] * 50.0)


@_jit
def joint_torque_sensors(
    act: np.ndarray, passive: np.ndarray, armature: np.ndarray, qacc: np.ndarray, tau_J: np.ndarray
) -> None:
    """τ_J ← actuator + passive − A q̈: the link-side torque the joint sensors read [N·m]."""
    for i in range(tau_J.shape[0]):
        tau_J[i] = (act[i] + passive[i]) - armature[i] * qacc[i]


@_jit
def geom_pair_contacts(
    geom1: np.ndarray, geom2: np.ndarray, a: np.ndarray, b: np.ndarray, idx: np.ndarray
) -> int:
    """The contacts between a geom of class ``a`` and one of class ``b``, in either order
    (a, b: boolean masks over geoms (ngeom,)): idx[:n] ← their indices, ascending, for
    n = min(the returned count, len(idx)); the count is of all of them (more than len(idx):
    the caller grows idx and scans again)."""
    n = 0
    for i in range(geom1.shape[0]):
        g1, g2 = geom1[i], geom2[i]
        if (a[g1] and b[g2]) or (a[g2] and b[g1]):
            if n < idx.shape[0]:
                idx[n] = i
            n += 1
    return n
