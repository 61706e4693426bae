"""Rotations for the compiled kernels, as MuJoCo computes them.

``mat2quat`` follows ``mju_mat2Quat`` (Shepperd's branch on the largest component, then
normalised), ``quat2rotvec`` ``mju_quat2Vel`` with dt = 1 (axis·angle the short way round,
|angle| ≤ π), ``rotvec2mat`` the exponential map through ``mju_quat2Mat``;
tests/sim/test_kernels.py checks each against MuJoCo's. R (3, 3) columns = axes; quaternions
[w, x, y, z].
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
