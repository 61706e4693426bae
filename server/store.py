"""Run records in SQLite: one row per live session (run), one row per event.

A run starts when the server starts and at every reset (the runner's ``generation``); it ends
at the next reset or at shutdown. Events are the twin's own (FSM transitions, detections,
faults, ...) and the commands clients sent. Writes go through a queue to one writer thread that
commits in small batches, so neither the sim thread nor the event loop ever waits on the disk.
Reads (the ``/api/runs`` routes) open their own short-lived connection.

Schema::

    runs(id INTEGER PRIMARY KEY, started_at REAL, ended_at REAL, seed INTEGER, meta TEXT)
    events(id INTEGER PRIMARY KEY, run_id INTEGER REFERENCES runs(id), t_wall REAL,
           sim_time_s REAL, kind TEXT, data TEXT)
"""

from __future__ import annotations

import json
import queue
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    started_at REAL NOT NULL,
    ended_at REAL,
    seed INTEGER,
    meta TEXT NOT NULL DEFAULT '{}'
);
CREATE TABLE IF NOT EXISTS events (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    run_id INTEGER NOT NULL REFERENCES runs(id),
    t_wall REAL NOT NULL,
    sim_time_s REAL,
    kind TEXT NOT NULL,
    data TEXT NOT NULL DEFAULT '{}'
);
CREATE INDEX IF NOT EXISTS events_run ON events(run_id, id);
"""

_STOP = object()


def _dumps(obj: Any) -> str:
    return json.dumps(obj, default=str, separators=(",", ":"))


class RunStore:
    """SQLite run/event store with a background writer thread."""

    def __init__(self, path: str | Path, max_queue: int = 100_000) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as con:
            con.executescript(_SCHEMA)
        self._q: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._run_by_gen: dict[int, int] = {}
        self._current_run: int | None = None
        self._dropped = 0
        self._thread = threading.Thread(target=self._writer, name="cotwin-store", daemon=True)
        self._thread.start()

    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=5.0)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")
        return con

    # ---------------------------------------------------------------- writes (non-blocking)

    @property
    def current_run_id(self) -> int | None:
        return self._current_run

    @property
    def dropped(self) -> int:
        return self._dropped

    def _put(self, item: Any) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self._dropped += 1

    def start_run(self, generation: int, seed: int | None = None, **meta: Any) -> None:
        """Open the run for a runner generation (the previous one, if any, is closed)."""
        self._put(("start", generation, time.time(), seed, meta))

    def record_event(
        self,
        generation: int,
        kind: str,
        data: dict[str, Any],
        sim_time_s: float | None = None,
        t_wall: float | None = None,
    ) -> None:
        self._put(("event", generation, t_wall or time.time(), sim_time_s, kind, data))

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until everything queued so far is committed."""
        done = threading.Event()
        self._put(("flush", done))
        done.wait(timeout)

    def close(self, timeout: float = 5.0) -> None:
        """End the open run, commit, and stop the writer thread."""
        if not self._thread.is_alive():
            return
        self._q.put(_STOP)
        self._thread.join(timeout)

    # ---------------------------------------------------------------- writer thread

    def _writer(self) -> None:
        con = self._connect()
        try:
            while True:
                item = self._q.get()
                batch = [item]
                while len(batch) < 500:
                    try:
                        batch.append(self._q.get_nowait())
                    except queue.Empty:
                        break
                stop = self._apply(con, batch)
                con.commit()
                for it in batch:
                    if isinstance(it, tuple) and it[0] == "flush":
                        it[1].set()
                if stop:
                    return
        finally:
            con.close()

    def _apply(self, con: sqlite3.Connection, batch: list[Any]) -> bool:
        for item in batch:
            if item is _STOP:
                self._end_current(con, time.time())
                return True
            kind = item[0]
            if kind == "start":
                _, gen, t, seed, meta = item
                self._end_current(con, t)
                cur = con.execute(
                    "INSERT INTO runs(started_at, seed, meta) VALUES (?, ?, ?)",
                    (t, seed, _dumps(meta)),
                )
                self._current_run = int(cur.lastrowid or 0)
                self._run_by_gen[gen] = self._current_run
            elif kind == "event":
                _, gen, t, sim_t, ev_kind, data = item
                run_id = self._run_by_gen.get(gen, self._current_run)
                if run_id is None:
                    continue
                con.execute(
                    "INSERT INTO events(run_id, t_wall, sim_time_s, kind, data) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (run_id, t, sim_t, str(ev_kind), _dumps(data)),
                )
        return False

    def _end_current(self, con: sqlite3.Connection, t: float) -> None:
        if self._current_run is not None:
            con.execute(
                "UPDATE runs SET ended_at = ? WHERE id = ? AND ended_at IS NULL",
                (t, self._current_run),
            )

    # ---------------------------------------------------------------- reads

    def list_runs(self, limit: int = 50) -> list[dict[str, Any]]:
        with self._connect() as con:
            rows = con.execute(
                "SELECT r.id, r.started_at, r.ended_at, r.seed, r.meta, "
                "(SELECT COUNT(*) FROM events e WHERE e.run_id = r.id) "
                "FROM runs r ORDER BY r.id DESC LIMIT ?",
                (limit,),
            ).fetchall()
        return [
            {
                "id": r[0],
                "started_at": r[1],
                "ended_at": r[2],
                "seed": r[3],
                "meta": json.loads(r[4] or "{}"),
                "n_events": r[5],
            }
            for r in rows
        ]

    def run_exists(self, run_id: int) -> bool:
        with self._connect() as con:
            return con.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is not None

    def events(self, run_id: int, after_id: int = 0, limit: int = 1000) -> list[dict[str, Any]]:
        with self._connect() as con:
            rows = con.execute(
                "SELECT id, run_id, t_wall, sim_time_s, kind, data FROM events "
                "WHERE run_id = ? AND id > ? ORDER BY id LIMIT ?",
                (run_id, after_id, limit),
            ).fetchall()
        return [
            {
                "id": r[0],
                "run_id": r[1],
                "t_wall": r[2],
                "sim_time_s": r[3],
                "kind": r[4],
                "data": json.loads(r[5] or "{}"),
            }
            for r in rows
        ]
