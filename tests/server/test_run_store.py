"""The SQLite run store: runs per generation, events, commands, reads, clean close; recovery of
runs a dead server left open, bounded records, collapsed repeats, lag and dropped writes."""

from __future__ import annotations

import json
import sqlite3
import time
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.records import MAX_BYTES, MAX_ITEMS, MAX_STR
from server.store import ABORT_CAUSE, RunStore
from tests.server.conftest import (
    OP_HEADERS,
    OPERATOR_TOKEN,
    VIEWER_TOKEN,
    make_settings,
    real_twin_factory,
)


def test_runs_and_events_are_recorded(tmp_path: Path) -> None:
    db = tmp_path / "sub" / "runs.db"
    store = RunStore(db)
    store.start_run(0, seed=7, note="first")
    store.record_event(0, "fsm", {"from": "IDLE", "to": "S1"}, sim_time_s=1.25)
    store.record_event(0, "command", {"name": "go"})
    store.start_run(1, seed=8)
    store.record_event(1, "fsm", {"to": "S3"}, sim_time_s=0.5)
    store.record_event(0, "late", {})  # an event of the old generation still lands in run 1
    store.flush()
    runs = store.list_runs()
    assert [r["seed"] for r in runs] == [8, 7]
    first, second = runs[1], runs[0]
    assert first["ended_at"] is not None and second["ended_at"] is None
    assert first["meta"] == {"note": "first"} and first["n_events"] == 3
    ev = store.events(first["id"])
    assert [e["kind"] for e in ev] == ["fsm", "command", "late"]
    assert ev[0]["data"] == {"from": "IDLE", "to": "S1"} and ev[0]["sim_time_s"] == 1.25
    assert store.events(first["id"], after_id=ev[1]["id"])[0]["kind"] == "late"
    assert store.run_exists(second["id"]) and not store.run_exists(12345)
    store.close()
    # A real file, readable by anything that speaks SQLite; the last run was closed.
    con = sqlite3.connect(db)
    assert con.execute("SELECT COUNT(*) FROM runs WHERE ended_at IS NULL").fetchone()[0] == 0
    assert con.execute("SELECT COUNT(*) FROM events").fetchone()[0] == 4
    con.close()


def test_reopening_keeps_history(tmp_path: Path) -> None:
    db = tmp_path / "runs.db"
    a = RunStore(db)
    a.start_run(0)
    a.close()
    b = RunStore(db)
    b.start_run(0)
    b.flush()
    assert len(b.list_runs()) == 2
    b.close()
    b.close()  # idempotent


# ---------------------------------------------------------------- recovery, bounds, collapse


def test_a_run_left_open_is_marked_aborted_at_the_next_start(tmp_path: Path) -> None:
    db = tmp_path / "runs.db"
    crashed = RunStore(db)  # never closed: as if the server died
    crashed.start_run(0, seed=3)
    t_last = time.time() + 5.0
    crashed.record_event(0, "fsm", {"to": "S1"}, t_wall=t_last - 1.0)
    crashed.record_event(0, "fsm", {"to": "S2"}, t_wall=t_last)
    crashed.flush()
    run_id = crashed.current_run_id
    assert crashed.list_runs()[0]["status"] == "open"
    after = RunStore(db)
    assert after.aborted_at_start == 1 and after.stats()["aborted_at_start"] == 1
    (run,) = after.list_runs()
    assert run["id"] == run_id and run["status"] == "aborted"
    assert run["end_cause"] == ABORT_CAUSE
    assert run["ended_at"] == t_last  # its last event
    after.start_run(0)
    after.close()
    runs = RunStore(db).list_runs()  # a clean close leaves nothing to abort
    assert [r["status"] for r in runs] == ["ended", "aborted"]
    crashed.close()


def test_a_store_of_the_first_schema_gains_the_new_columns(tmp_path: Path) -> None:
    db = tmp_path / "old.db"
    con = sqlite3.connect(db)
    con.executescript(
        "CREATE TABLE runs (id INTEGER PRIMARY KEY AUTOINCREMENT, started_at REAL NOT NULL, "
        "ended_at REAL, seed INTEGER, meta TEXT NOT NULL DEFAULT '{}');"
        "CREATE TABLE events (id INTEGER PRIMARY KEY AUTOINCREMENT, run_id INTEGER NOT NULL, "
        "t_wall REAL NOT NULL, sim_time_s REAL, kind TEXT NOT NULL, data TEXT NOT NULL);"
        "INSERT INTO runs(started_at, ended_at, seed) VALUES (1.0, 2.0, 0), (3.0, NULL, 1);"
        "INSERT INTO events(run_id, t_wall, kind, data) VALUES (2, 4.0, 'fsm', '{}');"
    )
    con.commit()
    con.close()
    store = RunStore(db)
    runs = {r["id"]: r for r in store.list_runs()}
    assert runs[1]["status"] == "ended" and runs[2]["status"] == "aborted"
    assert runs[2]["ended_at"] == 4.0
    assert store.events(2)[0]["repeat"] == 1
    store.close()


def test_a_huge_payload_is_stored_cut_to_bounded_size(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "runs.db")
    store.start_run(0)
    huge = {
        "name": "set_gains",
        "args": {"x" * 10_000_000: 1.0, **{f"k{i}": float(i) for i in range(100_000)}},
        "list": list(range(1_000_000)),
        "deep": {"a": {"b": {"c": {"d": {"e": {"f": {"g": 1}}}}}}},
    }
    store.record_event(0, "command", huge)
    store.record_event(0, "note", {"text": "short"})
    store.flush()
    big, small = store.events(store.current_run_id or 0)
    con = sqlite3.connect(store.path)
    size = con.execute("SELECT MAX(length(data)) FROM events").fetchone()[0]
    con.close()
    assert size <= MAX_BYTES  # not 10 MB
    data = big["data"]
    assert data["_truncated"] is True and data["name"] == "set_gains"
    assert (
        len(data["args"]) == MAX_ITEMS + 1 and data["args"]["…"] == f"+{100_001 - MAX_ITEMS} keys"
    )
    assert (
        data["list"][:3] == [0, 1, 2] and data["list"][-1] == f"…(+{1_000_000 - MAX_ITEMS} items)"
    )
    key = next(iter(data["args"]))
    assert key.startswith("x" * MAX_STR) and key.endswith(f"(+{10_000_000 - MAX_STR} chars)")
    assert small["data"] == {"text": "short"}  # small records stay whole, unmarked
    assert store.stats()["truncated"] == 1
    store.close()


def test_identical_events_collapse_into_a_count(tmp_path: Path) -> None:
    store = RunStore(tmp_path / "runs.db")
    store.start_run(0)
    for i in range(50):  # the same refusal 50 times, interleaved with another event
        store.record_event(0, "fsm_event", {"seq": i, "t": i * 0.1, "message": "no screw"},
                           t_wall=100.0 + i)  # fmt: skip
        store.record_event(0, "command", {"name": "go", "ok": True}, t_wall=100.5 + i)
    store.record_event(0, "command", {"name": "rest", "ok": True}, t_wall=200.0)
    store.record_event(0, "fsm_event", {"seq": 99, "message": "no screw"}, t_wall=300.0)
    store.flush()
    ev = store.events(store.current_run_id or 0)
    summary = [(e["kind"], e["data"].get("name") or e["data"]["message"], e["repeat"]) for e in ev]
    assert summary == [
        ("fsm_event", "no screw", 50),
        ("command", "go", 50),
        ("command", "rest", 1),
        ("fsm_event", "no screw", 1),  # 151 s after the last: past the collapse window
    ]
    assert ev[0]["data"]["seq"] == 0 and ev[0]["t_wall_last"] == 149.0
    assert store.stats()["collapsed"] == 98 and store.stats()["written"] == 4
    store.start_run(1)  # a new run starts its own rows
    store.record_event(1, "command", {"name": "go", "ok": True})
    store.flush()
    assert store.events(store.current_run_id or 0)[0]["repeat"] == 1
    store.close()


def test_lag_and_dropped_writes_are_counted(tmp_path: Path) -> None:
    db = tmp_path / "runs.db"
    store = RunStore(db, max_queue=5)
    store.start_run(0)
    store.flush()
    blocker = sqlite3.connect(db, timeout=0)
    blocker.execute("BEGIN EXCLUSIVE")  # the writer now waits on the database lock
    futures = [store.record_event(0, "e", {"i": i}, wait=True) for i in range(20)]
    time.sleep(0.5)
    stats = store.stats()
    assert stats["dropped"] >= 10 and stats["queue_depth"] <= 5
    assert stats["lag_s"] >= 0.4  # the oldest record has waited since before the sleep
    blocker.rollback()
    blocker.close()
    results = [f.result(10) for f in futures if f is not None]
    assert results.count(False) == stats["dropped"] and results.count(True) >= 1
    store.flush()
    assert store.stats()["lag_s"] == 0.0 and store.stats()["queue_depth"] == 0
    assert store.stats()["written"] == results.count(True)
    store.close()


# ---------------------------------------------------------------- through the app


def test_app_records_the_seed_used_commits_before_replying_and_reports_lag(
    tmp_path: Path,
) -> None:
    settings = make_settings(tmp_path, seed=0)
    app = create_app(settings, twin_factory=real_twin_factory(0))
    db = settings.db_path
    assert db is not None
    with TestClient(app) as c:
        r = c.post("/api/sim/reset", json={"seed": 7}, headers=OP_HEADERS)
        assert r.status_code == 200, r.text
        r = c.post("/api/buttons/rest", headers=OP_HEADERS)
        assert r.status_code == 200, r.text
        # acknowledged ⇒ committed: a fresh connection sees it at once (no flush)
        con = sqlite3.connect(db)
        names = [json.loads(d)["name"] for (d,) in con.execute("SELECT data FROM events "
                 "WHERE kind = 'command' ORDER BY id")]  # fmt: skip
        con.close()
        assert names == ["reset", "rest"]
        runs = c.get("/api/runs", headers=OP_HEADERS).json()
        assert [(r["seed"], r["session_status"], r["status"]) for r in runs] == [
            (7, "open", "running"),
            (0, "ended", "done"),
        ]
        c.post("/api/sim/reset", json={}, headers=OP_HEADERS)  # no seed: the twin keeps 7
        for _ in range(20):  # no screw: each press is refused by the FSM the same way
            assert c.post("/api/buttons/go", headers=OP_HEADERS).status_code == 200
        app.state.store.flush()
        run = c.get("/api/runs", headers=OP_HEADERS).json()[0]
        assert run["seed"] == 7
        events = c.get(f"/api/runs/{run['id']}/events", headers=OP_HEADERS).json()
        go = [e for e in events if e["kind"] == "command" and e["data"]["name"] == "go"]
        assert [e["repeat"] for e in go] == [20]  # one row, counted
        health = c.get("/api/health")
        assert health.status_code == 200
        store = health.json()["store"]
        assert store["writer_alive"] is True and store["dropped"] == 0 and store["failed"] == 0
        assert store["queue_depth"] >= 0 and store["lag_s"] >= 0 and store["written"] >= 3
        text = health.text
        assert str(db) not in text and "runs.db" not in text
        assert OPERATOR_TOKEN not in text and VIEWER_TOKEN not in text


def test_a_failed_write_is_counted_and_the_writer_goes_on(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    store = RunStore(tmp_path / "runs.db")
    store.start_run(0)
    store.flush()
    real_insert = store._insert_event
    calls = {"n": 0}

    def failing_once(*args: object) -> None:
        calls["n"] += 1
        if calls["n"] == 1:
            raise sqlite3.OperationalError("disk I/O error")
        real_insert(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(store, "_insert_event", failing_once)
    lost = store.record_event(0, "e", {"i": 1}, wait=True)
    assert lost is not None and lost.result(10) is False
    kept = store.record_event(0, "e", {"i": 2}, wait=True)
    assert kept is not None and kept.result(10) is True
    stats = store.stats()
    assert stats["failed"] == 1 and stats["writer_alive"] and stats["written"] == 1
    assert [e["data"] for e in store.events(store.current_run_id or 0)] == [{"i": 2}]
    store.close()
