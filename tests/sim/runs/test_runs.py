"""Scripted runs and sweeps (issue 12): specs validated like ``--set``, the grid's order, the
summary table, and the same sweep on the local pool and on a real local Ray cluster giving the
same summaries (the runs are deterministic), a running run cancelled."""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

import pytest
from pydantic import ValidationError

from sim.runs.execute import RunResult, deterministic, execute
from sim.runs.executor import LocalExecutor, RayExecutor
from sim.runs.spec import RunSpec, SpecError, SweepSpec
from sim.runs.summary import summarise
from sim.runs.sweep import run_sweep


@pytest.mark.parametrize(
    ("fields", "key"),
    [
        ({"scenario": "insert", "overrides": {"nokey": 1}}, "overrides.nokey"),
        ({"scenario": "insert", "overrides": {"kf_z": -1.0}}, "overrides.kf_z"),
        ({"scenario": "insert", "overrides": {"K_d": 1e9}}, "overrides.K_d"),
        ({"scenario": "insert", "overrides": {"tail_s": "soon"}}, "overrides.tail_s"),
        ({"scenario": "two-screws", "overrides": {"rest_in": "S9"}}, "overrides.rest_in"),
        ({"scenario": "screw-physics", "overrides": {"rig.nokey": 1}}, "overrides.rig.nokey"),
        ({"scenario": "screw-physics", "controller": "adaptive"}, "controller"),
        ({"scenario": "nope"}, "scenario"),
    ],
)
def test_a_bad_spec_is_refused_naming_the_key(fields: dict[str, Any], key: str) -> None:
    with pytest.raises(SpecError) as err:
        RunSpec.model_validate(fields).check()
    assert err.value.field == key


@pytest.mark.parametrize(
    "fields",
    [
        {"scenario": "insert", "seed": False},
        {"scenario": "insert", "seed": -1},
        {"scenario": "insert", "seed": 2**70},
        {"scenario": "insert", "controller": "pid"},
        {"scenario": "insert", "overrides": {"kf_z": [0.001]}},
        {"scenario": "insert", "surprise": 1},
    ],
)
def test_malformed_specs_fail_validation(fields: dict[str, Any]) -> None:
    with pytest.raises(ValidationError):
        RunSpec.model_validate(fields)


def test_a_grid_expands_in_a_stable_order_with_seed_and_controller_as_fields() -> None:
    sweep = SweepSpec(
        scenario="insert",
        overrides={"tail_s": 0.5},
        grid={"controller": ["adaptive", "impedance"], "kf_z": [0.001, 0.003], "seed": [4, 5]},
    )
    runs = sweep.expand()
    assert len(runs) == 8
    assert [(r.controller, r.overrides["kf_z"], r.seed) for r in runs[:3]] == [
        ("adaptive", 0.001, 4),
        ("adaptive", 0.001, 5),
        ("adaptive", 0.003, 4),
    ]
    assert all(r.overrides["tail_s"] == 0.5 for r in runs)
    assert runs[-1].scenario_overrides() == {
        "tail_s": "0.5",
        "kf_z": "0.003",
        "controller": "impedance",
    }
    with pytest.raises(SpecError) as err:
        SweepSpec(scenario="insert", grid={"kf_z": []}).expand()
    assert err.value.field == "grid.kf_z"
    with pytest.raises(SpecError) as err:
        SweepSpec(scenario="insert", grid={"kf_z": [0.001, -2.0]}).expand()
    assert err.value.field == "overrides.kf_z"


def _result(seed: int, kf: float, **summary: Any) -> RunResult:
    spec = RunSpec(scenario="insert", seed=seed, overrides={"kf_z": kf})
    return RunResult(
        spec=spec,
        status="done",
        summary=summary,
        wall_time_s=1.0,
        versions={},
        worker="w",
    )


def test_the_summary_groups_seeds_of_a_point_and_lists_failures() -> None:
    results = [
        _result(0, 0.001, peak_n=10.0, seated=True, wall_time_s=3.0),
        _result(1, 0.001, peak_n=14.0, seated=False, success=False, failure="stalled"),
        _result(0, 0.003, peak_n=7.0, seated=True),
        RunResult(
            spec=RunSpec(scenario="insert", seed=1, overrides={"kf_z": 0.003}),
            status="failed",
            error="RuntimeError: diverged",
            wall_time_s=0.1,
            versions={},
            worker="w",
        ),
    ]
    s = summarise(results, ["kf_z", "seed"])
    assert (s["runs"], s["done"], s["failed"]) == (4, 3, 1)
    g1, g3 = s["groups"]
    assert g1["point"] == {"kf_z": 0.001} and g1["runs"] == 2
    assert g1["figures"]["peak_n"] == {"n": 2, "mean": 12.0, "min": 10.0, "max": 14.0}
    assert g1["figures"]["seated"]["mean"] == 0.5
    assert "wall_time_s" not in g1["figures"]
    assert g3["figures"]["peak_n"] == {"n": 1, "mean": 7.0, "min": 7.0, "max": 7.0}
    assert s["failures"] == [
        {"seed": 1, "point": {"kf_z": 0.001}, "cause": "stalled"},
        {"seed": 1, "point": {"kf_z": 0.003}, "cause": "RuntimeError: diverged"},
    ]


def test_a_failing_run_is_a_failed_result_with_its_cause() -> None:
    # a valid spec whose scenario raises at run time: screw-physics rejects a key at run time
    r = execute({"scenario": "abuse", "overrides": {"cases": "no_such_case"}})
    assert r.status == "failed" and r.summary is None
    assert r.error is not None and "no_such_case" in r.error


#: 8 cheap deterministic runs: the screw rig at four run-down forces, two seeds each
SWEEP = SweepSpec(
    scenario="screw-physics", grid={"rig.rundown_force_n": [20.0, 30.0, 40.0, 50.0], "seed": [0, 1]}
)


@pytest.mark.slow  # a sweep (16 runs on two executors and a Ray cluster): make test-slow
@pytest.mark.timeout(900)
def test_the_same_sweep_on_the_pool_and_on_ray_gives_the_same_summaries(tmp_path: Path) -> None:
    pool = LocalExecutor(workers=2)
    try:
        local = run_sweep(SWEEP, pool)
    finally:
        pool.shutdown()
    ray = RayExecutor("local", num_cpus=2)
    try:
        on_ray = run_sweep(SWEEP, ray)
        # Ray's workers (alive while the cluster is) run below this process's priority, as the
        # pool's do: Ray's raylet lowers them itself (worker_niceness 15)
        pids = {int(r["worker"].rsplit(":", 1)[1]) for r in on_ray["runs"]}
        stat = lambda p: Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()  # noqa: E731
        assert all(int(stat(p)[16]) > os.nice(0) for p in pids)
        _cancel_a_running_ray_task(ray, tmp_path)  # the same cluster: it takes a while to start
    finally:
        ray.shutdown()
    assert (local["executor"], on_ray["executor"]) == ("local", "ray")
    assert len(local["runs"]) == len(on_ray["runs"]) == 8
    assert all(r["status"] == "done" for r in local["runs"] + on_ray["runs"])
    # the same spec in the same slot, and the same figures to the last bit
    for a, b in zip(local["runs"], on_ray["runs"], strict=True):
        assert a["spec"] == b["spec"]
        assert deterministic(a["summary"]) == deterministic(b["summary"])
    assert local["summary"] == on_ray["summary"]
    # each run went to a worker process, not this one
    assert all(not r["worker"].endswith(f":{_pid()}") for r in local["runs"] + on_ray["runs"])
    # the sweep varied what it says it varied: torque grows with the run-down push
    torques = [g["figures"]["rundown_torque_nm"]["mean"] for g in local["summary"]["groups"]]
    assert torques == sorted(torques) and torques[0] < torques[-1]


def _cancel_a_running_ray_task(ray: RayExecutor, tmp_path: Path) -> None:
    """A Ray task that is running (its twin's sim time is growing) is cancelled: its future
    ends without a result and the worker stops (the sim time it reports stops growing)."""
    from sim.runs.progress import read_sim_time

    path = tmp_path / "ray.simtime"
    fut = ray.submit(RunSpec(scenario="two-screws"), None, str(path))
    deadline = time.monotonic() + 240
    while (read_sim_time(path) or 0.0) < 0.5:
        assert time.monotonic() < deadline and not fut.done(), "the Ray task never ran"
        time.sleep(0.1)
    assert ray.cancel(fut)
    with pytest.raises(Exception):  # noqa: B017 - Ray's own cancellation/crash error
        fut.result(timeout=120)
    stopped = read_sim_time(path)
    time.sleep(1.0)  # the worker was killed: nothing writes the file any more
    assert read_sim_time(path) == stopped
    assert not ray.cancel(fut)  # done: nothing left to cancel


def _pid() -> int:
    import os

    return os.getpid()


@pytest.mark.timeout(300)
def test_a_running_run_is_cancelled_and_its_worker_stopped() -> None:
    pool = LocalExecutor(workers=1)
    try:
        fut = pool.submit(RunSpec(scenario="two-screws"))
        deadline = time.monotonic() + 120
        while not fut.running() and time.monotonic() < deadline:
            time.sleep(0.05)
        assert fut.running()
        assert pool.cancel(fut)
        assert fut.cancelled()
        # the pool still works after its worker was killed
        after = pool.submit(RunSpec(scenario="screw-physics")).result(timeout=240)
        assert after.status == "done"
    finally:
        pool.shutdown()
