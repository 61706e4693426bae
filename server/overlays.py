"""Overlays of the 3D view, drawn with viser on top of mjviser's scene (all in X_B = world).

* frames X_B (robot base), X_E (flange), X_T (F/T sensor), X_S (the current screw's frame);
* arrows: F_ext^T at X_T (orange) and the human's F_H at the flange (blue), 5 mm per N;
* the planned path (the trajectory's waypoints or, failing those, a line to its goal);
* detected screws: a green ball on each detected pose, grey while the hand still holds it;
* the depth camera's frustum; the hand-guiding spring while the gizmo is dragged.

Poses come from the viewer's own MjData copy; wrenches, screws and the plan from the frame's
snapshot dict. Missing keys simply hide the matching overlay.
"""

from __future__ import annotations

from typing import Any

import mujoco
import numpy as np
import viser.transforms as vtf

N_TO_M = 0.005
_MAX_SCREWS = 16


def _vec3(value: Any) -> np.ndarray | None:
    """The first three numbers of a list/dict-ish vector, or None."""
    if isinstance(value, dict):
        value = value.get("force", value.get("p", value.get("pos")))
    try:
        arr = np.asarray(value, dtype=float).reshape(-1)
    except (TypeError, ValueError):
        return None
    if arr.size < 3 or not np.isfinite(arr[:3]).all():
        return None
    return arr[:3]


def _wxyz(R: np.ndarray) -> np.ndarray:
    return vtf.SO3.from_matrix(R).wxyz


class Overlays:
    """Creates the overlay handles once and moves them on every frame."""

    def __init__(self, server: Any, model: mujoco.MjModel, names: dict[str, Any]) -> None:
        self.server = server
        self.model = model
        sites: dict[str, int] = names["sites"]
        self.site = {k: sites.get(k, -1) for k in ("X_B", "X_E", "X_T", "tcp", "touch_flange")}
        self.screw_sites = [sites.get(f"s{i}_head_site", -1) for i in range(_MAX_SCREWS)]
        self.screw_sites = [s for s in self.screw_sites if s >= 0]
        self.camera = names["cameras"].get("d435i", -1)
        sc = server.scene
        self.frames = {
            "X_B": sc.add_frame("/overlays/X_B", axes_length=0.15, axes_radius=0.004),
            "X_E": sc.add_frame("/overlays/X_E", axes_length=0.08, axes_radius=0.003),
            "X_T": sc.add_frame("/overlays/X_T", axes_length=0.06, axes_radius=0.0025),
            "X_S": sc.add_frame("/overlays/X_S", axes_length=0.05, axes_radius=0.002),
        }
        for key, handle in self.frames.items():
            sc.add_label(f"/overlays/{key}/label", key, position=(0.0, 0.0, 0.02))
            handle.visible = key != "X_S"
        zero = np.zeros((1, 2, 3))
        self.f_T = sc.add_arrows(
            "/overlays/F_ext_T",
            zero,
            (255, 140, 0),
            shaft_radius=0.004,
            head_radius=0.01,
            head_length=0.02,
        )
        self.f_H = sc.add_arrows(
            "/overlays/F_H",
            zero,
            (40, 120, 255),
            shaft_radius=0.004,
            head_radius=0.01,
            head_length=0.02,
        )
        self.path = sc.add_line_segments(
            "/overlays/path", np.zeros((1, 2, 3)), (220, 40, 200), thickness=0.003
        )
        self.spring_line = sc.add_line_segments(
            "/overlays/spring", np.zeros((1, 2, 3)), (255, 255, 0), thickness=0.004
        )
        self.spring_line.visible = False
        self.screws = [
            sc.add_icosphere(f"/overlays/screws/{i}", radius=0.008, color=(60, 200, 80))
            for i in range(_MAX_SCREWS)
        ]
        for h in self.screws:
            h.visible = False
        self.frustum = None
        if self.camera >= 0:
            fovy = float(np.radians(model.cam_fovy[self.camera]))
            self.frustum = sc.add_camera_frustum(
                "/overlays/camera", fov=fovy, aspect=1280 / 720, scale=0.12, color=(90, 90, 90)
            )

    def flange_position(self, d: mujoco.MjData) -> np.ndarray:
        sid = self.site["X_E"] if self.site["X_E"] >= 0 else self.site["tcp"]
        return np.array(d.site_xpos[sid]) if sid >= 0 else np.zeros(3)

    def spring(self, start: np.ndarray | None, end: np.ndarray | None) -> None:
        if start is None or end is None:
            if self.spring_line.visible:
                self.spring_line.visible = False
            return
        self.spring_line.points = np.array([[start, end]], dtype=np.float32)
        self.spring_line.visible = True

    def update(self, d: mujoco.MjData, snap: dict[str, Any]) -> None:
        for key in ("X_B", "X_E", "X_T"):
            sid = self.site[key]
            if sid >= 0:
                self.frames[key].position = d.site_xpos[sid].copy()
                self.frames[key].wxyz = _wxyz(d.site_xmat[sid].reshape(3, 3))
        self._update_screw_frame(d, snap)
        self._arrow(self.f_T, self.site["X_T"], d, snap.get("F_ext_T"))
        self._arrow(self.f_H, self.site["touch_flange"], d, snap.get("F_H"))
        self._update_path(d, snap)
        self._update_screws(d, snap)
        if self.frustum is not None:
            R = d.cam_xmat[self.camera].reshape(3, 3)
            # MuJoCo cameras look along −z with +y up; viser frustums along +z with +y down.
            self.frustum.wxyz = _wxyz(R @ np.diag([1.0, -1.0, -1.0]))
            self.frustum.position = d.cam_xpos[self.camera].copy()

    def _arrow(self, handle: Any, sid: int, d: mujoco.MjData, value: Any) -> None:
        f = _vec3(value)
        if sid < 0 or f is None or np.linalg.norm(f) < 0.5:
            handle.visible = False
            return
        p = d.site_xpos[sid]
        handle.points = np.array([[p, p + N_TO_M * f]], dtype=np.float32)
        handle.visible = True

    def _current_screw(self, snap: dict[str, Any]) -> int | None:
        cur = snap.get("current_screw")
        if isinstance(cur, dict):
            cur = cur.get("hole", cur.get("index", cur.get("id")))
        return cur if isinstance(cur, int) and not isinstance(cur, bool) else None

    def _update_screw_frame(self, d: mujoco.MjData, snap: dict[str, Any]) -> None:
        idx = self._current_screw(snap)
        handle = self.frames["X_S"]
        if idx is None or not 0 <= idx < len(self.screw_sites):
            handle.visible = False
            return
        sid = self.screw_sites[idx]
        handle.position = d.site_xpos[sid].copy()
        handle.wxyz = _wxyz(d.site_xmat[sid].reshape(3, 3))
        handle.visible = True

    def _update_path(self, d: mujoco.MjData, snap: dict[str, Any]) -> None:
        plan = snap.get("plan") or snap.get("path")
        pts: list[np.ndarray] = []
        if isinstance(plan, dict):
            for p in plan.get("waypoints") or plan.get("points") or []:
                v = _vec3(p)
                if v is not None:
                    pts.append(v)
            if not pts:
                start, goal = _vec3(plan.get("start")), _vec3(plan.get("goal"))
                if goal is not None:
                    tcp = self.site["tcp"]
                    start = start if start is not None else d.site_xpos[tcp].copy()
                    pts = [start, goal]
        elif isinstance(plan, list):
            pts = [v for v in (_vec3(p) for p in plan) if v is not None]
        if len(pts) < 2:
            self.path.visible = False
            return
        arr = np.asarray(pts, dtype=np.float32)
        self.path.points = np.stack([arr[:-1], arr[1:]], axis=1)
        self.path.visible = True

    def _update_screws(self, d: mujoco.MjData, snap: dict[str, Any]) -> None:
        screws = snap.get("screws") or []
        shown = set()
        for s in screws if isinstance(screws, list) else []:
            if not isinstance(s, dict):
                continue
            i = s.get("hole", s.get("index", s.get("id")))
            if not isinstance(i, int) or not 0 <= i < len(self.screws):
                continue
            pose = s.get("detected_pose") or s.get("pose") or s.get("p")
            p = _vec3(pose)
            if p is None:
                continue
            h = self.screws[i]
            h.position = p
            detected = bool(s.get("detected", s.get("status") == "detected"))
            h.color = (60, 200, 80) if detected else (150, 150, 150)
            h.visible = True
            shown.add(i)
        for i, h in enumerate(self.screws):
            if i not in shown and h.visible:
                h.visible = False
