"""Live benchmark: a real ``cotwin serve`` with 10 WebSocket and 2 viser clients on loopback
(access control on: the operator token; the viser clients go through the app's ``/viewer`` proxy).

``run_live_bench()`` starts the server in a subprocess (so the clients do not share its GIL),
connects the clients from this process (asyncio), measures for ``duration_s`` and returns:

* ``live_rtf``: real-time factor seen in the telemetry, Δ sim_time_s / Δ t_wall_tick, over the
  window (target 1.00 ± 0.02), and ``live_rtf_server`` (the runner's own 1-s figure at the end);
* ``ws_msgs_per_s_per_client``: mean telemetry messages per second and client (``_min`` too);
* ``ws_latency_p50_ms`` / ``ws_latency_p99_ms``: from the tick that produced a frame
  (``t_wall_tick``) to its arrival in a client, all clients pooled (same host, same clock);
* ``go_latency_ms``: median over ``go_repeats`` presses (``_max_ms`` too) of the time from
  sending GO (WebSocket command) to the first telemetry frame showing the FSM's new state: a
  screw is placed and detected first, then GO (IDLE → S1) and REST (back home) alternate
  (``go_latency_kind = "fsm_state"``); if the vision finds no screw within the wait, GO is
  pressed once anyway and the FSM's reaction event ("ignored: no screw detected") is timed
  instead (``go_latency_kind = "fsm_event"``). Expect about one tick plus up to one frame
  period (1/60 s) plus the loopback.

The viser clients are raw WebSocket clients speaking viser's subprotocol: each announces its
camera as viser's browser client does (:func:`viser_camera_hello`), then receives (and
counts) every scene update the server sends, which is the server-side cost of a viewer; the
browser's own WebGL rendering happens on the viewer's machine and is not measured here.
Only 127.0.0.1 is used; every loop is bounded in time.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
from websockets.asyncio.client import ClientConnection, connect

REPO = Path(__file__).resolve().parent.parent
HOST = "127.0.0.1"
#: the operator token of the bench's own server (unless COTWIN_OPERATOR_TOKEN is set)
BENCH_TOKEN = "cotwin-bench-operator"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def _percentile(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    ys = sorted(xs)
    k = min(len(ys) - 1, max(0, round(q / 100 * (len(ys) - 1))))
    return ys[k]


class _Server:
    """``python -m server.cli serve`` on free loopback ports, stopped with SIGINT."""

    def __init__(self, tmp: Path, settings: dict[str, str] | None = None) -> None:
        """``settings``: environment settings of the server (server/settings.py), over this
        process's environment."""
        self.port, self.viser_port = _free_port(), _free_port()
        env = {**os.environ, "COTWIN_DB": str(tmp / "bench.db"), "PYTHONUNBUFFERED": "1"}
        env.update(settings or {})
        env.setdefault("COTWIN_OPERATOR_TOKEN", BENCH_TOKEN)  # access control (issue 11)
        env.setdefault("COTWIN_VIEWER_TOKEN", BENCH_TOKEN + "-viewer")
        self.token = env["COTWIN_OPERATOR_TOKEN"]
        env.setdefault("COTWIN_STATE_DIR", str(tmp))
        cmd = [sys.executable, "-m", "server.cli", "serve", "--host", HOST]
        cmd += ["--port", str(self.port), "--viser-port", str(self.viser_port)]
        self.log = open(tmp / "server.log", "wb")  # noqa: SIM115 - closed in stop()
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=self.log, stderr=subprocess.STDOUT
        )
        self.url = f"http://{HOST}:{self.port}"
        self.api = httpx.Client(
            base_url=self.url, timeout=10, headers={"Authorization": f"Bearer {self.token}"}
        )
        self.ws_url = f"ws://{HOST}:{self.port}/ws?token={self.token}"

    def wait_ready(self, timeout: float = 90.0) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError("the server exited during start-up")
            with contextlib.suppress(httpx.HTTPError):
                if self.api.get("/api/health").status_code == 200:
                    info = self.api.get("/api/info").json()
                    self.viser_port = info.get("viser_port") or self.viser_port
                    return
            time.sleep(0.2)
        raise RuntimeError("the server did not start in time")

    def stop(self) -> None:
        self.api.close()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()


class _WsClient:
    def __init__(self) -> None:
        self.frames: list[tuple[float, float, float]] = []  # (t_recv, t_wall_tick, sim_time)
        self.recording = False
        self.last: dict[str, Any] = {}
        self.events: list[tuple[float, dict[str, Any]]] = []
        self.acks: dict[Any, tuple[float, dict[str, Any]]] = {}

    async def run(self, url: str, stop: asyncio.Event, ws_out: list[ClientConnection]) -> None:
        async with connect(url, max_size=2**22, close_timeout=1) as ws:
            ws_out.append(ws)
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                now = time.time()
                msg = json.loads(raw)
                kind = msg.get("type")
                if kind == "telemetry":
                    self.last = msg
                    if self.recording:
                        self.frames.append((now, msg["t_wall_tick"], msg["sim_time_s"]))
                elif kind == "event":
                    self.events.append((now, msg.get("event", {})))
                elif kind == "ack":
                    self.acks[msg.get("id")] = (now, msg)


def viser_camera_hello() -> bytes:
    """The first message viser's browser client sends, its camera (a ``ViewerCameraMessage``,
    msgpack as viser encodes it): viser counts a connection as a client from then on, and the
    live 3D view draws only while it has one (``server.viewer.ViewerService._watched``)."""
    import msgspec.msgpack
    from viser._messages import ViewerCameraMessage

    cam = ViewerCameraMessage(
        wxyz=(1.0, 0.0, 0.0, 0.0), position=(0.5, -0.5, 0.5), fov=0.9, near=0.01, far=100.0,
        image_height=720, image_width=1280, look_at=(0.5, 0.0, 0.1), up_direction=(0.0, 0.0, 1.0),
    )  # fmt: skip
    return bytes(msgspec.msgpack.encode(cam.as_serializable_dict()))


async def _viser_client(url: str, stop: asyncio.Event, counts: list[int], i: int) -> None:
    import viser

    proto: Any = f"viser-v{viser.__version__}"
    async with connect(url, subprotocols=[proto], max_size=2**26, close_timeout=1) as ws:
        await ws.send(viser_camera_hello())  # as a browser does: viser counts it as a client
        while not stop.is_set():
            try:
                await asyncio.wait_for(ws.recv(), 0.5)
            except TimeoutError:
                continue
            counts[i] += 1


async def _until(cond: Any, timeout: float, every: float = 0.01) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        await asyncio.sleep(every)
    return False


async def _press(probe: _WsClient, ws: ClientConnection, button: str, cid: str) -> float:
    """Send a button press; ms until a telemetry frame shows another FSM state (nan if none)."""
    before = probe.last.get("fsm_state")
    t0 = time.time()
    await ws.send(json.dumps({"type": "command", "id": cid, "name": button, "args": {}}))
    ok = await _until(lambda: probe.last.get("fsm_state") != before, 5.0, 0.0005)
    return (time.time() - t0) * 1e3 if ok else float("nan")


async def _go_latency(
    srv: _Server, probe: _WsClient, ws: ClientConnection, repeats: int
) -> tuple[list[float], str]:
    """Place a screw, wait for its detection, then ``repeats`` × (GO → S1, REST → home)."""
    await asyncio.to_thread(srv.api.post, "/api/screws", json={"hole": 1})
    detected = await _until(lambda: bool(probe.last.get("queue")), 20.0, 0.05)
    if not detected:
        n_events = len(probe.events)
        t0 = time.time()
        await ws.send(json.dumps({"type": "command", "id": "go", "name": "go", "args": {}}))
        ok = await _until(lambda: len(probe.events) > n_events, 5.0, 0.0005)
        return [(probe.events[n_events][0] - t0) * 1e3 if ok else float("nan")], "fsm_event"
    out: list[float] = []
    for i in range(repeats):
        await _until(lambda: probe.last.get("fsm_state") == "IDLE", 20.0, 0.01)
        out.append(await _press(probe, ws, "go", f"go{i}"))
        await asyncio.sleep(0.2)
        await _press(probe, ws, "rest", f"rest{i}")
    return out, "fsm_state"


async def _bench(
    srv: _Server, duration_s: float, n_ws: int, n_viser: int, go_repeats: int
) -> dict[str, Any]:
    stop = asyncio.Event()
    clients = [_WsClient() for _ in range(n_ws)]
    sockets: list[ClientConnection] = []
    viser_counts = [0] * n_viser
    ws_url = srv.ws_url
    tasks = [asyncio.create_task(c.run(ws_url, stop, sockets)) for c in clients]
    vurl = f"ws://{HOST}:{srv.port}/viewer?token={srv.token}"  # viser through the app's proxy
    tasks += [
        asyncio.create_task(_viser_client(vurl, stop, viser_counts, i)) for i in range(n_viser)
    ]
    try:
        await _until(lambda: len(sockets) == n_ws and all(c.last for c in clients), 20.0, 0.05)
        await asyncio.sleep(1.0)  # settle
        for c in clients:
            c.recording = True
        t_start = time.time()
        await asyncio.sleep(duration_s)
        for c in clients:
            c.recording = False
        window = time.time() - t_start
        health = await asyncio.to_thread(lambda: srv.api.get("/api/health").json())
        v0 = list(viser_counts)
        await asyncio.sleep(1.0)
        viser_rate = [b - a for a, b in zip(v0, viser_counts, strict=True)]
        go_ms, go_kind = await _go_latency(srv, clients[0], sockets[0], go_repeats)
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    rates = [len(c.frames) / window for c in clients]
    lat = [(t_recv - t_tick) * 1e3 for c in clients for (t_recv, t_tick, _s) in c.frames]
    f = clients[0].frames
    rtf = (f[-1][2] - f[0][2]) / (f[-1][1] - f[0][1]) if len(f) > 1 else float("nan")
    return {
        "live_rtf": round(rtf, 4),
        "live_rtf_server": health["runner"]["rtf"],
        "live_overruns": health["runner"]["overruns"],
        "ws_clients": n_ws,
        "viser_clients": n_viser,
        "ws_msgs_per_s_per_client": round(statistics.fmean(rates), 2),
        "ws_msgs_per_s_per_client_min": round(min(rates), 2),
        "ws_latency_p50_ms": round(_percentile(lat, 50), 3),
        "ws_latency_p99_ms": round(_percentile(lat, 99), 3),
        "viser_msgs_per_s_per_client": round(statistics.fmean(viser_rate), 1) if n_viser else 0,
        "go_latency_ms": round(statistics.median(go_ms), 2),
        "go_latency_max_ms": round(max(go_ms), 2),
        "go_latency_samples": len(go_ms),
        "go_latency_kind": go_kind,
        "live_window_s": round(window, 2),
    }


def run_live_bench(
    duration_s: float = 10.0, n_ws: int = 10, n_viser: int = 2, go_repeats: int = 5
) -> dict[str, Any]:
    """Run the live benchmark (about ``duration_s`` + 30 s) and return its figures."""
    with tempfile.TemporaryDirectory(prefix="cotwin-bench-") as tmp:
        srv = _Server(Path(tmp))
        try:
            srv.wait_ready()
            return asyncio.run(_bench(srv, duration_s, n_ws, n_viser, go_repeats))
        finally:
            srv.stop()


if __name__ == "__main__":
    print(json.dumps(run_live_bench(), indent=2))
