"""Screw pose X_S from depth data: table plane → normal z, screw head top → origin.

The skeleton hold (:mod:`sim.vision.skeleton`) gives a rough screw position (mm to cm off); this
module refines it from the depth camera and adds the axis the paper takes from the point cloud
(Sec. III.B: "a camera detects the normal axis (z) of the screw through the 3D point cloud
method ... the new frame X_S is defined on top of the screw assigning the other axes (y and x)
arbitrarily").

Algorithm, on one view (several frames of a static view are averaged first: a temporal filter):

1. Crop the organized cloud (X_B) to a sphere of ``crop_radius`` around the estimate.
2. Table plane in *disparity space* (:func:`fit_plane_disparity`): a plane is affine in inverse
   depth, 1/z = a·x' + b·y' + c (x', y' normalized image coordinates), and stereo noise
   σ_z = c_n·z² is constant in 1/z, so least squares there is the maximum-likelihood fit (a 3D
   total-least-squares fit is biased by the noise along the rays: ~0.3° here). RANSAC, then three
   refits on inliers within ``refine_sigmas`` robust σ̂ (MAD). n is turned toward the camera.
3. Heights above the plane, median-filtered in the image (edge-preserving), threshold → connected
   components (OpenCV); the biggest blob near the estimate that rises to the head height is the
   screw. The plane is refitted without anything standing on it.
4. Head model fit: an ideal screw (head disk of ``head_radius`` at height H, head wall, shank)
   is ray-cast analytically through the pixels around the blob and its centre c and H are
   found by a coarse-to-fine grid search of the truncated squared depth residuals. Table pixels
   fix the silhouette, head pixels fix H; no pixel's depth noise moves the result sideways.

X_S: origin at the head top centre, z = n (out of the surface), x = ``x_ref`` projected on the
plane (world x by default), y = z × x. Units: m. Shapes: points (N, 3), images (H, W).

Resolution: a 10 mm head at 0.8 m is ~3 px wide in the 424×240 default stream, too few; use a
camera at 1280×720 (8 px) and ray-cast only a window around the estimate
(:meth:`DepthCamera.window_around`), as :func:`locate_screw` does (5 frames by default).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import cast

import cv2
import mujoco
import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from sim.control.state import Pose
from sim.vision.camera import DepthCamera, DepthFrame, organized_cloud, temporal_mean
from sim.vision.planes import PlaneFit, ScrewNotFoundError, fit_plane_disparity, mad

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
    median_ksize: int = Field(3, description="median filter aperture (1 = off, 3 or 5) [px]")
    min_plane_points: int = Field(60, ge=3, description="fewest plane points")
    min_head_pixels: int = Field(5, ge=1, description="fewest head pixels")
    x_ref: tuple[float, float, float] = Field((1.0, 0.0, 0.0), description="x axis hint in X_B")
    seed: int = Field(0, description="RANSAC seed")

    @model_validator(mode="after")
    def _check(self) -> ScrewDetectorConfig:
        if self.median_ksize not in (1, 3, 5):
            raise ValueError("median_ksize must be 1, 3 or 5")
        if self.max_height <= self.min_height:
            raise ValueError("max_height must exceed min_height")
        if self.shank_radius >= self.head_radius:
            raise ValueError("the shank must be thinner than the head")
        if np.linalg.norm(self.x_ref) < 1e-9:
            raise ValueError("x_ref must be non-zero")
        return self


@dataclass(frozen=True, slots=True)
class ScrewDetection:
    """X_S in X_B (origin = head top centre, z = surface normal) and fit diagnostics.

    n_points: cloud points in the crop; n_head: pixels that see the head top; residual: plane
    rms [m]; height: head top above the plane [m]; sigma: robust depth noise σ̂ of the plane [m].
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


def screw_frame(origin: Vec, normal: Vec, x_ref: Vec | Sequence[float] = (1.0, 0.0, 0.0)) -> Pose:
    """X_S: z = normal, x = x_ref projected on the plane (world y if parallel), y = z × x."""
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
        """X_S of the screw near ``estimate`` (3,) [m, X_B] from frames of one view (averaged);
        raises :class:`ScrewNotFoundError` with a reason."""
        cfg = self.config
        fl = [frames] if isinstance(frames, DepthFrame) else list(frames)
        if not fl:
            raise ScrewNotFoundError("no frames")
        try:
            frame = fl[0] if len(fl) == 1 else temporal_mean(fl)
        except ValueError as e:
            raise ScrewNotFoundError(str(e)) from e
        est = np.asarray(estimate, dtype=np.float64)
        cloud = organized_cloud(frame)
        rays_O = frame.intrinsics.rays()
        with np.errstate(invalid="ignore"):
            crop = np.linalg.norm(cloud - est, axis=-1) < cfg.crop_radius
        n_points = int(np.count_nonzero(crop))
        if n_points < cfg.min_plane_points:
            raise ScrewNotFoundError(f"only {n_points} points within the crop")
        rng = np.random.default_rng(cfg.seed)
        # pass 1: plane of the whole crop, find the blob; pass 2: refit without what stands on it
        plane = self._plane(frame, rays_O, crop, rng)
        blob_c, standing = self._blob_centre(cloud, crop, plane, est)
        with np.errstate(invalid="ignore"):
            lateral = np.linalg.norm(np.cross(cloud - blob_c, plane.normal), axis=-1)
        plane = self._plane(frame, rays_O, crop & ~standing & (lateral > 3 * cfg.head_radius), rng)
        top, height, n_top = self._head_top(frame, cloud, rays_O, crop, plane, blob_c)
        return ScrewDetection(
            X_S=screw_frame(top, plane.normal, cfg.x_ref),
            n_points=n_points,
            n_head=n_top,
            residual=plane.rms,
            height=height,
            sigma=plane.sigma,
            t=frame.t,
        )

    # -- steps -------------------------------------------------------------------------------
    def _plane(
        self, frame: DepthFrame, rays_O: Vec, mask: NDArray[np.bool_], rng: np.random.Generator
    ) -> PlaneFit:
        """Robust table plane of the masked pixels, normal turned toward the camera."""
        cfg = self.config
        if np.count_nonzero(mask) < cfg.min_plane_points:
            raise ScrewNotFoundError("too few table pixels around the screw")
        plane = fit_plane_disparity(
            rays_O[mask], frame.depth[mask], frame.X_BO,
            cfg.ransac_iters, cfg.plane_tol, cfg.refine_sigmas, rng,
        )  # fmt: skip
        if np.count_nonzero(plane.inliers) < cfg.min_plane_points:
            raise ScrewNotFoundError("too few points on the table plane")
        if plane.normal @ (frame.X_BO.p - plane.point) < 0.0:
            plane = PlaneFit(plane.point, -plane.normal, plane.rms, plane.sigma, plane.inliers)
        return plane

    def _heights(self, cloud: Vec, crop: NDArray[np.bool_], plane: PlaneFit) -> Vec:
        """Median-filtered heights above the plane (H, W) [m]; NaN outside the crop."""
        with np.errstate(invalid="ignore"):
            h = np.where(crop, (cloud - plane.point) @ plane.normal, 0.0)
        h = np.nan_to_num(h).astype(np.float32)  # dropouts count as table
        k = self.config.median_ksize
        hf = cv2.medianBlur(h, k) if k > 1 else h
        return np.where(crop, hf.astype(np.float64), np.nan)

    def _blob_centre(
        self, cloud: Vec, crop: NDArray[np.bool_], plane: PlaneFit, est: Vec
    ) -> tuple[Vec, NDArray[np.bool_]]:
        """Centre (3,), on the plane, of the screw's blob, and the (dilated) mask of everything
        standing on the plane.

        Blob pixels: filtered height above max(min_height, 3 σ̂_f) (σ̂_f: robust spread of the
        filtered heights of the table). Among the blobs within ``max_offset`` of the estimate the
        one with the most pixels above 70 % of the head height wins (noise has none), then the
        nearest."""
        cfg = self.config
        p0, n = plane.point, plane.normal
        e = est - p0
        est_on_plane = p0 + e - (e @ n) * n
        hf = self._heights(cloud, crop, plane)
        with np.errstate(invalid="ignore"):
            sigma_f = mad(hf[crop & (np.abs(hf) < cfg.min_height)], 0.0)
            thr = min(max(cfg.min_height, 3.0 * sigma_f), 0.6 * cfg.head_height)
            mask = (hf > thr) & (hf < cfg.max_height)
        count, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
        standing = cv2.dilate(mask.astype(np.uint8), np.ones((5, 5), np.uint8)).astype(bool)
        best: tuple[int, float, Vec] | None = None
        for lab in range(1, count):
            sel = labels == lab
            tall = int(np.count_nonzero(hf[sel] > 0.7 * cfg.head_height))
            if tall < cfg.min_head_pixels:
                continue
            c = np.mean(cloud[sel], axis=0)
            c = c - ((c - p0) @ n) * n
            off = float(np.linalg.norm(c - est_on_plane))
            if off <= cfg.max_offset and (best is None or (tall, -off) > best[:2]):
                best = (tall, -off, c)
        if best is None:
            raise ScrewNotFoundError("nothing stands above the plane near the estimate")
        return best[2], standing

    def _head_top(
        self,
        frame: DepthFrame,
        cloud: Vec,
        rays_O: Vec,
        crop: NDArray[np.bool_],
        plane: PlaneFit,
        blob_c: Vec,
    ) -> tuple[Vec, float, int]:
        """Head top centre (3,) in X_B, its height above the plane [m], pixels on the head top."""
        cfg = self.config
        p0 = plane.point
        E = _plane_basis(plane.normal)  # columns e1, e2, n: plane coordinates
        c_blob = E[:, :2].T @ (blob_c - p0)
        o = E.T @ (frame.X_BO.p - p0)
        d = rays_O[crop] @ frame.X_BO.R.T @ E  # (P, 3) rays in plane coordinates
        z = frame.depth[crop]
        hf = self._heights(cloud, crop, plane)[crop]
        near = _segment_distance(o, d, c_blob, cfg.max_height) < 3.0 * cfg.head_radius
        d, z, hf = d[near], z[near], hf[near]
        head = (hf > cfg.min_height) & (hf < cfg.max_height)
        table = ~head & (np.abs(hf) < cfg.min_height)
        if np.count_nonzero(head) < cfg.min_head_pixels:
            raise ScrewNotFoundError("the screw head was lost after the plane refit")
        # robust noise: depth residuals and filtered heights of the table pixels
        tz = table & (z > 0)
        sigma = mad(z[tz] - (-o[2] / d[tz, 2]), 0.002)
        sigma_f = mad(hf[table], 0.001)
        # initial guess: head-top band of the filtered heights, rays cut at that height
        H0 = float(np.percentile(hf[head], 90))
        band = max(cfg.top_band_sigmas * sigma_f, cfg.min_top_band)
        sel = head
        for _ in range(2):
            sel = head & (np.abs(hf - H0) < band)
            if not np.any(sel):
                sel = head
            H0 = float(np.median(hf[sel]))
        s0 = (H0 - o[2]) / d[sel, 2]
        c0 = np.mean(o[:2] + s0[:, None] * d[sel, :2], axis=0)
        # fit the head model to the depths of the pixels that can see it
        reach = cfg.head_radius + cfg.search_radius + 0.002
        fit = (_segment_distance(o, d, c0, H0 + 0.003) < reach) & (z > 0)
        # every ray starts at the camera: the origin o (3,) is shared (broadcast in the models)
        c, H = _fit_head_model(o, d[fit], z[fit], c0, H0, cfg, max(3.0 * sigma, 0.0015))
        on_top = _hits_top(o, d, c[None, :], np.array([H]), cfg.head_radius)[0] & (z > 0)
        n_top = int(np.count_nonzero(on_top))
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
    return cast("NDArray[np.float64]", np.linalg.norm(a + t[:, None] * ab - c, axis=1))


def _origin(o: Vec) -> tuple[Vec, Vec, Vec]:
    """Ray origins as broadcastable (1, P) rows, or (1,) when one origin (3,) is shared."""
    if o.ndim == 1:
        return o[0:1], o[1:2], o[2:3]
    return o[None, :, 0], o[None, :, 1], o[None, :, 2]


def _hits_top(o: Vec, d: Vec, c: Vec, H: Vec, r: float) -> NDArray[np.bool_]:
    """(K, P): does ray p (origins o (P, 3), directions d (P, 3)) hit the top disk of candidate
    k (centre c (K, 2), height H (K,))?"""
    ox, oy, oz = _origin(o)
    s = (H[:, None] - oz) / d[None, :, 2]
    x = ox + s * d[None, :, 0] - c[:, 0:1]
    y = oy + s * d[None, :, 1] - c[:, 1:2]
    return x * x + y * y <= r * r


def _wall_hit(o: Vec, d: Vec, c: Vec, r: float, z_lo: Vec, z_hi: Vec) -> Vec:
    """(K, P) z-depth where each ray enters a vertical cylinder wall (radius r, axis at c (K, 2),
    heights z_lo..z_hi (K,)); +inf where it does not."""
    ox, oy, oz = _origin(o)
    qx = ox - c[:, 0:1]  # (K, 1) for one shared origin, else (K, P)
    qy = oy - c[:, 1:2]
    a = d[None, :, 0] ** 2 + d[None, :, 1] ** 2
    b = 2.0 * (qx * d[None, :, 0] + qy * d[None, :, 1])
    disc = b * b - 4.0 * a * (qx * qx + qy * qy - r * r)
    s = (-b - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * a)
    z = oz + s * d[None, :, 2]
    ok = (disc >= 0.0) & (s > 0.0) & (z >= z_lo[:, None]) & (z <= z_hi[:, None])
    return np.where(ok, s, np.inf)


def _model_depth(o: Vec, d: Vec, c: Vec, H: Vec, cfg: ScrewDetectorConfig) -> Vec:
    """(K, P) z-depth of an ideal screw (head disk + wall, shank) standing on the plane z = 0."""
    r, hh = cfg.head_radius, cfg.head_height
    oz = _origin(o)[2]
    s_top = (H[:, None] - oz) / d[None, :, 2]
    model = np.where(_hits_top(o, d, c, H, r), s_top, -oz / d[None, :, 2])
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
    if o.ndim == 2:
        o = o[valid]
    d, z = d[valid], z[valid]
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
    n_frames: int = 5,
) -> ScrewDetection:
    """Capture ``n_frames`` windows around ``estimate`` with ``camera`` (the data must be
    forwarded; the frames are averaged: the scene is static, so one ray cast serves them all,
    each with its own noise) and detect the screw."""
    det = detector or ScrewDetector()
    window = camera.window_around(data, estimate, det.config.crop_radius)
    if window is None:
        raise ScrewNotFoundError("the estimate is outside the camera's view")
    frames = camera.capture_burst(data, n_frames, window=window, colour=False)
    return det.detect(frames, estimate)
