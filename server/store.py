"""Run records in SQLite (WAL): one row per live session (run), one row per event.

A run starts when the server starts and at every reset (the runner's ``generation``); it ends
at the next reset or at shutdown (``status`` ``ended``). A run still open when a store is opened
was left by a server that died (crash, kill -9, power loss): it is marked ``aborted`` at start-up,
with its cause, and ends at its last event. Events are the twin's own (FSM transitions,
detections, faults, ...) and the commands clients sent, each of bounded size
(:mod:`server.records`); an event identical to one of the run's last ``COLLAPSE_RECENT``
distinct events, within ``COLLAPSE_WINDOW_S`` of its last occurrence, adds one to that row's
``repeat`` (and sets ``t_wall_last``) instead of adding a row.

Writes go through a queue to one writer thread that commits in small batches, so neither the
sim thread nor the event loop ever waits on the disk. ``record_event(..., wait=True)`` returns a
future that completes once the record is committed (``True``), or at once when it was dropped
(``False``): the command bus awaits it before acknowledging a command. ``stats()`` gives the lag
(queue depth, age of the oldest unwritten record [s]) and what was dropped or failed.
Reads (the ``/api/runs`` routes) open their own short-lived connection. Times: ``t_wall`` and
``started_at``/``ended_at`` are Unix seconds; ``sim_time_s`` the twin's clock.

Schema::

    runs(id, started_at, ended_at, seed, meta TEXT, status TEXT, end_cause TEXT)
    events(id, run_id REFERENCES runs(id), t_wall, sim_time_s, kind, data TEXT,
           repeat INTEGER, t_wall_last REAL)
"""

from __future__ import annotations

import collections
import concurrent.futures
import json
import logging
import queue
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from server.records import bound_record, collapse_key, dumps, record_text

log = logging.getLogger("cotwin.store")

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
#: columns added since the first schema (a store written by an older server gains them)
_ADDED = {
    "runs": {"status": "TEXT NOT NULL DEFAULT 'open'", "end_cause": "TEXT"},
    "events": {"repeat": "INTEGER NOT NULL DEFAULT 1", "t_wall_last": "REAL"},
}
ABORT_CAUSE = "the server stopped without closing the run (crash, kill or power loss)"
COLLAPSE_RECENT = 16
COLLAPSE_WINDOW_S = 60.0

_STOP = object()


class RunStore:
    """SQLite run/event store with a background writer thread."""

    def __init__(self, path: str | Path, max_queue: int = 100_000) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with self._connect() as con:
            con.executescript(_SCHEMA)
            _migrate(con)
            self.aborted_at_start = _abort_open_runs(con)
        self._q: queue.Queue[Any] = queue.Queue(maxsize=max_queue)
        self._run_by_gen: dict[int, int] = {}
        self._current_run: int | None = None
        self._recent: collections.OrderedDict[str, tuple[int, float]] = collections.OrderedDict()
        self._inflight_since: float | None = None  # enqueue time of the batch being written
        self._n = collections.Counter[str]()
        self._thread = threading.Thread(target=self._writer, name="cotwin-store", daemon=True)
        self._thread.start()

    def _connect(self) -> sqlite3.Connection:
        con = sqlite3.connect(self.path, timeout=5.0)
        con.execute("PRAGMA journal_mode=WAL")
        con.execute("PRAGMA synchronous=NORMAL")  # WAL: a commit survives a process kill
        return con

    # ---------------------------------------------------------------- writes (non-blocking)

    @property
    def current_run_id(self) -> int | None:
        return self._current_run

    @property
    def dropped(self) -> int:
        return self._n["dropped"]

    def _put(self, item: tuple[Any, ...]) -> bool:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self._n["dropped"] += 1
            return False
        return True

    def start_run(self, generation: int, seed: int | None = None, **meta: Any) -> None:
        """Open the run for a runner generation (the previous one, if any, is closed)."""
        self._put(("start", time.monotonic(), generation, time.time(), seed, meta))

    def record_event(
        self,
        generation: int,
        kind: str,
        data: dict[str, Any],
        sim_time_s: float | None = None,
        t_wall: float | None = None,
        wait: bool = False,
    ) -> concurrent.futures.Future[bool] | None:
        """Queue an event (cut to bounded size here, in the caller's thread). With ``wait``, a
        future: ``True`` once committed, ``False`` if it was dropped or its write failed."""
        bounded, cut = bound_record(data)
        if cut:
            self._n["truncated"] += 1
        fut: concurrent.futures.Future[bool] | None = concurrent.futures.Future() if wait else None
        item = ("event", time.monotonic(), generation, t_wall or time.time(), sim_time_s)
        if not self._put((*item, str(kind), bounded, fut)) and fut is not None:
            fut.set_result(False)
        return fut

    def note_late_ack(self) -> None:
        """A command was acknowledged before its record was committed (the bus gave up
        waiting): counted in ``stats()["late_acks"]``."""
        self._n["late_acks"] += 1

    def flush(self, timeout: float = 5.0) -> None:
        """Wait until everything queued so far is committed."""
        done = threading.Event()
        if self._put(("flush", time.monotonic(), done)):
            done.wait(timeout)

    def close(self, timeout: float = 5.0) -> None:
        """End the open run, commit, and stop the writer thread."""
        if not self._thread.is_alive():
            return
        self._q.put(_STOP)
        self._thread.join(timeout)

    def stats(self) -> dict[str, Any]:
        """Lag and counters for health: ``queue_depth``, ``lag_s`` (age of the oldest record
        not yet committed, 0 when none), ``written``, ``collapsed``, ``truncated``,
        ``dropped`` (queue full), ``failed`` (write errors), ``late_acks``,
        ``aborted_at_start``."""
        with self._q.mutex:
            head = self._q.queue[0] if self._q.queue else None
        oldest = self._inflight_since
        if oldest is None and isinstance(head, tuple):
            oldest = head[1]
        keys = ("written", "collapsed", "truncated", "dropped", "failed", "late_acks")
        return {
            "queue_depth": self._q.qsize(),
            "lag_s": round(max(0.0, time.monotonic() - oldest), 4) if oldest else 0.0,
            **{k: self._n[k] for k in keys},
            "aborted_at_start": self.aborted_at_start,
            "writer_alive": self._thread.is_alive(),
        }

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
                self._inflight_since = item[1] if isinstance(item, tuple) else time.monotonic()
                stop, ok = self._write(con, batch)
                self._inflight_since = None
                for it in batch:
                    if isinstance(it, tuple) and it[0] == "flush":
                        it[2].set()
                    elif isinstance(it, tuple) and it[0] == "event" and it[-1] is not None:
                        it[-1].set_result(ok)
                if stop:
                    return
        finally:
            con.close()

    def _write(self, con: sqlite3.Connection, batch: list[Any]) -> tuple[bool, bool]:
        """Apply and commit a batch: (stop asked, committed)."""
        n = sum(1 for it in batch if isinstance(it, tuple) and it[0] == "event")
        before = self._current_run, dict(self._run_by_gen)
        try:
            stop = self._apply(con, batch)
            con.commit()
        except sqlite3.Error:
            log.exception("run store: a batch of %d events could not be written", n)
            con.rollback()
            self._current_run, self._run_by_gen = before  # the runs it opened are gone too
            self._recent.clear()
            self._n["failed"] += n
            return any(it is _STOP for it in batch), False
        return stop, True

    def _apply(self, con: sqlite3.Connection, batch: list[Any]) -> bool:
        for item in batch:
            if item is _STOP:
                self._end_current(con, time.time())
                return True
            kind = item[0]
            if kind == "start":
                _, _t_enq, gen, t, seed, meta = item
                self._end_current(con, t)
                cur = con.execute(
                    "INSERT INTO runs(started_at, seed, meta) VALUES (?, ?, ?)",
                    (t, seed, dumps(meta)),
                )
                self._current_run = int(cur.lastrowid or 0)
                self._run_by_gen[gen] = self._current_run
                self._recent.clear()
            elif kind == "event":
                _, _t_enq, gen, t, sim_t, ev_kind, data, _fut = item
                run_id = self._run_by_gen.get(gen, self._current_run)
                if run_id is not None:
                    self._insert_event(con, run_id, t, sim_t, ev_kind, data)
        return False

    def _insert_event(
        self,
        con: sqlite3.Connection,
        run_id: int,
        t: float,
        sim_t: float | None,
        kind: str,
        data: dict[str, Any],
    ) -> None:
        key = f"{run_id}\x00{collapse_key(kind, data)}"
        seen = self._recent.get(key)
        if seen is not None and t - seen[1] <= COLLAPSE_WINDOW_S:
            con.execute(
                "UPDATE events SET repeat = repeat + 1, t_wall_last = ? WHERE id = ?",
                (t, seen[0]),
            )
            self._recent[key] = (seen[0], t)
            self._recent.move_to_end(key)
            self._n["collapsed"] += 1
            return
        cur = con.execute(
            "INSERT INTO events(run_id, t_wall, sim_time_s, kind, data) VALUES (?, ?, ?, ?, ?)",
            (run_id, t, sim_t, kind, record_text(data)),
        )
        self._recent[key] = (int(cur.lastrowid or 0), t)
        while len(self._recent) > COLLAPSE_RECENT:
            self._recent.popitem(last=False)
        self._n["written"] += 1

    def _end_current(self, con: sqlite3.Connection, t: float) -> None:
        if self._current_run is not None:
            con.execute(
                "UPDATE runs SET ended_at = ?, status = 'ended' WHERE id = ? AND ended_at IS NULL",
                (t, self._current_run),
            )

    # ---------------------------------------------------------------- reads

    def list_runs(self, limit: int = 50) -> list[dict[str, Any]]:
        with self._connect() as con:
            rows = con.execute(
                "SELECT r.id, r.started_at, r.ended_at, r.seed, r.meta, r.status, r.end_cause, "
                "(SELECT COUNT(*) FROM events e WHERE e.run_id = r.id) "
                "FROM runs r ORDER BY r.id DESC LIMIT ?",
                (limit,),
            ).fetchall()
        keys = ("id", "started_at", "ended_at", "seed", "meta", "status", "end_cause", "n_events")
        out = [dict(zip(keys, r, strict=True)) for r in rows]
        for r in out:
            r["meta"] = json.loads(r["meta"] or "{}")
        return out

    def run_exists(self, run_id: int) -> bool:
        with self._connect() as con:
            return con.execute("SELECT 1 FROM runs WHERE id = ?", (run_id,)).fetchone() is not None

    def recent_commands(self, limit: int = 256, scan: int = 5000) -> list[dict[str, Any]]:
        """The last ``limit`` command records sent with a ``cmd_id`` (of the last ``scan``
        command events), oldest first: what ``server.outcomes`` seeds its table with. A record
        written while its GO/REST was still waiting for the FSM (``queued``) gains
        ``decision``: the twin event that decided it later (:meth:`_decision`), or None."""
        with self._connect() as con:
            rows = con.execute(
                "SELECT run_id, data FROM events WHERE kind = 'command' ORDER BY id DESC LIMIT ?",
                (scan,),
            ).fetchall()
            recs = [(r[0], json.loads(r[1] or "{}")) for r in rows]
            recs = [(run, d) for run, d in recs if "cmd_id" in d][:limit][::-1]
            for run, rec in recs:  # written while its GO/REST waited for the FSM: decided since?
                if (rec.get("outcome") or {}).get("status") in ("pending", "queued"):
                    rec["decision"] = self._decision(con, int(run), str(rec["cmd_id"]))
        return [rec for _run, rec in recs]

    @staticmethod
    def _decision(con: sqlite3.Connection, run_id: int, cmd_id: str) -> dict[str, Any] | None:
        """The twin's ``fsm``/``ignored`` event that decided the GO/REST sent with ``cmd_id``,
        the first one as :meth:`OutcomeTable.on_frame` takes it, or None: its data, as the twin
        emitted it. Looked for in run ``run_id`` (the twin generation the command was recorded
        in) and the run after it (a reset's new twin says which presses the old one dropped:
        ``sim.twin.RESET_CAUSE``); two runs' events only (the ``events_run`` index)."""
        row = con.execute(
            "SELECT kind, data FROM events WHERE run_id IN (?, "
            "(SELECT MIN(id) FROM runs WHERE id > ?)) AND kind IN ('fsm', 'ignored') "
            "AND json_extract(data, '$.cmd_id') = ? ORDER BY id LIMIT 1",
            (run_id, run_id, cmd_id),
        ).fetchone()
        if row is None:
            return None
        data: dict[str, Any] = json.loads(row[1] or "{}")
        return {**data, "kind": row[0]}

    def events(self, run_id: int, after_id: int = 0, limit: int = 1000) -> list[dict[str, Any]]:
        with self._connect() as con:
            rows = con.execute(
                "SELECT id, run_id, t_wall, sim_time_s, kind, data, repeat, t_wall_last "
                "FROM events WHERE run_id = ? AND id > ? ORDER BY id LIMIT ?",
                (run_id, after_id, limit),
            ).fetchall()
        keys = ("id", "run_id", "t_wall", "sim_time_s", "kind", "data", "repeat", "t_wall_last")
        out = [dict(zip(keys, r, strict=True)) for r in rows]
        for e in out:
            e["data"] = json.loads(e["data"] or "{}")
        return out


def ensure_schema(con: sqlite3.Connection) -> None:
    """Create the tables, or bring an older store's up to date (also used by
    :mod:`server.run_records`, which shares the ``runs`` table)."""
    con.executescript(_SCHEMA)
    _migrate(con)


def _migrate(con: sqlite3.Connection) -> None:
    """Add the columns a store written by an older server lacks (its closed runs: ``ended``)."""
    for table, cols in _ADDED.items():
        have = {row[1] for row in con.execute(f"PRAGMA table_info({table})")}
        for name, decl in cols.items():
            if name not in have:
                con.execute(f"ALTER TABLE {table} ADD COLUMN {name} {decl}")
                if name == "status":
                    con.execute("UPDATE runs SET status = 'ended' WHERE ended_at IS NOT NULL")


def _abort_open_runs(con: sqlite3.Connection) -> int:
    """Mark the runs a dead server left open as ``aborted`` (ended at their last event, or at
    their start when they have none); returns how many."""
    cur = con.execute(
        "UPDATE runs SET status = 'aborted', end_cause = ?, ended_at = MAX(started_at, "
        "COALESCE((SELECT MAX(COALESCE(e.t_wall_last, e.t_wall)) FROM events e "
        "WHERE e.run_id = runs.id), started_at)) WHERE ended_at IS NULL",
        (ABORT_CAUSE,),
    )
    n = cur.rowcount
    if n:
        log.warning("run store: %d run(s) left open by a server that died marked aborted", n)
    return n
