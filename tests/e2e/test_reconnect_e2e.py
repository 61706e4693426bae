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

import contextlib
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
from playwright.sync_api import TimeoutError as PlaywrightTimeout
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


@pytest.fixture(autouse=True)
def _server_up(server: Restartable) -> None:
    """Each test starts with the server up (one that failed midway may have left it down)."""
    if server.proc is None:
        server.start()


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


def _wait_outcome(
    page: Any, server: Restartable, artifacts: Path, outcomes: tuple[str, ...]
) -> str:
    """Wait until the GO's line shows one of ``outcomes``; failing, say what the page showed,
    what its link still held (commands in flight, asked for, waiting for the twin) and the
    server's log (and keep a screenshot)."""
    sel = "[data-testid=button-confirm]"
    try:
        page.wait_for_function(
            "([sel, outs]) => outs.includes(document.querySelector(sel).dataset.outcome)",
            arg=[sel, list(outcomes)],
            timeout=MS,
        )
    except PlaywrightTimeout:
        page.screenshot(path=str(artifacts / "e2e_reconnect_no_outcome.png"))
        fb = _tid(page, "button-confirm")
        link = page.evaluate(
            "() => { const c = window.__cotwinConn;"
            " return {status: c.status, pending: c.pending.size,"
            " orphans: c.orphans.map((o) => [o.cmdId, o.retried, o.lost]),"
            " undecided: c.undecided ? [...c.undecided.keys()] : null}; }"
        )
        log = (server.tmp / "server.log").read_text(errors="replace").splitlines()[-15:]
        pytest.fail(
            f"the GO's line never showed {outcomes}: {fb.get_attribute('data-outcome')!r},"
            f" {fb.inner_text()!r}; pill {_tid(page, 'connection').inner_text()!r}; link {link};"
            f" server log: {' | '.join(log)}"
        )
    return str(_tid(page, "button-confirm").get_attribute("data-outcome"))


class Wire:
    """The page's socket through Playwright's route: the server's telemetry can be hidden
    (the page does not learn that the twin paused, so GO stays enabled), its acks held
    (``held``, sent on by :meth:`release`) or dropped, and its events dropped."""

    def __init__(self, page: Any) -> None:
        self.hide_telemetry = False
        self.drop_acks = False
        self.drop_events = False
        self.held: list[Any] | None = None  # acks held back while a list
        self.ws: Any = None
        page.route_web_socket(re.compile(r"/ws\?"), self._route)

    def _route(self, ws: Any) -> None:
        upstream = ws.connect_to_server()
        self.ws = ws
        ws.on_message(lambda m: upstream.send(m))
        upstream.on_message(lambda m: self._down(ws, m))

    def _down(self, ws: Any, m: Any) -> None:
        text = str(m)
        if self.hide_telemetry and '"type":"telemetry"' in text:
            return
        if self.drop_events and '"type":"event"' in text:
            return
        if '"type":"ack"' in text:
            if self.drop_acks:
                return
            if self.held is not None:
                self.held.append(m)
                return
        ws.send(m)

    def release(self) -> None:
        held, self.held = self.held or [], None
        for m in held:
            self.ws.send(m)


@contextlib.contextmanager
def _idle_page(browser_context: Any, server: Restartable) -> Iterator[tuple[Any, Wire]]:
    """A new operator page, its socket through a :class:`Wire`, live and the robot idle."""
    page = browser_context.new_page()
    wire = Wire(page)
    try:
        page.goto(f"{server.url}/?view=off#token={OPERATOR_TOKEN}")
        expect(_tid(page, "connection")).to_have_text("live", timeout=MS)
        expect(_tid(page, "robot-state")).to_have_attribute("data-state", "idle", timeout=MS)
        yield page, wire
    finally:
        page.close()


def _queue_go(page: Any, server: Restartable, wire: Wire) -> tuple[Any, str]:
    """GO pressed on a twin paused unseen: its line says queued. Its line and its cmd_id."""
    _pause_unseen(page, server, wire)
    fb = _tid(page, "button-confirm")
    _tid(page, "btn-go").click()
    expect(fb).to_contain_text("queued", timeout=MS)
    expect(fb).to_have_attribute("data-outcome", "pending")
    return fb, str(fb.get_attribute("data-cmd-id"))


def _paused(server: Restartable) -> bool:
    r = httpx.get(f"{server.url}/api/state", headers=OP_HEADERS, timeout=10)
    return bool(r.json()["paused"])


def _pause_unseen(page: Any, server: Restartable, wire: Wire) -> None:
    """Pause the twin from the page, the page not seeing it (its telemetry hidden)."""
    wire.hide_telemetry = True
    _tid(page, "sim-pause").click()
    expect(_tid(page, "feedback-sim")).to_have_attribute("data-outcome", "done", timeout=MS)
    assert _paused(server)
    expect(_tid(page, "btn-go")).to_be_enabled()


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
        # Its real outcome, one of two. Either the GO reached a server (the old one before it
        # stopped, or the new one on the page's one retry): no screw was ever detected, so the
        # FSM ignored it, wherever it ran (at most once). Or it reached neither (seen once in
        # CI: neither run recorded it; the likely way, the page's one retry went to the old
        # server while it shut down, the page reconnecting with back-off, and was dropped
        # unanswered): the page says "not sent", and no record anywhere has it.
        # (Waited for from the start: a line shows its outcome for a few seconds only.)
        _wait_outcome(page, server, artifacts, ("refused", "unsent"))
        expect(pill).to_have_text("live", timeout=MS)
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


def test_a_go_queued_when_its_server_stops_is_sent_again(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """A GO queued on a paused twin (the twin decides at its next tick) whose server stops
    before it decides: no decision ever comes from that twin. Once the new server is up the page
    asks, the new one has no record of it (its twin never decided it), and the page sends it
    once more: the new twin decides it."""
    with _idle_page(browser_context, server) as (page, wire):
        runs = [_run_id(server)]
        fb, cmd_id = _queue_go(page, server, wire)
        r = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
        assert r.json()["status"] == "queued", r.text
        server.stop()
        wire.hide_telemetry = False
        expect(fb).to_contain_text("connection lost", timeout=MS)
        server.start()
        assert _wait_outcome(page, server, artifacts, ("refused", "unsent", "done")) == "refused"
        expect(fb).to_contain_text("no screw detected")
        expect(fb).to_contain_text("(sent again after reconnecting)")
        page.screenshot(path=str(artifacts / "e2e_reconnect_queued_sent_again.png"))
        runs.append(_run_id(server))
        out = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
        assert out.json()["status"] == "ignored" and not out.json()["previous_server"], out.text
        decided = [
            (run, e["kind"]) for run in runs for e in _events(server, run)
            if e["kind"] in ("fsm", "ignored") and (e.get("data") or {}).get("cmd_id") == cmd_id
        ]  # fmt: skip
        assert decided == [(runs[1], "ignored")], decided  # the old twin never decided it
        assert not _paused(server)


def test_a_late_answer_asked_back_after_a_failed_question(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """The GO's answer never comes (its ack dropped on the way) while the socket stays open:
    the page asks by its cmd_id. Its first question fails (aborted): it asks again, and shows the
    outcome the server recorded, as asked back."""
    asked: list[str] = []

    def question(route: Any) -> None:
        asked.append(route.request.url)
        route.abort() if len(asked) == 1 else route.continue_()

    with _idle_page(browser_context, server) as (page, wire):
        page.route(re.compile(r"/api/commands/"), question)
        fb = _tid(page, "button-confirm")
        wire.drop_acks = True
        _tid(page, "btn-go").click()
        assert _wait_outcome(page, server, artifacts, ("refused", "unknown", "unsent")) == "refused"
        expect(fb).to_contain_text("no screw detected")
        expect(fb).to_contain_text("(asked back)")
        assert len(asked) >= 2, asked
        assert _tid(page, "connection").get_attribute("data-state") == "open"


def test_a_decision_that_comes_before_its_queued_ack(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """A GO queued on a paused twin, its ack ("queued") held back until the twin has resumed
    and decided it (its ``ignored`` event, with the GO's cmd_id, reaches the page first, as it
    does when the decision comes while the server is still writing the ack's record): the
    page still shows the decision, from the socket, not asked back."""
    with _idle_page(browser_context, server) as (page, wire):
        _pause_unseen(page, server, wire)
        fb = _tid(page, "button-confirm")
        # (its held ack is not asked back meanwhile, however slow this machine: only the path
        # under test answers it)
        page.evaluate("() => { window.__cotwinConn.answerMs = 600000; }")
        wire.held = []
        _tid(page, "btn-go").click()
        expect(fb).to_have_attribute("data-cmd-id", re.compile(r".+"), timeout=MS)
        cmd_id = fb.get_attribute("data-cmd-id")
        end = time.monotonic() + MS / 1e3
        while not wire.held and time.monotonic() < end:
            page.wait_for_timeout(50)  # (a sync Playwright call: the routed socket flows)
        assert wire.held, "the GO's ack never came"
        wire.hide_telemetry = False
        page.evaluate("() => { window.__cotwinConn.command('resume', {}); }")  # its ack held too
        page.wait_for_function(
            "(id) => window.__cotwinConn.decisions.has(id)", arg=cmd_id, timeout=MS
        )  # the decision reached the page, its ack not yet
        expect(fb).to_have_attribute("data-outcome", "pending")
        wire.release()
        assert _wait_outcome(page, server, artifacts, ("refused", "unknown", "done")) == "refused"
        expect(fb).to_contain_text("no screw detected")
        assert "after reconnecting" not in fb.inner_text() and "asked back" not in fb.inner_text()
        assert not _paused(server)


def test_a_queued_go_whose_decision_event_is_lost_is_asked_for(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """A GO queued on a paused twin whose decision event never reaches the page (dropped on the
    way): the page asks for a queued command's outcome now and then, and shows the decision."""
    with _idle_page(browser_context, server) as (page, wire):
        fb, cmd_id = _queue_go(page, server, wire)
        wire.drop_events = True
        wire.hide_telemetry = False
        page.evaluate("() => { window.__cotwinConn.command('resume', {}); }")
        end = time.monotonic() + MS / 1e3
        while time.monotonic() < end:  # the twin decided it; the page was not told
            r = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
            if r.json()["status"] != "queued":
                break
            page.wait_for_timeout(100)
        assert r.json()["status"] == "ignored", r.text
        assert _wait_outcome(page, server, artifacts, ("refused", "unknown", "done")) == "refused"
        expect(fb).to_contain_text("no screw detected")
        expect(fb).to_contain_text("(asked back)")
        assert _tid(page, "connection").get_attribute("data-state") == "open"
        assert not _paused(server)


def test_a_queued_go_the_twin_is_reset_before_deciding(
    server: Restartable, browser_context: Any, artifacts: Path
) -> None:
    """A GO queued on a paused twin, then the twin is reset (not from the GO's own Reset
    button, whose answer clears the lines): the new twin's first event ignores it, and the page
    shows that, not "queued" for ever."""
    with _idle_page(browser_context, server) as (page, wire):
        fb, cmd_id = _queue_go(page, server, wire)
        wire.hide_telemetry = False
        page.evaluate("() => { window.__cotwinConn.command('reset', {}); }")
        assert _wait_outcome(page, server, artifacts, ("refused", "unknown", "done")) == "refused"
        expect(fb).to_contain_text("the twin was reset before it decided")
        out = httpx.get(f"{server.url}/api/commands/{cmd_id}", headers=OP_HEADERS, timeout=10)
        assert out.json()["status"] == "ignored", out.text
        assert out.json()["reason"] == "the twin was reset before it decided"
        assert _paused(server)  # a reset keeps the clock as it was
        ack = page.evaluate("() => window.__cotwinConn.command('resume', {})")
        assert ack["ok"], ack
        assert not _paused(server)
