"""Memory across resets: the old cell is freed at once (no reference cycles), and the server
process's resident size stays flat over many resets through the runner (real Twin)."""

from __future__ import annotations

import gc
import math
import weakref
from collections.abc import Iterator

import pytest

from server.memory import rss_mb
from server.runner import SimRunner
from sim.twin import Twin


def test_reset_frees_the_old_cell_without_the_cycle_collector() -> None:
    tw = Twin(seed=0)
    tw.advance(50)
    old = [weakref.ref(o) for o in (tw.world, tw.perception, tw.operator, tw.controller)]
    old.append(weakref.ref(tw.perception.tracker))
    gc.disable()
    try:
        tw.reset(1)
        alive = [type(r()).__name__ for r in old if r() is not None]
    finally:
        gc.enable()
    assert alive == []  # freed by reference counting alone: nothing in a cycle
    tw.advance(10)
    assert tw.world.t > 0  # the new cell runs


@pytest.fixture
def runner() -> Iterator[SimRunner]:
    r = SimRunner(lambda: Twin(seed=0), speed=math.inf)
    r.start()
    yield r
    r.stop()


def _rss_after_resets(runner: SimRunner, counts: tuple[int, ...]) -> dict[int, float]:
    out: dict[int, float] = {}
    done = 0
    for n in counts:
        while done < n:
            runner.reset(done).result(60)
            done += 1
        out[n] = rss_mb()
    return out


def test_memory_flat_over_60_resets(runner: SimRunner) -> None:
    rss = _rss_after_resets(runner, (10, 60))
    assert runner.status()["generation"] == 60
    assert rss[60] <= 1.10 * rss[10], rss  # before the fix: +12 MB a reset (≈ 700 MB here)


@pytest.mark.slow
def test_memory_after_200_resets_within_10_percent_of_after_10(runner: SimRunner) -> None:
    rss = _rss_after_resets(runner, (10, 200))
    assert rss[200] <= 1.10 * rss[10], rss
