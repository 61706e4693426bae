"""Scripted runs over REST (issue 12's interface contract), on the real app with its store:
create → queued → done with the CLI's summary; bad specs 422 naming the key; list filters and
pages; cancel; delete; exports (CSV, MCAP, PNG, JSON columns); a sweep with its table."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from typing import Any

import pytest
from fastapi.testclient import TestClient

from sim.runs.execute import deterministic

pytestmark = pytest.mark.timeout(900)


def _until(client: TestClient, run_id: int, statuses: set[str], timeout: float = 300) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        r = client.get(f"/api/runs/{run_id}")
        assert r.status_code == 200, r.text
        if r.json()["status"] in statuses:
            return r.json()
        time.sleep(0.2)
    raise AssertionError(f"run {run_id} never reached {statuses}")


@pytest.fixture(scope="module")
def done_run(client: TestClient) -> dict[str, Any]:
    body = {"scenario": "insert", "controller": "adaptive", "overrides": {"kf_z": 0.003,
            "tail_s": 0.3}, "seed": 0, "tags": ["api"]}  # fmt: skip
    r = client.post("/api/runs", json=body)
    assert r.status_code == 201, r.text
    assert r.json()["status"] == "queued"
    return dict(_until(client, r.json()["id"], {"done", "failed"}))


def test_a_run_reports_the_summary_the_cli_prints(done_run: dict[str, Any]) -> None:
    assert done_run["status"] == "done" and done_run["progress"] == 1.0
    assert done_run["scenario"] == "insert" and done_run["controller"] == "adaptive"
    assert done_run["overrides"] == {"kf_z": 0.003, "tail_s": 0.3} and done_run["seed"] == 0
    assert set(done_run["versions"]) == {"cotwin", "mujoco"}
    assert done_run["wall_time_s"] > 0 and done_run["sim_time_s"] > 1.0
    cli = subprocess.run(
        [sys.executable, "-m", "server.cli", "run", "insert", "--json", "--controller",
         "adaptive", "--set", "kf_z=0.003", "--set", "tail_s=0.3", "--seed", "0"],
        capture_output=True, text=True, timeout=300, check=True,
    )  # fmt: skip
    assert deterministic(json.loads(cli.stdout)) == deterministic(done_run["summary"])


@pytest.mark.parametrize(
    ("body", "loc"),
    [
        ({"scenario": "insert", "overrides": {"nokey": 1}}, ["body", "overrides", "nokey"]),
        ({"scenario": "insert", "overrides": {"kf_z": -1}}, ["body", "overrides", "kf_z"]),
        ({"scenario": "warp"}, ["body", "scenario"]),
        ({"scenario": "insert", "seed": False}, ["body", "seed"]),
        ({"scenario": "insert", "seed": 2**70}, ["body", "seed"]),
        ({"scenario": "insert", "controller": "pid"}, ["body", "controller"]),
        ({"scenario": "insert", "record_hz": 5000}, ["body", "record_hz"]),
        ({"scenario": "insert", "extra": 1}, ["body", "extra"]),
    ],
)
def test_bad_run_specs_are_422_naming_the_key(
    client: TestClient, body: dict[str, Any], loc: list[Any]
) -> None:
    before = len(client.get("/api/runs", params={"limit": 1000}).json())
    r = client.post("/api/runs", json=body)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"][: len(loc)] == loc
    assert len(client.get("/api/runs", params={"limit": 1000}).json()) == before  # nothing kept


def test_list_filters_and_pages(client: TestClient, done_run: dict[str, Any]) -> None:
    rid = done_run["id"]
    ids = lambda **q: [r["id"] for r in client.get("/api/runs", params=q).json()]  # noqa: E731
    assert rid in ids(scenario="insert", status="done", tag="api", controller="adaptive")
    assert rid not in ids(status="failed") and rid not in ids(tag="nope")
    assert rid not in ids(scenario="two-screws")
    live = client.get("/api/runs", params={"scenario": "live"}).json()
    assert live and all(r["scenario"] == "live" and r["session_status"] for r in live)
    everything = ids(limit=1000)
    assert ids(limit=1, offset=1) == everything[1:2]
    assert client.get("/api/runs", params={"status": "bogus"}).status_code == 422
    assert client.get("/api/runs/9223372036854775808").status_code == 422
    assert client.get("/api/runs/999999").status_code == 404


def test_exports_of_a_recorded_run(client: TestClient, done_run: dict[str, Any]) -> None:
    rid = done_run["id"]
    csv = client.get(f"/api/runs/{rid}/export.csv")
    assert csv.status_code == 200 and csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.splitlines()
    assert lines[0].startswith("t [s],q.0 [rad]")
    assert abs((len(lines) - 1) - done_run["sim_time_s"] * 100) <= 2
    mcap = client.get(f"/api/runs/{rid}/export.mcap")
    assert mcap.status_code == 200 and mcap.content[:8] == b"\x89MCAP0\r\n"
    png = client.get(f"/api/runs/{rid}/summary.png")
    assert png.status_code == 200 and png.content[:8] == b"\x89PNG\r\n\x1a\n"
    cols = client.get(f"/api/runs/{rid}/telemetry", params={"columns": "t,F_ext_T.z",
                                                            "max_points": 100}).json()  # fmt: skip
    assert cols["units"] == {"t": "s", "F_ext_T.z": "N"}
    assert len(cols["columns"]["t"]) <= 100 and cols["stride"] >= 1
    bad = client.get(f"/api/runs/{rid}/telemetry", params={"columns": "t,nope"})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "columns"]


def test_cancel_and_delete(client: TestClient, done_run: dict[str, Any]) -> None:
    r = client.post("/api/runs", json={"scenario": "two-screws", "record_hz": None})
    rid = r.json()["id"]
    _until(client, rid, {"running"})
    c = client.post(f"/api/runs/{rid}/cancel")
    assert c.status_code == 200 and c.json()["status"] == "cancelled"
    assert client.post(f"/api/runs/{rid}/cancel").status_code == 409
    assert client.get(f"/api/runs/{rid}/export.csv").status_code == 404  # never recorded
    assert client.post(f"/api/runs/{done_run['id']}/cancel").status_code == 409  # done
    assert client.delete(f"/api/runs/{rid}").status_code == 204
    assert client.get(f"/api/runs/{rid}").status_code == 404
    assert client.delete(f"/api/runs/{rid}").status_code == 404
    live = client.get("/api/runs", params={"scenario": "live"}).json()[0]["id"]
    assert client.delete(f"/api/runs/{live}").status_code == 409


def test_a_sweep_over_rest(client: TestClient) -> None:
    # two runs (the grouping over seeds: tests/server/test_run_service.py)
    body = {"scenario": "screw-physics", "grid": {"rig.rundown_force_n": [20, 40]},
            "executor": "local"}  # fmt: skip
    r = client.post("/api/sweeps", json=body)
    assert r.status_code == 201, r.text
    sid, runs = r.json()["id"], r.json()["runs"]
    assert len(runs) == 2
    for rid in runs:
        _until(client, rid, {"done", "failed"})
    sw = client.get(f"/api/sweeps/{sid}").json()
    assert sw["status"] == "done" and sw["progress"] == 1.0
    assert [x["id"] for x in sw["runs"]] == runs
    assert [g["point"] for g in sw["summary"]["groups"]] == [
        {"rig.rundown_force_n": 20},
        {"rig.rundown_force_n": 40},
    ]
    bad = client.post("/api/sweeps", json={"scenario": "insert", "grid": {"kf_z": []}})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "grid", "kf_z"]
    assert client.get("/api/sweeps/424242").status_code == 404


def test_runs_need_a_token_and_starting_one_needs_the_operator(client: TestClient) -> None:
    from tests.server.conftest import VIEWER_HEADERS

    body = {"scenario": "screw-physics"}
    assert client.get("/api/runs", headers={"Authorization": ""}).status_code == 401
    assert client.get("/api/runs", headers=VIEWER_HEADERS).status_code == 200
    r = client.post("/api/runs", json=body, headers=VIEWER_HEADERS)
    assert r.status_code == 403, r.text
    assert client.post("/api/sweeps", json={**body, "grid": {"seed": [0]}},
                       headers=VIEWER_HEADERS).status_code == 403  # fmt: skip
    assert client.post("/api/runs", json=body, headers={"Authorization": ""}).status_code == 401


def test_a_recorded_run_replays_in_the_3d_view(
    client: TestClient, done_run: dict[str, Any]
) -> None:
    """The replay shows the recorded state: at its end, the recorded screw depth; its viser page
    is served through the proxy at /replay/ for a token; a refused seek changes nothing."""
    from tests.server.conftest import VIEWER_HEADERS

    rid = done_run["id"]
    assert client.get("/api/replay").json()["run_id"] is None
    r = client.post(f"/api/runs/{rid}/replay", headers=VIEWER_HEADERS)  # either role
    assert r.status_code == 200, r.text
    st = r.json()
    assert st["run_id"] == rid and st["url"] == "/replay/" and st["t"] == 0.0
    assert st["playing"] is False and abs(st["samples"] - done_run["sim_time_s"] * 100) <= 2
    assert st["duration_s"] == pytest.approx(done_run["sim_time_s"], abs=0.02)
    assert st["sample"]["fsm_state"] == "IDLE"  # the run starts at rest
    end = client.post("/api/replay/seek", json={"t": 1e5}).json()  # clamped to the end
    assert end["t"] == pytest.approx(st["duration_s"])
    assert end["sample"]["screw_depth_mm"] == pytest.approx(
        done_run["summary"]["screw_depth_mm"], abs=0.05
    )
    assert end["frames_rendered"] > st["frames_rendered"]
    mid = client.post("/api/replay/seek", json={"t": 1.0}).json()
    assert mid["sample"]["t"] == pytest.approx(mid["t"] + (st["sample"]["t"]), abs=0.011)
    bad = client.post("/api/replay/seek", json={"speed": 3})
    assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["body", "speed"]
    assert client.get("/api/replay").json()["t"] == mid["t"]  # the refusal changed nothing
    play = client.post("/api/replay/seek", json={"playing": True, "speed": 4}).json()
    assert play["playing"] is True
    deadline = time.monotonic() + 60
    while client.get("/api/replay").json()["t"] <= mid["t"] and time.monotonic() < deadline:
        time.sleep(0.1)
    assert client.get("/api/replay").json()["t"] > mid["t"]  # it plays
    client.post("/api/replay/seek", json={"playing": False})
    page = client.get("/replay/", headers=VIEWER_HEADERS)
    assert page.status_code == 200 and "<html" in page.text.lower()
    assert client.get("/replay/", headers={"Authorization": ""}).status_code == 401
    assert client.post("/api/runs/999999/replay").status_code == 404


def test_a_recording_without_3d_state_is_refused_and_keeps_the_open_replay(
    client: TestClient, done_run: dict[str, Any]
) -> None:
    import io

    import numpy as np

    from sim.runs.record import COLUMNS

    svc = client.app.state.run_service  # type: ignore[attr-defined]
    old = io.BytesIO()  # a blob as recorded before the 3D state was: columns only
    np.savez_compressed(old, meta=np.array(json.dumps({"rate_hz": 100.0})),
                        **{c: np.zeros(3) for c, _ in COLUMNS})  # fmt: skip
    rid = svc.records.create({"scenario": "insert", "overrides": {}, "seed": 0}, 100.0, None)
    svc.records.finish(rid, {"status": "done", "summary": {}}, old.getvalue())
    client.post(f"/api/runs/{done_run['id']}/replay")
    r = client.post(f"/api/runs/{rid}/replay")
    assert r.status_code == 409 and "no 3D state" in r.json()["detail"][0]["msg"]
    assert client.get("/api/replay").json()["run_id"] == done_run["id"]


def test_a_running_run_reports_its_sim_time_and_progress(
    client: TestClient, done_run: dict[str, Any]
) -> None:
    """The same spec again: while it runs, its sim time done grows and its progress (over the
    earlier run's sim time) lies strictly between 0 and 1; done, it is 1 and the sim time is
    the run's whole."""
    body = {k: done_run[k] for k in ("scenario", "controller", "overrides", "seed")}
    rid = client.post("/api/runs", json=body).json()["id"]
    seen: list[tuple[float, float]] = []
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        r = client.get(f"/api/runs/{rid}").json()
        if r["status"] == "running" and r["sim_time_s"]:
            seen.append((r["progress"], r["sim_time_s"]))
        if r["status"] not in ("queued", "running"):
            break
        time.sleep(0.1)
    assert r["status"] == "done" and r["progress"] == 1.0
    assert seen, "no progress was reported while the run ran"
    assert all(0.0 < p < 1.0 for p, _t in seen)
    assert all(t <= done_run["sim_time_s"] + 1e-6 for _p, t in seen)
    assert [t for _p, t in seen] == sorted(t for _p, t in seen)
    for p, t in seen:  # progress = sim time done / the earlier run's
        assert p == pytest.approx(min(0.99, t / done_run["sim_time_s"]), abs=1e-6)
    assert r["sim_time_s"] == pytest.approx(done_run["sim_time_s"])
