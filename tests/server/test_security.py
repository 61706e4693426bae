"""Host and Origin allow-lists, CORS off by default, security headers (``server.security``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from server.app import create_app
from server.security import HostOriginGuard, default_hosts
from server.settings import ServerSettings
from tests.server.conftest import OP_HEADERS, OPERATOR_TOKEN


@pytest.fixture
def made(
    settings_for: Callable[..., ServerSettings], fake_twin: type
) -> Iterator[Callable[..., Any]]:
    """``made(**settings)``: a TestClient (operator token) on a FakeTwin app, and its port."""
    clients: list[TestClient] = []

    def make(**kw: Any) -> tuple[TestClient, int]:
        settings = settings_for(**kw)
        c = TestClient(create_app(settings, twin_factory=fake_twin), headers=OP_HEADERS)
        clients.append(c.__enter__())
        return c, settings.port

    yield make
    for c in clients:
        c.__exit__(None, None, None)


@pytest.fixture
def served(made: Callable[..., Any]) -> tuple[TestClient, int]:
    out: tuple[TestClient, int] = made()
    return out


def test_foreign_host_is_refused_own_forms_accepted(served: tuple[TestClient, int]) -> None:
    c, port = served
    for host in ("evil.example", f"evil.example:{port}", "127.0.0.1:1", f"localhost:{port + 1}"):
        r = c.get("/api/health", headers={"Host": host})
        assert r.status_code == 400, host
        item = r.json()["detail"][0]
        assert item["loc"] == ["header", "host"] and "COTWIN_ALLOWED_HOSTS" in item["msg"]
    for host in (f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", f"LOCALHOST:{port}"):
        assert c.get("/api/health", headers={"Host": host}).status_code == 200, host


def test_foreign_origin_is_refused_even_with_the_token(served: tuple[TestClient, int]) -> None:
    c, port = served
    for origin in ("http://evil.example", f"http://evil.example:{port}", "null"):
        r = c.post("/api/buttons/go", json={}, headers={"Origin": origin})
        assert r.status_code == 403, origin
        assert r.json()["detail"][0]["loc"] == ["header", "origin"]
    for origin in (f"http://127.0.0.1:{port}", f"http://localhost:{port}", "http://testserver"):
        r = c.post("/api/buttons/rest", json={}, headers={"Origin": origin})
        assert r.status_code == 200, (origin, r.text)


def test_ws_with_a_foreign_origin_or_host_is_refused(served: tuple[TestClient, int]) -> None:
    c, port = served
    url = f"/ws?token={OPERATOR_TOKEN}"
    for headers in ({"origin": "http://evil.example"}, {"host": "rebind.example"}):
        with pytest.raises(WebSocketDisconnect) as e, c.websocket_connect(url, headers=headers):
            pass
        assert e.value.code == 1008
    with c.websocket_connect(url, headers={"origin": f"http://127.0.0.1:{port}"}) as ws:
        assert ws.receive_json()["type"] == "hello"


def test_allow_lists_from_settings(made: Callable[..., Any]) -> None:
    c, _port = made(
        allowed_hosts=("testserver", "cell.example"), allowed_origins=("https://hmi.example",)
    )
    assert c.get("/api/health", headers={"Host": "cell.example:9999"}).status_code == 200
    assert c.get("/api/state", headers={"Origin": "https://hmi.example"}).status_code == 200
    assert c.get("/api/state", headers={"Origin": "https://cell.example:443"}).status_code == 200
    assert c.get("/api/state", headers={"Origin": "https://other.example"}).status_code == 403


def test_security_headers_on_every_response(served: tuple[TestClient, int]) -> None:
    c, _port = served
    for path, headers in (
        ("/", {}),
        ("/src/main.js", {}),
        ("/api/health", {}),
        ("/api/state", {"Authorization": "Bearer wrong"}),
        ("/docs", {}),
        ("/api/health", {"Origin": "http://evil.example"}),
    ):
        r = c.get(path, headers=headers)
        assert r.headers["x-content-type-options"] == "nosniff", path
        assert r.headers["referrer-policy"] == "no-referrer", path
        assert r.headers["x-frame-options"] == "SAMEORIGIN", path
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'self'" in csp and "object-src 'none'" in csp, path
    page = c.get("/").headers["content-security-policy"]
    assert "script-src 'self';" in page  # the operator page runs only its own modules


def test_cors_is_off_unless_configured(made: Callable[..., Any]) -> None:
    c, port = made()
    r = c.get("/api/state", headers={"Origin": f"http://localhost:{port}"})
    assert r.status_code == 200 and "access-control-allow-origin" not in r.headers
    c, _ = made(cors_origins=("https://dash.example",))
    pre = c.options(
        "/api/state",
        headers={
            "Origin": "https://dash.example",
            "Access-Control-Request-Method": "GET",
            "Access-Control-Request-Headers": "authorization",
        },
    )
    assert pre.status_code == 200
    assert pre.headers["access-control-allow-origin"] == "https://dash.example"
    r = c.get("/api/state", headers={"Origin": "https://dash.example"})
    assert r.headers["access-control-allow-origin"] == "https://dash.example"


def test_default_hosts_are_the_servers_own_and_loopback() -> None:
    assert set(default_hosts("0.0.0.0", 8000)) == {
        "localhost:8000",
        "127.0.0.1:8000",
        "[::1]:8000",
    }
    assert "cell.lan:8000" in default_hosts("cell.lan", 8000)
    guard = HostOriginGuard(app=None, hosts=default_hosts("::1", 80))  # type: ignore[arg-type]
    assert guard.host_ok("[::1]:80") and not guard.host_ok("[::2]:80")
    assert guard.origin_ok(None) and guard.origin_ok("http://[::1]:80")
    assert not guard.origin_ok("http://[::1]:81")
