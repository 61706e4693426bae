"""Compiled per-tick checks of :mod:`sim.safety`: the reflex scan, the soft joint-limit
torque, the torque clip and the speeds of X_C and X_E, and :func:`arm_guard`, which runs the
four as one call a tick over the monitor's workspace (:data:`G_FIELDS`). Joint vectors (7,)
[rad, rad/s, N·m]; F/T (6,) [N, N·m]; J_E (6, 7) [linear; angular] in X_B. The hand-guiding
scale is in :mod:`sim.kernels.control` (the controller's tick computes it).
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


#: the reflex monitor's workspace (one float64 array, ``ReflexMonitor``): name, length. ``scal``
#: = [q_soft_margin_rad, K_limit, D_limit, min(q_allow), 1/brake_omega, sat_ticks, enabled]
G_FIELDS: tuple[tuple[str, int], ...] = (
    ("q_min", 7), ("q_max", 7), ("q_allow", 7), ("inv_dq_max", 7), ("tau_trip", 7),
    ("tau_max", 7), ("inv_ft_range", 6), ("limits", 3), ("peaks", len(PEAK_FIELDS)),
    ("scal", 7),
)  # fmt: skip


def _offsets() -> dict[str, int]:
    out, o = {}, 0
    for name, n in G_FIELDS:
        out[name] = o
        o += n
    out["size"] = o
    return out


#: where each G_FIELDS slot starts in the workspace, by name ("size": its length)
G_OFFSETS = _offsets()
G_SIZE = G_OFFSETS["size"]
# one constant per slot, by name: compiled into arm_guard's slices
_QMIN, _QMAX, _QALLOW = G_OFFSETS["q_min"], G_OFFSETS["q_max"], G_OFFSETS["q_allow"]
_INVDQ, _TRIP, _TMAX = G_OFFSETS["inv_dq_max"], G_OFFSETS["tau_trip"], G_OFFSETS["tau_max"]
_INVFT, _LIM, _PEAKS = G_OFFSETS["inv_ft_range"], G_OFFSETS["limits"], G_OFFSETS["peaks"]
_SCAL = G_OFFSETS["scal"]
_NPEAK = len(PEAK_FIELDS)


@_jit
def arm_guard(
    q: np.ndarray,
    dq: np.ndarray,
    tau: np.ndarray,
    rep: np.ndarray,
    with_rep: bool,
    J_E: np.ndarray,
    v_C: np.ndarray,
    ft: np.ndarray,
    ft_saturated: bool,
    contact_n: float,
    G: np.ndarray,
    sat_count: np.ndarray,
    tau_cmd: np.ndarray,
) -> tuple[int, int, float, float, float]:
    """ReflexMonitor.guard, one tick, from the controller's τ to the reflexes' verdict:

    1. ``with_rep``: :func:`joint_limit_torque` into ``rep``; when a joint is inside its soft
       zone it returns (-1, 0, 0, 0, 0) at once, having done nothing else: the caller adds the
       nullspace projection N·rep to τ (with numpy, as the rest of the tick's matrix products)
       and calls again with ``with_rep`` False;
    2. :func:`clip_torque`: tau_cmd ← τ within ±tau_max;
    3. :func:`point_speeds` of X_C and X_E;
    4. when enabled, :func:`reflex_scan` on q, q̇, tau_cmd, the F/T reading and the contact.

    Returns (code, index, value) as :func:`reflex_scan` (0 when nothing trips or the reflexes
    are off) and the two speeds [m/s]. ``G`` (G_SIZE,) the monitor's workspace
    (:data:`G_FIELDS`), ``sat_count`` (7,) int64 its torque timers."""
    q_min, q_max = G[_QMIN : _QMIN + 7], G[_QMAX : _QMAX + 7]
    sc = G[_SCAL : _SCAL + 7]
    if with_rep and joint_limit_torque(q, dq, q_min, q_max, sc[0], sc[1], sc[2], rep):
        return -1, 0, 0.0, 0.0, 0.0
    clip_torque(tau, G[_TMAX : _TMAX + 7], tau_cmd)
    vc, ve = point_speeds(J_E, dq, v_C)
    if sc[6] == 0.0:
        return 0, 0, 0.0, vc, ve
    code, j, lim = reflex_scan(
        q, dq, tau_cmd, ft, ft_saturated, vc, ve, contact_n, q_min, q_max,
        G[_QALLOW : _QALLOW + 7], sc[3], sc[4], G[_INVDQ : _INVDQ + 7], G[_TRIP : _TRIP + 7],
        sat_count, int(sc[5]), G[_INVFT : _INVFT + 6], G[_LIM : _LIM + 3],
        G[_PEAKS : _PEAKS + _NPEAK],
    )  # fmt: skip
    return code, j, lim, vc, ve
