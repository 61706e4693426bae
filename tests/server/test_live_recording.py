"""Recording the live twin over REST (issue 12): start, the twin runs, stop → a run of scenario
``live-recording`` with the samples its sim time spans at the asked rate, exported like any
run; start twice or stop idle → 409; a viewer may look but not start."""

from __future__ import annotations

import time

from fastapi.testclient import TestClient

from tests.server.conftest import VIEWER_HEADERS


def test_record_the_live_twin_then_export(client: TestClient) -> None:
    assert client.get("/api/recording").json()["active"] is False
    assert client.post("/api/recording/stop").status_code == 409
    assert client.post("/api/recording/start", headers=VIEWER_HEADERS).status_code == 403
    r = client.post("/api/recording/start", json={"rate_hz": 50, "tags": ["live"]})
    assert r.status_code == 201, r.text
    run_id = r.json()["id"]
    assert client.post("/api/recording/start").status_code == 409
    assert client.get(f"/api/runs/{run_id}").json()["status"] == "running"
    t0 = client.get("/api/state").json()["sim_time_s"]
    deadline = time.monotonic() + 120
    while client.get("/api/state").json()["sim_time_s"] < t0 + 1.0:  # one second of sim time
        assert time.monotonic() < deadline
        time.sleep(0.05)
    stop = client.post("/api/recording/stop")
    assert stop.status_code == 200, stop.text
    assert stop.json()["id"] == run_id and stop.json()["active"] is False
    run = client.get(f"/api/runs/{run_id}").json()
    assert run["status"] == "done" and run["scenario"] == "live-recording"
    assert run["tags"] == ["live"] and run["record_hz"] == 50
    s = run["summary"]
    span = s["t_end_s"] - s["t_start_s"]
    assert span >= 0.98 and s["ended"] == "stopped"
    assert abs(s["samples"] - (span * 50 + 1)) <= 2  # 50 Hz of sim time, both ends counted
    lines = client.get(f"/api/runs/{run_id}/export.csv").text.splitlines()
    assert len(lines) - 1 == s["samples"] and lines[0].startswith("t [s],")
    assert client.get(f"/api/runs/{run_id}/export.mcap").content[:8] == b"\x89MCAP0\r\n"
    assert client.get("/api/recording").json()["active"] is False
