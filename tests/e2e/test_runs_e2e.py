"""The Runs page in a real browser (issue 12): start a sweep from the form, watch it finish in
the list and the sweep table, open a run (recorded forces plotted, summary), compare two runs
on one plot, replay one in the 3D view and move its time slider; a bad key in the form is
refused with its name beside the form."""

from __future__ import annotations

import base64
import time
from pathlib import Path
from typing import Any

import pytest

from tests.e2e.conftest import NO_SHADOWS

pytestmark = [pytest.mark.e2e, pytest.mark.timeout(900)]
SERVER_ENV = NO_SHADOWS  # what is done through the 3D view is tested here, not its shading


def test_a_sweep_from_the_runs_page_then_open_and_compare(
    cotwin_server: Any, browser_context: Any, artifacts: Path
) -> None:
    from playwright.sync_api import expect

    page = browser_context.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    try:
        page.goto(cotwin_server.gui("/runs"))
        tid = page.get_by_test_id
        expect(page.locator("[data-testid=f-scenario] option")).to_have_count(5)
        # a refused spec: the reason, naming the key, beside the form
        tid("f-scenario").select_option("insert")
        tid("f-overrides").fill("nokey=1")
        tid("btn-run").click()
        result = tid("form-result")
        expect(result).to_contain_text("refused")
        assert "overrides.nokey" in result.inner_text()
        # a sweep: insert × two K_f z (S2 alone, short tail)
        tid("f-overrides").fill("tail_s=0.3")
        tid("f-grid").fill("kf_z=0.001,0.003")
        tid("f-tags").fill("e2e")
        tid("btn-sweep").click()
        expect(result).to_contain_text("sweep")
        assert "2 runs" in result.inner_text()
        expect(tid("sweep-progress")).to_contain_text("done:", timeout=600_000)
        rows = cotwin_server.api.get("/api/runs", params={"tag": "e2e"}).json()
        assert [r["status"] for r in rows] == ["done", "done"]
        ids = sorted(r["id"] for r in rows)
        sweep_text = tid("sweep-table").inner_text()
        assert '"kf_z":0.001' in sweep_text and '"kf_z":0.003' in sweep_text
        # open one: its recorded forces are plotted, its summary shown
        page.wait_for_selector(f"[data-testid=open-{ids[0]}]")
        tid(f"open-{ids[0]}").click()
        page.wait_for_selector("[data-testid=run-plot] canvas")
        assert '"screw_seated": true' in tid("run-summary").inner_text()
        # compare both on one plot
        tid(f"pick-{ids[0]}").check()
        tid(f"pick-{ids[1]}").check()
        tid("btn-compare").click()
        page.wait_for_selector("[data-testid=compare-plot] canvas")
        legend = tid("compare-panel").inner_text()
        assert f"run {ids[0]}" in legend and f"run {ids[1]}" in legend
        page.screenshot(path=str(artifacts / "e2e_runs_page.png"), full_page=True)
        # replay one in 3D: viser's page through the proxy, its time slider moves the replay
        tid("btn-replay").click()
        expect(tid("replay-state")).to_contain_text("samples")
        # this Chromium renders WebGL in software: the view at half resolution (viewdpr.js)
        assert tid("replay-frame").get_attribute("src") == f"/replay/?run={ids[0]}&fixedDpr=0.5"
        frame = page.frame_locator("[data-testid=replay-frame]")
        expect(frame.get_by_text(f"Replay of run {ids[0]}")).to_be_visible(timeout=120_000)
        slider = frame.get_by_role("slider").first
        expect(slider).to_be_visible()
        assert cotwin_server.api.get("/api/replay").json()["t"] == 0.0
        slider.press("End")  # the keyboard moves a slider as a drag does: to the last sample
        deadline = time.monotonic() + 60
        while cotwin_server.api.get("/api/replay").json()["t"] == 0.0:
            assert time.monotonic() < deadline, "the slider never moved the replay"
            time.sleep(0.2)
        st = cotwin_server.api.get("/api/replay").json()
        assert st["run_id"] == ids[0] and st["t"] == pytest.approx(st["duration_s"], abs=0.01)
        # one compositor frame of the page as shown (a full-page screenshot resizes the
        # viewport, and the software-rendered replay view draws again at the new size)
        shot = browser_context.new_cdp_session(page).send(
            "Page.captureScreenshot", {"format": "png"}
        )
        (artifacts / "e2e_replay.png").write_bytes(base64.b64decode(shot["data"]))
    finally:
        page.close()
    assert errors == []
