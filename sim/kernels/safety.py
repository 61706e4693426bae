"""Compiled per-tick checks of :mod:`sim.safety`: the reflex scan, the hand-guiding scale
and the soft joint-limit torque. Joint vectors (7,) [rad, rad/s, N·m]; F/T (6,) [N, N·m].
"""

from __future__ import annotations

import math

import numpy as np

from sim.kernels import jit as _jit

#: :func:`reflex_scan` codes (0: nothing trips), in the order the reflexes are checked
REFLEX_CODES = (
    "", "non_finite_joint", "non_finite_ft", "joint_position_limit", "joint_velocity_limit",
    "cartesian_speed_C", "cartesian_speed_E", "torque_limit", "collision", "ft_range",
)  # fmt: skip
#: :func:`reflex_scan` peaks (a float array), in this order
PEAK_FIELDS = (
    "q_distance", "dq_fraction", "v_C", "v_E", "sat_ticks", "contact_n", "ft_fraction", "ft_axis",
)  # fmt: skip


@_jit
def reflex_scan(
    q: np.ndarray,
    dq: np.ndarray,
    tau_cmd: np.ndarray,
    ft: np.ndarray,
    ft_saturated: bool,
    v_C: float,
    v_E: float,
    contact_n: float,
    q_min: np.ndarray,
    q_max: np.ndarray,
    q_allow: np.ndarray,
    allow_min: float,
    inv_om: float,
    inv_dq_max: np.ndarray,
    tau_trip: np.ndarray,
    sat_count: np.ndarray,
    sat_ticks: int,
    inv_ft_range: np.ndarray,
    limits: np.ndarray,
    peaks: np.ndarray,
) -> tuple[int, int, float]:
    """ReflexMonitor.check, one tick: (code, index, value) of the first reflex that trips
    (:data:`REFLEX_CODES`; index a joint or an F/T axis, value the joint limit it would pass),
    (0, 0, 0) when none; updates ``peaks`` (:data:`PEAK_FIELDS`) and the per-joint run of ticks
    at the torque limit. ``limits`` = [v_C_max, v_E_max, collision_force_n].

    Joint position: the reflex trips ahead of the limit by the brake's stopping distance q̇/ω
    (q_stop = q + q̇/ω), beyond the per-joint allowance q_allow. Fast path: no stopping point
    lies farther than max|q̇|/ω from q, so nothing can trip while the closest distance to a
    limit minus that, plus min(q_allow), is positive (1 µrad kept for rounding)."""
    n = q.shape[0]
    s = 0.0
    for i in range(n):
        s += q[i] + dq[i] + tau_cmd[i]
    if not math.isfinite(s):
        return 1, 0, 0.0
    s = 0.0
    for i in range(ft.shape[0]):
        s += ft[i]
    if not math.isfinite(s):
        return 2, 0, 0.0
    d_lim = math.inf
    dq_abs_max = 0.0
    for i in range(n):
        d_lim = min(d_lim, q[i] - q_min[i], q_max[i] - q[i])
        dq_abs_max = max(dq_abs_max, abs(dq[i]))
    peaks[0] = min(peaks[0], d_lim)
    if d_lim - dq_abs_max * inv_om + allow_min <= 1e-6:
        best, j, lim = 0.0, -1, 0.0
        for i in range(n):
            q_stop = q[i] + dq[i] * inv_om
            lo = q_min[i] - min(q[i], q_stop)
            hi = max(q[i], q_stop) - q_max[i]
            over = max(lo, hi) - q_allow[i]
            if over > best:
                best, j = over, i
                lim = q_min[i] if lo > hi else q_max[i]
        if j >= 0:
            return 3, j, lim
    r_max, j = -1.0, 0
    for i in range(n):
        r = abs(dq[i]) * inv_dq_max[i]
        if r > r_max:
            r_max, j = r, i
    peaks[1] = max(peaks[1], r_max)
    if r_max > 1.0:
        return 4, j, 0.0
    peaks[2] = max(peaks[2], v_C)
    peaks[3] = max(peaks[3], v_E)
    if v_C > limits[0]:
        return 5, 0, 0.0
    if v_E > limits[1]:
        return 6, 0, 0.0
    longest, j = 0, 0
    for i in range(n):  # a run of ticks at the limit goes on, starts or ends, per joint
        if abs(tau_cmd[i]) >= tau_trip[i]:
            sat_count[i] += 1
        else:
            sat_count[i] = 0
        if sat_count[i] > longest:
            longest, j = sat_count[i], i
    peaks[4] = max(peaks[4], float(longest))
    if longest >= sat_ticks:
        return 7, j, 0.0
    peaks[5] = max(peaks[5], contact_n)
    if contact_n > limits[2]:
        return 8, 0, 0.0
    rf_max, k = -1.0, 0
    for i in range(ft.shape[0]):
        rf = abs(ft[i]) * inv_ft_range[i]
        if rf > rf_max:
            rf_max, k = rf, i
    if rf_max > peaks[6]:
        peaks[6], peaks[7] = rf_max, float(k)
    if ft_saturated or rf_max >= 1.0:
        return 9, k, 0.0
    return 0, 0, 0.0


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
def joint_limit_torque(
    q: np.ndarray,
    dq: np.ndarray,
    q_min: np.ndarray,
    q_max: np.ndarray,
    margin: float,
    K: float,
    D: float,
    tau: np.ndarray,
) -> bool:
    """sim.safety.joint_limit_torque: tau ← K (lo − hi) − D (min(q̇, 0) where lo > 0,
    max(q̇, 0) where hi > 0), lo/hi the depths into the lower/upper soft zones (≥ 0); False
    (tau untouched) when no joint is inside a zone."""
    if margin <= 0.0:
        return False
    inside = False
    for i in range(q.shape[0]):  # a NaN joint counts as inside: its torque comes out NaN
        if not (q_min[i] + margin - q[i] <= 0.0 and q[i] - (q_max[i] - margin) <= 0.0):
            inside = True
    if not inside:
        return False
    for i in range(q.shape[0]):
        lo = max(q_min[i] + margin - q[i], 0.0)
        hi = max(q[i] - (q_max[i] - margin), 0.0)
        t = K * (lo - hi)
        if lo > 0.0:
            t -= D * min(dq[i], 0.0)
        if hi > 0.0:
            t -= D * max(dq[i], 0.0)
        tau[i] = t
    return True
