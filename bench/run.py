"""``make bench``: performance figures as one JSON object (also written to ``--out``).

Headless: the full loop of the twin (physics + estimator + contact-adaptive controller + planner
+ FSM, vision off) at 1 kHz, against bare ``mj_step`` of the same model in the same run, one core.
Live (when ``bench/live.py`` is present and ``--no-live`` is not given): a real server with
WebSocket and viser clients on loopback.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import mujoco

from sim.config import apply_overrides, load_config
from sim.twin import Twin


def headless(ticks: int = 5000) -> dict[str, float]:
    cfg = apply_overrides(load_config(), {"vision.enabled": False})
    tw = Twin(cfg)
    tw.advance(200)  # warm-up
    t0 = time.perf_counter()
    tw.advance(ticks)
    full = (time.perf_counter() - t0) / ticks
    m, d = tw.world.model, tw.world.data
    t0 = time.perf_counter()
    for _ in range(ticks):
        mujoco.mj_step(m, d)
    bare = (time.perf_counter() - t0) / ticks
    dt = tw.dt
    return {
        "rtf_headless": dt / full,
        "rtf_bare_mj_step": dt / bare,
        "us_per_tick": full * 1e6,
        "us_per_bare_step": bare * 1e6,
        "ticks": float(ticks),
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="bench")
    p.add_argument("--out", default="bench.json")
    p.add_argument("--ticks", type=int, default=5000)
    p.add_argument("--no-live", action="store_true")
    args = p.parse_args(argv)
    result: dict[str, object] = {"headless": headless(args.ticks)}
    result.update(result["headless"])  # type: ignore[arg-type]
    if not args.no_live:
        try:
            from bench.live import run_live_bench
        except ImportError:
            print("bench: bench/live.py not available, live figures skipped", file=sys.stderr)
        else:
            result.update(run_live_bench())
    text = json.dumps(result, indent=2, default=float)
    with open(args.out, "w") as f:
        f.write(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
