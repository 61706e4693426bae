"""Access control in a real browser: the token dialog, the viewer role refused an action with a
clear message, and taking over control from another operator (who is told)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import pytest

pytestmark = [pytest.mark.e2e]

WAIT_S = 60.0  # generous deadline for a condition (never a bound on how fast it happened)


def _until(cond: Callable[[], Any], what: str) -> Any:
    end = time.monotonic() + WAIT_S
    while time.monotonic() < end:
        if out := cond():
            return out
        time.sleep(0.1)
    raise AssertionError(f"timed out after {WAIT_S:.0f} s waiting for {what}")


def _text(page: Any, testid: str) -> str:
    return str(page.locator(f"[data-testid={testid}]").inner_text())


def test_token_dialog_then_viewer_role_is_refused_actions(
    cotwin_server: Any, browser_context: Any
) -> None:
    from tests.e2e.conftest import VIEWER_TOKEN

    page = browser_context.new_page()
    try:
        page.goto(cotwin_server.url + "/?view=off")  # no token: the page asks for one
        dialog = page.locator("[data-testid=token-dialog]")
        dialog.wait_for(state="visible", timeout=WAIT_S * 1e3)
        page.fill("[data-testid=token-input]", "not-the-token-at-all")
        page.click("[data-testid=token-submit]")
        # refused by the server: asked again, with its reason
        _until(lambda: "401" in _text(page, "token-message"), "the refusal in the dialog")
        page.fill("[data-testid=token-input]", VIEWER_TOKEN)
        page.click("[data-testid=token-submit]")
        page.wait_for_selector("[data-testid=connection][data-state=open]", timeout=WAIT_S * 1e3)
        assert _text(page, "role") == "viewer"
        assert "#token" not in page.url
        page.click("[data-testid=btn-go]")
        _until(lambda: "refused" in _text(page, "button-confirm"), "GO refused")
        assert "needs the operator role" in _text(page, "button-confirm")
        assert page.locator("[data-testid=take-control]").is_hidden()
    finally:
        page.close()


def test_take_control_from_another_operator(cotwin_server: Any, browser_context: Any) -> None:
    api = cotwin_server.api  # the test's own client id (E2E_CLIENT)
    page = browser_context.new_page()
    try:
        page.goto(cotwin_server.gui("/?view=off"))
        # this tab is another operator: its own client id, kept by the tab across the reload
        page.evaluate("sessionStorage.setItem('cotwin-client', 'second-tab')")
        page.reload()
        assert api.post("/api/control/take").status_code == 200  # another operator has it
        page.wait_for_selector("[data-testid=connection][data-state=open]", timeout=WAIT_S * 1e3)
        assert _text(page, "role") == "operator"
        _until(lambda: "e2e-operator" in _text(page, "control-owner"), "the owner shown")
        page.click("[data-testid=btn-rest]")
        _until(lambda: "control held by" in _text(page, "button-confirm"), "REST refused: 409")
        take = page.locator("[data-testid=take-control]")
        assert take.is_visible()
        take.click()
        _until(lambda: _text(page, "control-owner") == "control: you", "control taken")
        _until(lambda: take.is_hidden(), "the button to go")
        assert api.get("/api/control").json()["owner"] == "second-tab"
        r = api.post("/api/buttons/rest")
        assert r.status_code == 409 and "second-tab" in r.json()["detail"][0]["msg"]
        _until(lambda: "taken over by second-tab" in _text(page, "event-log"), "the control event")
    finally:
        page.close()
        api.post("/api/control/take")
