"""The operator page tells the truth (issue 10), in Debian Chromium against a real server:
a refused GO shows the twin's reason beside GO; Pause shows PAUSED and disables GO; the
coupling's feedback and the next action after it; per-screw results and the run summary after
a two-screw run; Reset asks first and separates the runs in the event log; GO, REST, E-STOP,
the state and the next action on screen without scrolling at three sizes. Screenshots in
artifacts/. Conditions are polled with generous deadlines (never a bound on speed)."""

from __future__ import annotations

import functools
import time
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import until

pytestmark = [pytest.mark.e2e]

WAIT_S = 90.0
MS = WAIT_S * 1e3


_until = functools.partial(until, every=0.2)


@pytest.fixture(scope="module")
def page(cotwin_server: Any, browser_context: Any) -> Any:
    pg = browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(cotwin_server.gui("/?view=off"))
    expect(pg.locator("[data-testid=connection]")).to_have_attribute(
        "data-state", "open", timeout=MS
    )
    pg.errors = errors
    yield pg
    pg.close()


def _tid(page: Any, testid: str) -> Any:
    return page.locator(f"[data-testid='{testid}']")


def test_a_refused_go_shows_its_reason_beside_go(page: Any, artifacts: Path) -> None:
    expect(_tid(page, "robot-state")).to_have_attribute("data-state", "idle", timeout=MS)
    expect(_tid(page, "connection")).to_have_text("live", timeout=MS)
    _tid(page, "btn-go").click()
    fb = _tid(page, "button-confirm")
    expect(fb).to_have_attribute("data-outcome", "refused", timeout=MS)
    expect(fb).to_contain_text("no screw detected")
    assert "✓" not in fb.inner_text()
    go, box = _tid(page, "btn-go").bounding_box(), fb.bounding_box()
    assert 0 <= box["y"] - (go["y"] + go["height"]) < 120, (go, box)  # right under GO
    page.screenshot(path=str(artifacts / "e2e_go_refused.png"))
    expect(fb).to_have_text("", timeout=MS)  # gone after a few seconds
    # the event log: the twin's "ignored" event, with its severity
    warn = page.locator("[data-testid=event-log] li[data-severity=warn]").first
    expect(warn).to_contain_text("no screw detected")


def _set_speed(page: Any, srv: Any, speed: str) -> None:
    """The header's speed select, until the runner reports it."""
    _tid(page, "sim-speed").select_option(speed)
    _until(
        lambda: srv.api.get("/api/health").json()["runner"]["speed"] == float(speed),
        WAIT_S,
        f"the twin to run at ×{speed}",
    )


def _rest_speed(srv: Any, factor: float) -> None:
    r = srv.api.post("/api/sim/speed", json={"factor": factor})
    assert r.status_code == 200, r.text


def test_pause_shows_paused_and_disables_go(page: Any, cotwin_server: Any, artifacts: Path) -> None:
    _tid(page, "sim-pause").click()
    try:
        expect(_tid(page, "robot-state")).to_have_attribute("data-state", "paused", timeout=MS)
        expect(_tid(page, "connection")).to_have_text("paused")
        expect(_tid(page, "connection")).to_have_attribute("data-fresh", "paused")
        for b in ("btn-go", "btn-rest", "btn-couple", "pad-+z"):
            expect(_tid(page, b)).to_be_disabled()
        expect(_tid(page, "next-action")).to_contain_text("Resume")
        expect(_tid(page, "feedback-sim")).to_contain_text("pause")
        page.screenshot(path=str(artifacts / "e2e_paused.png"))
        # A paused twin publishes no telemetry: the page's pings keep its socket open (it is
        # dropped after 4 s of silence), so the pill stays "paused", never "down", meanwhile.
        page.evaluate(
            "() => { const el = document.querySelector('[data-testid=connection]');"
            " window.__pill = []; new MutationObserver(() => window.__pill.push("
            "el.dataset.state)).observe(el, {attributes: true}); }"
        )
        page.wait_for_timeout(9000)  # twice the silence that drops a socket
        assert page.evaluate("window.__pill.filter((s) => s !== 'open')") == []
        expect(_tid(page, "connection")).to_have_attribute("data-fresh", "paused")
    finally:
        _tid(page, "sim-resume").click()
    expect(_tid(page, "btn-go")).to_be_enabled(timeout=MS)
    expect(_tid(page, "connection")).to_have_text("live", timeout=MS)
    assert cotwin_server.state()["paused"] is False


@pytest.mark.timeout(900)
def test_two_screws_with_coupling_feedback_and_results(
    page: Any, cotwin_server: Any, artifacts: Path
) -> None:
    srv = cotwin_server
    # The journey at twice real time, set from the header's speed select: the same steps and
    # checks, half the waiting (the twin runs slower than asked if the machine cannot keep up);
    # each drive at ×1, so that the page's "driving" lasts as long as it does for an operator.
    _set_speed(page, srv, "2")
    try:
        for hole in (1, 3):
            _tid(page, f"place-hole-{hole}").click()
            expect(_tid(page, "feedback-holes")).to_contain_text("done", timeout=MS)
        _until(lambda: len(srv.state()["queue"]) == 2, 2 * WAIT_S, "both screws detected")
        for k in range(2):
            expect(_tid(page, "next-action")).to_contain_text("Press GO", timeout=MS)
            _tid(page, "btn-go").click()
            expect(_tid(page, "button-confirm")).to_contain_text("BUTTON_GO", timeout=MS)
            next_action = _tid(page, "next-action")
            expect(next_action).to_contain_text("couple the bit by touch", timeout=2 * MS)
            expect(_tid(page, "btn-couple")).to_have_class("couple wanted")
            _tid(page, "btn-couple").click()
            expect(_tid(page, "feedback-couple")).to_have_attribute(
                "data-outcome", "done", timeout=MS
            )
            expect(next_action).to_contain_text("Bit coupled", timeout=MS)
            if k == 0:
                page.screenshot(path=str(artifacts / "e2e_coupled.png"))
            time.sleep(1.0)  # the hand holds still, then lets go
            _rest_speed(srv, 1.0)
            _tid(page, "btn-go").click()
            expect(_tid(page, "robot-state")).to_have_attribute("data-state", "driving", timeout=MS)
            n_seated = k + 1
            _until(
                lambda n=n_seated: sum(s["seated"] for s in srv.state()["screws"]) >= n,
                3 * WAIT_S,
                f"{n_seated} screw(s) seated",
            )
            _rest_speed(srv, 2.0)
        results = page.locator("[data-testid=screw-result]")
        expect(results).to_have_count(2, timeout=MS)
        for i in range(2):
            expect(results.nth(i)).to_contain_text("seated in", timeout=MS)
            expect(results.nth(i)).to_contain_text("N raw")
        summary = _tid(page, "run-summary")
        expect(summary).to_contain_text("2/2 seated", timeout=2 * MS)
        body = srv.api.get("/api/screws/results").json()
        assert [s["outcome"] for s in body["screws"]] == ["seated", "seated"]
        for s in body["screws"]:
            assert s["peak_force_raw_n"] > 0 and s["time_to_seat_s"] > 0 and s["depth_mm"] > 0
        summary.scroll_into_view_if_needed()
        page.screenshot(path=str(artifacts / "e2e_two_screws_results.png"), full_page=True)
    finally:
        _rest_speed(srv, 1.0)  # over REST: a broken page cannot leave the server at ×2


def test_reset_asks_first_and_separates_the_runs(page: Any, cotwin_server: Any) -> None:
    gen0 = cotwin_server.state()["generation"]
    page.once("dialog", lambda d: d.dismiss())
    _tid(page, "sim-reset").click()
    expect(_tid(page, "feedback-sim")).to_contain_text("cancelled", timeout=MS)
    assert cotwin_server.state()["generation"] == gen0
    page.once("dialog", lambda d: d.accept())
    _tid(page, "sim-reset").click()
    _until(lambda: cotwin_server.state()["generation"] > gen0, WAIT_S, "the reset")
    expect(_tid(page, "event-separator").first).to_be_visible(timeout=MS)
    expect(_tid(page, "button-confirm")).to_have_text("")
    assert not page.errors, page.errors


@pytest.mark.parametrize(
    "size", [(1440, 900), (768, 1024), (390, 844)], ids=["laptop", "tablet", "phone"]
)
def test_the_controls_fit_without_scrolling(
    cotwin_server: Any, browser_context: Any, artifacts: Path, size: tuple[int, int]
) -> None:
    pg = browser_context.new_page()
    try:
        pg.set_viewport_size({"width": size[0], "height": size[1]})
        pg.goto(cotwin_server.gui("/?view=off"))
        expect(_tid(pg, "next-action")).not_to_have_text("", timeout=MS)
        for t in ("btn-go", "btn-rest", "btn-estop", "robot-state", "next-action"):
            box = _tid(pg, t).bounding_box()
            assert box is not None, t
            assert box["y"] >= 0 and box["y"] + box["height"] <= size[1], (t, box, size)
            assert box["x"] >= 0 and box["x"] + box["width"] <= size[0], (t, box, size)
        assert pg.evaluate("window.scrollY") == 0
        pg.screenshot(path=str(artifacts / f"e2e_fit_{size[0]}x{size[1]}.png"))
    finally:
        pg.close()
