"""``cotwin sweep SCENARIO --seeds N``: one scenario over many seeds, on an executor.

A thin form of :func:`sim.runs.sweep.run_sweep` (which also takes grids of gains and
controllers): the runs go to a local process pool (one worker per core by default) or to Ray
(``executor="ray"``). Summary: ``runs`` (each run's scenario summary, its ``events`` and
``curve`` left out, with its ``seed``), ``success_rate`` (for scenarios that report
``success``), ``failures`` (seed and cause), ``table`` (mean/min/max per figure),
``wall_time_s``.
"""

from __future__ import annotations

import os
import time
from typing import Any

from sim.runs.executor import make_executor
from sim.runs.spec import SweepSpec
from sim.runs.sweep import Progress, run_sweep


def sweep(
    name: str,
    seeds: int,
    overrides: dict[str, str] | None = None,
    workers: int | None = None,
    executor: str = "local",
    address: str | None = None,
    progress: Progress | None = None,
) -> dict[str, Any]:
    if seeds < 1:
        raise ValueError(f"--seeds must be >= 1, got {seeds}")
    ov = dict(overrides or {})
    controller = ov.pop("controller", None)
    spec = SweepSpec.model_validate(
        {
            "scenario": name,
            "controller": controller,
            "overrides": ov,
            "grid": {"seed": list(range(seeds))},
        }
    )
    spec.expand()  # a bad key fails here, before any worker starts
    n = max(1, min(workers or (os.cpu_count() or 1), seeds))
    wall0 = time.perf_counter()
    ex = make_executor(executor, address, n)
    try:
        out = run_sweep(spec, ex, progress)
    finally:
        ex.shutdown()
    runs = []
    for r in out["runs"]:
        s = dict(r["summary"] or {"success": False, "failure": r["error"]})
        s.pop("events", None)
        s.pop("curve", None)
        s.setdefault("seed", r["spec"]["seed"])
        runs.append(s)
    ok = [r["success"] for r in runs if "success" in r]
    return {
        "scenario": name,
        "seeds": seeds,
        "executor": executor,
        "success_rate": (sum(ok) / len(ok)) if ok else None,
        "failures": out["summary"]["failures"],
        "table": out["summary"]["groups"],
        "runs": runs,
        "workers": n,
        "wall_time_s": time.perf_counter() - wall0,
    }
