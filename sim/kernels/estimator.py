"""Compiled per-tick body of the tool's inertial compensation (:mod:`sim.control.tool`): the
drill's COM acceleration and the gravity term with it, ``ToolCompensator.inertial_gravity``.

The other estimators (momentum observer, wrench map, tool compensation, low-pass, F_H) are in
:mod:`sim.kernels.control`: the controller's fused tick calls them, and a kernel calls only
kernels of its own module (numba's on-disk cache does not see a change in another module's
function that a cached kernel inlined). This one runs before that tick, from Python.

Frames: everything in X_B. Shapes: v_C (6,) [m/s; rad/s]; p (3,) [m]; R (3, 3) columns = axes.
"""

from __future__ import annotations

import numpy as np

from sim.kernels import jit as _jit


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
