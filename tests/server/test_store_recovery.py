"""kill -9 during a session: a real ``cotwin serve`` subprocess on a store in tmp is sent
operator commands from several threads and killed (SIGKILL) while commands are in flight and
the store lags (the test holds its write lock for 0.5 s, so records queue up unwritten); a
restart on the same store finds it intact (``PRAGMA integrity_check``), marks the interrupted
run ``aborted`` with its cause, and every command that was acknowledged (HTTP 200) is recorded:
the command bus replies only once the record is committed (WAL: a commit survives the kill)."""

from __future__ import annotations

import json
import os
import signal
import sqlite3
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path

import httpx

from server.store import ABORT_CAUSE
from tests.server.conftest import OP_HEADERS, OPERATOR_TOKEN, VIEWER_TOKEN, free_port

REPO = Path(__file__).resolve().parents[2]
START_S = 180  # a deadline for start-up on a loaded machine, not a bound on speed


@contextmanager
def serve(db: Path, log: Path) -> Iterator[tuple[subprocess.Popen[bytes], httpx.Client]]:
    port = free_port()
    env = {**os.environ, "COTWIN_DB": str(db), "COTWIN_VIEWER": "0", "PYTHONUNBUFFERED": "1"}
    env |= {"COTWIN_OPERATOR_TOKEN": OPERATOR_TOKEN, "COTWIN_VIEWER_TOKEN": VIEWER_TOKEN}
    cmd = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--viser-port", str(free_port())]
    with log.open("ab") as out:
        proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=out, stderr=subprocess.STDOUT)
    api = httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10, headers=OP_HEADERS)
    try:
        deadline = time.monotonic() + START_S
        while True:
            assert proc.poll() is None, log.read_text()[-2000:]
            with suppress(httpx.HTTPError):
                if api.get("/api/health").status_code == 200:
                    break
            assert time.monotonic() < deadline, "the server did not start"
            time.sleep(0.2)
        yield proc, api
    finally:
        api.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(10)


def test_kill_9_loses_no_acknowledged_command_and_marks_the_run_aborted(tmp_path: Path) -> None:
    db, log = tmp_path / "runs.db", tmp_path / "server.log"
    acked: list[float] = []  # the speed factors whose command was answered 200
    lock = threading.Lock()
    stop = threading.Event()

    def sender(proc_api: httpx.Client, k0: int) -> None:
        with httpx.Client(base_url=proc_api.base_url, timeout=5, headers=OP_HEADERS) as api:
            for k in range(k0, k0 + 10_000, 4):
                if stop.is_set():
                    return
                factor = round(1.0 + k / 10_000, 4)  # distinct: no two records alike
                try:
                    r = api.post("/api/sim/speed", json={"factor": factor})
                except httpx.HTTPError:
                    return  # the server is gone
                if r.status_code == 200:
                    with lock:
                        acked.append(factor)

    with serve(db, log) as (proc, api):
        assert api.post("/api/sim/reset", json={"seed": 7}).status_code == 200
        run_id = api.get("/api/health").json()["run_id"]
        threads = [threading.Thread(target=sender, args=(api, k)) for k in range(4)]
        for t in threads:
            t.start()
        deadline = time.monotonic() + 60
        while len(acked) < 40 and time.monotonic() < deadline:
            time.sleep(0.01)
        # The store lags (another process holds the write lock) while commands keep coming:
        # a reply sent before its record is committed would now be lost by the kill.
        blocker = sqlite3.connect(db, timeout=30)
        blocker.execute("BEGIN EXCLUSIVE")
        time.sleep(0.5)
        proc.send_signal(signal.SIGKILL)  # while the senders are still sending
        proc.wait(10)
        blocker.rollback()
        blocker.close()
        stop.set()
        for t in threads:
            t.join(30)
    assert proc.returncode == -signal.SIGKILL
    assert len(acked) >= 40

    with serve(db, log) as (_proc, api):
        health = api.get("/api/health").json()
        assert health["store"]["aborted_at_start"] == 1
        runs = {r["id"]: r for r in api.get("/api/runs").json()}
        assert runs[run_id]["status"] == "aborted" and runs[run_id]["end_cause"] == ABORT_CAUSE
        assert runs[run_id]["seed"] == 7 and runs[run_id]["ended_at"] is not None
        assert runs[health["run_id"]]["session_status"] == "open"  # the new session's run
        assert runs[health["run_id"]]["status"] == "running" and runs[run_id]["scenario"] == "live"

    con = sqlite3.connect(db)
    try:
        assert con.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        rows = con.execute(
            "SELECT data, repeat FROM events WHERE run_id = ? AND kind = 'command'", (run_id,)
        ).fetchall()
    finally:
        con.close()
    recorded: dict[float, int] = {}
    for text, repeat in rows:
        data = json.loads(text)
        if data["name"] == "speed" and data["ok"]:
            recorded[data["args"]["factor"]] = recorded.get(data["args"]["factor"], 0) + repeat
    missing = sorted(set(acked) - set(recorded))
    assert missing == [], f"{len(missing)} of {len(acked)} acknowledged commands lost"
    assert all(n == 1 for n in recorded.values())  # each exactly once
