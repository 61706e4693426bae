"""Access control (issue 11): tokens and roles over REST and the WebSocket, the generated token
file, and the single control owner."""

from __future__ import annotations

import stat
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.access import banner
from server.app import create_app
from server.auth import AccessControl, Tokens, load_tokens
from server.settings import ServerSettings
from tests.server.conftest import OP_HEADERS, OPERATOR_TOKEN, VIEWER_HEADERS, VIEWER_TOKEN


@pytest.fixture
def app_client(
    settings_for: Callable[..., ServerSettings], fake_twin: type
) -> Iterator[TestClient]:
    """An app on the FakeTwin, and a TestClient that sends no token unless told to."""
    app = create_app(settings_for(), twin_factory=fake_twin)
    with TestClient(app) as c:
        yield c


def _detail(resp: Any) -> dict[str, Any]:
    body = resp.json()
    assert isinstance(body["detail"], list) and body["detail"], body
    item: dict[str, Any] = body["detail"][0]
    assert {"loc", "msg", "type"} <= set(item)
    return item


def _op(client: str) -> dict[str, str]:
    return {**OP_HEADERS, "X-Cotwin-Client": client}


# ---------------------------------------------------------------- REST


def test_health_is_open_and_says_nothing_secret(app_client: TestClient) -> None:
    r = app_client.get("/api/health")
    assert r.status_code == 200 and r.json()["status"] in {"ok", "fault"}
    assert OPERATOR_TOKEN not in r.text and VIEWER_TOKEN not in r.text


def test_the_page_and_its_assets_are_open(app_client: TestClient) -> None:
    assert app_client.get("/").status_code == 200
    assert app_client.get("/src/main.js").status_code == 200
    assert app_client.get("/src/access.js").status_code == 200


@pytest.mark.parametrize(
    ("method", "path", "body"),
    [
        ("POST", "/api/buttons/go", {}),
        ("POST", "/api/sim/pause", None),
        ("POST", "/api/human/force", {"point": "flange", "force": [0, 0, 1], "duration_s": 0.1}),
        ("PATCH", "/api/config/gains", {"K_f_z": 0.003}),
        ("POST", "/api/control/take", None),
    ],
)
def test_operator_actions_need_the_operator_token(
    app_client: TestClient, method: str, path: str, body: Any
) -> None:
    r = app_client.request(method, path, json=body)
    assert r.status_code == 401
    assert r.headers["www-authenticate"].startswith("Bearer")
    assert "token is required" in _detail(r)["msg"]
    r = app_client.request(method, path, json=body, headers={"Authorization": "Bearer nope"})
    assert r.status_code == 401 and "unknown token" in _detail(r)["msg"]
    r = app_client.request(method, path, json=body, headers=VIEWER_HEADERS)
    assert r.status_code == 403
    assert "needs the operator role" in _detail(r)["msg"]
    r = app_client.request(method, path, json=body, headers=OP_HEADERS)
    assert r.status_code == 200, r.text


@pytest.mark.parametrize(
    "path", ["/api/state", "/api/info", "/api/runs", "/api/config/gains", "/api/control"]
)
def test_reads_need_a_viewer_or_operator_token(app_client: TestClient, path: str) -> None:
    assert app_client.get(path).status_code == 401
    assert app_client.get(path, headers={"Authorization": f"Basic {VIEWER_TOKEN}"}).status_code == (
        401
    )
    assert app_client.get(path, headers=VIEWER_HEADERS).status_code == 200
    assert app_client.get(path, headers=OP_HEADERS).status_code == 200


def test_a_token_prefix_or_extension_is_no_token() -> None:
    access = AccessControl(Tokens(OPERATOR_TOKEN, VIEWER_TOKEN))
    assert access.role_of(OPERATOR_TOKEN) == "operator"
    assert access.role_of(VIEWER_TOKEN) == "viewer"
    for bad in (OPERATOR_TOKEN[:-1], OPERATOR_TOKEN + "x", "", None, VIEWER_TOKEN.upper()):
        assert access.role_of(bad) is None
    assert access.check(OPERATOR_TOKEN, "viewer") and not access.check(VIEWER_TOKEN, "operator")


# ---------------------------------------------------------------- WebSocket


def test_ws_without_a_token_is_closed_with_a_reason(app_client: TestClient) -> None:
    for url in ("/ws", "/ws?token=wrong-token-0123456789"):
        with app_client.websocket_connect(url) as ws, pytest.raises(WebSocketDisconnect) as e:
            ws.receive_json()
        assert e.value.code == 1008 and "401" in e.value.reason


def _ack(
    ws: Any, cid: int, name: str, args: Any = None, seen: list[Any] | None = None
) -> dict[str, Any]:
    """Send a command, return its ack; the messages read meanwhile go to ``seen``."""
    ws.send_json({"type": "command", "id": cid, "name": name, "args": args or {}})
    while True:
        msg: dict[str, Any] = ws.receive_json()
        if msg["type"] == "ack" and msg["id"] == cid:
            return msg
        if seen is not None:
            seen.append(msg)


def test_ws_viewer_reads_but_may_not_command(app_client: TestClient) -> None:
    with app_client.websocket_connect(f"/ws?token={VIEWER_TOKEN}") as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["role"] == "viewer"
        ack = _ack(ws, 1, "go")
        assert ack["ok"] is False and ack["error"]["status"] == 403
        assert "needs the operator role" in ack["error"]["detail"][0]["msg"]
        assert _ack(ws, 2, "get_gains")["ok"] is True  # a read
        assert any(ws.receive_json()["type"] == "telemetry" for _ in range(20))
    with app_client.websocket_connect(f"/ws?token={OPERATOR_TOKEN}") as ws:
        assert ws.receive_json()["role"] == "operator"
        ack = _ack(ws, 1, "go")
        assert ack["ok"] is True, ack


# ---------------------------------------------------------------- the control owner


def test_second_operator_must_take_over_and_the_first_sees_it(app_client: TestClient) -> None:
    c = app_client
    with c.websocket_connect(f"/ws?token={OPERATOR_TOKEN}&client=alice") as alice:
        assert alice.receive_json()["control"] == {"owner": None, "since": None}
        assert _ack(alice, 1, "go")["ok"] is True  # the first to act holds control
        assert c.get("/api/control", headers=VIEWER_HEADERS).json()["owner"] == "alice"
        r = c.post("/api/buttons/rest", headers=_op("bob"))
        assert r.status_code == 409
        assert _detail(r)["msg"].startswith("control held by alice; take over first")
        r = c.post("/api/control/take", headers=_op("bob"))
        assert r.status_code == 200 and r.json()["owner"] == "bob"
        assert r.json()["previous"] == "alice"
        assert c.post("/api/buttons/rest", headers=_op("bob")).status_code == 200
        seen: list[Any] = []
        ack = _ack(alice, 2, "go", seen=seen)
        assert ack["ok"] is False and ack["error"]["status"] == 409
        assert "control held by bob" in ack["error"]["detail"][0]["msg"]
        # alice sees it: a control event and the owner in the telemetry
        seen_event = seen_owner = False
        for i in range(200):
            msg = seen[i] if i < len(seen) else alice.receive_json()
            ev = msg.get("event") or {}
            if msg["type"] == "event" and ev.get("kind") == "control" and ev["owner"] == "bob":
                seen_event = "taken over by bob from alice" in ev["message"]
            if msg["type"] == "telemetry" and (msg.get("control") or {}).get("owner") == "bob":
                seen_owner = True
            if seen_event and seen_owner:
                break
        assert seen_event and seen_owner
    state = c.get("/api/state", headers=OP_HEADERS).json()
    assert state["control"]["owner"] == "bob" and state["control"]["since"] > 0


def test_control_is_freed_when_the_owners_last_socket_closes(app_client: TestClient) -> None:
    c = app_client
    url = f"/ws?token={OPERATOR_TOKEN}&client=carol"
    with c.websocket_connect(url) as one, c.websocket_connect(url) as two:
        one.receive_json()
        two.receive_json()
        assert _ack(one, 1, "pause")["ok"] is True
        one.close()
        assert c.post("/api/sim/resume", headers=_op("dave")).status_code == 409
    assert c.get("/api/control", headers=OP_HEADERS).json() == {"owner": None, "since": None}
    assert c.post("/api/sim/resume", headers=_op("dave")).status_code == 200


# ---------------------------------------------------------------- tokens


def test_generated_tokens_are_stored_0600_and_reused(tmp_path: Path) -> None:
    state = tmp_path / "state"
    first = load_tokens(None, None, state)
    assert first.operator_file == state / "operator.token"
    for f in (first.operator_file, first.viewer_file):
        assert f is not None and stat.S_IMODE(f.stat().st_mode) == 0o600
    assert len(first.operator) >= 32 and first.operator != first.viewer
    again = load_tokens(None, None, state)
    assert (again.operator, again.viewer) == (first.operator, first.viewer)
    assert first.operator not in repr(first)
    # the app uses them, and `cotwin serve` prints the GUI URL with the operator token
    settings = ServerSettings(db_path=None, viewer=False, state_dir=state, port=8123)
    app = create_app(settings)
    assert app.state.access.role_of(first.operator) == "operator"
    lines = banner("http://localhost:8123", app.state.access.tokens)
    assert lines[0] == f"cotwin GUI:     http://localhost:8123/#token={first.operator}"
    assert any("/viewer/" in line for line in lines)


def test_a_token_file_readable_by_others_is_tightened(tmp_path: Path) -> None:
    f = tmp_path / "operator.token"
    f.write_text("a-token-someone-wrote-by-hand\n")
    f.chmod(0o644)
    tokens = load_tokens(None, VIEWER_TOKEN, tmp_path)
    assert tokens.operator == "a-token-someone-wrote-by-hand"
    assert stat.S_IMODE(f.stat().st_mode) == 0o600


def test_given_tokens_are_used_and_checked(tmp_path: Path) -> None:
    tokens = load_tokens(OPERATOR_TOKEN, VIEWER_TOKEN, tmp_path)
    assert (tokens.operator, tokens.viewer, tokens.operator_file) == (
        OPERATOR_TOKEN,
        VIEWER_TOKEN,
        None,
    )
    assert not list(tmp_path.iterdir())  # nothing generated
    with pytest.raises(ValueError, match="at least 16 characters"):
        load_tokens("short", None, tmp_path)
    with pytest.raises(ValueError, match="must differ"):
        load_tokens(OPERATOR_TOKEN, OPERATOR_TOKEN, tmp_path)
    line = banner("http://h:1", tokens)[0]
    assert OPERATOR_TOKEN not in line and "COTWIN_OPERATOR_TOKEN" in line


def test_tokens_from_the_environment(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    monkeypatch.setenv("COTWIN_OPERATOR_TOKEN", "env-operator-token-xyz")
    monkeypatch.setenv("COTWIN_VIEWER_TOKEN", "env-viewer-token-xyz12")
    monkeypatch.setenv("COTWIN_ALLOWED_HOSTS", "cell.example:8000, twin.local")
    s = ServerSettings.from_env(db_path=None, viewer=False, state_dir=tmp_path)
    assert s.allowed_hosts == ("cell.example:8000", "twin.local")
    assert "env-operator-token-xyz" not in repr(s)
    app = create_app(s)
    assert app.state.access.role_of("env-operator-token-xyz") == "operator"
    assert app.state.access.role_of("env-viewer-token-xyz12") == "viewer"


def test_refusals_are_documented(app_client: TestClient) -> None:
    paths = app_client.get("/openapi.json").json()["paths"]
    assert {"401", "403"} <= set(paths["/api/state"]["get"]["responses"])
    assert {"401", "403", "409"} <= set(paths["/api/buttons/go"]["post"]["responses"])
    assert "401" not in paths["/api/health"]["get"]["responses"]
