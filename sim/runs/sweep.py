"""``run_sweep(spec, executor)``: a sweep's runs on an executor, then its summary table.

Every run is submitted at once (the executor queues them on its workers); ``progress(done,
total)`` is called as each finishes. Results come back in the sweep's own order
(:meth:`SweepSpec.expand`), whatever order the workers finish in, so the same sweep gives the
same table on any executor.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from concurrent.futures import as_completed
from typing import Any

from sim.runs.execute import RunResult
from sim.runs.executor import Executor
from sim.runs.spec import SweepSpec
from sim.runs.summary import summarise

Progress = Callable[[int, int], None]


def run_sweep(
    spec: SweepSpec, executor: Executor, progress: Progress | None = None
) -> dict[str, Any]:
    """``{scenario, executor, runs: [RunResult as JSON], summary, wall_time_s}``."""
    runs = spec.expand()
    wall0 = time.perf_counter()
    futures = [executor.submit(r) for r in runs]
    index = {id(f): i for i, f in enumerate(futures)}
    results: list[RunResult | None] = [None] * len(runs)
    for n, fut in enumerate(as_completed(futures), start=1):
        results[index[id(fut)]] = RunResult.model_validate(fut.result())
        if progress is not None:
            progress(n, len(runs))
    done = [r for r in results if r is not None]
    varied = [k for k in spec.grid] + sorted({k for c in spec.cases for k in c})
    return {
        "scenario": spec.scenario,
        "executor": executor.name,
        "runs": [r.model_dump(mode="json") for r in done],
        "summary": summarise(done, varied),
        "wall_time_s": time.perf_counter() - wall0,
    }
