"""GUI benchmark: ``gui_click_to_visible_ms`` (p50, p95), from a click on GO to the first
frame that shows its feedback beside the button, in Debian Chromium (headless, software WebGL
as in the browser tests) with the embedded 3D view shown, against a real ``cotwin serve``.

Measured in the page: the click's ``pointerdown`` event time (``event.timeStamp``, when the
browser got the input) to the ``requestAnimationFrame`` callback after the feedback element
(``button-confirm``) changed: "pending" (the click is seen: ``gui_click_to_visible_ms``) and
the outcome ("refused: no screw detected": GO with no screw, which changes nothing and can be
repeated: ``gui_click_to_outcome_ms``). Three pages in one run, one after the other: the 3D
view shown with the page's render throttle (``frontend/src/viewthrottle.js``) and its
resolution choice (``frontend/src/viewdpr.js``: half resolution on this software renderer),
shown without either (``?throttle=off&view_dpr=auto``: the page as it was before them), and
hidden (``?view=off``).

Skipped (``gui_skipped``) when /usr/bin/chromium or Playwright is missing."""

from __future__ import annotations

import os
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from bench.live import _percentile, _Server

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--no-sandbox", "--disable-gpu", "--enable-unsafe-swiftshader", "--no-first-run",
        "--disable-background-networking", "--disable-component-update"]  # fmt: skip

_PROBE = """() => {
  window.__clk = [];
  const el = document.querySelector('[data-testid=button-confirm]');
  document.querySelector('[data-testid=btn-go]').addEventListener('pointerdown', (e) => {
    window.__cur = {t0: e.timeStamp, pending: null, outcome: null};
  }, {capture: true});
  new MutationObserver(() => {
    const c = window.__cur;
    const o = el.dataset.outcome;
    if (!c) return;
    requestAnimationFrame(() => {
      const dt = performance.now() - c.t0;
      if (o === 'pending' && c.pending === null) c.pending = dt;
      if ((o === 'refused' || o === 'done') && c.outcome === null) {
        c.outcome = dt;
        window.__clk.push(c);
        window.__cur = null;
      }
    });
  }).observe(el, {attributes: true, childList: true, characterData: true, subtree: true});
}"""


#: the most wall time spent clicking on one page [s] (a software-rendered view is slow)
PAGE_BUDGET_S = 150.0


def _wait(cond: Any, timeout: float, every: float = 0.1) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(every)
    return False


def _log(text: str) -> None:
    print(f"bench.gui: {text}", file=sys.stderr, flush=True)


def _clicks(ctx: Any, url: str, n: int, view: bool) -> tuple[list[float], list[float]]:
    page = ctx.new_page()
    _log(f"opening {url.split('#')[0]}")
    try:
        page.goto(url, timeout=180_000)
        page.wait_for_selector("[data-testid=connection][data-state=open]", timeout=120_000)
        if view:
            page.frame_locator("[data-testid=viewer]").locator("canvas").first.wait_for(
                timeout=240_000
            )
            time.sleep(5.0)  # the scene streams in and draws
        page.evaluate(_PROBE)
        box = page.locator("[data-testid=btn-go]").bounding_box(timeout=60_000)
        x, y = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        _log(f"page ready, {n} clicks")
        end = time.monotonic() + PAGE_BUDGET_S
        for k in range(n):
            if time.monotonic() > end:
                _log(f"time budget spent after {k} clicks")
                break
            page.mouse.click(x, y)  # a plain click where GO is (no actionability waits)
            _wait(lambda k=k: page.evaluate("window.__clk.length") > k, 20.0)
            time.sleep(0.4)
        got = page.evaluate("window.__clk")
    finally:
        page.close()
    pending = [float(c["pending"]) for c in got if c["pending"] is not None]
    outcome = [float(c["outcome"]) for c in got if c["outcome"] is not None]
    return pending, outcome


def _figures(xs: list[float]) -> dict[str, float]:
    return {"p50": statistics.median(xs) if xs else float("nan"), "p95": _percentile(xs, 95),
            "n": float(len(xs))}  # fmt: skip


def run_gui_bench(clicks: int = 12) -> dict[str, Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        return {"gui_skipped": "playwright is not installed"}
    if not os.access(CHROMIUM, os.X_OK):
        return {"gui_skipped": f"{CHROMIUM} is missing"}
    with tempfile.TemporaryDirectory(prefix="cotwin-gui-bench-") as tmp:
        srv = _Server(Path(tmp))
        try:
            srv.wait_ready()
            base = f"{srv.url}/"
            frag = f"#token={srv.token}"
            out: dict[str, Any] = {}
            with sync_playwright() as p:
                browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
                try:
                    ctx = browser.new_context(viewport={"width": 1440, "height": 900})
                    for key, query, view in (
                        ("", "", True),
                        ("_no_throttle", "?throttle=off&view_dpr=auto", True),
                        ("_view_hidden", "?view=off", False),
                    ):
                        pending, outcome = _clicks(ctx, base + query + frag, clicks, view)
                        out[f"gui_click_to_visible_ms{key}"] = _figures(pending)
                        out[f"gui_click_to_outcome_ms{key}"] = _figures(outcome)
                finally:
                    browser.close()
            out["gui_clicks"] = float(clicks)
            return out
        finally:
            srv.stop()


if __name__ == "__main__":
    import json

    print(json.dumps(run_gui_bench(), indent=2))
