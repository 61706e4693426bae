"""The 3D view: a viser server (127.0.0.1 only, proxied at ``/viewer`` by
``server.viewer_proxy``) streaming the cell with mjviser, plus overlays.

Thread safety: the viewer never touches the live ``MjData``. It gets a *copy* of the MjModel
(made in the sim thread), keeps its own ``MjData``, and on each of its frames (``viewer_hz``)
copies the qpos/qvel/mocap that the runner published with the latest :class:`Frame`, runs
``mj_forward`` and hands that data to ``mjviser.ViserMujocoScene.update_from_mjdata``
(mjviser owns all the geometry conversion).

Overlays (``server.overlays``): frames X_B, X_E, X_T, X_S; F_ext^T and F_H arrows; the planned
path; detected screws; the depth camera's frustum.

Hand guiding: a translation gizmo sits on the robot's flange. Dragging it pulls the flange
with a spring, like MuJoCo's viewer perturbation: each frame the viewer sends the ``push``
command ``{"point": "flange", "force": sim.operator.drag_spring_force(gizmo, flange), ...}``
through the command bus (``server.bus``: authorised, validated, run in the sim thread and
recorded in the run store with ``source = "viewer"``, exactly as a REST or WebSocket push, with
the token and client id of the operator whose proxied connection is dragging:
:meth:`ViewerService.grant_drag`; without a grant the bus refuses the push), so
the twin sees a human wrench at X_E (F_H ≠ 0: the contact-adaptive controller's hand-guiding
term). The spring is capped at ``sim.operator.DRAG_SPRING_MAX_N``; each push lasts a few frames
and replaces the previous one, so letting go (or a stalled viewer) stops it. A refused push
(409 while a reflex is latched) is logged at debug level and the drag goes on being drawn.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import contextlib
import io
import logging
import threading
import time
from typing import Any

import mujoco
import numpy as np

from server.bus import CommandBus
from server.errors import ApiError
from server.overlays import Overlays
from server.runner import Frame, SimRunner
from sim.operator import drag_spring_force

log = logging.getLogger("cotwin.viewer")


class ViewerService:
    """Owns the viser server and the thread that refreshes it."""

    def __init__(
        self,
        runner: SimRunner,
        host: str,
        port: int,
        hz: float = 30.0,
        bus: CommandBus | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        shadows: bool = True,
    ) -> None:
        """``bus``/``loop``: the app's command bus and the event loop it runs on; without them
        the viewer makes its own bus (no store) on a small loop thread of its own. ``shadows``:
        viser's default lights cast shadows (the robot's on the table)."""
        self.shadows = shadows
        self.runner = runner
        self.bus = bus if bus is not None else CommandBus(runner, None)
        self._cmd_loop: asyncio.AbstractEventLoop | None = loop
        self._cmd_thread: threading.Thread | None = None
        self._push_future: concurrent.futures.Future[Any] | None = None
        self._last_warning = ("", 0.0)
        self.host = host
        self.requested_port = port
        self.period = 1.0 / hz
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._server: Any = None
        self._drag_lock = threading.Lock()
        self._drag_target: np.ndarray | None = None
        self._drag_by: tuple[str, str] | None = None  # (token, client) of the dragging operator
        self.frames_rendered = 0
        self.frames_skipped = 0  # published frames left undrawn: nobody watched (_watched)

    @property
    def port(self) -> int:
        return int(self._server.get_port()) if self._server is not None else self.requested_port

    def clients(self) -> int:
        return len(self._server.get_clients()) if self._server is not None else 0

    def start(self) -> None:
        import viser
        from mjviser import ViserMujocoScene

        model = self.runner.call_sync(lambda twin: twin.mj_model(), 30.0)
        names = _site_names(model)
        self.model = model
        self.data = mujoco.MjData(model)
        banner = io.StringIO()  # viser prints its own URL: internal here, /viewer/ is the way in
        with contextlib.redirect_stdout(banner):
            self._server = viser.ViserServer(
                host=self.host, port=self.requested_port, verbose=False
            )
        log.debug("viser: %s", banner.getvalue())
        server = self._server
        server.gui.configure_theme(show_logo=False)
        server.gui.set_panel_label("cotwin 3D view")  # not viser's "Connected": the page says it
        server.gui.main_panel.minimize()  # embedded in the GUI: the scene gets the room
        self.scene = ViserMujocoScene(server, model, num_envs=1)
        # World coordinates on screen: the overlays are drawn in X_B (= MuJoCo world).
        self.scene.camera_tracking_enabled = False
        server.scene.configure_default_lights(cast_shadow=self.shadows)

        self._camera = default_camera(model, self.data)

        @server.on_client_connect
        def _(client: Any) -> None:
            client.camera.position, client.camera.look_at = self._camera

        self.overlays = Overlays(server, model, names)
        self._gizmo = server.scene.add_transform_controls(
            "/hand_guide", scale=0.15, disable_rotations=True, depth_test=False
        )
        self._gizmo.on_update(self._on_drag)
        if self._cmd_loop is None:
            loop = asyncio.new_event_loop()
            self._cmd_thread = threading.Thread(
                target=loop.run_forever, name="cotwin-viewer-commands", daemon=True
            )
            self._cmd_thread.start()
            self._cmd_loop = loop
        self._render(self.runner.latest)
        self._camera = default_camera(model, self.data)  # the robot as the twin has it now
        self._thread = threading.Thread(target=self._loop, name="cotwin-viewer", daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if self._server is not None:
            self._server.stop()
        if self._cmd_thread is not None and self._cmd_loop is not None:
            self._cmd_loop.call_soon_threadsafe(self._cmd_loop.stop)
            self._cmd_thread.join(5.0)
            self._cmd_loop.close()
            self._cmd_loop = self._cmd_thread = None

    def grant_drag(self, token: str, client: str) -> None:
        """The operator (token, client id) whose drag the next pushes carry (set by the proxy
        for an operator-role connection before it relays the drag)."""
        with self._drag_lock:
            self._drag_by = (token, client)

    def revoke_drag(self, client: str) -> None:
        """Forget ``client``'s grant (its proxied connection closed)."""
        with self._drag_lock:
            if self._drag_by is not None and self._drag_by[1] == client:
                self._drag_by = None
                self._drag_target = None

    # ------------------------------------------------------------------ thread

    def _on_drag(self, event: Any) -> None:
        phase = getattr(event, "phase", "update")
        with self._drag_lock:
            if phase == "end":
                self._drag_target = None
                self._drag_by = None
            else:
                self._drag_target = np.asarray(event.target.position, dtype=float).copy()

    def _loop(self) -> None:
        last_seq = skipped_seq = -1
        next_t = time.perf_counter()
        while not self._stop.is_set():
            next_t += self.period
            frame = self.runner.latest
            try:
                if frame is not None and frame.seq != last_seq:
                    if self._watched():
                        last_seq = frame.seq
                        self._render(frame)
                    elif frame.seq != skipped_seq:
                        skipped_seq = frame.seq
                        self.frames_skipped += 1
                self._hand_guide()
            except Exception as exc:  # never let a drawing glitch kill the view
                self._warn(f"3D view frame failed: {type(exc).__name__}: {exc}", exc)
                time.sleep(0.1)
            delay = next_t - time.perf_counter()
            if delay > 0:
                self._stop.wait(delay)
            else:
                next_t = time.perf_counter()

    def _watched(self) -> bool:
        """Whether a frame is worth drawing: a viser client is connected, or a drag is on (its
        spring is pulled from the drawn flange). With nobody watching, the scene stays as last
        drawn and a client that connects gets the frame of the next period: mj_forward and
        mjviser's update of every body at 30 Hz cost an idle server about a quarter of its CPU
        (README: ``server_idle_cpu_s_per_s``). The GUI page embeds the 3D view, so an open GUI
        counts as watching."""
        if self._server.get_clients():
            return True
        with self._drag_lock:
            return self._drag_target is not None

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
            self.overlays.update(d, frame.snapshot)
            with self._drag_lock:
                dragging = self._drag_target is not None
            if not dragging:
                self._gizmo.position = tuple(self.overlays.flange_position(d))
        self.frames_rendered += 1

    def _hand_guide(self) -> None:
        with self._drag_lock:
            target = None if self._drag_target is None else self._drag_target.copy()
        if target is None:
            self.overlays.spring(None, None)
            return
        p = self.overlays.flange_position(self.data)
        self.overlays.spring(p, target)
        force = drag_spring_force(target, p)
        self._submit_push([float(v) for v in force], 3.0 * self.period)

    def _submit_push(self, force: list[float], duration_s: float) -> None:
        """Send one drag push through the command bus (never blocks the viewer's thread). While
        the previous one is still on its way the frame sends none: the pushes last three frames
        and replace each other, so a late one is skipped rather than queued."""
        loop = self._cmd_loop
        if loop is None or loop.is_closed():
            return
        if self._push_future is not None and not self._push_future.done():
            return
        args = {"point": "flange", "force": force, "torque": [0.0] * 3, "duration_s": duration_s}
        with self._drag_lock:
            token, client = self._drag_by or (None, "3d-view")
        coro = self.bus.run_raw("push", args, "viewer", token, ("args",), client)
        try:
            fut = asyncio.run_coroutine_threadsafe(coro, loop)
        except RuntimeError:  # the loop is closing (shutdown)
            log.debug("3D drag push dropped: the event loop is closing")
            coro.close()
            return
        fut.add_done_callback(self._push_done)
        self._push_future = fut

    def _push_done(self, fut: concurrent.futures.Future[Any]) -> None:
        if fut.cancelled():
            return
        exc = fut.exception()
        if exc is None:
            return
        if isinstance(exc, ApiError) and exc.status in (401, 403, 409, 503):
            # refused: no operator's grant, another operator holds control, a latched reflex,
            # or the sim is stopping: expected
            log.debug("3D drag push refused (%d): %s", exc.status, exc)
        else:
            self._warn(f"3D drag push failed: {type(exc).__name__}: {exc}", exc)

    def _warn(self, text: str, exc: BaseException) -> None:
        """Log a warning, the same text at most every 10 s (the loop runs at ``hz``)."""
        last, when = self._last_warning
        now = time.monotonic()
        if text != last or now - when > 10.0:
            self._last_warning = (text, now)
            log.warning("%s", text, exc_info=exc)


#: the default camera's offset from the point it looks at [m, in X_B]: in front of the plate
#: (−y), above it, a little towards the robot's base, so the operator stands off to the side
CAMERA_OFFSET = (0.02, -0.48, 0.30)
#: where between the plate (0) and the flange (1) the camera looks
CAMERA_AIM = 0.35


def default_camera(
    m: mujoco.MjModel, d: mujoco.MjData
) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(position, look_at) [m, X_B] framing the plate and the tool: looks at a point between
    the plate's body and the flange (``X_E`` site, as posed in ``d``, after mj_forward)."""
    plate = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "plate")
    tcp = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "X_E")
    if plate >= 0 and tcp >= 0:
        centre = (1.0 - CAMERA_AIM) * d.xpos[plate] + CAMERA_AIM * d.site_xpos[tcp]
    else:
        centre = np.array([0.5, 0.0, 0.1])
    centre = np.asarray(centre, dtype=float)
    return tuple(float(v) for v in centre + CAMERA_OFFSET), tuple(float(v) for v in centre)


def _site_names(m: mujoco.MjModel) -> dict[str, Any]:
    """The site/camera names the overlays need (from the twin's model)."""

    def name(obj: mujoco.mjtObj, i: int) -> str:
        return mujoco.mj_id2name(m, obj, i) or ""

    sites = {name(mujoco.mjtObj.mjOBJ_SITE, i): i for i in range(m.nsite)}
    cams = {name(mujoco.mjtObj.mjOBJ_CAMERA, i): i for i in range(m.ncam)}
    return {"sites": sites, "cameras": cams}
