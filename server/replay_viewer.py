"""Replay of a recorded run in a 3D view of its own, with a time slider (issue 12).

A second viser server (127.0.0.1, a free port, proxied at ``/replay/`` by
``server.viewer_proxy``) shows one recording at a time: ``ReplayService.open(run_id, blob)``
rebuilds that run's cell (:class:`sim.runs.replay.Replay`) and draws it with mjviser; the
viser panel holds the time slider (sim time [s] from the first sample), Play/Pause, the playback
speed and a readout of the sample shown (FSM state, F_ext^T z [N], |F_H| [N], screw depth [mm],
drill). The live twin is never touched: the replay has its own model and ``MjData``, and its
state is written from the recorded ``qpos``/mocap (no physics is stepped). Everyone who opens
``/replay/`` sees the same replay (viser shares its GUI state between clients); opening another
run replaces it. Started on the first ``open``, stopped with the app.
"""

from __future__ import annotations

import contextlib
import io
import logging
import math
import threading
import time
from typing import Any

import mujoco

from sim.runs.replay import Replay

log = logging.getLogger("cotwin.replay")

SPEEDS = ("0.25", "0.5", "1", "2", "4")


class ReplayClosed(RuntimeError):
    """The app is shutting down: no replay opens now."""


class ReplayService:
    """Owns the replay's viser server and the thread that plays it."""

    def __init__(self, hz: float = 30.0, shadows: bool = True) -> None:
        """``shadows``: viser's default lights cast shadows (as in the live 3D view)."""
        self.period = 1.0 / hz
        self.shadows = shadows
        self._lock = threading.RLock()
        self._server: Any = None
        self._scene: Any = None
        self._replay: Replay | None = None
        self._data: mujoco.MjData | None = None
        self._gui: dict[str, Any] = {}
        self.run_id: int | None = None
        self.t = 0.0  # [s] from the first sample
        self.playing = False
        self.speed = 1.0
        self.frames_rendered = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False

    @property
    def running(self) -> bool:
        return self._server is not None

    @property
    def port(self) -> int:
        server = self._server
        return int(server.get_port()) if server is not None else 0

    def status(self) -> dict[str, Any]:
        with self._lock:
            rp = self._replay
            i = rp.index(rp.t0 + self.t) if rp is not None else None
            return {
                "run_id": self.run_id,
                "url": "/replay/" if rp is not None else None,
                "t": self.t,
                "duration_s": rp.duration if rp is not None else None,
                "samples": int(rp.t.size) if rp is not None else 0,
                "playing": self.playing,
                "speed": self.speed,
                "sample": rp.readout(i) if rp is not None and i is not None else None,
                "frames_rendered": self.frames_rendered,
            }

    # ------------------------------------------------------------------ commands
    def open(self, run_id: int, blob: bytes) -> dict[str, Any]:
        """Show recording ``blob`` of run ``run_id`` from its start, paused (``ReplayError``
        when it cannot be replayed)."""
        replay = Replay(blob)  # before anything changes: a refusal leaves the old replay on
        with self._lock:
            if self._closed:
                raise ReplayClosed("the server is stopping")
            if self._server is None:
                self._start()
            self._load(run_id, replay)
        return self.status()

    def seek(self, t: float | None = None, playing: bool | None = None,
             speed: float | None = None) -> dict[str, Any]:  # fmt: skip
        """Move the replay (``t`` [s] from the first sample, clamped), play or pause it."""
        with self._lock:
            if self._replay is None:
                raise LookupError("no replay is open")
            if t is not None:
                self.t = min(max(float(t), 0.0), self._replay.duration)
            if playing is not None:
                self.playing = bool(playing)
            if speed is not None:
                self.speed = float(speed)
            self._sync_gui()
            self._render()
        return self.status()

    def stop(self) -> None:
        with self._lock:
            self._closed = True
            server, self._server, self._scene, self._replay = self._server, None, None, None
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)
        if server is not None:
            server.stop()

    # ------------------------------------------------------------------ internals
    def _start(self) -> None:
        import viser

        banner = io.StringIO()  # viser prints its internal URL: /replay/ is the way in
        with contextlib.redirect_stdout(banner):
            self._server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
        srv = self._server
        srv.gui.configure_theme(show_logo=False, control_width="medium")

        @srv.on_client_connect
        def _(client: Any) -> None:
            client.camera.position = (0.95, -0.55, 0.55)
            client.camera.look_at = (0.55, 0.0, 0.08)

        g = self._gui
        g["title"] = srv.gui.add_markdown("**Replay**")
        g["t"] = srv.gui.add_slider("t [s]", min=0.0, max=1.0, step=0.01, initial_value=0.0)
        g["play"] = srv.gui.add_button("Play")
        g["speed"] = srv.gui.add_dropdown("speed", SPEEDS, initial_value="1")
        g["readout"] = srv.gui.add_markdown("")
        # a value set here calls the callback too (with no client): only a user's input counts
        g["t"].on_update(lambda e: self._on_slider(e.target.value) if e.client else None)
        g["play"].on_click(lambda _e: self._on_play())
        g["speed"].on_update(lambda e: self._on_speed(e.target.value) if e.client else None)
        self._thread = threading.Thread(target=self._loop, name="cotwin-replay", daemon=True)
        self._thread.start()

    def _load(self, run_id: int, replay: Replay) -> None:
        from mjviser import ViserMujocoScene

        if self._scene is None or self._replay is None or not _same_model(self._replay, replay):
            if self._scene is not None:
                with contextlib.suppress(Exception):
                    self._server.scene.reset()
            self._scene = ViserMujocoScene(self._server, replay.model, num_envs=1)
            self._scene.camera_tracking_enabled = False
            self._server.scene.configure_default_lights(cast_shadow=self.shadows)
        self._replay = replay
        self._data = mujoco.MjData(replay.model)
        self.run_id = run_id
        self.t, self.playing, self.speed = 0.0, False, 1.0
        self._gui["title"].content = (
            f"**Replay of run {run_id}**: {replay.t.size} samples at {replay.rate_hz:g} Hz, "
            f"{replay.duration:.2f} s of sim time"
        )
        self._gui["t"].max = max(round(replay.duration, 2), 0.01)
        self._sync_gui()
        self._render()

    def _sync_gui(self) -> None:
        self._gui["t"].value = round(self.t, 2)
        self._gui["play"].label = "Pause" if self.playing else "Play"
        speed = f"{self.speed:g}"
        self._gui["speed"].value = speed if speed in SPEEDS else "1"

    def _on_slider(self, value: Any) -> None:
        """A user moved the slider (any client may send anything): a finite time, clamped;
        dragging pauses the playback so that the play loop does not move it back."""
        with self._lock:
            if self._replay is None:
                return
            t = _finite(value)
            if t is not None:
                self.t = min(max(t, 0.0), self._replay.duration)
                self.playing = False
            self._sync_gui()
            self._render()

    def _on_play(self) -> None:
        with self._lock:
            if self._replay is None:
                return
            if not self.playing and self.t >= self._replay.duration:
                self.t = 0.0  # at the end: play again from the start
            self.playing = not self.playing
            self._sync_gui()

    def _on_speed(self, value: Any) -> None:
        with self._lock:
            if isinstance(value, str) and value in SPEEDS:
                self.speed = float(value)
            self._sync_gui()  # anything else: the control shows the speed in force again

    def _loop(self) -> None:
        last = time.perf_counter()
        while not self._stop.wait(self.period):
            now = time.perf_counter()
            dt, last = now - last, now
            try:
                with self._lock:
                    if self._replay is None or not self.playing:
                        continue
                    self.t = min(self.t + dt * self.speed, self._replay.duration)
                    if self.t >= self._replay.duration:
                        self.playing = False
                    self._sync_gui()
                    self._render()
            except Exception:  # never let a drawing glitch kill the replay
                log.exception("replay frame failed")
                time.sleep(0.1)

    def _render(self) -> None:
        rp, d = self._replay, self._data
        if rp is None or d is None:
            return
        i = rp.apply(d, rp.t0 + self.t)
        r = rp.readout(i)
        self._gui["readout"].content = _readout(r)
        with self._server.atomic():
            self._scene.update_from_mjdata(d)
        self.frames_rendered += 1


def _finite(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


def _same_model(a: Replay, b: Replay) -> bool:
    return a.world == b.world


def _fmt(v: float, unit: str) -> str:
    return "—" if v != v else f"{v:.2f} {unit}"  # NaN: not recorded (no screw engaged)


def _readout(r: dict[str, Any]) -> str:
    drill = f"on, {r['drill_speed_rpm']:.0f} rpm" if r["drill_on"] else "off"
    fault = "  \n**fault latched**" if r["fault"] else ""
    return (
        f"t = {r['t']:.2f} s · **{r['fsm_state']}**  \n"
        f"F_ext^T z {_fmt(r['F_ext_T_z'], 'N')} (raw 100 Hz sample) · |F_H| "
        f"{_fmt(r['F_H_norm'], 'N')}  \n"
        f"screw depth {_fmt(r['screw_depth_mm'], 'mm')} · drill {drill}{fault}"
    )
