"""Live detection benchmark: tick overruns and real-time factor while screws are detected.

``run_detection_live_bench()`` starts a real ``cotwin serve`` (``bench.live._Server``: loopback,
the operator token) twice: with the screw detections on the vision worker (the default,
``server.live_vision``) and inline in the tick (``COTWIN_VISION_WORKER=0``, the way it was
before). Each time 10 WebSocket clients and 2 viser clients (through ``/viewer``) watch while the
simulated operator places ``holes`` screws one after the other; each is held 3 s, the hand goes,
the camera looks, the detection arrives (seen in the telemetry's ``vision.detections``). Over the
window from the first placement to the last detection:

* ``live_overruns_during_detection``: the runner's ``late_loops`` (loops that found the sim more
  than ``max_catchup_s``, 50 ms, behind its 1 kHz schedule) while the camera was at it: from the
  telemetry's ``waiting_for_camera`` to 0.2 s after the detection shows, summed over the screws
  (``live_camera_window_s`` in all; goal 0); ``live_overruns_baseline``: the same count over as
  long right after, the same cell and clients, nothing detected (what the machine's other load
  causes by itself); ``live_overruns_whole_window``: from the first placement to the last
  detection; ``_runner_overruns``: the runner's ``overruns`` (more than 0.5 s behind, dropped);
* ``live_rtf_with_detection``: Δ sim_time_s / Δ t_wall_tick seen by a client over the window;
* ``live_max_stall_ms_during_detection``: the longest the sim fell behind the wall clock in the
  telemetry (max over frames of (t_wall − sim) minus its smallest value so far) [ms];
* ``live_detections``: detections seen; ``live_detection_latency_s``: sim time from capture
  (the detection's ``t``) to the first telemetry frame that shows it, the largest (worker
  mode: ``frames_averaged / fps`` = 0.33 s plus up to one frame; inline: one frame at most).

The ``_inline`` keys are the same figures with the detection in the tick.
"""

from __future__ import annotations

import asyncio
import contextlib
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.live import _Server, _until, _viser_client, _WsClient

HOLES = (1, 4)


def _max_stall_ms(frames: list[tuple[float, float, float]]) -> float:
    """(t_recv, t_wall_tick, sim_time) frames → the longest lag of sim behind wall [ms]."""
    worst, low = 0.0, float("inf")
    for _recv, wall, sim in frames:
        d = wall - sim
        low = min(low, d)
        worst = max(worst, d - low)
    return worst * 1e3


async def _late_loops(srv: _Server) -> int:
    r = await asyncio.to_thread(srv.api.get, "/api/health")
    return int(r.json()["runner"]["late_loops"])


async def _place_and_detect(
    srv: _Server, probe: _WsClient, hole: int, probe_seen: dict[float, float]
) -> tuple[bool, int, float]:
    """Place a screw at ``hole`` (retried while the operator is busy) and wait for its
    detection in the telemetry: (detected, late loops while the camera was at it, that
    window [s of wall time]). The window opens when the telemetry says the vision waits for
    the camera (the hold was seen: the hand goes, the frames are taken, the fit runs) and closes
    0.2 s after the detection shows."""
    vision = lambda: probe.last.get("vision", {})  # noqa: E731
    n0 = len(vision().get("detections") or [])
    end = time.monotonic() + 30
    while time.monotonic() < end:
        r = await asyncio.to_thread(srv.api.post, "/api/screws", json={"hole": hole})
        if r.status_code == 200:
            break
        await asyncio.sleep(0.5)
    else:
        return False, 0, 0.0

    def seen() -> bool:
        dets = vision().get("detections") or []
        if len(dets) > n0:  # first frame with it: sim time now, capture time in the detection
            probe_seen.setdefault(dets[-1]["t"], probe.last["sim_time_s"])
        return len(dets) > n0

    waiting = await _until(lambda: vision().get("waiting_for_camera") or seen(), 60.0, 0.005)
    late0, t0 = await _late_loops(srv), time.monotonic()
    ok = waiting and await _until(seen, 60.0, 0.005)
    await asyncio.sleep(0.2)
    return ok, await _late_loops(srv) - late0, time.monotonic() - t0


async def _run(srv: _Server, n_ws: int, n_viser: int) -> dict[str, Any]:
    stop = asyncio.Event()
    clients = [_WsClient() for _ in range(n_ws)]
    sockets: list[Any] = []
    counts = [0] * n_viser
    tasks = [asyncio.create_task(c.run(srv.ws_url, stop, sockets)) for c in clients]
    vurl = f"ws://127.0.0.1:{srv.port}/viewer?token={srv.token}"
    tasks += [asyncio.create_task(_viser_client(vurl, stop, counts, i)) for i in range(n_viser)]
    probe = clients[0]
    try:
        await _until(lambda: len(sockets) == n_ws and all(c.last for c in clients), 30.0, 0.05)
        await asyncio.sleep(1.0)  # settle
        before = (await asyncio.to_thread(srv.api.get, "/api/health")).json()["runner"]
        probe.recording = True
        probe_seen: dict[float, float] = {}  # capture time → sim time of the first frame seen
        runs = [await _place_and_detect(srv, probe, h, probe_seen) for h in HOLES]
        probe.recording = False
        after = (await asyncio.to_thread(srv.api.get, "/api/health")).json()["runner"]
        # the same cell (screws in it), the same clients, as long, nothing detected
        window = sum(w for _ok, _n, w in runs)
        late0 = await _late_loops(srv)
        await asyncio.sleep(window)
        baseline = await _late_loops(srv) - late0
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    f = probe.frames
    rtf = (f[-1][2] - f[0][2]) / (f[-1][1] - f[0][1]) if len(f) > 1 else float("nan")
    dets = probe.last.get("vision", {}).get("detections") or []
    lat = [sim - cap for cap, sim in probe_seen.items()]
    return {
        "overruns": sum(n for _ok, n, _w in runs),
        "camera_window_s": round(window, 2),
        "baseline_overruns": baseline,
        "window_overruns": after["late_loops"] - before["late_loops"],
        "runner_overruns": after["overruns"] - before["overruns"],
        "rtf": round(rtf, 4),
        "max_stall_ms": round(_max_stall_ms(f), 1),
        "detections": sum(ok for ok, _n, _w in runs),
        "detection_latency_s": round(max(lat), 4) if lat else None,
        "detection_error_mm_max": max((d["detection_error_mm"] for d in dets), default=None),
        "window_s": round(f[-1][1] - f[0][1], 2) if len(f) > 1 else 0.0,
    }


def _one(worker: bool, n_ws: int, n_viser: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="cotwin-detect-") as tmp:
        srv = _Server(Path(tmp), {"COTWIN_VISION_WORKER": "1" if worker else "0"})
        try:
            srv.wait_ready()
            return asyncio.run(_run(srv, n_ws, n_viser))
        finally:
            with contextlib.suppress(Exception):
                srv.stop()


def run_detection_live_bench(n_ws: int = 10, n_viser: int = 2) -> dict[str, Any]:
    """Both modes (about a minute in all); keys as in the module docstring."""
    out: dict[str, Any] = {}
    for worker, suffix in ((True, ""), (False, "_inline")):
        r = _one(worker, n_ws, n_viser)
        out[f"live_overruns_during_detection{suffix}"] = r["overruns"]
        out[f"live_overruns_during_detection_runner_overruns{suffix}"] = r["runner_overruns"]
        out[f"live_overruns_baseline{suffix}"] = r["baseline_overruns"]
        out[f"live_overruns_whole_window{suffix}"] = r["window_overruns"]
        out[f"live_camera_window_s{suffix}"] = r["camera_window_s"]
        out[f"live_rtf_with_detection{suffix}"] = r["rtf"]
        out[f"live_max_stall_ms_during_detection{suffix}"] = r["max_stall_ms"]
        out[f"live_detections{suffix}"] = r["detections"]
        out[f"live_detection_latency_s{suffix}"] = r["detection_latency_s"]
        out[f"live_detection_error_mm_max{suffix}"] = r["detection_error_mm_max"]
        out[f"live_detection_window_s{suffix}"] = r["window_s"]
    return out


if __name__ == "__main__":
    import json

    print(json.dumps(run_detection_live_bench(), indent=2))
