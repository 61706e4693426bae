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
def heads_along(
    tip: np.ndarray,
    site_xpos: np.ndarray,
    site_xmat: np.ndarray,
    head_sites: np.ndarray,
    along: np.ndarray,
) -> None:
    """along[k] ← (p_tip − p_head,k) · z_k, the bit tip's height above each screw head along
    its outward axis z_k (column 2 of the head site's rotation) [m]; site_xpos (nsite, 3),
    site_xmat (nsite, 9) as MjData holds them."""
    for k in range(head_sites.shape[0]):
        h = head_sites[k]
        acc = 0.0
        for i in range(3):
            acc += (tip[i] - site_xpos[h, i]) * site_xmat[h, 3 * i + 2]
        along[k] = acc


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
def clip_torque(tau: np.ndarray, tau_max: np.ndarray, out: np.ndarray) -> None:
    """out ← τ clipped to ±tau_max [N·m] (a NaN stays NaN: the reflexes report it)."""
    for i in range(tau.shape[0]):
        t = tau[i]
        if t > tau_max[i]:
            t = tau_max[i]
        elif t < -tau_max[i]:
            t = -tau_max[i]
        out[i] = t


@_jit
def point_speeds(J_E: np.ndarray, dq: np.ndarray, v_C: np.ndarray) -> tuple[float, float]:
    """(|v_C,lin|, |J_E,lin q̇|): the speeds of the bit tip and of the flange [m/s]."""
    vc = math.sqrt(v_C[0] * v_C[0] + v_C[1] * v_C[1] + v_C[2] * v_C[2])
    ve = 0.0
    for i in range(3):
        acc = 0.0
        for j in range(dq.shape[0]):
            acc += J_E[i, j] * dq[j]
        ve += acc * acc
    return vc, math.sqrt(ve)
