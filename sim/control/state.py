"""The robot's measured state as the controller sees it: one immutable sample per 1 ms tick.

Everything here is what the real Panda + ATI Mini45 would give the controller; nothing is ground
truth from the simulator (no contact forces, no applied human wrench).

Frames (see ../shared/PAPER_NOTES.md): X_B base (= MuJoCo world), X_E flange, X_T F/T sensor
(tool side), X_C the controlled point (bit tip, "TCP"). Wrenches and twists are 6-vectors
[linear (3); angular (3)]; Jacobians are (6, 7) [linear rows; angular rows], resolved in X_B.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Vec = NDArray[np.float64]


def cross3(a: Vec, b: Vec) -> Vec:
    """a × b of two 3-vectors (new array): numpy.cross's arithmetic (a₁b₂ − a₂b₁, …) in
    Python floats, without its per-call overhead (≈ 10× cheaper on 3-vectors)."""
    a0, a1, a2 = a.tolist()
    b0, b1, b2 = b.tolist()
    return np.array((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0))


def norm3(v: Vec) -> float:
    """‖v‖ of a 3-vector (an ndarray): numpy.linalg.norm's arithmetic (the square root of v·v),
    without its per-call overhead (``ndarray.dot``: the same bits as ``@``, half its cost)."""
    return math.sqrt(float(v.dot(v)))


@dataclass(frozen=True, slots=True)
class Pose:
    """A rigid pose in X_B: position ``p`` (3,) [m] and rotation ``R`` (3, 3) (columns = axes)."""

    p: Vec
    R: Vec


@dataclass(frozen=True, slots=True)
class RobotState:
    """One tick of measurements (arm only: the 7 Panda joints).

    q, dq:      joint positions [rad] and velocities [rad/s], (7,)
    tau_J:      measured link-side joint torques [N·m], (7,) (the Panda's torque sensors)
    tau_cmd:    torque commanded on the previous tick [N·m], (7,)
    M:          link-side joint-space inertia of arm + tool, (7, 7) [kg·m²]
    bias:       Coriolis/centrifugal + gravity torques C(q, dq) dq + g(q), (7,) [N·m]
    gravity:    g(q) alone, (7,) [N·m]
    X_E, X_T, X_C: poses of flange, F/T sensor and controlled point (bit tip) in X_B
    J_E, J_C:   geometric Jacobians (6, 7) of X_E and X_C, in X_B
    v_C:        twist of X_C in X_B, (6,) = J_C dq
    ft_T:       F/T sensor reading in X_T: [force (3) N, torque (3) N·m], raw: the wrench the
                tool exerts on the sensor, about the X_T origin (at rest = the tool weight)
    t:          simulation time [s]
    ft_saturated: True when any axis of the F/T reading is at the sensor's calibrated range
                (the reading is clipped there: the true wrench may be larger; sim.ft_sensor)
    """

    q: Vec
    dq: Vec
    tau_J: Vec
    tau_cmd: Vec
    M: Vec
    bias: Vec
    gravity: Vec
    X_E: Pose
    X_T: Pose
    X_C: Pose
    J_E: Vec
    J_C: Vec
    v_C: Vec
    ft_T: Vec
    t: float
    ft_saturated: bool = False
