"""``/docs`` in a real browser with every request off this machine refused: Swagger UI comes from
the local swagger-ui-dist and lists the API's operations (it used to load from a CDN and stay
blank without internet)."""

from __future__ import annotations

from pathlib import Path
from typing import Any
from urllib.parse import urlparse

import pytest

pytestmark = [pytest.mark.e2e]


def test_docs_render_their_operations_offline(
    cotwin_server: Any, browser_context: Any, artifacts: Path
) -> None:
    page = browser_context.new_page()
    outside: list[str] = []

    def only_local(route: Any) -> None:
        host = urlparse(route.request.url).hostname
        if host in ("127.0.0.1", "localhost"):
            route.continue_()
        else:
            outside.append(route.request.url)
            route.abort()

    page.route("**/*", only_local)
    try:
        page.goto(f"{cotwin_server.url}/docs")
        page.wait_for_selector(".opblock", timeout=60_000)  # generous: a loaded machine
        ops = page.locator(".opblock-summary-path").all_inner_texts()
        assert "/api/recover" in ops and "/api/buttons/go" in ops and "/api/state" in ops
        page.screenshot(path=str(artifacts / "e2e_docs_offline.png"))
    finally:
        page.close()
    assert outside == []  # nothing was asked of the internet
