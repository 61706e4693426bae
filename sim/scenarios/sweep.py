"""``cotwin sweep SCENARIO --seeds N``: one scenario over many seeds, in worker processes.

The runs go to a local process pool (one worker per core by default); a cluster engine can
stand behind the same :func:`sweep` signature later. Summary: ``runs`` (each run's summary, its
``events`` left out), ``success_rate`` (for scenarios that report ``success``), ``failures``
(seed and cause), ``wall_time_s``.
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ProcessPoolExecutor
from typing import Any

from sim import scenarios


def _one(args: tuple[str, dict[str, str], int]) -> dict[str, Any]:
    name, overrides, seed = args
    out = scenarios.load(name)(overrides=dict(overrides), seed=seed)
    out.pop("events", None)
    out.pop("curve", None)
    out.setdefault("seed", seed)
    return out


def sweep(
    name: str,
    seeds: int,
    overrides: dict[str, str] | None = None,
    workers: int | None = None,
) -> dict[str, Any]:
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    scenarios.load(name)  # unknown names fail here, before any worker starts
    wall0 = time.perf_counter()
    jobs = [(name, dict(overrides or {}), s) for s in range(seeds)]
    n = max(1, min(workers or (os.cpu_count() or 1), seeds))
    if n == 1:
        runs = [_one(j) for j in jobs]
    else:
        with ProcessPoolExecutor(max_workers=n) as pool:
            runs = list(pool.map(_one, jobs))
    ok = [r["success"] for r in runs if "success" in r]
    return {
        "scenario": name,
        "seeds": seeds,
        "success_rate": (sum(ok) / len(ok)) if ok else None,
        "failures": [
            {"seed": r["seed"], "cause": r.get("failure")}
            for r in runs
            if r.get("success") is False
        ],
        "runs": runs,
        "workers": n,
        "wall_time_s": time.perf_counter() - wall0,
    }
