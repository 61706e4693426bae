"""Bounded work under load: GO latency while ``step`` bursts keep the sim thread busy.

``run_bounds_bench()`` starts a real ``cotwin serve`` (``bench.live._Server``, loopback only),
and ``repeats`` times: pauses, sends 3 parallel ``POST /api/sim/step {"n": MAX_STEP_TICKS}``,
waits until they have started (sim time moves), then times one ``POST /api/buttons/go`` from
send to answer (wall clock, ms). Returns ``go_latency_ms_during_step_burst_p50`` / ``_max``,
``go_during_step_burst_ok`` (GOs answered 200 while a step of the burst was still running) and
``go_latency_repeats``. Before chunked steps a GO waited for the whole burst (504 after 10 s).
"""

from __future__ import annotations

import os
import statistics
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx

from bench.live import _Server
from server.schemas import MAX_STEP_TICKS

TOKEN = "bench-operator-token"


def _burst_and_go(api: httpx.Client, n: int) -> tuple[float, bool]:
    api.post("/api/sim/pause")
    t0 = api.get("/api/state").json()["sim_time_s"]
    steps = [
        threading.Thread(target=api.post, args=("/api/sim/step",), kwargs={"json": {"n": n}})
        for _ in range(3)
    ]
    for th in steps:
        th.start()
    end = time.monotonic() + 30
    while api.get("/api/state").json()["sim_time_s"] <= t0 and time.monotonic() < end:
        time.sleep(0.002)
    t = time.perf_counter()
    r = api.post("/api/buttons/go")
    ms = (time.perf_counter() - t) * 1e3
    during = any(th.is_alive() for th in steps)
    for th in steps:
        th.join(120)
    return ms, r.status_code == 200 and during


def run_bounds_bench(repeats: int = 10, n: int = MAX_STEP_TICKS) -> dict[str, Any]:
    os.environ.setdefault("COTWIN_OPERATOR_TOKEN", TOKEN)
    os.environ["COTWIN_VIEWER"] = "0"
    with tempfile.TemporaryDirectory(prefix="cotwin-bounds-") as tmp:
        srv = _Server(Path(tmp))
        try:
            srv.wait_ready()
            token = os.environ["COTWIN_OPERATOR_TOKEN"]
            headers = {"Authorization": f"Bearer {token}"}
            with httpx.Client(base_url=srv.url, headers=headers, timeout=120) as api:
                runs = [_burst_and_go(api, n) for _ in range(repeats)]
                api.post("/api/sim/resume")
        finally:
            srv.stop()
    lat = [ms for ms, _ in runs]
    return {
        "go_latency_ms_during_step_burst_p50": statistics.median(lat),
        "go_latency_ms_during_step_burst_max": max(lat),
        "go_during_step_burst_ok": sum(ok for _, ok in runs),
        "go_latency_repeats": repeats,
        "go_latency_step_burst": f"3 x {n} ticks",
    }


if __name__ == "__main__":
    import json
    import sys

    print(json.dumps(run_bounds_bench(n=int(sys.argv[1]) if len(sys.argv) > 1 else MAX_STEP_TICKS)))
