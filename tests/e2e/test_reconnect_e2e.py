"""A reconnect in a real browser: the server is frozen (SIGSTOP: the socket stays open, nothing
comes) and the page says "stale"; then it is stopped and started again on the same port.
While it is down the page says so (the pill leaves "live": disconnected, and the robot's
state is not taken as current), a GO pressed meanwhile is reported as not sent (the REST
fallback cannot reach the server either); once the server is back the page is live again by
itself. A GO sent to a frozen server that is then stopped shows, once the server is back, its
real outcome, linked by its cmd_id (server.outcomes): recorded by the old server (from the run
store), or, if it never arrived, its one retry's. Screenshots: artifacts/e2e_reconnect_down.png,
artifacts/e2e_reconnect_back.png, artifacts/e2e_reconnect_outcome.png (never arrived: sent once
more) and artifacts/e2e_reconnect_recorded_outcome.png (ran, its answer lost: asked back)."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import (
    OP_HEADERS,
    OPERATOR_TOKEN,
    REPO,
    SERVER_START_S,
    VIEWER_TOKEN,
    _free_port,
)

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]
MS = 120_000


class Restartable:
    """``cotwin serve`` on fixed ports, stopped and started again at will."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.port, self.viser_port = _free_port(), _free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.proc: subprocess.Popen[bytes] | None = None

    def start(self) -> None:
        env = {**os.environ, "COTWIN_DB": str(self.tmp / "runs.db"), "PYTHONUNBUFFERED": "1"}
        env.update(COTWIN_OPERATOR_TOKEN=OPERATOR_TOKEN, COTWIN_VIEWER_TOKEN=VIEWER_TOKEN)
        env["COTWIN_VIEWER"] = "off"  # no 3D view: the page's link is what is tested
        cmd = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1"]
        cmd += ["--port", str(self.port), "--viser-port", str(self.viser_port)]
        log = open(self.tmp / "server.log", "ab")  # noqa: SIM115 - the child keeps it
        self.proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
        end = time.monotonic() + SERVER_START_S
        while time.monotonic() < end:
            if self.proc.poll() is not None:
                raise RuntimeError((self.tmp / "server.log").read_text()[-2000:])
            try:
                if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                    return
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
        raise RuntimeError("the server did not come up")

    def stop(self) -> None:
        if self.proc is None:
            return
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(5)
        self.proc = None


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Restartable]:
    srv = Restartable(tmp_path_factory.mktemp("reconnect"))
    srv.start()
    try:
        yield srv
    finally:
        srv.stop()


def _run_id(server: Restartable) -> int:
    health = httpx.get(f"{server.url}/api/health", headers=OP_HEADERS, timeout=10).json()
    return int(health["run_id"])


def _events(server: Restartable, run: int) -> list[dict[str, Any]]:
    r = httpx.get(f"{server.url}/api/runs/{run}/events", headers=OP_HEADERS,
                  params={"limit": 10000}, timeout=10)  # fmt: skip
    assert r.status_code == 200, r.text
    out: list[dict[str, Any]] = r.json()
    return out


def _tid(page: Any, testid: str) -> Any:
    return page.locator(f"[data-testid='{testid}']")


def test_server_restart_shows_down_then_recovers(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    page = browser_context.new_page()
    try:
        page.goto(f"{server.url}/?view=off#token={OPERATOR_TOKEN}")
        pill = _tid(page, "connection")
        expect(pill).to_have_text("live", timeout=MS)
        # A server that stops answering (frozen) while the socket stays open: "stale", never
        # "live"; the page then drops the silent socket and reconnects once it answers again.
        assert server.proc is not None
        server.proc.send_signal(signal.SIGSTOP)
        try:
            expect(pill).to_have_attribute("data-fresh", "stale", timeout=MS)
            expect(pill).to_contain_text("behind")
            page.screenshot(path=str(artifacts / "e2e_stale.png"))
        finally:
            server.proc.send_signal(signal.SIGCONT)
        expect(pill).to_have_text("live", timeout=MS)
        server.stop()
        expect(pill).not_to_have_text("live", timeout=MS)
        expect(pill).to_have_attribute("data-fresh", "down", timeout=MS)
        expect(pill).to_contain_text("disconnected")
        _tid(page, "btn-go").click()
        fb = _tid(page, "button-confirm")
        expect(fb).to_have_attribute("data-outcome", "unsent", timeout=MS)
        expect(fb).to_contain_text("not sent")
        page.screenshot(path=str(artifacts / "e2e_reconnect_down.png"))
        server.start()
        expect(pill).to_have_text("live", timeout=MS)
        expect(pill).to_have_attribute("data-state", "open")
        expect(_tid(page, "link-stats")).to_contain_text("/s", timeout=MS)
        state = httpx.get(f"{server.url}/api/state", headers=OP_HEADERS, timeout=10).json()
        assert state["fsm_state"] == "IDLE"  # the GO pressed while down never ran
        page.screenshot(path=str(artifacts / "e2e_reconnect_back.png"))
    finally:
        page.close()


def test_a_command_in_flight_at_a_stop_shows_its_real_outcome(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    page = browser_context.new_page()
    try:
        page.goto(f"{server.url}/?view=off#token={OPERATOR_TOKEN}")
        pill = _tid(page, "connection")
        expect(pill).to_have_text("live", timeout=MS)
        expect(_tid(page, "robot-state")).to_have_attribute("data-state", "idle", timeout=MS)
        fb = _tid(page, "button-confirm")
        runs = [_run_id(server)]  # the old server's run, then the new one's
        assert server.proc is not None
        server.proc.send_signal(signal.SIGSTOP)  # the GO reaches a server that cannot answer
        try:
            _tid(page, "btn-go").click()
            expect(fb).to_have_attribute("data-outcome", "pending", timeout=MS)
            # the silent socket is dropped: the GO is in flight, its outcome not known yet
            expect(fb).to_contain_text("connection lost", timeout=MS)
        finally:
            server.proc.send_signal(signal.SIGCONT)
        server.stop()
        cmd_id = fb.get_attribute("data-cmd-id")
        assert cmd_id
        server.start()
        expect(pill).to_have_text("live", timeout=MS)
        # Its real outcome, one of two. Either the GO reached a server (the old one before it
        # stopped, or the new one on the page's one retry): no screw was ever detected, so the
        # FSM ignored it, wherever it ran (at most once). Or it reached neither (seen once in
        # CI: neither run recorded it; the likely way, the page's one retry went to the old
        # server while it shut down, the page reconnecting with back-off, and was dropped
        # unanswered): the page says "not sent", and no record anywhere has it.
        page.wait_for_function(
            "() => ['refused', 'unsent'].includes(document.querySelector("
            "'[data-testid=button-confirm]').dataset.outcome)",
            timeout=MS,
        )
        runs.append(_run_id(server))
        if fb.get_attribute("data-outcome") == "unsent":
            assert "the server never got it" in fb.inner_text()
            r = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
            assert r.status_code == 404, r.text
            ran = [
                e for run in runs for e in _events(server, run)
                if (e.get("data") or {}).get("cmd_id") == cmd_id
            ]  # fmt: skip
            assert ran == [], ran
            return
        expect(fb).to_contain_text("no screw detected")
        expect(fb).to_contain_text("after reconnecting")
        retried = "sent again" in fb.inner_text()
        page.screenshot(path=str(artifacts / "e2e_reconnect_outcome.png"))
        r = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
        assert r.status_code == 200, r.text
        out = r.json()
        assert out["command"] == "go" and out["status"] == "ignored"
        assert "no screw detected" in out["reason"]
        # asked back without a retry: the answer is the old server's record (a retry may have
        # gone to the old server too, before it stopped, and be answered from its record)
        assert retried or out["previous_server"]
        # wherever it went, the FSM decided that GO exactly once (one ignored event, both runs)
        decided = [
            e for run in runs for e in _events(server, run)
            if e["kind"] == "ignored" and (e.get("data") or {}).get("cmd_id") == cmd_id
        ]  # fmt: skip
        assert len(decided) == 1, decided
    finally:
        page.close()


def test_a_command_run_before_a_stop_whose_answer_was_lost(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """The other path: the GO reached the server and ran, its ack was lost (dropped on the
    way, Playwright's WebSocket route), then the server stopped: once it is back, the page
    asks, and shows what the old server recorded (from the run store), without running it
    again."""
    page = browser_context.new_page()
    lose_acks = {"on": False}

    def route(ws: Any) -> None:
        upstream = ws.connect_to_server()
        ws.on_message(lambda m: upstream.send(m))
        upstream.on_message(
            lambda m: None if lose_acks["on"] and '"type":"ack"' in str(m) else ws.send(m)
        )

    page.route_web_socket(re.compile(r"/ws\?"), route)
    try:
        page.goto(f"{server.url}/?view=off#token={OPERATOR_TOKEN}")
        expect(_tid(page, "connection")).to_have_text("live", timeout=MS)
        expect(_tid(page, "robot-state")).to_have_attribute("data-state", "idle", timeout=MS)
        fb = _tid(page, "button-confirm")
        lose_acks["on"] = True
        _tid(page, "btn-go").click()
        expect(fb).to_have_attribute("data-cmd-id", re.compile(r".+"), timeout=MS)
        cmd_id = fb.get_attribute("data-cmd-id")
        end = time.monotonic() + MS / 1e3
        while time.monotonic() < end:  # the server ran it (and recorded it)
            r = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
            if r.status_code == 200 and r.json()["status"] == "ignored":
                break
            page.wait_for_timeout(200)  # (a sync Playwright call: the routed socket flows)
        expect(fb).to_have_attribute("data-outcome", "pending")  # the page does not know yet
        server.stop()
        lose_acks["on"] = False
        expect(fb).to_contain_text("connection lost", timeout=MS)
        server.start()
        expect(fb).to_have_attribute("data-outcome", "refused", timeout=MS)
        expect(fb).to_contain_text("no screw detected")
        expect(fb).to_contain_text("(after reconnecting)")
        assert "sent again" not in fb.inner_text()
        expect(_tid(page, "connection")).to_have_text("live", timeout=MS)
        page.screenshot(path=str(artifacts / "e2e_reconnect_recorded_outcome.png"))
        out = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
        assert out.json()["previous_server"] and out.json()["status"] == "ignored"
    finally:
        page.close()
