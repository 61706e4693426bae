"""A sweep's summary table.

Runs are grouped by their grid point without the seed (``{"controller": "adaptive",
"kf_z": 0.003}``: every seed of that point in one group). Each group gives, for every numeric
figure of the scenario's summary (top-level numbers; booleans as the fraction true), ``n``,
``mean``, ``min`` and ``max``; wall-clock keys are left out (:data:`sim.runs.execute.WALL_KEYS`).
``failures`` lists every run that failed (the exception) or that the scenario reports as not a
success (its ``failure`` cause), with its seed and point.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from sim.runs.execute import WALL_KEYS, RunResult


def point(result: RunResult, varied: Sequence[str]) -> dict[str, Any]:
    """The grid point of a run: the varied keys but the seed, with this run's values."""
    spec = result.spec
    out: dict[str, Any] = {}
    for key in varied:
        if key == "seed":
            continue
        out[key] = spec.controller if key == "controller" else spec.overrides.get(key)
    return out


def _figures(summary: dict[str, Any]) -> dict[str, float]:
    out: dict[str, float] = {}
    for key, value in summary.items():
        if key in WALL_KEYS:
            continue
        if isinstance(value, bool):
            out[key] = 1.0 if value else 0.0
        elif isinstance(value, int | float) and math.isfinite(float(value)):
            out[key] = float(value)
    return out


def summarise(results: Sequence[RunResult], varied: Sequence[str] = ()) -> dict[str, Any]:
    """``{groups: [{point, runs, figures: {name: {n, mean, min, max}}}], failures, runs, done,
    failed}`` for ``results`` (in any order)."""
    groups: dict[str, dict[str, Any]] = {}
    failures: list[dict[str, Any]] = []
    for r in results:
        p = point(r, varied)
        key = repr(sorted(p.items()))
        g = groups.setdefault(key, {"point": p, "runs": 0, "values": {}})
        g["runs"] += 1
        if r.status != "done" or r.summary is None:
            failures.append({"seed": r.spec.seed, "point": p, "cause": r.error})
            continue
        if r.summary.get("success") is False:
            failures.append({"seed": r.spec.seed, "point": p, "cause": r.summary.get("failure")})
        for name, v in _figures(r.summary).items():
            g["values"].setdefault(name, []).append(v)
    table = []
    for g in groups.values():
        figures = {
            name: {"n": len(vs), "mean": sum(vs) / len(vs), "min": min(vs), "max": max(vs)}
            for name, vs in g["values"].items()
        }
        table.append({"point": g["point"], "runs": g["runs"], "figures": figures})
    done = sum(1 for r in results if r.status == "done")
    return {
        "runs": len(results),
        "done": done,
        "failed": len(results) - done,
        "groups": table,
        "failures": failures,
    }
