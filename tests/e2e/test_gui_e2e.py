"""The operator page in a real browser against a real server: live state, GO → S1, REST → S3,
the force chart (and its freeze and drag-to-zoom), the event log's severity filter, the
hand-guiding pad and which resolution the embedded 3D view is loaded at (the view drawn:
tests/e2e/test_view_e2e.py).

No test asserts how fast anything happened (a loaded machine with software WebGL stretches
everything): each condition is polled with a generous deadline (``WAIT_S``), and the telemetry
stream is checked by its sequence numbers."""

from __future__ import annotations

import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from playwright.sync_api import expect

from tests.e2e.conftest import until as _until

pytestmark = [pytest.mark.e2e]

WAIT_S = 60.0  # generous deadline for a condition (never a bound on how fast it happened)


@pytest.fixture(scope="module")
def page(cotwin_server: Any, browser_context: Any) -> Iterator[Any]:
    pg = browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    # The GUI's logic without the embedded 3D view (software WebGL would eat the small CI
    # machine's CPU); test_the_3d_view_renders loads the page with it.
    pg.goto(cotwin_server.gui("/?view=off"))
    pg.wait_for_selector("[data-testid=connection][data-state=open]", timeout=WAIT_S * 1e3)
    pg.errors = errors
    yield pg
    pg.close()  # a live page left open beside a later module's 3D view slows it down


def _text(page: Any, testid: str) -> str:
    return str(page.locator(f"[data-testid={testid}]").inner_text()).strip()


def test_page_shows_live_state(page: Any) -> None:
    assert _text(page, "fsm-state") in {"IDLE", "S1", "S2", "S3"}
    t0 = float(_text(page, "sim-time"))
    _until(lambda: float(_text(page, "sim-time")) > t0 + 0.3, WAIT_S, "the sim clock to advance")
    seen = "[window.__cotwin.count, window.__cotwin.last.seq]"
    n0, seq0 = page.evaluate(seen)
    _until(lambda: page.evaluate(seen)[0] >= n0 + 120, WAIT_S, "120 more telemetry messages")
    n1, seq1 = page.evaluate(seen)
    # The page handled (nearly) every frame the server published meanwhile: a frame is only
    # skipped when it went stale before its turn (the server keeps one frame per client).
    assert seq1 > seq0
    assert n1 - n0 >= 0.5 * (seq1 - seq0), f"{n1 - n0} messages for frames {seq0}..{seq1}"
    assert page.locator("[data-testid=place-hole-0]").count() == 1
    assert not page.errors, page.errors


def test_force_chart_updates(page: Any) -> None:
    n0 = page.evaluate("window.__cotwin.chartPoints")
    r0 = page.evaluate("window.__cotwin.chartRedraws")
    # The first load of the embedded 3D view can hold a software-rendered browser for a
    # moment: wait for the points rather than sampling a fixed window.
    _until(lambda: page.evaluate("window.__cotwin.chartPoints") > n0 + 45, WAIT_S, "chart points")
    _until(lambda: page.evaluate("window.__cotwin.chartRedraws") > r0, WAIT_S, "a chart redraw")
    assert page.locator("[data-testid=chart-force] canvas").count() >= 1


_X_RANGE = (
    "(() => { const s = window.__cotwinCharts.plots[0].plot.scales.x; return [s.min, s.max]; })()"
)


def test_chart_freeze_then_drag_zooms_and_double_click_unzooms(page: Any) -> None:
    freeze = page.locator("[data-testid=chart-freeze]")
    freeze.check()
    try:
        # a redraw already scheduled when the box was ticked may still land: wait until none
        def settled() -> bool:
            a = page.evaluate("window.__cotwin.chartRedraws")
            page.wait_for_timeout(500)
            return bool(page.evaluate("window.__cotwin.chartRedraws") == a)

        _until(settled, WAIT_S, "the charts to stop redrawing")
        r0 = page.evaluate("window.__cotwin.chartRedraws")
        n0 = page.evaluate("window.__cotwin.chartPoints")
        _until(lambda: page.evaluate("window.__cotwin.chartPoints") > n0 + 30, WAIT_S, "data")
        assert page.evaluate("window.__cotwin.chartRedraws") == r0  # frozen: data, no redraw
        lo, hi = page.evaluate(_X_RANGE)
        assert hi > lo
        box = page.locator("[data-testid=chart-force] .u-over").bounding_box()
        y = box["y"] + box["height"] / 2
        page.mouse.move(box["x"] + 0.3 * box["width"], y)
        page.mouse.down()
        page.mouse.move(box["x"] + 0.6 * box["width"], y, steps=5)
        page.mouse.up()
        zlo, zhi = page.evaluate(_X_RANGE)
        assert lo < zlo < zhi < hi and zhi - zlo < 0.5 * (hi - lo), ((lo, hi), (zlo, zhi))
        page.mouse.dblclick(box["x"] + 0.5 * box["width"], y)
        _until(lambda: page.evaluate(_X_RANGE)[1] - page.evaluate(_X_RANGE)[0] > 0.9 * (hi - lo),
               WAIT_S, "the zoom undone")  # fmt: skip
    finally:
        freeze.uncheck()
    _until(lambda: page.evaluate("window.__cotwin.chartRedraws") > r0, WAIT_S, "redraws again")


def test_event_log_severity_filter(page: Any, cotwin_server: Any) -> None:
    log = page.locator("[data-testid=event-log]")
    cmd = {"X-Cotwin-Cmd-Id": f"e2e-log-filter-{time.time_ns()}"}
    r = cotwin_server.api.post("/api/buttons/go", json={"source": "api"}, headers=cmd)  # warn
    assert r.status_code == 200 and r.json()["outcome"] == "ignored", r.text
    warn = log.locator("li[data-severity=warn]").first
    info = log.locator("li[data-severity=info]").first
    expect(warn).to_be_visible(timeout=WAIT_S * 1e3)
    expect(info).to_be_visible()
    sel = page.locator("[data-testid=event-filter]")
    try:
        sel.select_option("warn")
        expect(info).to_be_hidden()
        expect(warn).to_be_visible()
        sel.select_option("error")
        expect(warn).to_be_hidden()
        assert (
            log.locator("li[data-severity=info]:visible, li[data-severity=warn]:visible").count()
            == 0
        )
    finally:
        sel.select_option("info")
    expect(info).to_be_visible()
    expect(warn).to_be_visible()


def test_reconnects_by_itself(page: Any) -> None:
    pill = "[data-testid=connection]"
    page.wait_for_selector(f"{pill}[data-state=open]", timeout=WAIT_S * 1e3)
    # Record every state the pill shows (the drop may be shorter than a poll).
    page.evaluate(
        """() => {
        const el = document.querySelector('[data-testid=connection]');
        window.__pill = [];
        new MutationObserver(() => window.__pill.push(el.dataset.state)).observe(
            el, {attributes: true, attributeFilter: ['data-state']});
    }"""
    )
    page.evaluate("window.__cotwinConn.ws.close()")
    _until(lambda: any(s != "open" for s in page.evaluate("window.__pill")), WAIT_S, "the drop")
    page.wait_for_selector(f"{pill}[data-state=open]", timeout=WAIT_S * 1e3)
    n0 = page.evaluate("window.__cotwin.count")
    _until(lambda: page.evaluate("window.__cotwin.count") > n0 + 10, WAIT_S, "telemetry again")


def test_go_moves_the_fsm_and_rest_sends_it_home(page: Any, cotwin_server: Any) -> None:
    # Record every text the detection line shows (the hold and "remove your hand" are brief).
    page.evaluate(
        """() => {
        const el = document.querySelector('[data-testid=detection-status]');
        window.__seen = [];
        new MutationObserver(() => window.__seen.push(el.textContent)).observe(
            el, {childList: true, characterData: true, subtree: true});
    }"""
    )
    page.locator("[data-testid=place-hole-1]").click()
    _until(lambda: cotwin_server.state()["screws"], WAIT_S, "the screw to be placed")
    _until(lambda: cotwin_server.state()["queue"], WAIT_S, "the vision to detect the screw", 0.2)
    _until(lambda: "queued" in _text(page, "screw-queue"), WAIT_S, "the queue to show it")
    assert "detected at" in _text(page, "screw-queue")
    _until(
        lambda: any("remove your hand" in t for t in page.evaluate("window.__seen")),
        WAIT_S,
        "the GUI to say the hand can be removed",
    )
    seen = page.evaluate("window.__seen")
    assert any(t.startswith("hold the screw still") for t in seen), seen
    page.locator("[data-testid=btn-go]").click()
    _until(lambda: _text(page, "fsm-state") == "S1", WAIT_S, "GO → S1")
    # the command's answer may come after the telemetry frame that shows S1 (a loaded machine)
    _until(lambda: "BUTTON_GO" in _text(page, "button-confirm"), WAIT_S, "GO's answer shown")
    assert "go to screw" in _text(page, "fsm-phase")
    page.locator("[data-testid=btn-rest]").click()
    _until(lambda: _text(page, "fsm-state") == "S3", WAIT_S, "REST → S3")
    _until(lambda: "BUTTON_REST" in _text(page, "button-confirm"), WAIT_S, "REST's answer shown")
    _until(lambda: _text(page, "fsm-state") == "IDLE", WAIT_S, "the robot to reach rest")


def test_a_screw_driven_from_the_gui(page: Any, cotwin_server: Any) -> None:
    """The operator's journey: place, GO, couple by touch, GO, the screw seats, the robot waits.

    Earlier tests may have left a screw in the queue: the FSM takes the queue's head, so the
    test follows whichever screw the robot goes to."""
    page.locator("[data-testid=place-hole-4]").click()
    _until(lambda: "screw-4" in cotwin_server.state()["queue"], WAIT_S, "screw 4 detected", 0.2)
    page.locator("[data-testid=btn-go]").click()
    _until(
        lambda: cotwin_server.state()["fsm_phase"] == "coupling", WAIT_S, "S1: at the screw", 0.2
    )
    # the page shows it once the frame that says so has arrived
    _until(lambda: "Couple" in _text(page, "instruction"), WAIT_S, "the coupling instruction")
    hole = int(cotwin_server.state()["current_screw"].split("-")[1])
    page.locator("[data-testid=btn-couple]").click()

    def screw(key: str) -> bool:
        return any(sc["hole"] == hole and sc[key] for sc in cotwin_server.state()["screws"])

    _until(lambda: screw("engaged"), WAIT_S, "the bit in the socket", 0.2)
    time.sleep(1.0)  # the hand holds still, then lets go
    page.locator("[data-testid=btn-go]").click()
    _until(lambda: cotwin_server.state()["fsm_state"] == "S2", WAIT_S, "GO → S2", 0.1)
    _until(lambda: screw("seated"), WAIT_S, "the screw to seat", 0.2)
    _until(lambda: cotwin_server.state()["fsm_state"] == "IDLE", WAIT_S, "backed off, waiting", 0.2)
    assert "S2" in _text(page, "event-log")


def test_hand_guiding_pad_moves_the_robot(page: Any, cotwin_server: Any) -> None:
    """Press and hold +z at the flange: F_H rises, the robot follows (held until it has risen
    5 mm: how far it gets in a given wall time depends on the machine's load), and stays when
    let go."""
    z0 = cotwin_server.state()["x"][2]
    btn = page.locator("[data-testid='pad-+z']")
    btn.scroll_into_view_if_needed()
    box = btn.bounding_box()
    page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
    page.mouse.down()
    try:
        _until(lambda: cotwin_server.state()["F_H"][2] > 3.0, WAIT_S, "F_H to rise while held")
        _until(lambda: cotwin_server.state()["x"][2] > z0 + 0.005, WAIT_S, "the flange to rise")
    finally:
        page.mouse.up()
    _until(lambda: abs(cotwin_server.state()["F_H"][2]) < 1.0, WAIT_S, "F_H to end when let go")
    time.sleep(1.0)  # the pushes have stopped; the robot keeps its new pose
    z1 = cotwin_server.state()["x"][2]
    assert z1 > z0 + 0.005, f"the flange is {1e3 * (z1 - z0):.1f} mm above where it started"


def test_the_3d_view_resolution_follows_the_renderer_or_the_url(
    cotwin_server: Any, browser_context: Any
) -> None:
    """Which URL the page loads the view from (read from the "open" link, without loading a
    WebGL view: ``?view=off``): half resolution on this software renderer, the resolution
    ``?view_dpr=`` asks for (``auto``: viser's own), and a ``view_dpr`` out of 0.25-2 ignored (the
    renderer decides)."""
    pg = browser_context.new_page()
    try:
        for query, want in (
            ("", "/viewer/?fixedDpr=0.5"),
            ("&view_dpr=1.5", "/viewer/?fixedDpr=1.5"),
            ("&view_dpr=auto", "/viewer/"),  # viser's own adaptive resolution
            ("&view_dpr=9", "/viewer/?fixedDpr=0.5"),
            ("&view_dpr=abc", "/viewer/?fixedDpr=0.5"),
        ):
            pg.goto(cotwin_server.gui(f"/?view=off{query}"))
            link = pg.locator("[data-testid=viewer-link]")
            _until(lambda link=link: link.get_attribute("href"), WAIT_S, "the 3D view's link")
            assert link.get_attribute("href") == want, query
            assert pg.locator("[data-testid=viewer]").get_attribute("src") is None  # not loaded
    finally:
        pg.close()


@pytest.mark.parametrize("size", [(820, 1180), (390, 844)], ids=["tablet", "phone"])
def test_layout_fits_small_screens(
    cotwin_server: Any, browser_context: Any, artifacts: Path, size: tuple[int, int]
) -> None:
    pg = browser_context.new_page()
    try:
        pg.set_viewport_size({"width": size[0], "height": size[1]})
        pg.goto(cotwin_server.gui("/?view=off"))
        pg.wait_for_selector("[data-testid=connection][data-state=open]", timeout=WAIT_S * 1e3)
        overflow = pg.evaluate("document.documentElement.scrollWidth - window.innerWidth")
        assert overflow <= 1, f"{overflow} px of horizontal scroll at {size}"
        big = pg.evaluate(
            "parseFloat(getComputedStyle(document.querySelector('[data-testid=fsm-state]'))"
            ".fontSize)"
        )
        assert big >= 40, f"state text {big} px"
        go = pg.locator("[data-testid=btn-go]").bounding_box()
        assert go["height"] >= 48 and go["width"] >= 100  # a finger-sized button
        pg.screenshot(path=str(artifacts / f"e2e_gui_{size[0]}x{size[1]}.png"))
    finally:
        pg.close()
