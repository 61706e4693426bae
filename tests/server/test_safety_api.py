"""Safe interaction over the API (issue 8): the emergency stop and recover (REST and WebSocket),
`/api/health` reporting a latched fault, commands refused with 409 while latched, gains refused
with 422 naming the field and its range, reset clearing a fault, and the 3D view's drag going
through the command bus (recorded; refusals do not stop the view).

All on the real Twin. No wall-clock duration is asserted: conditions are polled with generous
deadlines."""

from __future__ import annotations

import time
from collections.abc import Callable
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from server.auth import AccessControl, Tokens
from server.bus import CommandBus
from server.runner import SimRunner
from server.store import RunStore
from server.viewer import ViewerService
from sim.gains import RANGES
from sim.operator import DRAG_SPRING_MAX_N
from tests.server.conftest import OPERATOR_TOKEN, VIEWER_TOKEN

WAIT_S = 30.0


def _until(cond: Callable[[], Any], what: str, timeout: float = WAIT_S) -> Any:
    end = time.monotonic() + timeout
    while True:
        out = cond()
        if out:
            return out
        assert time.monotonic() < end, f"timed out after {timeout:.0f} s waiting for {what}"
        time.sleep(0.02)


def _state(client: TestClient) -> dict[str, Any]:
    r = client.get("/api/state")
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def _detail(resp: Any, status: int) -> list[dict[str, Any]]:
    assert resp.status_code == status, resp.text
    detail: list[dict[str, Any]] = resp.json()["detail"]
    assert detail and all({"loc", "msg", "type"} <= set(d) for d in detail)
    return detail


@pytest.fixture
def unlatched(client: TestClient) -> Any:
    """The cell free of any fault before and after the test."""
    client.post("/api/recover")
    yield client
    client.post("/api/recover")


def test_estop_latches_a_fault_that_health_reports(unlatched: TestClient) -> None:
    client = unlatched
    assert client.get("/api/health").json()["status"] == "ok"
    assert client.get("/api/health").json()["fault"] is None
    r = client.post("/api/estop", json={"source": "api"})
    assert r.status_code == 200, r.text
    st = _until(lambda: (s := _state(client))["fault"] and s, "the fault in /api/state")
    assert st["fault"]["cause"] == "estop"
    assert st["fsm_state"] == "FAULT"
    assert "recover" in st["instruction"].lower()
    h = client.get("/api/health").json()
    assert h["status"] == "fault"
    assert h["fault"]["cause"] == "estop" and "emergency stop" in h["fault"]["message"]
    # A second press keeps the first cause (and is not an error).
    assert client.post("/api/estop").status_code == 200
    assert client.get("/api/health").json()["fault"]["cause"] == "estop"


def test_commands_refused_while_latched(unlatched: TestClient) -> None:
    client = unlatched
    assert client.post("/api/estop").status_code == 200
    push = {"point": "flange", "force": [0.0, 0.0, 10.0], "duration_s": 0.2}
    for path, body in (
        ("/api/buttons/go", {"source": "api"}),
        ("/api/buttons/rest", None),
        ("/api/human/force", push),
    ):
        d = _detail(client.post(path, json=body), 409)
        assert "recover first" in d[0]["msg"], (path, d)
        assert d[0]["type"] == "conflict"


def test_recover_clears_the_fault_and_the_robot_moves_again(unlatched: TestClient) -> None:
    client = unlatched
    assert client.post("/api/estop").status_code == 200
    _until(lambda: _state(client)["fault"], "the fault")
    r = client.post("/api/recover")
    assert r.status_code == 200, r.text
    _until(lambda: _state(client)["fault"] is None, "the fault to clear")
    st = _state(client)
    assert st["fsm_state"] != "FAULT"
    h = client.get("/api/health").json()
    assert h["status"] == "ok" and h["fault"] is None
    # Usable again: a push at the flange is taken and moves the robot.
    z0 = st["x"][2]
    push = {"point": "flange", "force": [0.0, 0.0, 15.0], "duration_s": 1.0}
    assert client.post("/api/human/force", json=push).status_code == 200
    _until(lambda: _state(client)["x"][2] > z0 + 0.005, "the flange to rise after recover")
    # Both are recorded once in the twin's event log.
    kinds = [e["kind"] for e in _state(client)["events"]]
    assert "fault" in kinds and "recover" in kinds


def test_recover_with_nothing_latched_is_a_conflict(unlatched: TestClient) -> None:
    d = _detail(unlatched.post("/api/recover"), 409)
    assert "no reflex" in d[0]["msg"]


def test_estop_body_is_validated(unlatched: TestClient) -> None:
    d = _detail(unlatched.post("/api/estop", json={"source": "elbow"}), 422)
    assert d[0]["loc"] == ["body", "source"]
    assert _state(unlatched)["fault"] is None


def _range(key: str) -> str:
    """The allowed range of a gain as the twin words it (from ``sim.gains.RANGES``)."""
    lo, hi, unit = RANGES[key]
    return f"{'> 0' if lo is None else f'≥ {lo:g}'} and ≤ {hi:g} {unit}"


@pytest.mark.parametrize(
    ("body", "loc", "key"),
    [
        ({"impedance": {"K_trans": 1e7}}, ["body", "impedance", "K_trans"], "impedance.K_trans"),
        ({"impedance.K_trans": 1e7}, ["body", "impedance", "K_trans"], "impedance.K_trans"),
        ({"K_d": 1e7}, ["body", "K_d"], "impedance.K_trans"),
        ({"observer_gain": 999}, ["body", "observer_gain"], "observer_gain"),
        (
            {"impedance": {"lambda_reg": 0}},
            ["body", "impedance", "lambda_reg"],
            "impedance.lambda_reg",
        ),
        ({"adaptive": {"kf3_scale": 1e9}}, ["body", "adaptive", "kf3_scale"], "adaptive.kf3_scale"),
        (
            {"impedance": {"tau_max": [1e6, 87, 87, 87, 12, 12, 12]}},
            ["body", "impedance", "tau_max", 0],
            "",
        ),
    ],
)
def test_gains_outside_the_stable_range_are_refused(
    client: TestClient, body: dict[str, Any], loc: list[Any], key: str
) -> None:
    before = client.get("/api/config/gains").json()
    d = _detail(client.patch("/api/config/gains", json=body), 422)
    assert d[0]["loc"] == loc, d
    assert "stable range" in d[0]["msg"], d
    want = _range(f"controller.{key}") if key else "≤ 87 N·m"  # tau_max: the Panda's limit
    assert want in d[0]["msg"], d
    assert client.get("/api/config/gains").json() == before  # all or nothing


@pytest.mark.parametrize("value", ["Infinity", "-Infinity", "NaN"])
def test_non_finite_gains_are_refused(client: TestClient, value: str) -> None:
    before = client.get("/api/config/gains").json()
    raw = '{"impedance": {"K_trans": ' + value + "}}"
    r = client.patch("/api/config/gains", content=raw, headers={"content-type": "application/json"})
    d = _detail(r, 422)
    assert d[0]["loc"] == ["body", "impedance", "K_trans"], d
    assert _range("controller.impedance.K_trans") in d[0]["msg"], d
    assert client.get("/api/config/gains").json() == before
    assert client.get("/api/health").json()["status"] == "ok"


def test_reset_clears_a_fault_and_restores_the_gains(unlatched: TestClient) -> None:
    client = unlatched
    configured = client.get("/api/config/gains").json()["controller"]["impedance"]["K_trans"]
    r = client.patch("/api/config/gains", json={"impedance": {"K_trans": configured / 2}})
    assert r.status_code == 200, r.text
    assert client.post("/api/estop").status_code == 200
    _until(lambda: client.get("/api/health").json()["status"] == "fault", "the fault")
    assert client.post("/api/sim/reset").status_code == 200
    assert _state(client)["fault"] is None
    assert client.get("/api/health").json()["status"] == "ok"
    k = client.get("/api/config/gains").json()["controller"]["impedance"]["K_trans"]
    assert k == configured


def _ws_command(ws: Any, cid: int, name: str, args: dict[str, Any] | None = None) -> Any:
    ws.send_json({"type": "command", "id": cid, "name": name, "args": args or {}})
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        msg = ws.receive_json()
        if msg.get("type") == "ack" and msg.get("id") == cid:
            return msg
    raise AssertionError(f"no ack for {name}")


def test_ws_estop_and_recover(unlatched: TestClient) -> None:
    client = unlatched
    with client.websocket_connect("/ws") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello"
        assert {"estop", "recover"} <= set(hello["commands"])
        ack = _ws_command(ws, 1, "estop", {"source": "gui"})
        assert ack["ok"] is True, ack
        _until(lambda: client.get("/api/health").json()["status"] == "fault", "the fault")
        assert "gui" in _state(client)["fault"]["message"]
        ack = _ws_command(ws, 2, "go", {"source": "gui"})
        assert ack["ok"] is False and ack["error"]["status"] == 409, ack
        ack = _ws_command(ws, 3, "recover")
        assert ack["ok"] is True, ack
        _until(lambda: _state(client)["fault"] is None, "the fault to clear")
        ack = _ws_command(ws, 4, "recover")
        assert ack["ok"] is False and ack["error"]["status"] == 409, ack
        ack = _ws_command(ws, 5, "set_gains", {"impedance": {"K_trans": 1e7}})
        assert ack["ok"] is False and ack["error"]["status"] == 422, ack
        assert ack["error"]["detail"][0]["loc"] == ["args", "impedance", "K_trans"]
    assert client.get("/api/health").json()["status"] == "ok"


def test_recover_and_estop_are_recorded(unlatched: TestClient) -> None:
    client = unlatched
    client.post("/api/estop")
    client.post("/api/recover")
    run = client.get("/api/runs").json()[0]["id"]

    def recorded() -> list[dict[str, Any]]:
        return list(client.get(f"/api/runs/{run}/events").json())

    evs = _until(
        lambda: (e := recorded()) and any(x["kind"] == "recover" for x in e) and e,
        "the twin's recover event in the store",
    )
    names = [e["data"].get("name") for e in evs if e["kind"] == "command"]
    assert "estop" in names and "recover" in names
    assert any(e["kind"] == "fault" and e["data"].get("cause") == "estop" for e in evs)


# ---------------------------------------------------------------- the 3D view's drag


@pytest.fixture
def viewer_on_bus(twin_factory: Any, tmp_path: Any) -> Any:
    """A runner, a store, the command bus and the 3D view sending its drags through it."""
    runner = SimRunner(twin_factory)
    runner.start()
    store = RunStore(tmp_path / "runs.db")
    store.start_run(0, seed=0)
    bus = CommandBus(runner, store, access=AccessControl(Tokens(OPERATOR_TOKEN, VIEWER_TOKEN)))
    viewer = ViewerService(runner, "127.0.0.1", 0, hz=30, bus=bus)
    viewer.start()
    try:
        yield viewer, runner, store
    finally:
        viewer.stop()
        runner.stop()
        store.close()


def _drag(viewer: ViewerService, offset: np.ndarray, phase: str = "update") -> None:
    p = viewer.overlays.flange_position(viewer.data)
    if phase != "end":  # what the /viewer proxy does for an operator's connection
        viewer.grant_drag(OPERATOR_TOKEN, "test-operator")
    viewer._on_drag(SimpleNamespace(phase=phase, target=SimpleNamespace(position=p + offset)))


def _viewer_pushes(store: RunStore) -> list[dict[str, Any]]:
    store.flush(5.0)
    run = store.current_run_id
    assert run is not None
    return [
        e["data"]
        for e in store.events(run, 0, 10_000)
        if e["kind"] == "command" and e["data"].get("source") == "viewer"
    ]


def test_drag_goes_through_the_command_bus(viewer_on_bus: Any) -> None:
    viewer, _runner, store = viewer_on_bus
    _drag(viewer, np.array([0.0, 0.0, 2.0]), "start")  # far: the spring is capped
    _until(lambda: len(_viewer_pushes(store)) >= 3, "drag pushes recorded in the store")
    _drag(viewer, np.zeros(3), "end")
    pushes = _viewer_pushes(store)
    assert all(p["name"] == "push" and p["ok"] for p in pushes), pushes[-1]
    f = np.asarray(pushes[-1]["args"]["force"])
    assert pushes[-1]["args"]["point"] == "flange"
    assert f[2] > 0 and np.linalg.norm(f) == pytest.approx(DRAG_SPRING_MAX_N, rel=1e-6)


def test_refused_drag_does_not_stop_the_view(viewer_on_bus: Any) -> None:
    viewer, runner, store = viewer_on_bus
    runner.call_sync(lambda twin: twin.estop())
    _drag(viewer, np.array([0.0, 0.0, 0.05]), "start")
    _until(lambda: any(not p["ok"] for p in _viewer_pushes(store)), "a refused drag push recorded")
    refused = next(p for p in _viewer_pushes(store) if not p["ok"])
    assert "recover first" in refused["error"][0]["msg"]
    n0 = viewer.frames_rendered
    _until(lambda: viewer.frames_rendered > n0 + 10, "the view to keep rendering")
    assert viewer._thread is not None and viewer._thread.is_alive()
    # Recovered, the same drag is taken again.
    runner.call_sync(lambda twin: twin.recover())
    k = len(_viewer_pushes(store))
    _until(lambda: any(p["ok"] for p in _viewer_pushes(store)[k:]), "a drag push accepted again")
    _drag(viewer, np.zeros(3), "end")
