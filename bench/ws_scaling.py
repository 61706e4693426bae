"""WebSocket scaling: what 1, 10 and 50 live telemetry clients cost the server.

``run_ws_scaling_bench()`` starts one real ``cotwin serve`` (``bench.live._Server``: loopback,
the operator token, ``/ws?token=``; the 3D viewer on, no viser client) and, for each count n,
connects n clients (one parses every message and gives the real-time factor, the others only
count telemetry messages), lets them settle, measures for ``window_s`` and disconnects them.
For each n (``ws_clients_scaling[str(n)]``):

* ``live_rtf``: Δ sim_time_s / Δ t_wall_tick seen by the parsing client over the window;
* ``msgs_per_s_min`` / ``msgs_per_s_mean``: telemetry messages per second per client;
* ``server_cpu_s_per_s``: the server process's CPU time (user + system, /proc) per second of
  wall time over the window, and ``server_cpu_per_client_ms_per_s``: its growth over the
  1-client figure divided by the added clients (ms of CPU per second per client).

``server_idle_cpu_s_per_s``: the same server's CPU time per second with no WebSocket client,
``{"no_client": …, "viser_client": …}``: nobody watching (the 3D view draws nothing then,
``server.viewer.ViewerService._watched``), and one viser client through ``/viewer``
(``bench.live._viser_client``: the view draws at its rate): what an idle twin costs, and what the
3D view adds.

``ws_clients_scaling_linear``: True when the server's CPU per second grows at most linearly in
the number of clients: the per-client growth from 10 to 50 clients
(``ws_cpu_per_client_ms_per_s_10_to_50``) is not above the one from 1 to 10 (with 20 % + 0.5 ms/s
slack for a shared machine). The real-time factors are figures of their own (a loaded machine
lowers them whatever the client count).
"""

from __future__ import annotations

import asyncio
import contextlib
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.live import HOST, _Server, _until, _viser_client, _WsClient
from bench.load import _Counter

COUNTS = (1, 10, 50)


def _cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


async def _cpu_window(srv: _Server, window_s: float) -> tuple[float, float]:
    """The server's CPU s per s over the next ``window_s``, and the window measured [s]."""
    cpu0, t0 = _cpu_s(srv.proc.pid), time.monotonic()
    await asyncio.sleep(window_s)
    cpu1, t1 = _cpu_s(srv.proc.pid), time.monotonic()
    return (cpu1 - cpu0) / (t1 - t0), t1 - t0


async def _measure(srv: _Server, n: int, window_s: float) -> dict[str, float]:
    stop = asyncio.Event()
    probe = _WsClient()
    counters = [_Counter() for _ in range(n - 1)]
    sockets: list[Any] = []
    tasks = [asyncio.create_task(probe.run(srv.ws_url, stop, sockets))]
    tasks += [asyncio.create_task(c.run(srv.ws_url, stop)) for c in counters]
    try:
        ok = await _until(lambda: bool(probe.last) and all(c.connected for c in counters), 30, 0.05)
        if not ok:
            raise RuntimeError(f"{n} WebSocket clients did not all connect in time")
        await asyncio.sleep(1.0)  # settle
        for c in (probe, *counters):
            c.recording = True
        cpu, wall = await _cpu_window(srv, window_s)
        for c in (probe, *counters):
            c.recording = False
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    rates = [len(probe.frames) / wall] + [c.count / wall for c in counters]
    f = probe.frames
    rtf = (f[-1][2] - f[0][2]) / (f[-1][1] - f[0][1]) if len(f) > 1 else float("nan")
    return {
        "live_rtf": round(rtf, 4),
        "msgs_per_s_min": round(min(rates), 2),
        "msgs_per_s_mean": round(statistics.fmean(rates), 2),
        "server_cpu_s_per_s": round(cpu, 4),
    }


async def _idle(srv: _Server, window_s: float, viser: bool) -> float:
    """The server's CPU s per s over ``window_s`` with no WebSocket client; ``viser``: one
    viser client watching the 3D view."""
    stop = asyncio.Event()
    counts = [0]
    url = f"ws://{HOST}:{srv.port}/viewer?token={srv.token}"
    tasks = [asyncio.create_task(_viser_client(url, stop, counts, 0))] if viser else []
    try:
        # more than the stored scene (a few messages): the view draws for this client
        if viser and not await _until(lambda: counts[0] > 20, 30, 0.05):
            raise RuntimeError("the 3D view did not stream to its viser client in time")
        await asyncio.sleep(1.0)  # settle
        cpu, _wall = await _cpu_window(srv, window_s)
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    return round(cpu, 4)


def run_ws_scaling_bench(window_s: float = 8.0) -> dict[str, Any]:
    """About 60 s; keys as in the module docstring."""
    with tempfile.TemporaryDirectory(prefix="cotwin-ws-scaling-") as tmp:
        srv = _Server(Path(tmp))
        try:
            srv.wait_ready()
            idle = {
                "no_client": asyncio.run(_idle(srv, window_s, viser=False)),
                "viser_client": asyncio.run(_idle(srv, window_s, viser=True)),
            }
            per = {n: asyncio.run(_measure(srv, n, window_s)) for n in COUNTS}
        finally:
            with contextlib.suppress(Exception):
                srv.stop()
    base = per[COUNTS[0]]["server_cpu_s_per_s"]
    for n in COUNTS[1:]:
        grow = (per[n]["server_cpu_s_per_s"] - base) / (n - COUNTS[0])
        per[n]["server_cpu_per_client_ms_per_s"] = round(grow * 1e3, 3)
    g10 = per[10]["server_cpu_per_client_ms_per_s"]
    g50 = (per[50]["server_cpu_s_per_s"] - per[10]["server_cpu_s_per_s"]) / 40 * 1e3
    linear = g50 <= 1.2 * max(g10, 0.0) + 0.5
    return {
        "server_idle_cpu_s_per_s": idle,
        "ws_clients_scaling": {str(n): v for n, v in per.items()},
        "ws_cpu_per_client_ms_per_s_10_to_50": round(g50, 3),
        "ws_clients_scaling_linear": bool(linear),
    }


if __name__ == "__main__":
    import json

    print(json.dumps(run_ws_scaling_bench(), indent=2))
