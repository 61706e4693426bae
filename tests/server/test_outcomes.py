"""Command outcomes by ``cmd_id`` (server.outcomes), over real HTTP and WebSocket on the real
Twin: a repeat is not run twice, the outcome can be asked, a GO the FSM ignores is linked to its
``ignored`` event by the ``cmd_id``, a bad ``cmd_id`` is a 422, and a restarted server still
knows what the previous one did (from the run store)."""

from __future__ import annotations

import asyncio
import json
import time
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from server.app import create_app
from server.frames import Frame
from server.outcomes import OutcomeTable
from server.schemas import CommandResult
from sim.snapshot import blank
from sim.twin import RESET_CAUSE
from tests.server.conftest import OP_HEADERS, OPERATOR_TOKEN, make_settings, real_twin_factory

CLIENT = "outcomes"
HEADERS = {**OP_HEADERS, "X-Cotwin-Client": CLIENT}
WS = f"/ws?token={OPERATOR_TOKEN}&client={CLIENT}"


def _rest(client: TestClient, path: str, body: Any, cmd_id: str | None) -> Any:
    headers = {**HEADERS, **({"X-Cotwin-Cmd-Id": cmd_id} if cmd_id is not None else {})}
    return client.post(path, headers=headers, json=body)


def _ws(ws: Any, name: str, args: dict[str, Any], cmd_id: Any, n: int) -> dict[str, Any]:
    """Send one command; return its ack (the events seen meanwhile in ``ws.seen``)."""
    ws.send_text(json.dumps({"type": "command", "id": n, "cmd_id": cmd_id, "name": name,
                             "args": args}))  # fmt: skip
    while True:
        msg = json.loads(ws.receive_text())
        if msg["type"] == "event":
            ws.seen.append(msg["event"])
        if msg["type"] == "ack" and msg["id"] == n:
            out: dict[str, Any] = msg
            return out


def _placements(client: TestClient) -> int:
    app: Any = client.app
    return int(app.state.runner.call_sync(lambda tw: len(tw.operator.queue)))


def test_a_repeated_cmd_id_is_not_run_twice(client: TestClient) -> None:
    first = _rest(client, "/api/screws", {"hole": 1}, "place-1-a")
    assert first.status_code == 200, first.text
    assert first.json()["cmd_id"] == "place-1-a" and first.json()["outcome"] == "accepted"
    assert not first.json()["repeated"]
    queued = _placements(client)
    # the same id again, over REST then over the socket: the recorded answer, nothing re-run
    # (run again, a second screw in hole 1 would be a 409)
    again = _rest(client, "/api/screws", {"hole": 1}, "place-1-a")
    assert again.status_code == 200 and again.json()["repeated"]
    assert again.json()["result"] == first.json()["result"]
    with client.websocket_connect(WS) as ws:
        ws.seen = []
        ack = _ws(ws, "place_screw", {"hole": 1}, "place-1-a", 1)
    assert ack["ok"] and ack["cmd_id"] == "place-1-a" and ack["result"]["repeated"]
    assert _placements(client) == queued
    # without a cmd_id it runs, and the twin refuses the second screw
    assert _rest(client, "/api/screws", {"hole": 1}, None).status_code == 409
    # the same id for another command: refused, nothing run
    other = _rest(client, "/api/screws", {"hole": 2}, "place-1-a")
    assert other.status_code == 409 and other.json()["detail"][0]["loc"] == ["cmd_id"]
    assert _placements(client) == queued


def test_the_outcome_can_be_asked(client: TestClient) -> None:
    assert _rest(client, "/api/screws", {"hole": 5}, "ask-5").status_code == 200
    r = client.get("/api/commands/ask-5", headers=HEADERS)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["command"] == "place_screw" and body["status"] == "accepted"
    assert body["result"]["result"] == 5 and not body["previous_server"]
    # a refusal is an outcome too, and its repeat is the same refusal
    refused = _rest(client, "/api/recover", None, "recover-none")
    assert refused.status_code == 409
    assert _rest(client, "/api/recover", None, "recover-none").json() == refused.json()
    out = client.get("/api/commands/recover-none", headers=HEADERS).json()
    assert out["status"] == "refused" and out["http_status"] == 409
    assert out["detail"] == refused.json()["detail"]
    missing = client.get("/api/commands/never-sent", headers=HEADERS)
    assert missing.status_code == 404 and missing.json()["detail"][0]["loc"] == ["cmd_id"]
    assert client.get("/api/commands/ask-5", headers={"Authorization": ""}).status_code == 401


def test_an_ignored_go_is_linked_by_its_cmd_id(client: TestClient) -> None:
    assert client.post("/api/sim/reset", headers=HEADERS, json={}).status_code == 200
    with client.websocket_connect(WS) as ws:
        ws.seen = []
        ack = _ws(ws, "go", {"source": "gui"}, "go-nothing-1", 2)
        res = ack["result"]
        assert ack["ok"] and res["outcome"] == "ignored", ack
        assert "no screw detected" in res["reason"]
        # the twin's own `ignored` event names the command it is about
        for _ in range(500):
            if any(e.get("cmd_id") == "go-nothing-1" for e in ws.seen):
                break
            ws.seen.append(json.loads(ws.receive_text()).get("event") or {})
    [ev] = [e for e in ws.seen if e.get("cmd_id") == "go-nothing-1"]
    assert ev["kind"] == "ignored" and ev["seq"] == res["event_seq"]
    assert "no screw detected" in ev["cause"]
    out = client.get("/api/commands/go-nothing-1", headers=HEADERS).json()
    assert out["status"] == "ignored" and out["event_seq"] == ev["seq"]
    # another GO's ignored event is not this one's
    other = _rest(client, "/api/buttons/go", {"source": "api"}, "go-nothing-2").json()
    assert other["outcome"] == "ignored" and other["event_seq"] != res["event_seq"]


def test_a_bad_cmd_id_is_a_422_and_runs_nothing(client: TestClient) -> None:
    for bad in ("has space", "x" * 65, "", "a/b"):
        r = _rest(client, "/api/estop", {"source": "api"}, bad)
        assert r.status_code == 422, (bad, r.text)
        assert r.json()["detail"][0]["loc"] == ["header", "X-Cotwin-Cmd-Id"]
    with client.websocket_connect(WS) as ws:
        ws.seen = []
        for n, bad in enumerate((12, "x" * 65, "a/b", ["x"]), start=10):
            ack = _ws(ws, "estop", {}, bad, n)
            assert not ack["ok"] and ack["error"]["status"] == 422, ack
            assert ack["error"]["detail"][0]["loc"][0] == "cmd_id"
    assert client.get("/api/commands/a%20b", headers=HEADERS).status_code == 422
    assert client.get("/api/health").json()["fault"] is None  # no estop ran


def test_a_restarted_server_knows_the_previous_ones_outcomes(tmp_path: Path) -> None:
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        r = _rest(c, "/api/estop", {"source": "api"}, "stop-before-restart")
        assert r.status_code == 200 and r.json()["outcome"] == "accepted"
    settings = make_settings(tmp_path)  # the same run store, new ports
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        out = c.get("/api/commands/stop-before-restart", headers=HEADERS).json()
        assert out["status"] == "accepted" and out["command"] == "estop"
        assert out["previous_server"]
        again = _rest(c, "/api/estop", {"source": "api"}, "stop-before-restart")
        assert again.status_code == 200 and again.json()["repeated"]
        assert c.get("/api/health").json()["fault"] is None  # the new twin was not stopped


def test_a_go_sent_while_paused_is_queued_then_decided(client: TestClient) -> None:
    assert client.post("/api/sim/reset", headers=HEADERS, json={}).status_code == 200
    assert client.post("/api/sim/pause", headers=HEADERS).status_code == 200
    try:
        r = _rest(client, "/api/buttons/go", {"source": "api"}, "go-paused-1")
        assert r.status_code == 200 and r.json()["outcome"] == "queued", r.text
        assert client.get("/api/commands/go-paused-1", headers=HEADERS).json()["status"] == "queued"
    finally:
        assert client.post("/api/sim/resume", headers=HEADERS).status_code == 200
    for _ in range(200):  # the next tick decides; its event reaches the table with a frame
        out = client.get("/api/commands/go-paused-1", headers=HEADERS).json()
        if out["status"] != "queued":
            break
        time.sleep(0.02)
    assert out["status"] == "ignored" and "no screw detected" in out["reason"]
    assert isinstance(out["event_seq"], int)


def test_a_go_queued_when_the_twin_is_reset_is_ignored(client: TestClient) -> None:
    """A reset drops the presses its twin had not decided; the new twin's ``ignored`` event
    (the GO's cmd_id, the reset as cause) decides it, so that a client asking is not told
    "queued" for ever."""
    assert client.post("/api/sim/pause", headers=HEADERS).status_code == 200
    try:
        r = _rest(client, "/api/buttons/go", {"source": "api"}, "go-reset-1")
        assert r.status_code == 200 and r.json()["outcome"] == "queued", r.text
        assert client.post("/api/sim/reset", headers=HEADERS, json={}).status_code == 200
        out = client.get("/api/commands/go-reset-1", headers=HEADERS).json()
        assert out["status"] == "ignored", out
        assert out["reason"] == "the twin was reset before it decided"
        events = client.get("/api/state", headers=HEADERS).json()["events"]
        decided = [e for e in events if e.get("cmd_id") == "go-reset-1"]
        assert [(e["kind"], e["seq"]) for e in decided] == [("ignored", out["event_seq"])]
        # a GO queued in the new twin is not touched by that reset
        r = _rest(client, "/api/buttons/go", {"source": "api"}, "go-reset-2")
        assert r.json()["outcome"] == "queued", r.text
    finally:
        assert client.post("/api/sim/resume", headers=HEADERS).status_code == 200
    for _ in range(200):  # the next tick decides it
        out = client.get("/api/commands/go-reset-2", headers=HEADERS).json()
        if out["status"] != "queued":
            break
        time.sleep(0.02)
    assert out["status"] == "ignored" and "no screw detected" in out["reason"], out


def test_a_go_a_reset_dropped_is_still_ignored_after_a_restart(tmp_path: Path) -> None:
    """The reset's decision on a queued GO is in the run store too: a restarted server answers
    it as ignored (the previous server's), and the same cmd_id sent again runs nothing."""
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        assert c.post("/api/sim/pause", headers=HEADERS).status_code == 200
        r = _rest(c, "/api/buttons/go", {"source": "api"}, "go-reset-restart")
        assert r.json()["outcome"] == "queued", r.text
        assert c.post("/api/sim/reset", headers=HEADERS, json={}).status_code == 200
        assert c.get("/api/commands/go-reset-restart", headers=HEADERS).json()["status"] == (
            "ignored"
        )
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        out = c.get("/api/commands/go-reset-restart", headers=HEADERS).json()
        assert out["previous_server"] and out["status"] == "ignored", out
        assert out["reason"] == "the twin was reset before it decided"
        r = _rest(c, "/api/buttons/go", {"source": "api"}, "go-reset-restart")
        assert r.status_code == 200 and r.json()["repeated"], r.text
        assert r.json()["outcome"] == "ignored"


def test_a_command_cut_off_by_its_socket_closing_still_gets_its_outcome(
    client: TestClient,
) -> None:
    """The socket closes while its command runs (a long step): the handler is cancelled, the
    command is not; its outcome is recorded, never left pending."""
    app: Any = client.app
    t0 = float(app.state.runner.call_sync(lambda tw: tw.world.t))
    with client.websocket_connect(WS) as ws:
        ws.send_text(json.dumps({"type": "command", "id": 1, "cmd_id": "cut-off-step",
                                 "name": "step", "args": {"n": 3000}}))  # fmt: skip
        deadline = time.monotonic() + 30
        while client.get("/api/commands/cut-off-step", headers=HEADERS).status_code == 404:
            assert time.monotonic() < deadline, "the step never reached the table"
            time.sleep(0.01)
    # closed while the step runs: its outcome comes once it has run
    deadline = time.monotonic() + 120
    while (out := client.get("/api/commands/cut-off-step", headers=HEADERS).json())[
        "status"
    ] == "pending":
        assert time.monotonic() < deadline, "the cut-off command stayed pending"
        time.sleep(0.05)
    assert out["status"] == "accepted", out
    assert float(app.state.runner.call_sync(lambda tw: tw.world.t)) >= t0 + 2.9  # it ran


def test_a_go_the_previous_server_left_queued_gets_its_real_outcome(tmp_path: Path) -> None:
    """Its record is written while the GO waits (queued) for the FSM; the decision that comes
    later is an event in the same store. A restarted server answers with that decision (a GO
    the old server ignored), or, when the old twin never decided (stopped while paused), does
    not know the id: the client's one retry runs it on the new twin."""
    settings = make_settings(tmp_path)
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        assert c.post("/api/sim/pause", headers=HEADERS).status_code == 200
        assert _rest(c, "/api/buttons/go", {"source": "api"}, "go-decided").json()["outcome"] == (
            "queued"
        )
        assert c.post("/api/sim/resume", headers=HEADERS).status_code == 200
        for _ in range(500):  # the next tick decides it
            if c.get("/api/commands/go-decided", headers=HEADERS).json()["status"] != "queued":
                break
            time.sleep(0.02)
        assert c.get("/api/commands/go-decided", headers=HEADERS).json()["status"] == "ignored"
        assert c.post("/api/sim/pause", headers=HEADERS).status_code == 200
        r = _rest(c, "/api/buttons/go", {"source": "api"}, "go-never-decided")
        assert r.json()["outcome"] == "queued"
    settings = make_settings(tmp_path)  # the same run store
    with TestClient(create_app(settings, twin_factory=real_twin_factory())) as c:
        out = c.get("/api/commands/go-decided", headers=HEADERS).json()
        assert out["previous_server"] and out["command"] == "go"
        assert out["status"] == "ignored" and "no screw detected" in out["reason"], out
        assert isinstance(out["event_seq"], int)
        assert c.get("/api/commands/go-never-decided", headers=HEADERS).status_code == 404
        r = _rest(c, "/api/buttons/go", {"source": "api"}, "go-never-decided")  # the retry
        assert r.status_code == 200 and not r.json()["repeated"]
        assert r.json()["outcome"] == "ignored" and "no screw detected" in r.json()["reason"]


def test_seeding_takes_the_newest_record_of_an_id_and_an_accepted_decision() -> None:
    """From records as the run store gives them (oldest first, a queued one with the decision
    found in the store): an id refused first and then sent again and never decided is
    forgotten (a retry runs it); a queued GO whose FSM accepted it later is accepted, with the
    event's message and seq."""
    from server.outcomes import OutcomeTable

    go = {"name": "go", "args": {"source": "gui"}, "ok": True, "result": None}
    refused = {"status": "refused", "http_status": 409}
    table = OutcomeTable()
    table.seed(
        [
            {**go, "cmd_id": "a", "ok": False, "outcome": refused},
            {**go, "cmd_id": "a", "outcome": {"status": "queued"}, "decision": None},
            {
                **go,
                "cmd_id": "b",
                "outcome": {"status": "queued", "t_wall": 1.0},
                "decision": {"kind": "fsm", "message": "IDLE -> S1", "seq": 7, "cmd_id": "b"},
            },
        ]
    )
    assert table.get("a") is None
    b = table.get("b")
    assert b is not None and b.previous_server
    assert (b.status, b.reason, b.event_seq) == ("accepted", "IDLE -> S1", 7)


def test_a_reset_decision_that_comes_before_the_gos_answer_stands() -> None:
    """A GO with a reset right behind it: the new twin's ``ignored`` event for it reaches the
    table (in the reset's frame) before the GO's answer is recorded; that answer does not put
    it back to ``queued``. A GO pressed into the new twin waits for it."""

    async def go() -> None:
        table = OutcomeTable()
        before, _ = table.begin("go-before", "go", "{}", fsm=True)
        reset = {"kind": "ignored", "seq": 1, "cmd_id": "go-before", "cause": RESET_CAUSE}
        frame = Frame(seq=1, generation=1, snapshot=blank(0.0), data={}, t_wall_tick=0.0,
                      sim_time_s=0.0, paused=True, speed=1.0, rtf=0.0, events=(reset,))  # fmt: skip
        table.on_frame(frame)  # the reset's frame
        after, _ = table.begin("go-after", "go", "{}", fsm=True)
        table.ran(before, CommandResult(command="go"), 1)
        table.ran(after, CommandResult(command="go"), 1)
        await asyncio.sleep(0)  # (the waiter is woken through the loop)
        out = table.get("go-before")
        assert out is not None and (out.status, out.reason, out.event_seq) == (
            "ignored", RESET_CAUSE, 1
        )  # fmt: skip
        assert before.decision is not None and before.decision.is_set()  # its waiter woken
        out = table.get("go-after")
        assert out is not None and out.status == "queued"

    asyncio.run(go())
