"""Screw pose X_S from depth data: table plane → normal z, screw head top → origin.

The skeleton hold (:mod:`sim.vision.skeleton`) gives a rough screw position (a few mm to cm off);
this module refines it from the depth camera and adds the axis the paper takes from the point
cloud (Sec. III.B: "a camera detects the normal axis (z) of the screw through the 3D point cloud
method ... the new frame X_S is defined on top of the screw assigning the other axes (y and x)
arbitrarily").

Algorithm (per call, on one or more :class:`~sim.vision.camera.DepthFrame` of the same scene):

1. Crop the organized clouds (in X_B) to a sphere of ``crop_radius`` around the estimate.
2. Fit the table plane: RANSAC on 3 points, then iterative SVD refits on the inliers with a
   tolerance from the residuals' MAD (robust σ̂); the normal n is oriented toward the camera.
3. Height above the plane per pixel, median-filtered in the image (edge-preserving, noise ÷ ~2.4),
   threshold ``min_height`` → connected components (OpenCV); the blob nearest the estimate is the
   screw (head + visible shank). The plane is refitted without the blob's surroundings.
4. Head top = blob pixels whose filtered height is within a band of the top height H. Their
   *rays* are intersected with the plane at height H (the depth noise then moves nothing
   sideways) and the centroid of these points is the head top centre.

X_S: origin at the head top centre, z = n (out of the surface), x = ``x_ref`` projected on the
plane (world x by default), y = z × x. Units: m. Shapes: points (N, 3), images (H, W).

The head must cover a few tens of pixels for millimetre accuracy: at 0.8 m a 10 mm head is ~3 px
wide in the 424×240 default stream, ~8 px at 1280×720. Use a 1280×720 camera and capture only a
window around the estimate (:meth:`DepthCamera.window_around`), as :func:`locate_screw` does.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.control.state import Pose
from sim.vision.camera import DepthCamera, DepthFrame, organized_cloud

Vec = NDArray[np.float64]


class ScrewDetectorConfig(BaseModel):
    """Geometry of an M6 socket head cap screw (ISO 4762: head Ø10 × 6 mm) and tolerances."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    crop_radius: float = Field(0.06, gt=0.005, le=0.5, description="crop sphere radius [m]")
    head_radius: float = Field(0.005, gt=0.0, description="screw head radius [m]")
    head_height: float = Field(0.006, gt=0.0, description="screw head height [m]")
    shank_radius: float = Field(0.003, gt=0.0, description="screw shank radius [m]")
    search_radius: float = Field(0.003, gt=0.0, description="model fit search half-width [m]")
    min_height: float = Field(0.003, gt=0.0, description="blob threshold above the plane [m]")
    max_height: float = Field(0.06, gt=0.0, description="taller is not a screw (a hand) [m]")
    max_offset: float = Field(0.03, gt=0.0, description="max blob distance to the estimate [m]")
    ransac_iters: int = Field(200, ge=10, description="RANSAC plane hypotheses")
    plane_tol: float = Field(0.005, gt=0.0, description="initial RANSAC inlier tolerance [m]")
    refine_sigmas: float = Field(2.5, gt=0.5, description="refit tolerance in units of σ̂")
    top_band_sigmas: float = Field(2.5, gt=0.5, description="head-top band in units of σ̂_f")
    min_top_band: float = Field(0.001, gt=0.0, description="narrowest head-top band [m]")
    median_ksize: int = Field(3, description="median filter aperture (3 or 5) [px]")
    min_plane_points: int = Field(60, ge=3, description="fewest plane points")
    min_head_pixels: int = Field(5, ge=1, description="fewest head-top pixels")
    x_ref: tuple[float, float, float] = Field((1.0, 0.0, 0.0), description="x axis hint in X_B")
    seed: int = Field(0, description="RANSAC seed")

    @model_validator(mode="after")
    def _check(self) -> ScrewDetectorConfig:
        if self.median_ksize not in (1, 3, 5):
            raise ValueError("median_ksize must be 1, 3 or 5")
        if self.max_height <= self.min_height:
            raise ValueError("max_height must exceed min_height")
        if np.linalg.norm(self.x_ref) < 1e-9:
            raise ValueError("x_ref must be non-zero")
        return self


class ScrewNotFoundError(RuntimeError):
    """No screw could be found; ``reason`` says why."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, slots=True)
class PlaneFit:
    """Plane n·(x − point) = 0 with unit normal n; rms [m] of the inliers; inlier mask (N,)."""

    point: Vec
    normal: Vec
    rms: float
    sigma: float
    inliers: NDArray[np.bool_]


@dataclass(frozen=True, slots=True)
class ScrewDetection:
    """X_S in X_B (origin = head top centre, z = surface normal) and fit diagnostics.

    n_points: cloud points in the crop; n_head: head-top pixels used; residual: plane rms [m];
    height: head top above the plane [m]; sigma: robust depth noise σ̂ across the plane [m].
    """

    X_S: Pose
    n_points: int
    n_head: int
    residual: float
    height: float
    sigma: float
    t: float

    @property
    def position(self) -> Vec:
        return self.X_S.p

    @property
    def normal(self) -> Vec:
        return self.X_S.R[:, 2]


def fit_plane(
    points: Vec,
    iters: int = 200,
    tol: float = 0.005,
    refine_sigmas: float = 2.5,
    rng: np.random.Generator | None = None,
) -> PlaneFit:
    """Robust plane of points (N, 3): RANSAC (``iters``, ``tol`` [m]) then 3 SVD refits."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.shape[0] < 3:
        raise ScrewNotFoundError("fewer than 3 points for a plane")
    rng = rng or np.random.default_rng(0)
    idx = rng.integers(0, pts.shape[0], size=(iters, 3))
    a, b, c = pts[idx[:, 0]], pts[idx[:, 1]], pts[idx[:, 2]]
    normals = np.cross(b - a, c - a)
    norm = np.linalg.norm(normals, axis=1)
    ok = norm > 1e-12
    if not np.any(ok):
        raise ScrewNotFoundError("degenerate point set (collinear)")
    normals, a = normals[ok] / norm[ok, None], a[ok]
    dist = np.abs((pts[None, :, :] - a[:, None, :]) @ normals[..., None])[..., 0]  # (K, N)
    best = int(np.argmax(np.sum(dist < tol, axis=1)))
    inl = dist[best] < tol
    for _ in range(3):
        if np.count_nonzero(inl) < 3:
            raise ScrewNotFoundError("too few plane inliers")
        centre = pts[inl].mean(axis=0)
        n = np.linalg.svd(pts[inl] - centre, full_matrices=False)[2][2]
        r = (pts - centre) @ n
        sigma = 1.4826 * float(np.median(np.abs(r[inl] - np.median(r[inl]))))
        inl = np.abs(r) < max(refine_sigmas * sigma, 5e-4)
    rms = float(np.sqrt(np.mean(r[inl] ** 2)))
    return PlaneFit(centre, n, rms, sigma, inl)


def screw_frame(origin: Vec, normal: Vec, x_ref: Vec | Sequence[float] = (1.0, 0.0, 0.0)) -> Pose:
    """X_S: z = normal, x = x_ref projected on the plane (fallbacks if parallel), y = z × x."""
    z = np.asarray(normal, dtype=np.float64)
    z = z / np.linalg.norm(z)
    for ref in (np.asarray(x_ref, dtype=np.float64), np.array([0.0, 1.0, 0.0])):
        x = ref - (ref @ z) * z
        if np.linalg.norm(x) > 1e-6:
            break
    x = x / np.linalg.norm(x)
    R = np.column_stack([x, np.cross(z, x), z])
    return Pose(p=np.asarray(origin, dtype=np.float64).copy(), R=R)


class ScrewDetector:
    """Refines a screw position estimate into the screw frame X_S from depth frames."""

    def __init__(self, config: ScrewDetectorConfig | None = None) -> None:
        self.config = config or ScrewDetectorConfig()

    def detect(self, frames: DepthFrame | Sequence[DepthFrame], estimate: Vec) -> ScrewDetection:
        """X_S of the screw nearest ``estimate`` (3,) [m, X_B]; raises :class:`ScrewNotFoundError`."""
        cfg = self.config
        fl = [frames] if isinstance(frames, DepthFrame) else list(frames)
        if not fl:
            raise ScrewNotFoundError("no frames")
        est = np.asarray(estimate, dtype=np.float64)
        clouds = [organized_cloud(f) for f in fl]
        crops = [np.linalg.norm(c - est, axis=-1) < cfg.crop_radius for c in clouds]  # NaN→False
        pts = np.concatenate([c[m] for c, m in zip(clouds, crops, strict=True)])
        if pts.shape[0] < cfg.min_plane_points:
            raise ScrewNotFoundError(f"only {pts.shape[0]} points within the crop")
        rng = np.random.default_rng(cfg.seed)
        # pass 1: plane of the whole crop, find the blob; pass 2: refit the plane without it
        plane = self._plane(pts, fl[0].X_BC.p, rng)
        blob_c = self._blob_centre(clouds, crops, plane, est)
        far = np.linalg.norm(np.cross(pts - blob_c, plane.normal), axis=1) > 2.0 * cfg.head_radius
        plane = self._plane(pts[far], fl[0].X_BC.p, rng)
        top, height, n_top = self._head_top(fl, clouds, crops, plane.point, plane.normal, blob_c)
        return ScrewDetection(
            X_S=screw_frame(top, plane.normal, cfg.x_ref),
            n_points=int(pts.shape[0]),
            n_head=n_top,
            residual=plane.rms,
            height=height,
            sigma=plane.sigma,
            t=fl[-1].t,
        )

    # -- steps -------------------------------------------------------------------------------
    def _plane(self, pts: Vec, camera_p: Vec, rng: np.random.Generator) -> PlaneFit:
        """Robust table plane with its normal turned toward the camera."""
        cfg = self.config
        plane = fit_plane(pts, cfg.ransac_iters, cfg.plane_tol, cfg.refine_sigmas, rng)
        if np.count_nonzero(plane.inliers) < cfg.min_plane_points:
            raise ScrewNotFoundError("too few points on the table plane")
        if plane.normal @ (camera_p - plane.point) < 0.0:
            plane = PlaneFit(plane.point, -plane.normal, plane.rms, plane.sigma, plane.inliers)
        return plane

    def _heights(self, cloud: Vec, crop: NDArray[np.bool_], p0: Vec, n: Vec) -> tuple[Vec, Vec]:
        """Raw and median-filtered heights above the plane (H, W); NaN outside the crop."""
        h = np.where(crop, (cloud - p0) @ n, np.nan)
        filled = np.where(np.isfinite(h), h, 0.0).astype(np.float32)
        k = self.config.median_ksize
        hf = cv2.medianBlur(filled, k).astype(np.float64) if k > 1 else filled.astype(np.float64)
        return h, np.where(crop, hf, np.nan)

    def _blob_centre(
        self, clouds: list[Vec], crops: list[NDArray[np.bool_]], plane: PlaneFit, est: Vec
    ) -> Vec:
        """Centre (3,), on the plane, of the blob standing above it nearest to the estimate.

        Blob pixels: filtered height above max(min_height, 3 σ̂_f) (σ̂_f: robust spread of the
        filtered heights of the plane inliers); a blob counts if it rises to 70 % of the head
        height (noise does not) and lies within ``max_offset`` of the estimate."""
        cfg = self.config
        p0, n = plane.point, plane.normal
        e = est - p0
        est_on_plane = p0 + e - (e @ n) * n
        best: tuple[float, Vec] | None = None
        for cloud, crop in zip(clouds, crops, strict=True):
            _, hf = self._heights(cloud, crop, p0, n)
            with np.errstate(invalid="ignore"):
                flat = hf[crop & (np.abs(hf) < cfg.min_height)]
                sigma_f = 1.4826 * float(np.median(np.abs(flat))) if flat.size else 0.0
                thr = min(max(cfg.min_height, 3.0 * sigma_f), 0.6 * cfg.head_height)
                mask = (hf > thr) & (hf < cfg.max_height)
            count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
            for lab in range(1, count):
                sel = (labels == lab) & crop
                if np.count_nonzero(sel) < cfg.min_head_pixels:
                    continue
                if np.percentile(hf[sel], 90) < 0.7 * cfg.head_height:
                    continue
                c = np.mean(cloud[sel], axis=0)
                c = c - ((c - p0) @ n) * n
                off = float(np.linalg.norm(c - est_on_plane))
                if off <= cfg.max_offset and (best is None or off < best[0]):
                    best = (off, c)
        if best is None:
            raise ScrewNotFoundError("nothing stands above the plane near the estimate")
        return best[1]

    def _head_top(
        self,
        frames: list[DepthFrame],
        clouds: list[Vec],
        crops: list[NDArray[np.bool_]],
        p0: Vec,
        n: Vec,
        blob_c: Vec,
    ) -> tuple[Vec, float, int]:
        """Head top centre (3,) in X_B, its height above the plane [m], pixels on the head top."""
        cfg = self.config
        E = _plane_basis(n)  # columns e1, e2, n
        reach = cfg.head_radius + cfg.search_radius + 0.002  # farther pixels see only table
        c_blob = E[:, :2].T @ (blob_c - p0)
        o_l, d_l, z_l, hf_l = [], [], [], []
        for f, cloud, crop in zip(frames, clouds, crops, strict=True):
            _, hf = self._heights(cloud, crop, p0, n)
            o = E.T @ (f.X_BC.p - p0)
            d = (f.intrinsics.rays()[crop] @ f.X_BC.R.T) @ E  # (P, 3) rays in plane coordinates
            z = f.depth[crop]
            # keep the pixels whose ray crosses the slab [0, 3 cm] within reach of the blob
            near = _segment_distance(o, d, c_blob, 0.03) < reach
            o_l.append(np.broadcast_to(o, (int(np.count_nonzero(near)), 3)))
            d_l.append(d[near])
            z_l.append(z[near])
            hf_l.append(hf[crop][near])
        o_a, d_a, z_a, hf_a = (np.concatenate(x) for x in (o_l, d_l, z_l, hf_l))
        s_plane = -o_a[:, 2] / d_a[:, 2]  # z-depth of the bare plane
        with np.errstate(invalid="ignore"):
            head = (hf_a > cfg.min_height) & (hf_a < cfg.max_height)
        table = ~head & (np.abs(hf_a) < cfg.min_height)
        if np.count_nonzero(head) < cfg.min_head_pixels:
            raise ScrewNotFoundError("the screw head was lost after the plane refit")
        # depth noise at this range from the table pixels around the head (robust)
        res_t = z_a[table] - s_plane[table]
        sigma = 1.4826 * float(np.median(np.abs(res_t))) if res_t.size > 10 else 0.002
        # initial H: upper cluster of the filtered heights; then fit the head model to depths
        H0 = float(np.percentile(hf_a[head], 90))
        c, H = _fit_head_model(o_a, d_a, z_a, c_blob, H0, cfg, max(3.0 * sigma, 0.0015))
        on_top = _hits_top(o_a, d_a, c[None, :], np.array([H]), cfg.head_radius)[0]
        n_top = int(np.count_nonzero(on_top & (z_a > 0)))
        if n_top < cfg.min_head_pixels:
            raise ScrewNotFoundError(f"only {n_top} pixels on the head top")
        return p0 + E @ np.array([c[0], c[1], H]), H, n_top


def _plane_basis(n: Vec) -> Vec:
    """Right-handed orthonormal basis (3, 3) with columns e1, e2, n."""
    a = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = a - (a @ n) * n
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(n, e1), n])


def _segment_distance(o: Vec, d: Vec, c: Vec, z_top: float) -> Vec:
    """In-plane distance (P,) from c (2,) to each ray's part between heights z_top and 0."""
    s0 = (z_top - o[2]) / d[:, 2]
    s1 = -o[2] / d[:, 2]
    a = o[:2] + s0[:, None] * d[:, :2]
    b = o[:2] + s1[:, None] * d[:, :2]
    ab = b - a
    t = np.clip(np.sum((c - a) * ab, axis=1) / np.maximum(np.sum(ab * ab, axis=1), 1e-18), 0, 1)
    return np.linalg.norm(a + t[:, None] * ab - c, axis=1)


def _hits_top(o: Vec, d: Vec, c: Vec, H: Vec, r: float) -> NDArray[np.bool_]:
    """(K, P): does ray p (origins o (P, 3), directions d (P, 3)) hit the top disk of candidate
    k (centre c (K, 2), height H (K,))?"""
    s = (H[:, None] - o[None, :, 2]) / d[None, :, 2]
    x = o[None, :, 0] + s * d[None, :, 0] - c[:, 0:1]
    y = o[None, :, 1] + s * d[None, :, 1] - c[:, 1:2]
    return x * x + y * y <= r * r


def _wall_hit(o: Vec, d: Vec, c: Vec, r: float, z_lo: Vec, z_hi: Vec) -> Vec:
    """(K, P) z-depth where each ray enters a vertical cylinder wall (radius r, axis at c (K, 2),
    heights z_lo..z_hi (K,)); +inf where it does not."""
    qx = o[None, :, 0] - c[:, 0:1]
    qy = o[None, :, 1] - c[:, 1:2]
    a = d[None, :, 0] ** 2 + d[None, :, 1] ** 2
    b = 2.0 * (qx * d[None, :, 0] + qy * d[None, :, 1])
    disc = b * b - 4.0 * a * (qx * qx + qy * qy - r * r)
    s = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    z = o[None, :, 2] + s * d[None, :, 2]
    ok = (disc >= 0.0) & (s > 0.0) & (z >= z_lo[:, None]) & (z <= z_hi[:, None])
    return np.where(ok, s, np.inf)


def _model_depth(o: Vec, d: Vec, c: Vec, H: Vec, cfg: ScrewDetectorConfig) -> Vec:
    """(K, P) z-depth of an ideal screw (head disk + wall, shank) standing on the plane z = 0."""
    r, hh = cfg.head_radius, cfg.head_height
    s_top = (H[:, None] - o[None, :, 2]) / d[None, :, 2]
    model = np.where(_hits_top(o, d, c, H, r), s_top, -o[None, :, 2] / d[None, :, 2])
    bottom = np.maximum(H - hh, 0.0)
    np.minimum(model, _wall_hit(o, d, c, r, bottom, H), out=model)
    if np.any(bottom > 0.0):
        np.minimum(model, _wall_hit(o, d, c, cfg.shank_radius, np.zeros_like(H), bottom), out=model)
    return model


# coarse-to-fine grid of the head model fit: (half-width as a fraction of search_radius, steps)
_SEARCH_STAGES = ((1.0, 9), (0.25, 7), (0.25 / 3.0, 7), (0.25 / 9.0, 5))


def _fit_head_model(
    o: Vec, d: Vec, z: Vec, c0: Vec, H0: float, cfg: ScrewDetectorConfig, tau: float
) -> tuple[Vec, float]:
    """Head centre c (2,) and top height H by a coarse-to-fine grid search of the truncated
    squared depth residuals between the measured depths z (P,) and :func:`_model_depth`."""
    valid = z > 0.0
    o, d, z = o[valid], d[valid], z[valid]
    c, H = np.asarray(c0, dtype=np.float64), float(H0)
    for frac, steps in _SEARCH_STAGES:
        g = np.linspace(-frac * cfg.search_radius, frac * cfg.search_radius, steps)
        gx, gy, gh = (a.ravel() for a in np.meshgrid(g, g, g, indexing="ij"))
        cand_c = c + np.column_stack([gx, gy])
        cand_H = np.maximum(H + gh, cfg.min_height)
        res = z[None, :] - _model_depth(o, d, cand_c, cand_H, cfg)
        cost = np.minimum(res * res, tau * tau).sum(axis=1)
        k = int(np.argmin(cost))
        c, H = cand_c[k], float(cand_H[k])
    return c, H


def locate_screw(
    camera: DepthCamera,
    data: mujoco.MjData,
    estimate: Vec,
    detector: ScrewDetector | None = None,
    n_frames: int = 1,
) -> ScrewDetection:
    """Capture ``n_frames`` windows around ``estimate`` with ``camera`` and detect the screw."""
    det = detector or ScrewDetector()
    window = camera.window_around(data, estimate, det.config.crop_radius)
    if window is None:
        raise ScrewNotFoundError("the estimate is outside the camera's view")
    frames = [camera.capture(data, window=window, colour=False) for _ in range(n_frames)]
    return det.detect(frames, estimate)
