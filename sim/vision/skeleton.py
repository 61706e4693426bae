"""3D human skeleton tracking (OpenPose BODY_25 + hands), the keypoints the hold detector reads.

Paper, Sec. III.B: "the operator is asked to wait three seconds while holding the screw. During
this interval, the position of the screw is identified from the estimated 3D human skeleton points
using the online OpenPose algorithm. Next, the GUI gives visual feedback stating that the hand of
the user can be removed from the screw."

Frames and units: every keypoint is a point in X_B [m]; times in s. Shapes: body (25, 3), hand
(21, 3), confidences (25,) / (21,) in [0, 1]; a keypoint that was not detected is NaN.

* :data:`BODY_25`, :data:`HAND_21`: OpenPose keypoint names in output order.
* :class:`SimulatedTracker`: ground truth (from the simulated operator) → keypoints with Gaussian
  noise σ (default 8 mm, a 3D OpenPose + depth setup), a fixed latency (ring buffer), a frame
  rate and missed detections; seeded.
* the 3-second hold on these keypoints: :mod:`sim.vision.hold`.

Hand model (:func:`hand_keypoints`): hand frame x = from the wrist toward the fingers, z = palm
normal (out of the palm), y = z × x; the thumb is on −y for the right hand, +y for the left.
``open`` = 1 is a flat hand, 0 a pinch whose thumb and index tips meet (1 cm apart, a screw head)
at :data:`PINCH_IN_HAND` — :func:`pinch_point` / :func:`wrist_for_pinch` convert.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, cast

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from sim.control.state import cross3, norm3

Vec = NDArray[np.float64]

BODY_25: tuple[str, ...] = (
    "Nose", "Neck", "RShoulder", "RElbow", "RWrist", "LShoulder", "LElbow", "LWrist", "MidHip",
    "RHip", "RKnee", "RAnkle", "LHip", "LKnee", "LAnkle", "REye", "LEye", "REar", "LEar",
    "LBigToe", "LSmallToe", "LHeel", "RBigToe", "RSmallToe", "RHeel",
)  # fmt: skip
_FINGERS = ("Index", "Middle", "Ring", "Pinky")
HAND_21: tuple[str, ...] = (
    "Wrist", "Thumb1CMC", "Thumb2Knuckles", "Thumb3IP", "Thumb4FingerTip",
    *(f"{f}{j}" for f in _FINGERS for j in ("1Knuckles", "2PIP", "3DIP", "4FingerTip")),
)  # fmt: skip
BODY = {name: i for i, name in enumerate(BODY_25)}
HAND = {name: i for i, name in enumerate(HAND_21)}
THUMB_TIP, INDEX_TIP = HAND["Thumb4FingerTip"], HAND["Index4FingerTip"]
PALM = (0, 5, 9, 13, 17)  # wrist and the four finger knuckles (MCP)

# Right hand, hand frame [m]: flat (open = 1) and pinching (open = 0).
_HAND_OPEN = np.array([
    [0.0, 0.0, 0.0],
    [0.025, -0.022, 0.006], [0.045, -0.042, 0.007], [0.065, -0.058, 0.007], [0.085, -0.068, 0.007],
    [0.085, -0.025, 0.0], [0.125, -0.028, 0.0], [0.150, -0.030, 0.0], [0.170, -0.031, 0.0],
    [0.088, -0.005, 0.0], [0.133, -0.005, 0.0], [0.161, -0.005, 0.0], [0.183, -0.005, 0.0],
    [0.083, 0.014, 0.0], [0.125, 0.016, 0.0], [0.151, 0.017, 0.0], [0.172, 0.018, 0.0],
    [0.076, 0.031, 0.0], [0.109, 0.035, 0.0], [0.129, 0.037, 0.0], [0.147, 0.039, 0.0],
])  # fmt: skip
PINCH_IN_HAND: Vec = np.array([0.105, -0.045, 0.045])
"""Pinch point (between thumb and index tips at open = 0) in the right-hand frame [m]."""
_HAND_PINCH = np.array([
    [0.0, 0.0, 0.0],
    [0.025, -0.022, 0.015], [0.050, -0.045, 0.030], [0.080, -0.055, 0.040], [0.105, -0.050, 0.045],
    [0.085, -0.025, 0.005], [0.120, -0.030, 0.025], [0.120, -0.038, 0.045], [0.105, -0.040, 0.045],
    [0.088, -0.005, 0.005], [0.115, -0.005, 0.040], [0.095, -0.005, 0.055], [0.075, -0.005, 0.050],
    [0.083, 0.014, 0.005], [0.108, 0.015, 0.038], [0.090, 0.016, 0.050], [0.072, 0.017, 0.045],
    [0.076, 0.031, 0.005], [0.098, 0.033, 0.032], [0.083, 0.034, 0.042], [0.068, 0.035, 0.038],
])  # fmt: skip
_BODY_REST = np.array([  # (forward, left, up) from MidHip [m], arms hanging
    [0.09, 0.0, 0.66], [0.0, 0.0, 0.50], [0.0, -0.18, 0.48], [0.0, -0.20, 0.18],
    [0.05, -0.20, -0.08], [0.0, 0.18, 0.48], [0.0, 0.20, 0.18], [0.05, 0.20, -0.08],
    [0.0, 0.0, 0.0], [0.0, -0.10, 0.0], [0.02, -0.10, -0.45], [0.0, -0.10, -0.88],
    [0.0, 0.10, 0.0], [0.02, 0.10, -0.45], [0.0, 0.10, -0.88], [0.08, -0.035, 0.70],
    [0.08, 0.035, 0.70], [0.0, -0.075, 0.68], [0.0, 0.075, 0.68], [0.18, 0.12, -0.93],
    [0.16, 0.16, -0.93], [-0.04, 0.10, -0.92], [0.18, -0.12, -0.93], [0.16, -0.16, -0.93],
    [-0.04, -0.10, -0.92],
])  # fmt: skip
_UPPER_ARM, _FOREARM = 0.30, 0.28

Side = Literal["right", "left"]


@dataclass(frozen=True, slots=True)
class HandTruth:
    """Ground-truth hand: wrist (3,) [m, X_B], palm normal (3,) out of the palm, openness in
    [0, 1] (0 = pinch, 1 = flat), fingers (3,) wrist→fingers direction (None: the body's
    facing direction made orthogonal to the palm normal)."""

    wrist: Vec
    palm_normal: Vec
    open: float = 1.0
    fingers: Vec | None = None


@dataclass(frozen=True, slots=True)
class OperatorTruth:
    """Ground-truth operator: root = MidHip (3,) [m, X_B], facing (3,) (horizontal), hands."""

    root: Vec
    facing: Vec
    right: HandTruth | None = None
    left: HandTruth | None = None


TruthProvider = Callable[[float], OperatorTruth | None]
"""Returns the operator's ground truth at simulation time t (None: nobody in view)."""


def hand_frame(hand: HandTruth, facing: Vec | None = None) -> Vec:
    """Rotation (3, 3) of the hand frame in X_B: columns x (fingers), y = z × x, z (palm normal)."""
    z = np.asarray(hand.palm_normal, dtype=np.float64)
    z = z / norm3(z)
    for ref in (hand.fingers, facing, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0])):
        if ref is None:
            continue
        x = np.asarray(ref, dtype=np.float64) - (np.asarray(ref) @ z) * z
        if norm3(x) > 1e-6:
            break
    x = x / norm3(x)
    return np.column_stack([x, cross3(z, x), z])


def _mirror(side: Side) -> Vec:
    return np.array([1.0, 1.0 if side == "right" else -1.0, 1.0])


def hand_keypoints(hand: HandTruth, side: Side = "right", facing: Vec | None = None) -> Vec:
    """True 21 hand keypoints (21, 3) in X_B (OpenPose order)."""
    a = float(np.clip(hand.open, 0.0, 1.0))
    local = (a * _HAND_OPEN + (1.0 - a) * _HAND_PINCH) * _mirror(side)
    return np.asarray(hand.wrist, dtype=np.float64) + local @ hand_frame(hand, facing).T


def pinch_point(hand: HandTruth, side: Side = "right", facing: Vec | None = None) -> Vec:
    """Midpoint (3,) of the true thumb and index fingertips (the held screw at open = 0)."""
    kp = hand_keypoints(hand, side, facing)
    return cast("NDArray[np.float64]", 0.5 * (kp[THUMB_TIP] + kp[INDEX_TIP]))


def pinch_offset(palm_normal: Vec, fingers: Vec, side: Side = "right") -> Vec:
    """Wrist → pinch point (3,) of a closed hand (open = 0) in X_B, for its orientation."""
    R = hand_frame(HandTruth(np.zeros(3), np.asarray(palm_normal), 0.0, np.asarray(fingers)))
    return cast("NDArray[np.float64]", R @ (PINCH_IN_HAND * _mirror(side)))


def wrist_for_pinch(pinch: Vec, palm_normal: Vec, fingers: Vec, side: Side = "right") -> Vec:
    """Wrist position (3,) that puts a closed hand's (open = 0) pinch point at ``pinch``."""
    return np.asarray(pinch, dtype=np.float64) - pinch_offset(palm_normal, fingers, side)


def body_keypoints(op: OperatorTruth) -> Vec:
    """True BODY_25 keypoints (25, 3) in X_B; arms reach the hands given (2-link IK)."""
    up = np.array([0.0, 0.0, 1.0])
    f = np.asarray(op.facing, dtype=np.float64) - (np.asarray(op.facing) @ up) * up
    f = f / norm3(f) if norm3(f) > 1e-9 else np.array([1.0, 0.0, 0.0])
    left = cross3(up, f)
    kp = np.asarray(op.root, dtype=np.float64) + _BODY_REST @ np.stack([f, left, up])
    for hand, (s, e, w), out in (
        (op.right, (2, 3, 4), -left),
        (op.left, (5, 6, 7), left),
    ):
        if hand is None:
            continue
        S, W = kp[s], np.asarray(hand.wrist, dtype=np.float64)
        kp[w], kp[e] = W, _elbow(S, W, hint=-up + 0.5 * out)
    return cast("NDArray[np.float64]", kp)


def _elbow(S: Vec, W: Vec, hint: Vec) -> Vec:
    """Elbow of a 2-link arm (upper arm, forearm) from shoulder S to wrist W, bent toward hint."""
    D = float(norm3(W - S))
    u = (W - S) / max(D, 1e-9)
    Dc = float(np.clip(D, abs(_UPPER_ARM - _FOREARM) + 1e-3, _UPPER_ARM + _FOREARM - 1e-6))
    cos_a = (_UPPER_ARM**2 + Dc**2 - _FOREARM**2) / (2.0 * _UPPER_ARM * Dc)
    v = hint - (hint @ u) * u
    v = v / norm3(v) if norm3(v) > 1e-9 else np.zeros(3)
    return cast(
        "NDArray[np.float64]", S + _UPPER_ARM * (cos_a * u + np.sqrt(max(0.0, 1.0 - cos_a**2)) * v)
    )


@dataclass(frozen=True, slots=True)
class SkeletonFrame:
    """One tracker output. t: when it is available; t_capture: the instant it shows [s].

    body (25, 3), body_conf (25,); right/left (21, 3) or None when that hand was not detected;
    right_conf/left_conf (21,) or None. Points in X_B [m].
    """

    t: float
    t_capture: float
    body: Vec
    body_conf: Vec
    right: Vec | None
    right_conf: Vec | None
    left: Vec | None
    left_conf: Vec | None

    def hand(self, side: Side) -> Vec | None:
        return self.right if side == "right" else self.left

    def hands(self) -> list[Vec]:
        """The detected hands (each (21, 3))."""
        return [h for h in (self.right, self.left) if h is not None]


class PoseTracker(Protocol):
    """A 3D skeleton tracker polled by the simulation loop."""

    def observe(self, t: float) -> SkeletonFrame | None:
        """The frame that became available at time t, or None (none new)."""
        ...


class TrackerConfig(BaseModel):
    """Simulated OpenPose + depth: rate, latency, noise and misses."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    fps: float = Field(15.0, gt=0.0, le=120.0, description="frame rate [Hz]")
    latency: float = Field(0.066, ge=0.0, le=2.0, description="capture → output delay [s]")
    sigma: float = Field(0.008, ge=0.0, description="hand keypoint noise σ per axis [m]")
    sigma_body: float = Field(0.015, ge=0.0, description="body keypoint noise σ per axis [m]")
    miss_rate: float = Field(0.03, ge=0.0, le=1.0, description="P(a hand is not detected)")
    confidence: float = Field(0.8, gt=0.0, le=1.0, description="mean keypoint confidence")
    seed: int | None = Field(0, description="noise seed")


class SimulatedTracker:
    """:class:`PoseTracker` on ground truth: frames captured at k/fps, output latency later.

    Call :meth:`observe` at every simulation step (at least at the frame rate): each call stores
    the current truth in a ring buffer; a frame uses the latest truth at or before its capture
    instant (zero-order hold at the call rate).
    """

    def __init__(self, provider: TruthProvider, config: TrackerConfig | None = None) -> None:
        self.provider = provider
        self.config = config or TrackerConfig()
        self._rng = np.random.default_rng(self.config.seed)
        self._buffer: deque[tuple[float, OperatorTruth | None]] = deque()
        self._last_k = -1

    def observe(self, t: float) -> SkeletonFrame | None:
        cfg = self.config
        self._buffer.append((t, self.provider(t)))
        k = int(np.floor((t - cfg.latency) * cfg.fps + 1e-9))
        if k < 0 or k <= self._last_k:
            return None
        self._last_k = k
        t_cap = k / cfg.fps
        while len(self._buffer) > 1 and self._buffer[1][0] <= t_cap + 1e-9:
            self._buffer.popleft()  # keep the latest sample at or before t_cap
        truth = self._buffer[0][1]
        if truth is None:
            return None
        return self._frame(t, t_cap, truth)

    def _frame(self, t: float, t_cap: float, op: OperatorTruth) -> SkeletonFrame:
        cfg, rng = self.config, self._rng
        body = body_keypoints(op) + cfg.sigma_body * rng.standard_normal((25, 3))
        hands: dict[str, tuple[Vec | None, Vec | None]] = {}
        for side, hand in (("right", op.right), ("left", op.left)):
            if hand is None or rng.random() < cfg.miss_rate:
                hands[side] = (None, None)
                continue
            kp = hand_keypoints(hand, side, op.facing)  # type: ignore[arg-type]
            hands[side] = (kp + cfg.sigma * rng.standard_normal(kp.shape), self._conf(21))
        return SkeletonFrame(t, t_cap, body, self._conf(25), *hands["right"], *hands["left"])

    def _conf(self, n: int) -> Vec:
        return np.clip(self.config.confidence + 0.08 * self._rng.standard_normal(n), 0.05, 1.0)
