"""Bounded work (issue 11): request body size (413), per-client command rate limits (429, REST
and WebSocket), one pending push per touch point, ``step`` bounded and chunked so that a GO is
not held up behind it, and half-sent requests closed by the header-read timeout."""

from __future__ import annotations

import asyncio
import json
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import pytest
import uvicorn
from fastapi.testclient import TestClient
from websockets.asyncio.client import connect

from server.app import create_app
from server.ratelimit import RateLimiter, bearer, client_key, retry_after
from server.runner import STEP_CHUNK_TICKS, SimRunner
from server.serving import uvicorn_config
from server.settings import ServerSettings
from tests.server.conftest import OP_HEADERS, FakeTwin, make_settings, with_token

WAIT_S = 30.0


class ServedApp:
    """``create_app`` under uvicorn with the service's own config (``server.serving``)."""

    def __init__(self, settings: ServerSettings, factory: Callable[[], Any]) -> None:
        self.app = create_app(settings, twin_factory=factory)
        self.port = settings.port
        config = uvicorn_config(self.app, settings, ws_ping_interval=None)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"

    def __enter__(self) -> ServedApp:
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            assert self.thread.is_alive() and time.monotonic() < deadline, "no server"
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(30)


@pytest.fixture
def served(tmp_path: Any) -> Iterator[Callable[..., ServedApp]]:
    def make(factory: Callable[[], Any] = FakeTwin, **kw: Any) -> ServedApp:
        return ServedApp(make_settings(tmp_path, **kw), factory)

    yield make


# ------------------------------------------------------------------ body size


def _raw_request(port: int, head: bytes, body: bytes = b"", timeout: float = WAIT_S) -> bytes:
    """Send ``head`` (+ ``body``) on a raw socket; what the server answers until it closes."""
    with socket.create_connection(("127.0.0.1", port), timeout=timeout) as s:
        s.sendall(head + body)
        out = b""
        while True:
            try:
                chunk = s.recv(65536)
            except (ConnectionResetError, TimeoutError):
                break
            if not chunk:
                break
            out += chunk
            if b"\r\n\r\n" in out and b"}" in out:
                break
        return out


def test_body_over_the_limit_is_refused_before_it_is_sent(served: Any) -> None:
    with served(max_body_bytes=4096) as srv:
        # 10 MB announced, none of it sent: the answer cannot have waited for the body
        head = (
            b"PATCH /api/config/gains HTTP/1.1\r\nHost: 127.0.0.1\r\n"
            b"Authorization: " + OP_HEADERS["Authorization"].encode() + b"\r\n"
            b"Content-Type: application/json\r\nContent-Length: 10485760\r\n\r\n"
        )
        answer = _raw_request(srv.port, head)
        assert answer.startswith(b"HTTP/1.1 413"), answer[:200]
        body = json.loads(answer.split(b"\r\n\r\n", 1)[1])
        assert body["detail"][0]["loc"] == ["body"] and "4096" in body["detail"][0]["msg"]
        # the sim still runs and the server still answers
        with httpx.Client(base_url=srv.url, headers=OP_HEADERS, timeout=WAIT_S) as c:
            assert c.get("/api/health").status_code == 200


def test_chunked_body_over_the_limit_is_cut_off(served: Any) -> None:
    with served(max_body_bytes=4096) as srv, httpx.Client(timeout=WAIT_S) as c:
        sent = []

        def chunks() -> Iterator[bytes]:
            for _ in range(64):  # 64 × 1 KiB, no Content-Length (chunked)
                sent.append(1)
                yield b" " * 1024

        r = c.patch(f"{srv.url}/api/config/gains", content=chunks(), headers=OP_HEADERS)
        assert r.status_code == 413, r.text
        assert r.json()["detail"][0]["type"] == "too_large"
        ok = c.patch(f"{srv.url}/api/config/gains", json={"K_f_z": 0.002}, headers=OP_HEADERS)
        assert ok.status_code == 200, ok.text  # under the limit: served


# ------------------------------------------------------------------ rate limits


def test_token_bucket() -> None:
    now = [0.0]
    rl = RateLimiter(rate_per_s=2.0, burst=3, max_clients=2, clock=lambda: now[0])
    assert [rl.acquire("a") for _ in range(3)] == [0.0, 0.0, 0.0]
    assert rl.acquire("a") == pytest.approx(0.5)  # one token every 0.5 s
    assert rl.acquire("b") == 0.0  # another client has its own bucket
    now[0] = 0.5
    assert rl.acquire("a") == 0.0
    assert rl.acquire("a") > 0
    now[0] = 100.0
    assert [rl.acquire("a") for _ in range(4)][-1] > 0  # refills to the burst, not beyond
    rl.acquire("c")  # a third client: the longest idle ("b") is forgotten
    assert len(rl._buckets) == 2 and "b" not in rl._buckets
    assert retry_after(0.01) == "1" and retry_after(2.2) == "3"
    assert client_key("tok", "1.2.3.4") != client_key(None, "1.2.3.4")
    assert "s3cret-value" not in client_key("s3cret-value", None)  # hashed
    assert bearer("Bearer abc") == "abc" and bearer("Basic abc") is None and bearer(None) is None


def test_rest_commands_rate_limited_per_client(tmp_path: Any) -> None:
    settings = make_settings(tmp_path, command_rate_per_s=0.5, command_burst=3)
    with TestClient(create_app(settings, twin_factory=FakeTwin), headers=OP_HEADERS) as c:
        codes = [c.post("/api/buttons/go", headers=OP_HEADERS).status_code for _ in range(5)]
        assert codes == [200, 200, 200, 429, 429]
        r = c.post("/api/sim/pause", headers=OP_HEADERS)
        assert r.status_code == 429
        assert int(r.headers["Retry-After"]) >= 1
        assert r.json()["detail"][0]["type"] == "rate_limited"
        # reads are not commands
        assert all(c.get("/api/state").status_code == 200 for _ in range(10))
        assert c.get("/api/config/gains").status_code == 200
        # another token is another client
        other = {"Authorization": "Bearer someone-else"}
        assert c.post("/api/buttons/go", headers=other).status_code in (200, 401, 403)


def test_websocket_commands_rate_limited(served: Any) -> None:
    with served(command_rate_per_s=0.5, command_burst=3) as srv:

        async def run() -> list[dict[str, Any]]:
            acks: dict[int, dict[str, Any]] = {}
            async with connect(with_token(srv.ws_url)) as ws:
                for i in range(5):
                    cmd = {"type": "command", "id": i, "name": "go", "args": {}}
                    await ws.send(json.dumps(cmd))
                await ws.send(json.dumps({"type": "command", "id": 9, "name": "get_gains"}))
                end = time.monotonic() + WAIT_S
                while len(acks) < 6 and time.monotonic() < end:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), WAIT_S))
                    if msg.get("type") == "ack":
                        acks[msg["id"]] = msg
            return [acks[i] for i in (0, 1, 2, 3, 4, 9)]

        acks = asyncio.run(run())
        assert [a["ok"] for a in acks] == [True, True, True, False, False, True]
        assert acks[3]["error"]["status"] == 429  # get_gains (a read) is not counted
        assert acks[3]["error"]["retry_after_s"] >= 1


# ------------------------------------------------------------------ pushes


def test_push_burst_leaves_one_pending_and_a_screw_is_placed_after(
    tmp_path: Any, twin_factory: Callable[[], Any]
) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, twin_factory=twin_factory), headers=OP_HEADERS) as c:
        runner: SimRunner = c.app.state.runner  # type: ignore[attr-defined]
        push = {"point": "flange", "force": [0.0, 0.0, 1.0], "duration_s": 10.0}
        codes = [c.post("/api/human/force", json=push, headers=OP_HEADERS) for _ in range(50)]
        assert all(r.status_code == 200 for r in codes), codes[-1].text
        pending = runner.call_sync(lambda t: {k: 1 for k in t.operator.pushes})
        assert pending == {"flange": 1}  # 50 pushes, one pending: the last replaced the others
        r = c.post("/api/screws", json={"hole": 2}, headers=OP_HEADERS)
        assert r.status_code == 200, r.text
        deadline = time.monotonic() + WAIT_S
        placed = False
        while time.monotonic() < deadline and not placed:
            placed = runner.call_sync(lambda t: bool(t.world.drive.screws[2].placed))
            time.sleep(0.1)
        assert placed, "the screw placed after the push burst was never put in"


# ------------------------------------------------------------------ step


def test_step_is_bounded(tmp_path: Any) -> None:
    with TestClient(
        create_app(make_settings(tmp_path), twin_factory=FakeTwin), headers=OP_HEADERS
    ) as c:
        r = c.post("/api/sim/step", json={"n": 5001}, headers=OP_HEADERS)
        assert r.status_code == 422 and r.json()["detail"][0]["loc"] == ["body", "n"]
        c.post("/api/sim/pause", headers=OP_HEADERS)
        t0 = c.get("/api/state").json()["sim_time_s"]
        r = c.post("/api/sim/step", json={"n": 5000}, headers=OP_HEADERS)
        assert r.status_code == 200, r.text
        assert c.get("/api/state").json()["sim_time_s"] == pytest.approx(t0 + 5.0, abs=1e-9)


def test_go_queued_behind_three_steps_is_applied_between_their_chunks() -> None:
    """Ordered by ticks: the sim thread is held while 3 steps and a GO are queued; GO is
    applied after the first chunk of each step, not after the 3 × n ticks."""
    runner = SimRunner(FakeTwin, start_paused=True)
    runner.start()
    try:
        gate = threading.Event()
        hold = runner.submit(lambda _t: gate.wait(WAIT_S))
        n = 2000
        steps = [runner.step(n) for _ in range(3)]
        go = runner.submit(lambda t: (t.press("GO", source="api"), t.ticks)[1])
        gate.set()
        hold.result(WAIT_S)
        ticks_at_go = go.result(WAIT_S)
        for s in steps:
            s.result(WAIT_S)
        total = runner.call_sync(lambda t: t.ticks)
        assert total == 3 * n  # every step done in full
        assert ticks_at_go == 3 * STEP_CHUNK_TICKS  # one chunk of each step, then GO
        t_go = runner.call_sync(lambda t: [e["t"] for e in t.events if e["kind"] == "button"])
        assert t_go == [pytest.approx(ticks_at_go * 0.001)]
    finally:
        runner.stop()


def test_go_during_a_rest_step_burst_is_applied_before_its_end(served: Any) -> None:
    """Over REST: 3 parallel steps of 5000 ticks, a GO sent once they run: the sim time the
    twin recorded for the GO is before the burst's end (15 s)."""
    factory = lambda: FakeTwin(tick_cost_s=0.0002)  # noqa: E731 - 15000 ticks ≈ 3 s of CPU
    with served(factory) as srv, httpx.Client(base_url=srv.url, headers=OP_HEADERS) as c:
        c.post("/api/sim/pause")
        t0 = c.get("/api/state").json()["sim_time_s"]
        results: list[int] = []

        def step() -> None:
            r = c.post("/api/sim/step", json={"n": 5000}, timeout=120)
            results.append(r.status_code)

        threads = [threading.Thread(target=step) for _ in range(3)]
        for th in threads:
            th.start()
        deadline = time.monotonic() + WAIT_S
        while c.get("/api/state").json()["sim_time_s"] <= t0 and time.monotonic() < deadline:
            time.sleep(0.005)
        go = c.post("/api/buttons/go", timeout=120)
        for th in threads:
            th.join(120)
        assert go.status_code == 200, go.text
        assert results == [200, 200, 200]
        state = c.get("/api/state").json()
        assert state["sim_time_s"] == pytest.approx(t0 + 15.0, abs=1e-6)
        presses = [e for e in state["events"] if e["kind"] == "button"]
        assert len(presses) == 1
        assert presses[0]["t"] < t0 + 15.0 - STEP_CHUNK_TICKS * 0.001


# ------------------------------------------------------------------ connections


def test_half_sent_requests_are_closed(served: Any) -> None:
    with served(header_timeout_s=1.0) as srv:
        socks = []
        for _ in range(30):
            s = socket.create_connection(("127.0.0.1", srv.port), timeout=WAIT_S)
            s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # never finished
            socks.append(s)
        idle = socket.create_connection(("127.0.0.1", srv.port), timeout=WAIT_S)  # says nothing
        socks.append(idle)
        # a complete request is still served meanwhile
        assert httpx.get(f"{srv.url}/api/health", timeout=WAIT_S).status_code == 200
        for s in socks:
            assert s.recv(1024) == b"", "a half-sent request stayed open"  # EOF: closed
            s.close()


def test_websocket_message_over_the_limit_closes_the_socket(served: Any) -> None:
    with served(ws_max_bytes=4096) as srv:

        async def run() -> int | None:
            async with connect(with_token(srv.ws_url)) as ws:
                await ws.send(json.dumps({"type": "ping", "pad": "x" * 10000}))
                try:
                    while True:
                        await asyncio.wait_for(ws.recv(), WAIT_S)
                except Exception:
                    pass
                return ws.close_code

        assert asyncio.run(run()) == 1009  # message too big
