"""Issue 4's claims on the real twin: the Fig. 7 two-screw run, REST mid-run, a seed sweep.

The default suite holds one run of each case (REST in S1 is in ``make test-slow``, beside REST in
S2); they start together in two worker processes (the ``runs`` fixture) and each test waits for
its own, so that two cores run them side by side. The 20-seed sweep is marked slow too."""

from __future__ import annotations

import multiprocessing
from collections.abc import Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from typing import Any

import pytest

from sim.scenarios.sweep import sweep
from sim.scenarios.two_screws import run as two_screws

# Each test waits for its run, and may wait for the runs ahead of it on a loaded machine.
pytestmark = pytest.mark.timeout(1200)

CASES: dict[str, tuple[dict[str, str], int]] = {
    "end_to_end": ({}, 0),
    "rest_in_S1": ({"rest_in": "S1"}, 1),
    "rest_in_S2": ({"rest_in": "S2"}, 1),
    "tilted_15": ({"table.tilt_deg": "15"}, 2),
}


#: the case each test of this module reads (``{param}``: from its parameters)
CASE_OF_TEST = {
    "test_two_screws_end_to_end": "end_to_end",
    "test_rest_mid_run_then_resume": "rest_in_{rest_in}",
    "test_two_screws_on_a_plate_tilted_15_degrees": "tilted_15",
}


def _selected_cases(request: pytest.FixtureRequest) -> list[str]:
    """The cases of the tests selected in this session (``-k`` runs only what it needs)."""
    out = []
    for item in request.session.items:
        if item.module is request.module and "runs" in getattr(item, "fixturenames", ()):
            params = getattr(getattr(item, "callspec", None), "params", {})
            out.append(CASE_OF_TEST[item.originalname].format(**params))
    return [c for c in CASES if c in out]


@pytest.fixture(scope="module")
def runs(request: pytest.FixtureRequest) -> Iterator[dict[str, Future[dict[str, Any]]]]:
    """The two-screw run of each selected case, all started at once on two worker processes
    (spawned: the test process may hold threads); each test waits for its own."""
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=2, mp_context=ctx) as pool:
        yield {c: pool.submit(two_screws, *CASES[c]) for c in _selected_cases(request)}


def test_two_screws_end_to_end(runs: dict[str, Future[dict[str, Any]]]) -> None:
    r = runs["end_to_end"].result()
    assert r["success"], r["failure"]
    assert r["fsm_trace"] == ["S1", "S2", "S1", "S2", "S3"]
    for s in r["screws"]:
        assert s["seated"]
        assert s["peak_force_z_n"] < 100.0  # under the damage limit
        assert s["detection_error_mm"] < 2.0
        assert s["normal_error_deg"] < 2.0
        assert s["human_correction_mm"] > 0.0  # the operator coupled the bit by touch
    assert r["force_curve_similarity"] > 0.7  # the two screws' S2 force curves are alike
    assert r["collision_ticks"] == 0


# REST in S2 (the screw half driven, then driven on) stays in the default suite; REST in S1 is
# the same scenario's other case (make test-slow)
@pytest.mark.parametrize("rest_in", [pytest.param("S1", marks=pytest.mark.slow), "S2"])
def test_rest_mid_run_then_resume(runs: dict[str, Future[dict[str, Any]]], rest_in: str) -> None:
    r = runs[f"rest_in_{rest_in}"].result()
    assert r["success"], r["failure"]
    assert r["rest_at_rest"]
    trace = r["fsm_trace"]
    i = trace.index("S3")
    assert trace[i - 1] == rest_in  # REST from that state went to S3 at once
    assert trace[-1] == "S3" and trace.count("S2") >= 2
    assert all(s["seated"] for s in r["screws"])  # the interrupted screw was driven on
    assert r["collision_ticks"] == 0


def test_sweep_runs_each_seed_in_a_worker_process() -> None:
    """The sweep's machinery on a cheap deterministic scenario (the seed sweep of the task is
    the slow test below): one run per seed, in a process pool, summarised."""
    r = sweep("screw-physics", 2, workers=2)
    assert r["workers"] == 2 and r["seeds"] == 2
    assert sorted(run["seed"] for run in r["runs"]) == [0, 1]
    assert r["runs"][0]["peak_torque_nm"] == r["runs"][1]["peak_torque_nm"]  # deterministic rig
    assert r["success_rate"] is None and r["failures"] == []  # no success to report


@pytest.mark.slow
@pytest.mark.timeout(1800)  # 20 two-screw runs: ~6 min on 2 cores, more on a loaded machine
def test_sweep_over_vision_noise() -> None:
    """Over 20 seeds at least 19 succeed (issue 4); the failures say why. Slow: ``make
    test-slow`` (and CI) runs it; the default suite keeps one run of each scenario above."""
    r = sweep("two-screws", 20)
    assert r["success_rate"] >= 0.95, r["failures"]
    assert all(f["cause"] for f in r["failures"])


def test_two_screws_on_a_plate_tilted_15_degrees(
    runs: dict[str, Future[dict[str, Any]]],
) -> None:
    r = runs["tilted_15"].result()
    assert r["success"], r["failure"]
    for s in r["screws"]:
        assert s["normal_error_deg"] < 2.0
        assert s["detection_error_mm"] < 2.0
