"""Typed errors (issue 11): refusals of the twin (``sim.errors``) → 422 with field / 409;
anything else → 500, logged with a trace id that the body carries; schemas and validators agree
(strict types, bounded ids, the real hole count in the OpenAPI, every status documented, the
documented examples accepted)."""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from fastapi.testclient import TestClient
from websockets.sync.client import connect

from server.app import create_app
from server.runner import SimRunner
from sim.errors import CommandError, ConflictError
from tests.server.conftest import OP_HEADERS, FakeTwin, LiveServer, make_settings, with_token


@dataclass
class BuggyTwin(FakeTwin):
    """Raises what a bug raises (TypeError, KeyError) and the twin's two refusals."""

    def press(self, button: str, source: str = "api", cmd_id: str | None = None) -> str:
        if button == "REST":
            raise TypeError("unsupported operand type(s) for +: 'NoneType' and 'int'")
        return super().press(button, source, cmd_id)

    def place_screw(self, hole: int | None = None, xy: Any = None) -> int:
        if hole == 3:
            raise KeyError("screw_3")
        if hole == 4:
            raise ConflictError("hole 4 already has a screw", "hole")
        if hole == 5:
            raise CommandError("no threaded hole there", "xy")
        return super().place_screw(hole, xy)


@pytest.fixture(scope="module")
def buggy(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    app = create_app(make_settings(tmp_path_factory.mktemp("err")), twin_factory=BuggyTwin)
    with TestClient(app, raise_server_exceptions=False, headers=OP_HEADERS) as c:
        yield c


def test_refusals_are_422_with_field_and_409(buggy: TestClient) -> None:
    r = buggy.post("/api/screws", json={"hole": 5}, headers=OP_HEADERS)
    assert r.status_code == 422
    assert r.json()["detail"] == [
        {"loc": ["body", "xy"], "msg": "no threaded hole there", "type": "value_error"}
    ]
    r = buggy.post("/api/screws", json={"hole": 4}, headers=OP_HEADERS)
    assert r.status_code == 409 and r.json()["detail"][0]["type"] == "conflict"


@pytest.mark.parametrize(
    ("path", "body", "text"),
    [("/api/buttons/rest", None, "NoneType"), ("/api/screws", {"hole": 3}, "screw_3")],
)
def test_bugs_are_500_with_a_logged_trace_id(
    buggy: TestClient, caplog: pytest.LogCaptureFixture, path: str, body: Any, text: str
) -> None:
    with caplog.at_level(logging.ERROR, logger="cotwin.server"):
        r = buggy.post(path, json=body, headers=OP_HEADERS)
    assert r.status_code == 500, r.text
    out = r.json()
    trace = out["trace_id"]
    assert len(trace) == 16 and trace in out["detail"][0]["msg"]
    assert text not in r.text  # the bug's text stays in the log
    logged = [rec for rec in caplog.records if trace in rec.getMessage()]
    assert logged and logged[0].exc_info is not None and text in caplog.text


def test_bugs_over_the_websocket_are_500_too(tmp_path: Any) -> None:
    with (
        LiveServer(make_settings(tmp_path), BuggyTwin) as srv,
        connect(with_token(srv.ws_url)) as ws,
    ):
        ws.send(json.dumps({"type": "command", "id": 1, "name": "rest", "args": {}}))
        while True:
            msg = json.loads(ws.recv(timeout=30))
            if msg.get("type") == "ack":
                break
        assert msg["ok"] is False and msg["error"]["status"] == 500
        assert msg["error"]["trace_id"] in msg["error"]["detail"][0]["msg"]


def test_an_exception_in_a_read_route_is_a_500_with_trace_id(
    buggy: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    def broken(*args: Any) -> Any:
        raise RuntimeError("disk on fire")

    records = buggy.app.state.run_service.records  # type: ignore[attr-defined]
    monkeypatch.setattr(records, "query", broken)
    r = buggy.get("/api/runs")
    assert r.status_code == 500 and r.json()["trace_id"]
    assert "disk on fire" not in r.text


def test_a_broken_subscriber_is_logged(caplog: pytest.LogCaptureFixture) -> None:
    runner = SimRunner(FakeTwin, start_paused=True)
    runner.start()
    try:

        def broken(_frame: Any) -> None:
            raise ZeroDivisionError("subscriber bug")

        runner.subscribe(broken)
        with caplog.at_level(logging.ERROR, logger="cotwin.server"):
            runner.publish_now().result(10)
            runner.publish_now().result(10)
        hits = [r for r in caplog.records if r.exc_info and "subscriber" in r.getMessage()]
        assert len(hits) == 1  # once, not at every frame
    finally:
        runner.stop()


# ------------------------------------------------------------------ schemas agree


@pytest.fixture(scope="module")
def real(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    from tests.server.conftest import real_twin_factory

    app = create_app(make_settings(tmp_path_factory.mktemp("real")), real_twin_factory())
    with TestClient(app, headers=OP_HEADERS) as c:
        yield c


@pytest.mark.parametrize(
    ("path", "body", "loc"),
    [
        ("/api/human/force", {"point": "tool", "force": [1, 0, 0], "torque": [False, 0, 0],
                              "duration_s": 1.0}, ["body", "torque", 0]),
        ("/api/sim/reset", {"seed": False}, ["body", "seed"]),
        ("/api/sim/step", {"n": True}, ["body", "n"]),
        ("/api/screws", {"hole": "1"}, ["body", "hole"]),
        ("/api/sim/speed", {"factor": True}, ["body", "factor"]),
        ("/api/sim/speed", {"factor": 1e9}, ["body", "factor"]),
    ],
)  # fmt: skip
def test_strict_types(real: TestClient, path: str, body: Any, loc: list[Any]) -> None:
    r = real.post(path, json=body, headers=OP_HEADERS)
    assert r.status_code == 422, r.text
    assert r.json()["detail"][0]["loc"] == loc


@pytest.mark.parametrize(
    "url", ["/api/runs/1/events?after=9223372036854775808", f"/api/runs/{2**70}/events"]
)
def test_ids_beyond_sqlite_are_422(real: TestClient, url: str) -> None:
    r = real.get(url)
    assert r.status_code == 422, r.text


def test_openapi_agrees_with_the_twin(real: TestClient) -> None:
    doc = real.get("/openapi.json").json()
    n_holes = real.get("/api/info").json()["n_holes"]
    assert n_holes == 6  # the plate of models/
    for name in ("PlaceScrewRequest", "CoupleRequest"):
        hole = doc["components"]["schemas"][name]["properties"]["hole"]
        assert [p["maximum"] for p in hole["anyOf"] if p["type"] == "integer"] == [n_holes - 1]
    r = real.post("/api/screws", json={"hole": n_holes}, headers=OP_HEADERS)
    assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "hole"]
    speed = doc["components"]["schemas"]["SpeedRequest"]["properties"]["factor"]["anyOf"][0]
    assert (speed["minimum"], speed["maximum"]) == (0.1, 100.0)
    step = doc["components"]["schemas"]["StepRequest"]["properties"]["n"]
    assert step["maximum"] == 5000
    events = doc["paths"]["/api/runs/{run_id}/events"]["get"]
    bounds = {p["name"]: p["schema"].get("maximum") for p in events["parameters"]}
    assert bounds["run_id"] == bounds["after"] == 2**63 - 1
    for path, ops in doc["paths"].items():
        for method, op in ops.items():
            codes = set(op["responses"])
            scripted = path.startswith(("/api/runs", "/api/sweeps"))  # never the sim thread
            replay = path.startswith("/api/replay")  # nor the replay (its own viser)
            if method in ("post", "patch", "delete"):
                want = {"400", "401", "403", "409", "413", "422", "429", "500"}
                want |= {"404"} if scripted else {"503"} if replay else {"503", "504"}
                assert want <= codes, (path, sorted(codes))
                assert "Retry-After" in op["responses"]["429"]["headers"]
            elif path == "/api/health":  # open: the container's HEALTHCHECK, no token
                assert "500" in codes and "401" not in codes, (path, sorted(codes))
            else:
                assert {"401", "403", "500"} <= codes, (path, sorted(codes))


def test_the_documented_gain_examples_are_accepted(real: TestClient) -> None:
    doc = real.get("/openapi.json").json()
    body = doc["paths"]["/api/config/gains"]["patch"]["requestBody"]["content"]
    examples = body["application/json"]["schema"]["examples"]
    assert {"K_f": {"z": 0.003}} in examples
    for ex in examples:
        r = real.patch("/api/config/gains", json=ex, headers=OP_HEADERS)
        assert r.status_code == 200, (ex, r.text)
    real.patch("/api/config/gains", json={"K_f": {"z": 0.003}}, headers=OP_HEADERS)
    assert real.get("/api/config/gains").json()["planner"]["kf_S"][2] == 0.003
    assert real.post("/api/sim/reset", json={"seed": 7}, headers=OP_HEADERS).status_code == 200


def test_a_gain_key_with_a_non_ascii_digit_is_a_422(real: TestClient) -> None:
    """Found by schemathesis: ``"¹".isdigit()`` is true but ``int("¹")`` fails (was a 500)."""
    for body in ({"controller": {"x": {"¹": 1}}}, {"planner.kf_S.²": 0.001}):
        r = real.patch("/api/config/gains", json=body, headers=OP_HEADERS)
        assert r.status_code == 422, r.text
