"""The embedded 3D view in a real browser against a real server: viser's view, proxied by the
app behind its access control, draws the cell; the page's toggle unloads and reloads it.
Screenshots: artifacts/e2e_viser.png (the view), artifacts/e2e_gui.png (the page with it).

A module of its own, so that no other live page is open beside it: this Chromium draws WebGL in
software, and a second page taking telemetry in the same browser slowed this test from 28 s to
47 s here. No test asserts how fast anything happened: each condition is polled with a
generous deadline (``WAIT_S``)."""

from __future__ import annotations

import base64
import io
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.conftest import until as _until
from tests.e2e.conftest import wait_for_view

WAIT_S = 60.0  # generous deadline for a condition (never a bound on how fast it happened)

pytestmark = [pytest.mark.e2e]


def _canvas_is_drawn(png: bytes) -> bool:
    """The lower half of the view (the table, its legs and the floor grid; the upper corners
    hold viser's notices, HTML over the canvas) has the contrast of the drawn cell: ~50 grey
    levels of standard deviation once drawn, ~10 while the scene still fades in, 0 blank."""
    from PIL import Image, ImageStat

    img = Image.open(io.BytesIO(png)).convert("L")
    lower = img.crop((0, img.height // 2, img.width, img.height))
    return max(ImageStat.Stat(lower).stddev) > 25.0


@pytest.mark.timeout(900)  # above the deadlines below; software WebGL on a loaded machine is slow
def test_the_3d_view_renders(cotwin_server: Any, browser_context: Any, artifacts: Path) -> None:
    """The page embeds viser's view, which draws the cell; the toggle unloads and reloads it.
    This Chromium renders WebGL in software (SwiftShader), so the page loads the view at half
    resolution (viser's ``fixedDpr``, frontend/src/viewdpr.js).

    Software WebGL shares the renderer's main thread with the page, and on a loaded machine a
    frame can take seconds: the test polls for a drawn frame with a long deadline and grabs it
    with CDP's ``Page.captureScreenshot`` (one compositor frame, no waiting for the canvas to
    be "stable" between two animation frames as an element screenshot does; a full-page
    screenshot resizes the viewport, and the view draws again at the new size)."""
    page = browser_context.new_page()
    try:
        page.goto(cotwin_server.gui("/"), timeout=3 * WAIT_S * 1e3)
        frame_el = page.locator("[data-testid=viewer]")
        # viser proxied by the app, behind its access control, at half resolution
        want = "/viewer/?fixedDpr=0.5"
        _until(
            lambda: frame_el.get_attribute("src") == want, WAIT_S, "the iframe to point at viser"
        )
        frame = page.frame_locator("[data-testid=viewer]")
        wait_for_view(page, cotwin_server)
        cdp = browser_context.new_cdp_session(page)
        shot = b""

        def drawn() -> bool:
            nonlocal shot
            box = frame_el.bounding_box(timeout=WAIT_S * 1e3)
            if not box or box["width"] < 10 or box["height"] < 10:
                return False
            r = cdp.send("Page.captureScreenshot", {"format": "png", "clip": {**box, "scale": 1}})
            shot = base64.b64decode(r["data"])
            return _canvas_is_drawn(shot)

        _until(drawn, 5 * WAIT_S, "the embedded 3D view to draw the cell", 1.0)
        (artifacts / "e2e_viser.png").write_bytes(shot)
        assert "swiftshader" in page.evaluate("window.__cotwinViewDpr.renderer").lower()
        # viser took it: its WebGL canvas (the one with a backing store; an empty 2D overlay
        # is the other) has half a pixel per CSS pixel (devicePixelRatio is 1 here)
        ratios = frame.locator("canvas").evaluate_all(
            "cs => cs.filter(c => c.width > 0).map(c => c.width / c.clientWidth)"
        )
        assert ratios and all(r == pytest.approx(0.5, abs=0.01) for r in ratios), ratios
        whole = cdp.send("Page.captureScreenshot", {"format": "png"})  # the page as shown
        (artifacts / "e2e_gui.png").write_bytes(base64.b64decode(whole["data"]))
        # Hidden on demand (the iframe is unloaded), shown again.
        toggle = page.locator("[data-testid=viewer-toggle]")
        toggle.click(timeout=2 * WAIT_S * 1e3)
        _until(lambda: frame_el.get_attribute("src") is None, WAIT_S, "the 3D view to unload")
        toggle.click(timeout=2 * WAIT_S * 1e3)
        _until(lambda: frame_el.get_attribute("src") == want, WAIT_S, "the 3D view to reload")
        assert cotwin_server.api.get("/api/health").json()["viewer"] is True
    finally:
        page.close()
