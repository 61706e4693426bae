"""The SQLite run store: runs per generation, events, commands, reads, clean close."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from server.store import RunStore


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
