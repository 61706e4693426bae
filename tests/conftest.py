"""The whole suite's one hook: how ``make test`` shares the tests between its two pytest-xdist
workers (``--dist loadgroup``).

A test module is one group, so that its module-scoped fixtures (a Twin, a server, a pool of
scenario runs) are built once, on one worker; the browser tests (tests/e2e) are one group
together, so that one worker runs them one after the other with its one Chromium (two browsers
with software WebGL side by side would starve both) while the other runs the rest."""

from __future__ import annotations

from pathlib import Path

import pytest

E2E = Path(__file__).parent / "e2e"


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    for item in items:
        group = "browser" if E2E in Path(item.path).parents else item.nodeid.split("::")[0]
        item.add_marker(pytest.mark.xdist_group(group))
