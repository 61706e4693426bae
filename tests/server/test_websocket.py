"""The WebSocket against a real uvicorn on 127.0.0.1: rate, content, commands, slow clients."""

from __future__ import annotations

import asyncio
import contextlib
import json
import statistics
import time
from typing import Any

import httpx
import pytest
from websockets.asyncio.client import connect

RATE_SECONDS = 2.0


async def _collect(url: str, seconds: float) -> list[dict[str, Any]]:
    out: list[dict[str, Any]] = []
    async with connect(url) as ws:
        end = time.monotonic() + seconds
        while (left := end - time.monotonic()) > 0:
            try:
                raw = await asyncio.wait_for(ws.recv(), left)
            except TimeoutError:
                break
            msg = json.loads(raw)
            msg["_t_recv"] = time.time()
            out.append(msg)
    return out


async def _command(ws: Any, cid: int, name: str, args: dict[str, Any]) -> dict[str, Any]:
    await ws.send(json.dumps({"type": "command", "id": cid, "name": name, "args": args}))
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), 10))
        if msg["type"] == "ack" and msg["id"] == cid:
            return msg


@pytest.fixture(scope="module")
def server(live_app: Any) -> Any:
    return live_app


def test_telemetry_rate_and_content(server: Any) -> None:
    msgs = asyncio.run(_collect(server.ws_url, RATE_SECONDS))
    assert msgs[0]["type"] == "hello"
    tele = [m for m in msgs if m["type"] == "telemetry"]
    rate = len(tele) / RATE_SECONDS
    assert rate >= 40, f"{rate:.1f} telemetry messages/s"
    last = tele[-1]
    for key in ("fsm_state", "screws", "F_ext_T", "F_ext_E", "F_H", "E", "x", "x_c", "drill"):
        assert key in last, key
    for key in ("seq", "t_wall_tick", "t_wall_sent", "sim_time_s", "rtf", "generation"):
        assert key in last, key
    seqs = [m["seq"] for m in tele]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    lat = [m["_t_recv"] - m["t_wall_tick"] for m in tele]
    assert statistics.median(lat) < 0.05
    sim = tele[-1]["sim_time_s"] - tele[0]["sim_time_s"]
    wall = tele[-1]["t_wall_tick"] - tele[0]["t_wall_tick"]
    assert sim / wall == pytest.approx(1.0, abs=0.05)


def test_command_round_trip(server: Any) -> None:
    async def run() -> None:
        async with connect(server.ws_url) as ws:
            ack = await _command(ws, 1, "place_screw", {"hole": 2})
            assert ack["ok"] is True, ack
            assert ack["result"]["command"] == "place_screw"
            ack = await _command(ws, 2, "place_screw", {"hole": 999})
            assert ack["ok"] is False
            assert ack["error"]["status"] == 422
            assert ack["error"]["detail"][0]["loc"] == ["args", "hole"]
            ack = await _command(ws, 3, "push", {"point": "flange", "force": [1, 2]})
            locs = [d["loc"] for d in ack["error"]["detail"]]
            assert ["args", "force"] in locs and ["args", "duration_s"] in locs
            ack = await _command(ws, "x", "teleport", {})
            assert ack["ok"] is False and ack["error"]["detail"][0]["loc"] == ["name"]
            ack = await _command(ws, 4, "rest", {})
            assert ack["ok"] is True and ack["result"]["confirmed"] == "BUTTON_REST"
            await ws.send(json.dumps({"type": "ping", "t": 1.5}))
            while (m := json.loads(await asyncio.wait_for(ws.recv(), 5)))["type"] != "pong":
                pass
            assert m["t"] == 1.5

    asyncio.run(run())


def test_rest_and_ws_commands_are_the_same(server: Any) -> None:
    r = httpx.post(f"{server.url}/api/sim/pause", timeout=10)
    assert r.status_code == 200

    async def run() -> None:
        async with connect(server.ws_url) as ws:
            ack = await _command(ws, 1, "step", {"n": 3})
            assert ack["ok"] and ack["result"]["result"]["paused"] is True
            ack = await _command(ws, 2, "resume", {})
            assert ack["ok"] and ack["result"]["result"]["paused"] is False

    asyncio.run(run())


def test_a_slow_client_does_not_slow_the_others(server: Any) -> None:
    async def run() -> tuple[int, float]:
        slow = await connect(server.ws_url, max_queue=1, close_timeout=0.5)
        try:
            await slow.recv()  # hello, then never read again
            t_sim0 = httpx.get(f"{server.url}/api/state", timeout=10).json()
            msgs = await _collect(server.ws_url, RATE_SECONDS)
            t_sim1 = httpx.get(f"{server.url}/api/state", timeout=10).json()
        finally:
            await slow.close()
        n = sum(1 for m in msgs if m["type"] == "telemetry")
        dsim = t_sim1["sim_time_s"] - t_sim0["sim_time_s"]
        dwall = t_sim1["t_wall_tick"] - t_sim0["t_wall_tick"]
        return n, dsim / dwall

    n, rtf = asyncio.run(run())
    assert n / RATE_SECONDS >= 40
    assert rtf == pytest.approx(1.0, abs=0.05)


def test_twin_events_arrive_once_as_event_messages(server: Any) -> None:
    """GO with no screw detected: the FSM answers with an event, sent once to each client."""

    async def run() -> list[dict[str, Any]]:
        async with connect(server.ws_url) as ws:
            await ws.send(json.dumps({"type": "command", "id": 1, "name": "go", "args": {}}))
            events: list[dict[str, Any]] = []
            end = time.monotonic() + 1.5
            while (left := end - time.monotonic()) > 0:
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), left))
                except TimeoutError:
                    break
                if msg["type"] == "event":
                    events.append(msg["event"])
            return events

    events = asyncio.run(run())
    assert events, "no event message"
    assert all({"t", "kind", "message"} <= set(e) for e in events)
    keys = [json.dumps(e, sort_keys=True) for e in events]
    assert len(keys) == len(set(keys)), "an event was sent twice"
    recorded = httpx.get(f"{server.url}/api/runs", timeout=10).json()[0]
    got = httpx.get(f"{server.url}/api/runs/{recorded['id']}/events", timeout=10).json()
    assert {e["kind"] for e in got} >= {"command", events[-1]["kind"]}


def test_garbage_only_costs_the_sender_its_connection(server: Any) -> None:
    async def run() -> int:
        async with connect(server.ws_url) as bad:
            await bad.send(json.dumps({"type": "command", "name": "go"})[:-3])  # not JSON
            await bad.send(json.dumps([1, 2]))
            await bad.send(json.dumps({"type": "dance"}))
            errors = 0
            while errors < 3:
                msg = json.loads(await asyncio.wait_for(bad.recv(), 5))
                errors += msg["type"] == "error"
            await bad.send(b"\x00\x01binary")
            with contextlib.suppress(Exception):
                while True:
                    await asyncio.wait_for(bad.recv(), 5)
        msgs = await _collect(server.ws_url, 1.0)
        return sum(m["type"] == "telemetry" for m in msgs)

    assert asyncio.run(run()) >= 40
