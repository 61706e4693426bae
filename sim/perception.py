"""Perception: the cell's vision pipeline wired to the world, the operator and the FSM.

As in the paper (III.B): the operator mates a screw and holds it still for 3 s; the skeleton
tracker's hand keypoints give the screw position (hold detector); the GUI then says the hand can
be removed; the depth camera's point cloud around that estimate gives the screw's normal axis
and the head position, from which X_S is built. The virtual buttons are the coloured markers:
a hand resting on one presses BUTTON_GO / BUTTON_REST.

``Perception.update(t)`` is called every tick and is cheap unless a sensor is due. It returns
FSM events: ``ButtonPressed`` and detections as ``(hole, X_S, info)`` (the twin names the screw
after the nearest hole, bookkeeping only: X_S itself comes from the depth data).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from sim.control.state import Pose
from sim.fsm import Button, ButtonPressed
from sim.operator import Operator, PlaceScrew
from sim.vision.camera import CameraConfig, DepthCamera
from sim.vision.screws import ScrewDetector, ScrewDetectorConfig, ScrewNotFoundError
from sim.world import World


class VisionConfig(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    noise_scale: float = Field(1.0, ge=0.0, le=10.0, description="scales camera and tracker noise")
    camera: CameraConfig = CameraConfig(geom_groups=(0, 2))
    detector: ScrewDetectorConfig = ScrewDetectorConfig()
    frames_averaged: int = Field(3, ge=1, le=30, description="depth frames per detection")
    hold_s: float = Field(3.0, gt=0, le=10, description="hand held still this long (paper: 3 s)")
    hold_radius_m: float = Field(0.015, gt=0, le=0.1)
    tracker_noise_m: float = Field(0.008, ge=0, le=0.1, description="3D keypoint noise std")
    tracker_latency_s: float = Field(0.066, ge=0, le=1.0)
    tracker_rate_hz: float = Field(30.0, gt=0, le=120)
    button_radius_m: float = Field(0.04, gt=0, le=0.2)
    button_dwell_s: float = Field(1.0, gt=0, le=10)


class Perception:
    """Vision for the twin (see module docstring)."""

    def __init__(
        self, world: World, operator: Operator, config: VisionConfig | None = None, seed: int = 0
    ) -> None:
        self.world = world
        self.operator = operator
        self.cfg = cfg = config or VisionConfig()
        self.rng = np.random.default_rng(seed)
        cam_cfg = cfg.camera.model_copy(
            update={"noise_coeff": cfg.camera.noise_coeff * cfg.noise_scale, "seed": seed}
        )
        self.camera = (
            DepthCamera(world.model, "d435i", cam_cfg, exclude_body="camera_stand")
            if cfg.enabled
            else None
        )
        self.detector = ScrewDetector(cfg.detector)
        self._history: list[tuple[float, np.ndarray]] = []  # tracker samples (t, hand)
        self._next_track = 0.0
        self.hold_state = "idle"
        self.hold_started: float | None = None
        self.hold_countdown = 0.0
        self.detections: list[dict[str, Any]] = []
        self.last_error: str | None = None
        self.button_progress: dict[str, float] = {"GO": 0.0, "REST": 0.0}
        self._button_since: dict[str, float | None] = {"GO": None, "REST": None}
        self._button_armed = {"GO": True, "REST": True}

    # ------------------------------------------------------------------ tracker
    def _observe_hand(self, t: float) -> np.ndarray | None:
        """The simulated skeleton tracker: hand keypoint with noise and latency, at its rate."""
        cfg = self.cfg
        if t + 1e-9 < self._next_track:
            return None
        self._next_track = t + 1.0 / cfg.tracker_rate_hz
        truth = self.operator.hand.copy()
        noisy = truth + self.rng.normal(0.0, cfg.tracker_noise_m * cfg.noise_scale, 3)
        self._history.append((t, noisy))
        while self._history and self._history[0][0] < t - cfg.tracker_latency_s - 1.0:
            self._history.pop(0)
        due = [p for (ts, p) in self._history if ts <= t - cfg.tracker_latency_s]
        return due[-1] if due else None

    # ------------------------------------------------------------------ per tick
    def update(self, t: float) -> list[Any]:
        if not self.cfg.enabled:
            return []
        hand = self._observe_hand(t)
        if hand is None:
            return []
        events: list[Any] = []
        events += self._buttons(t, hand)
        det = self._hold(t, hand)
        if det is not None:
            events.append(det)
        return events

    def _hold(self, t: float, hand: np.ndarray) -> tuple[int, Pose, dict[str, Any]] | None:
        cfg = self.cfg
        if self.hold_state == "remove_hand":
            if self.operator.current is None or not isinstance(self.operator.current, PlaceScrew):
                self.hold_state = "idle"
            return None
        near_table = hand[2] < 0.15 and hand[0] < 0.8
        window = [p for (ts, p) in self._history if ts >= t - cfg.tracker_latency_s - cfg.hold_s]
        if not near_table:
            self.hold_state, self.hold_started = "idle", None
            return None
        if self.hold_started is None:
            self.hold_started = t
        centre = np.mean(
            [p for p in window if np.linalg.norm(p - hand) < 3 * cfg.hold_radius_m] or [hand],
            axis=0,
        )
        if np.linalg.norm(hand - centre) > cfg.hold_radius_m * 2:
            self.hold_started = t  # the hand moved: start counting again
        self.hold_state = "holding"
        self.hold_countdown = max(0.0, cfg.hold_s - (t - self.hold_started))
        if self.hold_countdown > 0:
            return None
        # Held still for hold_s: the mean hand keypoint gives the screw position estimate.
        samples = [p for (ts, p) in self._history if ts >= t - cfg.hold_s]
        estimate = np.mean(samples, axis=0) - np.array([0.0, 0.0, 0.012])
        self.hold_state = "remove_hand"
        self.operator.detection_ack = True
        self.hold_started = None
        return self._detect(t, estimate)

    def _detect(self, t: float, estimate: np.ndarray) -> tuple[int, Pose, dict[str, Any]] | None:
        w = self.world
        assert self.camera is not None
        dist = np.full(w.n_holes, np.inf)
        for i in range(w.n_holes):
            if w.drive.screws[i].placed:
                dist[i] = float(np.linalg.norm(w.screw_frame(i).p - estimate))
        hole = int(np.argmin(dist))
        # the operator's hand leaves before the camera looks (the GUI told them to)
        saved = w.data.mocap_pos[w.hand_mocap].copy()
        w.data.mocap_pos[w.hand_mocap] = [2.0, 0.0, 2.0]
        import mujoco

        mujoco.mj_kinematics(w.model, w.data)
        frames = [self.camera.capture(w.data, t) for _ in range(self.cfg.frames_averaged)]
        w.data.mocap_pos[w.hand_mocap] = saved
        mujoco.mj_kinematics(w.model, w.data)
        try:
            det = self.detector.detect(frames, estimate)
        except ScrewNotFoundError as exc:
            self.last_error = str(exc)
            return None
        truth = w.screw_frame(hole)
        pos_err = float(np.linalg.norm(det.X_S.p - truth.p))
        cosang = float(np.clip(det.X_S.R[:, 2] @ truth.R[:, 2], -1, 1))
        info = {
            "position": [float(x) for x in det.X_S.p],
            "normal": [float(x) for x in det.X_S.R[:, 2]],
            "skeleton_error_mm": float(np.linalg.norm(estimate - truth.p)) * 1e3,
            "detection_error_mm": pos_err * 1e3,
            "normal_error_deg": float(np.degrees(np.arccos(cosang))),
            "hole": hole,
            "t": t,
        }
        self.detections.append(info)
        return hole, det.X_S, info

    def _buttons(self, t: float, hand: np.ndarray) -> list[ButtonPressed]:
        cfg = self.cfg
        out: list[ButtonPressed] = []
        for name, marker in self.operator.markers.items():
            on = np.linalg.norm(hand[:2] - marker[:2]) < cfg.button_radius_m and hand[2] < 0.06
            if not on:
                self._button_since[name] = None
                self._button_armed[name] = True
                self.button_progress[name] = 0.0
                continue
            since = self._button_since[name]
            if since is None:
                self._button_since[name] = since = t
            self.button_progress[name] = min(1.0, (t - since) / cfg.button_dwell_s)
            if self.button_progress[name] >= 1.0 and self._button_armed[name]:
                self._button_armed[name] = False
                out.append(ButtonPressed(Button(name), "vision"))
        return out

    def status(self) -> dict[str, Any]:
        return {
            "hold_state": self.hold_state,
            "hold_countdown_s": self.hold_countdown if self.hold_state == "holding" else None,
            "detections": self.detections[-6:],
            "last_error": self.last_error,
            "buttons": dict(self.button_progress),
        }
