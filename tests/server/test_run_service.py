"""Scripted runs in the server's store (issue 12), without HTTP: submitted, executed in a worker
process, recorded with summary and telemetry; cancelled; a sweep's table; runs cut off by a
stopped server marked aborted when the store is opened again."""

from __future__ import annotations

import sqlite3
import time
from pathlib import Path
from typing import Any

import pytest

from server.run_records import RunRecords, path_of
from server.run_service import RunConflict, RunService
from sim.runs.record import load
from sim.runs.spec import RunSpec, SweepSpec


def _wait(records: RunRecords, run_id: int, statuses: set[str], timeout: float = 240) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        row = records.get(run_id)
        if row is not None and row["status"] in statuses:
            return row
        time.sleep(0.1)
    raise AssertionError(f"run {run_id} never reached {statuses}: {records.get(run_id)}")


@pytest.fixture
def service(tmp_path: Path) -> Any:
    svc = RunService(RunRecords(tmp_path / "runs.db"), workers=2)
    yield svc
    svc.shutdown()


@pytest.mark.timeout(600)
def test_a_run_is_executed_recorded_and_exported(service: RunService) -> None:
    events: list[dict[str, Any]] = []
    service.listeners.append(events.append)
    spec = RunSpec(scenario="insert", overrides={"tail_s": 0.3}, seed=2, tags=("smoke",))
    rid = service.submit(spec.check(), record_hz=100.0)
    assert service.records.get(rid)["status"] in ("queued", "running")
    row = _wait(service.records, rid, {"done", "failed"})
    assert row["status"] == "done", row["error"]
    assert row["progress"] == 1.0 and row["seed"] == 2 and row["tags"] == ["smoke"]
    assert row["summary"]["screw_seated"] is True
    assert row["sim_time_s"] == row["summary"]["sim_time_s"]
    assert set(row["versions"]) == {"cotwin", "mujoco"}
    blob = service.records.telemetry(rid)
    assert blob is not None
    cols, _meta = load(blob)
    assert abs(len(cols["t"]) - row["sim_time_s"] * 100) <= 2
    assert [e["status"] for e in events if e["id"] == rid][-1] == "done"
    assert [r["id"] for r in service.records.query(tag="smoke")] == [rid]
    assert service.records.query(tag="other") == []
    assert [r["id"] for r in service.records.query(scenario="insert", status="done")] == [rid]
    with pytest.raises(RunConflict):
        service.cancel(rid)
    service.delete(rid)
    assert service.records.get(rid) is None and service.records.telemetry(rid) is None


@pytest.mark.timeout(600)
def test_a_running_run_is_cancelled_and_stays_cancelled(service: RunService) -> None:
    rid = service.submit(RunSpec(scenario="two-screws").check(), record_hz=None)
    _wait(service.records, rid, {"running"})
    service.cancel(rid)
    row = service.records.get(rid)
    assert row["status"] == "cancelled" and row["error"] == "cancelled by a client"
    time.sleep(1.0)  # the killed worker's future settles: nothing overwrites the status
    assert service.records.get(rid)["status"] == "cancelled"
    # the pool still serves runs after its worker was terminated
    after = service.submit(RunSpec(scenario="screw-physics").check(), record_hz=None)
    assert _wait(service.records, after, {"done", "failed"})["status"] == "done"


@pytest.mark.timeout(600)
def test_a_sweep_has_its_runs_and_a_table(service: RunService) -> None:
    spec = SweepSpec(scenario="screw-physics", grid={"rig.rundown_force_n": [20.0, 40.0],
                                                      "seed": [0, 1]})  # fmt: skip
    out = service.sweep(spec)
    assert len(out["runs"]) == 4
    for rid in out["runs"]:
        _wait(service.records, rid, {"done", "failed"})
    st = service.sweep_status(out["id"])
    assert st is not None and st["status"] == "done" and st["progress"] == 1.0
    assert [r["id"] for r in st["runs"]] == out["runs"]
    groups = st["summary"]["groups"]
    assert [g["point"] for g in groups] == [
        {"rig.rundown_force_n": 20.0},
        {"rig.rundown_force_n": 40.0},
    ]
    assert all(g["runs"] == 2 for g in groups)
    t20, t40 = (g["figures"]["rundown_torque_nm"]["mean"] for g in groups)
    assert t20 < t40


def test_runs_cut_off_by_a_stopped_server_are_aborted_at_start_up(tmp_path: Path) -> None:
    db = tmp_path / "runs.db"
    first = RunRecords(db)
    queued = first.create({"scenario": "insert", "seed": 0}, None, None)
    running = first.create({"scenario": "insert", "seed": 1}, None, None)
    first.set_running(running)
    done = first.create({"scenario": "insert", "seed": 2}, None, None)
    first.finish(done, {"status": "done", "summary": {"x": 1}, "versions": {}}, None)
    again = RunRecords(db)  # the server starts again on the same file
    assert again.aborted_at_start == 2
    for rid in (queued, running):
        row = again.get(rid)
        assert row["status"] == "aborted" and "stopped" in row["error"]
    assert again.get(done)["status"] == "done"
    with sqlite3.connect(db) as con:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"


def test_store_urls() -> None:
    assert path_of("sqlite:///runs/cotwin.db") == Path("runs/cotwin.db")
    assert path_of("sqlite:////tmp/x.db") == Path("/tmp/x.db")
    assert path_of("runs/cotwin.db") == Path("runs/cotwin.db")
    with pytest.raises(ValueError, match="only sqlite"):
        path_of("postgresql://db/cotwin")
