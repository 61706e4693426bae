"""Safe interaction in a real browser (issue 8): drag the 3D view's hand-guide handle hard →
a reflex trips → the page shows the red fault banner with its cause (and the state FAULT, GO
and REST disabled) → Recover → the robot is usable again.

The drag is a real mouse drag on viser's transform gizmo inside the embedded 3D view: the test
finds the gizmo's xz-plane handle on screen by its colour (drei's PivotControls draws it in a
fixed green, on top of everything: ``depth_test=False``), presses it and pulls it down, so the
viewer sends its capped spring pushes through the command bus until the bit hits the plate
or a joint runs too fast. Screenshot: ``artifacts/e2e_fault_banner.png``.

No wall-clock duration is asserted; every condition is polled with a generous deadline."""

from __future__ import annotations

import io
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sim.operator import DRAG_SPRING_MAX_N
from tests.e2e.conftest import NO_SHADOWS, wait_for_view
from tests.e2e.conftest import until as _until

#: above the deadlines below (the view's canvas, the gizmo, four drags)
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]
SERVER_ENV = NO_SHADOWS  # what is done through the 3D view is tested here, not its shading


#: the gizmo's xz-plane handle (PivotControls' y-axis colour, with its opacity) on screen
PLANE_HANDLE_RGB = (120, 216, 155)
PLANE_HANDLE_TOL = 18


def _text(page: Any, testid: str) -> str:
    return str(page.locator(f"[data-testid={testid}]").inner_text()).strip()


def _find_handle(png: bytes) -> tuple[float, float] | None:
    """Centre (px, in the screenshot) of the gizmo's plane handle, None when not drawn."""
    from PIL import Image

    rgb = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).astype(int)
    mask = np.abs(rgb - np.array(PLANE_HANDLE_RGB)).max(axis=2) <= PLANE_HANDLE_TOL
    ys, xs = np.nonzero(mask)
    if len(xs) < 20:  # a few stray pixels are not the handle
        return None
    # the largest blob: pixels within 15 px of the median
    mx, my = np.median(xs), np.median(ys)
    near = (np.abs(xs - mx) < 15) & (np.abs(ys - my) < 15)
    if near.sum() < 20:
        return None
    return float(xs[near].mean()), float(ys[near].mean())


@pytest.fixture  # closed after its test: its 3D view keeps the renderer busy
def page(cotwin_server: Any, browser_context: Any) -> Any:
    pg = browser_context.new_page()
    errors: list[str] = []
    pg.on("pageerror", lambda exc: errors.append(str(exc)))
    pg.goto(cotwin_server.gui("/"))  # with the embedded 3D view
    pg.wait_for_selector("[data-testid=connection][data-state=open]", timeout=30_000)
    pg.errors = errors
    yield pg
    pg.close()


def _viewer_pushes(srv: Any) -> list[dict[str, Any]]:
    run = srv.api.get("/api/health").json()["run_id"]
    events = srv.api.get(f"/api/runs/{run}/events", params={"limit": 10000}).json()
    return [
        e["data"]
        for e in events
        if e["kind"] == "command"
        and e["data"].get("name") == "push"
        and e["data"].get("source") == "viewer"
    ]


def _drag_hard(page: Any, srv: Any) -> dict[str, Any]:
    """Press the gizmo's plane handle and pull it ~200 px down; hold until a reflex trips.
    A drag that missed the handle (a frame drawn while the robot moved) is tried again."""
    frame_el = page.locator("[data-testid=viewer]")
    want = "/viewer/?fixedDpr=0.5"  # viser proxied by the app; half resolution (SwiftShader)
    _until(lambda: frame_el.get_attribute("src") == want, 20, "the iframe to point at viser")
    wait_for_view(page, srv)
    for _attempt in range(4):
        box = frame_el.bounding_box()
        # page.screenshot with a clip does not wait for the canvas to be "stable"
        spot = _until(
            lambda box=box: _find_handle(page.screenshot(clip=box)),
            120,
            "the 3D view to draw the hand-guide gizmo",
            1.0,
        )
        x, y = box["x"] + spot[0], box["y"] + spot[1]
        page.mouse.move(x, y)
        time.sleep(0.5)  # the gizmo's hover state (it takes the pointer on press)
        page.mouse.down()
        try:
            # 200 px down in 5 moves: the gizmo follows the pointer wherever it is, and each
            # input event waits for a renderer frame (seconds apiece with software WebGL on
            # a loaded machine), so 25 small moves cost a minute for the same pull
            for k in range(1, 6):
                page.mouse.move(x, y + 40 * k)
            try:
                return dict(_until(lambda: srv.state()["fault"], 30, "a reflex", 0.2))
            except AssertionError:
                pass
        finally:
            page.mouse.up()
        time.sleep(2.0)
    raise AssertionError("dragging the 3D view's handle never tripped a reflex")


def test_hard_drag_shows_the_fault_banner_and_recover_clears_it(
    page: Any, cotwin_server: Any, artifacts: Path
) -> None:
    srv = cotwin_server
    assert srv.api.get("/api/health").json()["status"] == "ok"
    banner = page.locator("[data-testid=fault-banner]")
    assert banner.is_hidden()
    assert page.locator("[data-testid=btn-recover]").is_disabled()

    fault = _drag_hard(page, srv)
    cause = fault["cause"]
    assert cause in {"collision", "joint_velocity_limit", "cartesian_speed", "torque_limit",
                     "joint_position_limit", "ft_range"}, fault  # fmt: skip
    # The drag went through the command bus like every other push: recorded, source "viewer".
    pushes = _until(lambda: _viewer_pushes(srv), 10, "the viewer's pushes in the run store")
    assert any(p["ok"] for p in pushes)
    assert all(np.linalg.norm(p["args"]["force"]) <= DRAG_SPRING_MAX_N + 1e-6 for p in pushes)

    # The 3D view has done its part: hide it (the page's own toggle unloads the iframe), so
    # that software WebGL does not hold up the page's telemetry on a loaded machine (there the
    # banner took more than 10 s to show behind a rendering view).
    page.locator("[data-testid=viewer-toggle]").click()
    _until(lambda: page.locator("[data-testid=viewer]").get_attribute("src") is None, 60,
           "the 3D view to unload")  # fmt: skip

    # The red banner with the cause, FAULT in the state, the refused controls disabled.
    _until(banner.is_visible, 30, "the fault banner")
    assert _text(page, "fault-cause").lower() == cause.replace("_", " ")
    assert fault["message"] and fault["message"] in _text(page, "fault-banner")
    color = page.evaluate(
        "getComputedStyle(document.querySelector('[data-testid=fault-banner]')).backgroundColor"
    )
    r, g, b = (int(v) for v in color[color.index("(") + 1 : color.index(")")].split(",")[:3])
    assert r > 180 and g < 110 and b < 110, color  # red
    _until(lambda: _text(page, "fsm-state") == "FAULT", 30, "the state FAULT")
    assert page.locator("[data-testid=btn-go]").is_disabled()
    assert page.locator("[data-testid=btn-rest]").is_disabled()
    assert page.locator("[data-testid=btn-couple]").is_disabled()
    assert page.locator("[data-testid=btn-recover]").is_enabled()
    h = srv.api.get("/api/health").json()
    assert h["status"] == "fault" and h["fault"]["cause"] == cause
    page.screenshot(path=str(artifacts / "e2e_fault_banner.png"))

    # Recover: the banner goes, the controls come back.
    page.locator("[data-testid=btn-recover]").click()
    _until(banner.is_hidden, 10, "the banner to go after Recover")
    _until(lambda: srv.state()["fault"] is None, 10, "the fault to clear")
    _until(lambda: "RECOVER" in _text(page, "button-confirm"), 10, "Recover's answer shown")
    _until(lambda: _text(page, "fsm-state") != "FAULT", 10, "the state to leave FAULT")
    assert page.locator("[data-testid=btn-go]").is_enabled()
    assert page.locator("[data-testid=btn-recover]").is_disabled()
    assert srv.api.get("/api/health").json()["status"] == "ok"

    # Usable again: the hand-guiding pad lifts the robot, and REST is taken (plans home).
    z0 = srv.state()["x"][2]
    btn = page.locator("[data-testid='pad-+z']")
    btn.scroll_into_view_if_needed()
    bb = btn.bounding_box()
    page.mouse.move(bb["x"] + bb["width"] / 2, bb["y"] + bb["height"] / 2)
    page.mouse.down()
    try:
        _until(lambda: srv.state()["x"][2] > z0 + 0.005, 30, "the pad to lift the robot", 0.2)
    finally:
        page.mouse.up()
    assert srv.state()["fault"] is None
    page.locator("[data-testid=btn-rest]").click()
    _until(lambda: "BUTTON_REST" in _text(page, "button-confirm"), 10, "REST accepted")

    def went_home() -> bool:  # S3 may be brief (a short way home): look for the transition
        return any(e["kind"] == "fsm" and "→ S3" in e["message"] for e in srv.state()["events"])

    _until(went_home, 10, "REST → S3", 0.2)
    assert not page.errors, page.errors


def test_estop_button_latches_and_recover_clears(cotwin_server: Any, browser_context: Any) -> None:
    # no 3D view in this tab: the E-stop and its banner are the page's own (the banner beside
    # the 3D view is the test above); software WebGL would make every action here slow
    srv = cotwin_server
    page = browser_context.new_page()
    page.errors = []
    page.on("pageerror", lambda exc: page.errors.append(str(exc)))
    page.goto(srv.gui("/?view=off"))
    page.wait_for_selector("[data-testid=connection][data-state=open]", timeout=30_000)
    try:
        _estop_then_recover(page, srv)
    finally:
        page.close()


def _estop_then_recover(page: Any, srv: Any) -> None:
    if srv.state()["fault"] is not None:  # left latched by a failed test above
        srv.api.post("/api/recover")
    page.locator("[data-testid=btn-estop]").click()
    _until(lambda: page.locator("[data-testid=fault-banner]").is_visible(), 10, "the banner")
    assert _text(page, "fault-cause").lower() == "estop"
    assert srv.state()["fault"]["cause"] == "estop"
    assert "gui" in srv.state()["fault"]["message"]
    page.locator("[data-testid=btn-go]").click(force=True)  # disabled: no command goes out
    assert srv.state()["fsm_state"] == "FAULT"
    page.locator("[data-testid=btn-recover]").click()
    _until(lambda: page.locator("[data-testid=fault-banner]").is_hidden(), 10, "no banner")
    assert srv.api.get("/api/health").json()["status"] == "ok"
    assert not page.errors, page.errors
