"""Load benchmark: a two-screw run driven on a real ``cotwin serve`` while 50 WebSocket clients
watch (10 of them never read), then the server's memory over many resets.

``run_load_bench()`` starts the server in a subprocess (bench.live's ``_Server``: operator token
from ``COTWIN_OPERATOR_TOKEN``, WebSocket ``?token=``), connects ``n_ws`` clients from this
process, ``n_silent`` of which connect and never read (their socket buffers fill; the server
must not slow down for them), and drives the paper's two-screw run over REST as the operator
would (place screw 1, GO, place screw 4, couple by touch, GO, ...; ``sim.scenarios.two_screws``
does the same headless). Figures:

* ``live_rtf_loaded``: Δ sim_time_s / Δ t_wall_tick seen by a reading client over the run;
  ``live_rtf_server_loaded`` the runner's own 1-s figure at the end, ``live_overruns_loaded``;
* ``ws_msgs_per_s_min_loaded`` / ``_mean_loaded``: telemetry messages per second of the reading
  clients over the run (the slowest one / the mean);
* ``load_two_screws_seated``: screws seated at the end (2 = the run completed),
  ``load_run_wall_s`` the run's wall time, ``load_failure`` why it did not complete (or null);
* ``rss_growth_mb_per_100_resets``: the server process's resident size after
  ``10 + resets`` resets minus after 10, per 100 resets [MB]; ``rss_after_10_resets_mb`` too.

Only 127.0.0.1 is used; every wait is bounded in time.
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

from websockets.asyncio.client import ClientConnection, connect

from bench.live import _Server, _until, _WsClient

HOLES = (1, 4)


def _rss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 1e6


class _Counter:
    """A reading client that only counts telemetry messages (no JSON parsing: the bench's own
    CPU should go to receiving, so that the figure is the server's)."""

    def __init__(self) -> None:
        self.count = 0
        self.recording = False
        self.connected = False

    async def run(self, url: str, stop: asyncio.Event) -> None:
        async with connect(url, max_size=2**22, close_timeout=1) as ws:
            self.connected = True
            while not stop.is_set():
                try:
                    raw = await asyncio.wait_for(ws.recv(), 0.5)
                except TimeoutError:
                    continue
                if self.recording and '"type":"telemetry"' in raw:
                    self.count += 1


async def _silent(url: str, stop: asyncio.Event, out: list[ClientConnection]) -> None:
    """Connect and never read: websockets stops reading the socket once 1 message is queued."""
    async with connect(url, max_queue=1, close_timeout=1) as ws:
        out.append(ws)
        await stop.wait()


async def _drive_two_screws(srv: _Server, probe: _WsClient, limit_s: float) -> dict[str, Any]:
    """The operator's two-screw run over REST, following the probe's telemetry."""

    async def post(path: str, body: dict[str, Any] | None = None) -> int:
        r = await asyncio.to_thread(srv.api.post, path, json=body)
        return r.status_code

    t0 = time.monotonic()
    await post("/api/screws", {"hole": HOLES[0]})
    placed_second, coupled_at = False, dict[int, float]()
    failure: str | None = "time limit"
    seated: set[int] = set()
    while time.monotonic() - t0 < limit_s:
        await asyncio.sleep(0.1)
        st = probe.last
        if st.get("fault"):
            failure = f"reflex: {st['fault']}"
            break
        state, phase, queue = st.get("fsm_state"), st.get("fsm_phase"), st.get("queue") or []
        screws = {sc.get("hole"): sc for sc in st.get("screws") or []}
        seated = {h for h, sc in screws.items() if sc.get("seated")}
        if state == "IDLE" and not queue and seated >= set(HOLES):
            failure = None
            break
        if state == "IDLE" and queue:
            await post("/api/buttons/go")
            await _until(lambda: probe.last.get("fsm_state") != "IDLE", 5.0)
            if not placed_second:
                placed_second = True
                await post("/api/screws", {"hole": HOLES[1]})
        elif state == "S1" and phase == "coupling" and st.get("current_screw"):
            hole = int(str(st["current_screw"]).split("-")[1])
            if hole not in coupled_at:  # 409 while the operator is busy: try again later
                if await post("/api/human/couple", {"hole": hole}) == 200:
                    coupled_at[hole] = time.monotonic()
            elif screws.get(hole, {}).get("engaged") and time.monotonic() - coupled_at[hole] > 1.5:
                await post("/api/buttons/go")  # the hand has let go: drive it
                await _until(lambda: probe.last.get("fsm_state") != "S1", 5.0)
    return {
        "load_two_screws_seated": len(seated & set(HOLES)),
        "load_run_wall_s": round(time.monotonic() - t0, 2),
        "load_failure": failure,
    }


async def _loaded_run(srv: _Server, n_ws: int, n_silent: int, limit_s: float) -> dict[str, Any]:
    stop = asyncio.Event()
    probe = _WsClient()  # parses every message: the driver follows its telemetry
    counters = [_Counter() for _ in range(n_ws - n_silent - 1)]
    sockets: list[ClientConnection] = []
    silent: list[ClientConnection] = []
    tasks = [asyncio.create_task(probe.run(srv.ws_url, stop, sockets))]
    tasks += [asyncio.create_task(c.run(srv.ws_url, stop)) for c in counters]
    tasks += [asyncio.create_task(_silent(srv.ws_url, stop, silent)) for _ in range(n_silent)]
    try:
        ok = await _until(
            lambda: (
                bool(probe.last) and all(c.connected for c in counters) and len(silent) == n_silent
            ),
            30.0,
            0.05,
        )
        if not ok:
            raise RuntimeError("the WebSocket clients did not all connect in time")
        await asyncio.sleep(1.0)  # settle
        for c in (probe, *counters):
            c.recording = True
        t_start = time.time()
        run = await _drive_two_screws(srv, probe, limit_s)
        for c in (probe, *counters):
            c.recording = False
        window = time.time() - t_start
        health = await asyncio.to_thread(lambda: srv.api.get("/api/health").json())
    finally:
        stop.set()
        await asyncio.gather(*tasks, return_exceptions=True)
    rates = [len(probe.frames) / window] + [c.count / window for c in counters]
    f = probe.frames
    rtf = (f[-1][2] - f[0][2]) / (f[-1][1] - f[0][1]) if len(f) > 1 else float("nan")
    return {
        "live_rtf_loaded": round(rtf, 4),
        "live_rtf_server_loaded": health["runner"]["rtf"],
        "live_overruns_loaded": health["runner"]["overruns"],
        "ws_msgs_per_s_min_loaded": round(min(rates), 2),
        "ws_msgs_per_s_mean_loaded": round(statistics.fmean(rates), 2),
        "load_ws_clients": n_ws,
        "load_ws_silent_clients": n_silent,
        "load_window_s": round(window, 2),
        **run,
        "load_store": health.get("store"),
    }


def _reset_growth(srv: _Server, resets: int) -> dict[str, float]:
    def reset(n: int) -> None:
        for i in range(n):
            srv.api.post("/api/sim/reset", json={"seed": i % 1000}).raise_for_status()

    reset(10)
    time.sleep(0.5)
    r10 = _rss_mb(srv.proc.pid)
    reset(resets)
    time.sleep(0.5)
    r_end = _rss_mb(srv.proc.pid)
    return {
        "rss_after_10_resets_mb": round(r10, 1),
        f"rss_after_{10 + resets}_resets_mb": round(r_end, 1),
        "rss_growth_mb_per_100_resets": round((r_end - r10) * 100 / resets, 1),
    }


def run_load_bench(
    n_ws: int = 50, n_silent: int = 10, limit_s: float = 180.0, resets: int = 100
) -> dict[str, Any]:
    """Run the load benchmark (the run takes about a minute, the resets about as long)."""
    with tempfile.TemporaryDirectory(prefix="cotwin-load-") as tmp:
        srv = _Server(Path(tmp))
        try:
            srv.wait_ready()
            out = asyncio.run(_loaded_run(srv, n_ws, n_silent, limit_s))
            out.update(_reset_growth(srv, resets))
            return out
        finally:
            with contextlib.suppress(Exception):
                srv.stop()


if __name__ == "__main__":
    import json

    print(json.dumps(run_load_bench(), indent=2))
