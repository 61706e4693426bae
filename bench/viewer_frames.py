"""3D-view benchmark: ``viewer_frames_per_s`` {shadows, no_shadows}, the frames per second the
live 3D view (viser, proxied at ``/viewer/``, at half resolution: ``?fixedDpr=0.5``) gets in
Debian Chromium with software WebGL (SwiftShader, as in the browser tests: no GPU), with the
server's default lights casting shadows and without them (``COTWIN_VIEWER_SHADOWS=0``).

Measured in the page: ``requestAnimationFrame`` callbacks over ``WINDOWS`` windows of
``WINDOW_S`` seconds each, after the scene has streamed in (the view renders on demand, at
every pose update of the running twin; a frame drawn in software blocks the page's thread, so
the callback count is the count of frames drawn). Figure: the median window, frames/s, each
window's figure beside it (``windows``). One server and one browser per setting, one after the
other. Skipped (``viewer_frames_skipped``) when /usr/bin/chromium or Playwright is missing."""

from __future__ import annotations

import contextlib
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.gui import ARGS, CHROMIUM
from bench.live import _Server

WINDOWS = 3
WINDOW_S = 5.0
SETTLE_S = 8.0  # after the first canvas: the scene streams in and draws

_COUNT = """(ms) => new Promise((done) => {
  let n = 0;
  const t0 = performance.now();
  const tick = () => { n++; if (performance.now() - t0 < ms) requestAnimationFrame(tick);
                       else done(n / ((performance.now() - t0) / 1000)); };
  requestAnimationFrame(tick);
})"""


def _frames_per_s(shadows: bool) -> list[float]:
    from playwright.sync_api import sync_playwright

    with tempfile.TemporaryDirectory(prefix="cotwin-view-bench-") as tmp:
        srv = _Server(Path(tmp), {"COTWIN_VIEWER_SHADOWS": "1" if shadows else "0"})
        try:
            srv.wait_ready()
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
                try:
                    page = browser.new_page(viewport={"width": 1440, "height": 900})
                    page.goto(f"{srv.url}/viewer/?fixedDpr=0.5&token={srv.token}")
                    page.locator("canvas").first.wait_for(timeout=240_000)
                    time.sleep(SETTLE_S)
                    return [float(page.evaluate(_COUNT, WINDOW_S * 1e3)) for _ in range(WINDOWS)]
                finally:
                    browser.close()
        finally:
            with contextlib.suppress(Exception):
                srv.stop()


def run_viewer_frames_bench() -> dict[str, Any]:
    try:
        import playwright.sync_api  # noqa: F401
    except ImportError:
        return {"viewer_frames_skipped": "playwright is not installed"}
    if not os.access(CHROMIUM, os.X_OK):
        return {"viewer_frames_skipped": f"{CHROMIUM} is missing"}
    out: dict[str, Any] = {}
    for key, shadows in (("shadows", True), ("no_shadows", False)):
        w = _frames_per_s(shadows)
        out[key] = {"median": statistics.median(w), "windows": w}
    return {"viewer_frames_per_s": out}


if __name__ == "__main__":
    import json

    print(json.dumps(run_viewer_frames_bench(), indent=2))
