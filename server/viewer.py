"""The 3D view: a viser server (own port) streaming the cell with mjviser, plus overlays.

Thread safety: the viewer never touches the live ``MjData``. It gets a *copy* of the MjModel
(made in the sim thread), keeps its own ``MjData``, and on each of its frames (``viewer_hz``)
copies the qpos/qvel/mocap that the runner published with the latest :class:`Frame`, runs
``mj_forward`` and hands that data to ``mjviser.ViserMujocoScene.update_from_mjdata``
(mjviser owns all the geometry conversion).

Overlays (``server.overlays``): frames X_B, X_E, X_T, X_S; F_ext^T and F_H arrows; the planned
path; detected screws; the depth camera's frustum.

Hand guiding: a translation gizmo sits on the robot's flange. Dragging it pulls the flange
with a spring, like MuJoCo's viewer perturbation: each frame the viewer sends
``Twin.push("flange", k·(gizmo − flange), 0, duration)`` through the command queue, so the twin
sees a human wrench at X_E (F_H ≠ 0: the contact-adaptive controller's hand-guiding term).
The spring force is clipped; the push lasts a few frames, so letting go (or a stalled viewer)
stops it.
"""

from __future__ import annotations

import copy
import threading
import time
from typing import Any

import mujoco
import numpy as np

from server.overlays import Overlays
from server.runner import Frame, SimRunner

SPRING_N_PER_M = 400.0
SPRING_MAX_N = 60.0


class ViewerService:
    """Owns the viser server and the thread that refreshes it."""

    def __init__(self, runner: SimRunner, host: str, port: int, hz: float = 30.0) -> None:
        self.runner = runner
        self.host = host
        self.requested_port = port
        self.period = 1.0 / hz
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._drag_lock = threading.Lock()
        self._drag_target: np.ndarray | None = None
        self.frames_rendered = 0

    @property
    def port(self) -> int:
        return int(self._server.get_port()) if self._server is not None else self.requested_port

    def clients(self) -> int:
        return len(self._server.get_clients()) if self._server is not None else 0

    def start(self) -> None:
        import viser
        from mjviser import ViserMujocoScene

        model = self.runner.call_sync(lambda twin: copy.deepcopy(twin.world.model), 30.0)
        names = self.runner.call_sync(_site_names, 30.0)
        self.model = model
        self.data = mujoco.MjData(model)
        self._server = viser.ViserServer(host=self.host, port=self.requested_port, verbose=False)
        server = self._server
        server.gui.configure_theme(show_logo=False)
        server.gui.main_panel.minimize()  # embedded in the GUI: the scene gets the room
        self.scene = ViserMujocoScene(server, model, num_envs=1)
        # World coordinates on screen: the overlays are drawn in X_B (= MuJoCo world).
        self.scene.camera_tracking_enabled = False

        @server.on_client_connect
        def _(client: Any) -> None:
            client.camera.position = (0.55, -1.15, 0.8)
            client.camera.look_at = (0.5, 0.0, 0.1)

        self.overlays = Overlays(server, model, names)
        self._gizmo = server.scene.add_transform_controls(
            "/hand_guide", scale=0.15, disable_rotations=True, depth_test=False
        )
        self._gizmo.on_update(self._on_drag)
        self._render(self.runner.latest)
        self._thread = threading.Thread(target=self._loop, name="cotwin-viewer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._server is not None:
            self._server.stop()

    # ------------------------------------------------------------------ thread

    def _on_drag(self, event: Any) -> None:
        phase = getattr(event, "phase", "update")
        with self._drag_lock:
            if phase == "end":
                self._drag_target = None
            else:
                self._drag_target = np.asarray(event.target.position, dtype=float).copy()

    def _loop(self) -> None:
        last_seq = -1
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += self.period
            frame = self.runner.latest
            try:
                if frame is not None and frame.seq != last_seq:
                    last_seq = frame.seq
                    self._render(frame)
                self._hand_guide()
            except Exception:  # never let a drawing glitch kill the view
                time.sleep(0.1)
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()

    def _render(self, frame: Frame | None) -> None:
        if frame is None or frame.qpos.size != self.model.nq:
            return
        d = self.data
        d.qpos[:] = frame.qpos
        d.qvel[:] = frame.qvel
        if self.model.nmocap and frame.mocap_pos.size:
            d.mocap_pos[:] = frame.mocap_pos
            d.mocap_quat[:] = frame.mocap_quat
        mujoco.mj_forward(self.model, d)
        with self._server.atomic():
            self.scene.update_from_mjdata(d)
            self.overlays.update(d, frame.data)
            with self._drag_lock:
                dragging = self._drag_target is not None
            if not dragging:
                self._gizmo.position = tuple(self.overlays.flange_position(d))
        self.frames_rendered += 1

    def _hand_guide(self) -> None:
        with self._drag_lock:
            target = None if self._drag_target is None else self._drag_target.copy()
        p = self.overlays.flange_position(self.data)
        if target is None:
            self.overlays.spring(None, None)
            return
        force = SPRING_N_PER_M * (target - p)
        norm = float(np.linalg.norm(force))
        if norm > SPRING_MAX_N:
            force *= SPRING_MAX_N / norm
        self.overlays.spring(p, target)
        f = [float(v) for v in force]
        duration = 3.0 * self.period
        self.runner.submit(lambda twin: twin.push("flange", f, [0.0, 0.0, 0.0], duration))


def _site_names(twin: Any) -> dict[str, Any]:
    """Sim thread: the site/camera names the overlays need (from the twin's world)."""
    m = twin.world.model

    def name(obj: mujoco.mjtObj, i: int) -> str:
        return mujoco.mj_id2name(m, obj, i) or ""

    sites = {name(mujoco.mjtObj.mjOBJ_SITE, i): i for i in range(m.nsite)}
    cams = {name(mujoco.mjtObj.mjOBJ_CAMERA, i): i for i in range(m.ncam)}
    return {"sites": sites, "cameras": cams}
