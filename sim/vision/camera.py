"""Simulated Intel RealSense D435i: depth (+ registered colour) by MuJoCo ray casting.

Frames and conventions
----------------------
* X_B is the MuJoCo world frame. Poses are :class:`sim.control.state.Pose` (p (3,) [m], R (3, 3)).
* A MuJoCo camera looks along its **−z** axis with **+y up** in the image and +x to the right
  (``data.cam_xmat`` columns are these axes in X_B). Vision code uses the **optical**
  (OpenCV/RealSense) frame X_O (O: optical; X_C is the bit tip) instead: +x right, **+y
  down**, **+z forward** (the viewing direction). Hence ``R_B_O = cam_xmat @ R_MJ_TO_OPTICAL``
  with ``R_MJ_TO_OPTICAL = diag(1, −1, −1)`` (its own inverse). Only the pose of the named
  MuJoCo camera is used; its ``fovy`` is ignored: the field of view is the D435i's
  (:class:`CameraIntrinsics`).
* Pixels (u, v): u = column (→ right), v = row (↓ down), pixel centres at integer coordinates.
  Pinhole model: u = fx·x/z + cx, v = fy·y/z + cy with (x, y, z) in X_O.
* Depth images hold the **z-depth** along the optical axis [m] (like RealSense, not the ray
  length), shape (H, W), float64; 0 = invalid (no return, out of range or dropped out).

Rays are precomputed in X_O with z = 1, so the distance ``mj_multiRay`` returns (in units of the
ray vector) is the z-depth itself. One ``mj_multiRay`` call per frame, or per burst of frames
of a still scene (:meth:`DepthCamera.capture_burst`).

Noise model of an active stereo camera (depth RMS error grows with z²):
σ(z) = c·z² (``noise_coeff`` c [1/m]; the D435i spec "< 2 % at 2 m" means c < 0.01; the default
0.004 is subpixel 0.08 / (f 430 px · baseline 50 mm), i.e. 0.8 % at 2 m, 2.6 mm at 0.8 m), then
quantisation to ``depth_unit`` (1 mm), dropouts at depth edges (pixels next to a jump larger than
``edge_jump``, with probability ``edge_dropout``) and random dropouts (``dropout_rate``). All
randomness comes from one seeded ``numpy.random.Generator``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass

import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from sim.control.state import Pose

Vec = NDArray[np.float64]
R_MJ_TO_OPTICAL: Vec = np.diag([1.0, -1.0, -1.0])
"""Rotation between the MuJoCo camera frame and the optical frame (its own inverse)."""
_DEFAULT_GEOM_RGBA = np.array([0.5, 0.5, 0.5, 1.0], dtype=np.float32)


class CameraConfig(BaseModel):
    """D435i depth stream settings (defaults: the native 424×240 mode at 15 Hz)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    width: int = Field(424, ge=8, le=1280, description="image columns [px]")
    height: int = Field(240, ge=8, le=800, description="image rows [px]")
    hfov_deg: float = Field(87.0, gt=10.0, lt=170.0, description="horizontal field of view [deg]")
    vfov_deg: float = Field(58.0, gt=10.0, lt=170.0, description="vertical field of view [deg]")
    fps: float = Field(15.0, gt=0.0, le=90.0, description="frame rate [Hz]")
    min_depth: float = Field(0.16, ge=0.0, description="closest valid z [m] (D435i min-Z)")
    max_depth: float = Field(6.0, gt=0.0, description="farthest valid z [m]")
    noise_coeff: float = Field(
        0.004, ge=0.0, le=0.01, description="c [1/m] of σ(z) = c·z²; ≤ 0.01: < 2 % at 2 m"
    )
    depth_unit: float = Field(0.001, ge=0.0, description="depth quantisation [m]; 0 = off")
    dropout_rate: float = Field(0.01, ge=0.0, le=1.0, description="random invalid pixels")
    edge_jump: float = Field(0.02, gt=0.0, description="depth jump that makes an edge [m]")
    edge_dropout: float = Field(0.5, ge=0.0, le=1.0, description="P(invalid) at a depth edge")
    geom_groups: tuple[int, ...] = Field(
        (0, 1, 2), description="geom groups the camera sees (leave the robot's group out)"
    )
    ambient: float = Field(0.35, ge=0.0, le=1.0, description="ambient share of the shading")
    seed: int | None = Field(0, description="seed of the noise generator")

    @field_validator("geom_groups")
    @classmethod
    def _groups_in_range(cls, v: tuple[int, ...]) -> tuple[int, ...]:
        if any(g < 0 or g > 5 for g in v):
            raise ValueError("MuJoCo geom groups are 0..5")
        return v

    @property
    def noiseless(self) -> CameraConfig:
        """The same camera with every noise source off (ground-truth depth)."""
        return self.model_copy(
            update={"noise_coeff": 0.0, "depth_unit": 0.0, "dropout_rate": 0.0, "edge_dropout": 0.0}
        )


@dataclass(frozen=True, slots=True)
class CameraIntrinsics:
    """Pinhole intrinsics of an image (or of a window of one) [px]."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @classmethod
    def from_fov(
        cls, width: int, height: int, hfov_deg: float = 87.0, vfov_deg: float = 58.0
    ) -> CameraIntrinsics:
        """Focal lengths from the field of view (image edges at ±FOV/2), principal point centred."""
        fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
        fy = 0.5 * height / math.tan(math.radians(vfov_deg) / 2.0)
        return cls(width, height, fx, fy, (width - 1) / 2.0, (height - 1) / 2.0)

    @classmethod
    def from_config(cls, cfg: CameraConfig) -> CameraIntrinsics:
        return cls.from_fov(cfg.width, cfg.height, cfg.hfov_deg, cfg.vfov_deg)

    def crop(self, u0: int, v0: int, width: int, height: int) -> CameraIntrinsics:
        """Intrinsics of the window whose top-left pixel is (u0, v0) of this image."""
        return CameraIntrinsics(width, height, self.fx, self.fy, self.cx - u0, self.cy - v0)

    def rays(self) -> Vec:
        """Ray directions in X_O with z = 1, shape (H, W, 3), read-only (computed once per
        intrinsics and shared: a 1280 × 720 image's are 22 MB, and every camera of every twin
        and every frame's point cloud asks for them)."""
        return _rays(self)

    def ray_norms(self) -> Vec:
        """‖ray‖ per pixel (H·W,), read-only (shared as :meth:`rays`)."""
        return _ray_norms(self)

    def project(self, points_O: Vec) -> Vec:
        """Pixel coordinates (N, 2) [u, v] of points (N, 3) in X_O (z > 0)."""
        p = np.atleast_2d(points_O)
        return np.stack(
            [self.fx * p[:, 0] / p[:, 2] + self.cx, self.fy * p[:, 1] / p[:, 2] + self.cy], 1
        )

    def deproject(self, depth: Vec) -> Vec:
        """Points in X_O (H, W, 3) from a z-depth image (H, W); invalid pixels (0) give NaN."""
        z = np.where(depth > 0.0, depth, np.nan)
        return self.rays() * z[..., None]


#: intrinsics whose rays are kept: a cell's two full images (~42 MB together) and the last few
#: detection windows (small), so that a window never pushes a full image out
_RAY_CACHE = 16


@functools.lru_cache(maxsize=_RAY_CACHE)
def _rays(K: CameraIntrinsics) -> Vec:
    u = (np.arange(K.width) - K.cx) / K.fx
    v = (np.arange(K.height) - K.cy) / K.fy
    uu, vv = np.meshgrid(u, v)
    rays = np.stack([uu, vv, np.ones_like(uu)], axis=-1)
    rays.setflags(write=False)
    return rays


@functools.lru_cache(maxsize=_RAY_CACHE)
def _ray_norms(K: CameraIntrinsics) -> Vec:
    norms: Vec = np.linalg.norm(_rays(K).reshape(-1, 3), axis=1)
    norms.setflags(write=False)
    return norms


@dataclass(frozen=True, slots=True)
class DepthFrame:
    """One captured frame (or a window of one).

    depth:   (H, W) z-depth [m], 0 = invalid (noise applied as configured)
    geom_id: (H, W) int32 id of the geom each ray hit (noise free), −1 = none
    rgb:     (H, W, 3) uint8 colour registered to depth (geom colour, Lambert-shaded)
    intrinsics: of this image (a window's principal point is shifted)
    X_BO:    pose of the optical frame X_O in X_B
    t:       capture time [s]
    """

    depth: Vec
    geom_id: NDArray[np.int32]
    rgb: NDArray[np.uint8]
    intrinsics: CameraIntrinsics
    X_BO: Pose
    t: float


def camera_pose(model: mujoco.MjModel, data: mujoco.MjData, camera_id: int) -> Pose:
    """Pose of the optical frame X_O of MuJoCo camera ``camera_id`` in X_B (needs mj_kinematics)."""
    del model
    R_mj = np.asarray(data.cam_xmat[camera_id], dtype=np.float64).reshape(3, 3)
    return Pose(p=np.array(data.cam_xpos[camera_id], dtype=np.float64), R=R_mj @ R_MJ_TO_OPTICAL)


def organized_cloud(frame: DepthFrame) -> Vec:
    """Organized point cloud (H, W, 3) in X_B; invalid pixels are NaN."""
    pts_O = frame.intrinsics.deproject(frame.depth)
    return pts_O @ frame.X_BO.R.T + frame.X_BO.p


def point_cloud(frame: DepthFrame) -> Vec:
    """Valid points (N, 3) in X_B of a depth frame."""
    pts = organized_cloud(frame).reshape(-1, 3)
    return pts[frame.depth.reshape(-1) > 0.0]


def temporal_mean(frames: Sequence[DepthFrame]) -> DepthFrame:
    """Per-pixel mean of the valid depths of frames of one static view (a temporal filter).

    The frames must share intrinsics and pose; a pixel valid in none stays 0. Colour and geom ids
    come from the last frame. Noise falls as 1/√(number of valid samples).
    """
    if not frames:
        raise ValueError("no frames")
    last = frames[-1]
    for f in frames:
        if f.intrinsics != last.intrinsics or not np.allclose(f.X_BO.p, last.X_BO.p):
            raise ValueError("temporal_mean needs frames of one view (same window and pose)")
    stack = np.stack([f.depth for f in frames])
    count = np.sum(stack > 0.0, axis=0)
    depth = np.where(count > 0, stack.sum(axis=0) / np.maximum(count, 1), 0.0)
    return DepthFrame(depth, last.geom_id, last.rgb, last.intrinsics, last.X_BO, last.t)


class DepthCamera:
    """Ray-cast depth camera at the MuJoCo camera ``camera_name``.

    ``exclude_body`` (name or id) is passed to ``mj_multiRay`` as ``bodyexclude`` (one body only);
    to hide a whole robot put its geoms in a group that ``config.geom_groups`` leaves out.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        camera_name: str,
        config: CameraConfig | None = None,
        exclude_body: str | int | None = None,
    ) -> None:
        self.model = model
        self.config = config or CameraConfig()
        self.camera_id = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, camera_name)
        if self.camera_id < 0:
            raise ValueError(f"no camera named {camera_name!r} in the model")
        if isinstance(exclude_body, str):
            bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, exclude_body)
            if bid < 0:
                raise ValueError(f"no body named {exclude_body!r} in the model")
            self._exclude_body = bid
        else:
            self._exclude_body = -1 if exclude_body is None else int(exclude_body)
        self.intrinsics = CameraIntrinsics.from_config(self.config)
        self._rays_O = self.intrinsics.rays()  # (H, W, 3), z = 1
        self._rays_flat = self._rays_O.reshape(-1, 3)
        self._ray_norms = self.intrinsics.ray_norms()
        self._cutoff = self.config.max_depth * float(self._ray_norms.max())
        self._groups = np.zeros(6, dtype=np.uint8)
        self._groups[list(self.config.geom_groups)] = 1
        self._rng = np.random.default_rng(self.config.seed)
        self._next_t: float | None = None
        self._colours = _geom_colours(model).astype(np.float32)  # (ngeom, 3) in [0, 1]

    @property
    def period(self) -> float:
        return 1.0 / self.config.fps

    def due(self, t: float) -> bool:
        """True once per frame period: call at every step, capture when it says so."""
        if self._next_t is not None and t < self._next_t - 1e-9:
            return False
        nxt = t if self._next_t is None else self._next_t
        while nxt <= t + 1e-9:
            nxt += self.period
        self._next_t = nxt
        return True

    def pose(self, data: mujoco.MjData) -> Pose:
        """Pose of the optical frame X_O in X_B."""
        return camera_pose(self.model, data, self.camera_id)

    def window_around(
        self, data: mujoco.MjData, point_B: Vec, radius: float
    ) -> tuple[int, int, int, int] | None:
        """Pixel window (u0, v0, w, h) covering a sphere (centre in X_B, radius [m]): the image
        of its bounding cube, clipped to the image; None if it is not in front of the camera."""
        X = self.pose(data)
        c = X.R.T @ (np.asarray(point_B, dtype=np.float64) - X.p)
        corners = c + radius * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        if np.any(corners[:, 2] <= 1e-3):
            return None
        K = self.intrinsics
        uv = K.project(corners)
        u0, u1 = max(0, math.floor(uv[:, 0].min())), min(K.width, math.ceil(uv[:, 0].max()) + 1)
        v0, v1 = max(0, math.floor(uv[:, 1].min())), min(K.height, math.ceil(uv[:, 1].max()) + 1)
        if u1 <= u0 or v1 <= v0:
            return None
        return u0, v0, u1 - u0, v1 - v0

    def capture(
        self,
        data: mujoco.MjData,
        t: float | None = None,
        window: tuple[int, int, int, int] | None = None,
        colour: bool = True,
    ) -> DepthFrame:
        """Ray-cast one frame (or the pixel window (u0, v0, w, h)); ``data`` must be forwarded.

        ``t`` defaults to ``data.time``; ``colour=False`` skips the colour image (left black).
        """
        return self.capture_burst(data, 1, t, window, colour)[0]

    def capture_burst(
        self,
        data: mujoco.MjData,
        n: int,
        t: float | None = None,
        window: tuple[int, int, int, int] | None = None,
        colour: bool = True,
    ) -> list[DepthFrame]:
        """``n`` frames of the scene as ``data`` holds it, as ``n`` calls of :meth:`capture`
        give them: each with its own sensor noise, drawn in the same order, from one ray cast
        (the scene does not move between them, so the rays hit the same geometry). The frames
        share their geom ids, colour image, intrinsics and pose (read them, never write them).
        """
        if n < 1:
            raise ValueError(f"n must be >= 1, got {n}")
        cfg = self.config
        if window is None:
            u0, v0, w, h = 0, 0, self.intrinsics.width, self.intrinsics.height
        else:
            u0, v0, w, h = window
            if u0 < 0 or v0 < 0 or w <= 0 or h <= 0:
                raise ValueError(f"bad window {window}")
            if u0 + w > self.intrinsics.width or v0 + h > self.intrinsics.height:
                raise ValueError(f"window {window} outside the image")
        if window is None:
            rays_O, norms = self._rays_flat, self._ray_norms
        else:
            rays_O = self._rays_O[v0 : v0 + h, u0 : u0 + w].reshape(-1, 3)
            norms = np.linalg.norm(rays_O, axis=1)
        X = self.pose(data)
        vec = np.ascontiguousarray(rays_O @ X.R.T)
        nray = rays_O.shape[0]
        geom_id = np.empty(nray, dtype=np.int32)
        dist = np.empty(nray, dtype=np.float64)
        normal = np.empty((nray, 3), dtype=np.float64) if colour else None
        mujoco.mj_multiRay(
            self.model, data, X.p, vec.reshape(-1), self._groups, 1, self._exclude_body,
            geom_id, dist, None if normal is None else normal.reshape(-1), nray, self._cutoff,
        )  # fmt: skip
        hit = (geom_id >= 0) & (dist >= cfg.min_depth) & (dist <= cfg.max_depth)
        depth = np.where(hit, dist, 0.0).reshape(h, w)
        geom_id = np.where(hit, geom_id, -1).astype(np.int32)
        if normal is not None:
            cos = (np.abs(np.einsum("ij,ij->i", normal, vec)) / norms).astype(np.float32)
            rgb = self._shade(geom_id, cos).reshape(h, w, 3)
        else:
            rgb = np.zeros((h, w, 3), dtype=np.uint8)
        K = self.intrinsics if window is None else self.intrinsics.crop(u0, v0, w, h)
        ids = geom_id.reshape(h, w)
        t_f = float(data.time if t is None else t)
        return [DepthFrame(self._noisy(depth), ids, rgb, K, X, t_f) for _ in range(n)]

    def _shade(self, geom_id: NDArray[np.int32], cos: Vec) -> NDArray[np.uint8]:
        """Lambert shading with the light at the camera: I = a + (1 − a)·|n·d̂|, (N,) → (N, 3)."""
        a = np.float32(self.config.ambient)
        shade = (a + (1 - a) * cos) * np.float32(255.0)
        col = self._colours[np.maximum(geom_id, 0)] * shade[:, None]
        col[geom_id < 0] = 0.0
        return np.clip(col + 0.5, 0, 255).astype(np.uint8)

    def _noisy(self, depth: Vec) -> Vec:
        cfg = self.config
        valid = depth > 0.0
        out = depth.copy()
        if cfg.noise_coeff > 0.0:
            out += cfg.noise_coeff * depth**2 * self._rng.standard_normal(depth.shape)
        if cfg.depth_unit > 0.0:
            out = np.rint(out / cfg.depth_unit) * cfg.depth_unit
        if cfg.edge_dropout > 0.0:
            edge = _depth_edges(depth, cfg.edge_jump)
            valid &= ~(edge & (self._rng.random(depth.shape) < cfg.edge_dropout))
        if cfg.dropout_rate > 0.0:
            valid &= self._rng.random(depth.shape) >= cfg.dropout_rate
        valid &= out > 0.0
        return np.where(valid, out, 0.0)


def _depth_edges(depth: Vec, jump: float) -> NDArray[np.bool_]:
    """Pixels with a 4-neighbour more than ``jump`` [m] away in depth (or next to no return)."""
    z = np.where(depth > 0.0, depth, 1e6)
    edge = np.zeros(depth.shape, dtype=bool)
    dx = np.abs(np.diff(z, axis=1)) > jump
    dy = np.abs(np.diff(z, axis=0)) > jump
    edge[:, 1:] |= dx
    edge[:, :-1] |= dx
    edge[1:, :] |= dy
    edge[:-1, :] |= dy
    return edge & (depth > 0.0)


def _geom_colours(model: mujoco.MjModel) -> Vec:
    """RGB in [0, 1] per geom as MuJoCo draws it: an explicit geom rgba wins over the material."""
    rgba = np.array(model.geom_rgba, dtype=np.float64)
    mat = np.asarray(model.geom_matid)
    is_default = np.isclose(model.geom_rgba, _DEFAULT_GEOM_RGBA).all(axis=1)  # as allclose
    from_mat = (mat >= 0) & is_default
    rgba[from_mat] = model.mat_rgba[mat[from_mat]]
    return rgba[:, :3]
