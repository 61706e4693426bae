"""``cotwin serve`` (``server.app.serve``): prints its URLs (the GUI's with the generated operator
token), serves, and stops cleanly on Ctrl-C."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

REPO = Path(__file__).resolve().parents[2]


def _port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_serve_prints_urls_and_exits_on_sigint(tmp_path: Path) -> None:
    port, vport = _port(), _port()
    env = {**os.environ, "COTWIN_DB": str(tmp_path / "runs.db"), "PYTHONUNBUFFERED": "1"}
    for var in ("COTWIN_OPERATOR_TOKEN", "COTWIN_VIEWER_TOKEN", "COTWIN_STATE_DIR"):
        env.pop(var, None)  # no token given: it is generated next to the run store
    cmd = [sys.executable, "-m", "server.cli", "serve", "--port", str(port)]
    cmd += ["--viser-port", str(vport)]
    proc = subprocess.Popen(
        cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        deadline = time.monotonic() + 90
        while True:
            assert proc.poll() is None, proc.stdout.read() if proc.stdout else ""
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=2).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.2)
        token = (tmp_path / "operator.token").read_text().strip()
        viewer = f"http://127.0.0.1:{port}/viewer/"
        assert httpx.get(viewer, timeout=10).status_code == 401
        assert httpx.get(viewer, params={"token": token}, timeout=10).status_code == 200
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(5)
    assert proc.returncode == 0, out
    assert f"http://127.0.0.1:{port}/#token={token}" in out
    assert f"http://127.0.0.1:{port}/viewer/" in out
    # viser is internal (127.0.0.1), reached through /viewer/: no URL of its own is printed
    assert not [line for line in out.splitlines() if f":{vport}" in line and "cotwin" in line]
    assert "Traceback" not in out
    assert (tmp_path / "runs.db").is_file()
