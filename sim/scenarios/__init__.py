"""Headless scenarios: each drives the twin as fast as the CPU allows and returns a JSON summary.

``REGISTRY`` maps the CLI name (``cotwin run NAME``) to ``module:function``; modules are imported
lazily so a scenario's dependencies load only when it runs. Every function takes
``(overrides: dict[str, str], seed: int)`` and returns a JSON-safe dict.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from typing import Any

REGISTRY: dict[str, str] = {
    "screw-physics": "sim.scenarios.screw_physics:run",
    "controller-check": "sim.scenarios.controller_check:run",
    "insert": "sim.scenarios.insert:run",
    "two-screws": "sim.scenarios.two_screws:run",
    "abuse": "sim.scenarios.abuse:run",
}

Scenario = Callable[..., dict[str, Any]]


def load(name: str) -> Scenario:
    if name not in REGISTRY:
        raise KeyError(f"unknown scenario {name!r}; choose one of: {', '.join(sorted(REGISTRY))}")
    module, func = REGISTRY[name].split(":")
    return getattr(importlib.import_module(module), func)  # type: ignore[no-any-return]


def list_keys(name: str) -> list[str] | None:
    """The ``--set`` keys of a scenario that takes its own (a ``list_keys()`` in its module),
    else None: the scenario takes the cell config's keys."""
    module = importlib.import_module(REGISTRY[name].split(":")[0])
    fn = getattr(module, "list_keys", None)
    return None if fn is None else list(fn())


def own_keys(name: str) -> dict[str, type]:
    """The keys a scenario reads itself before the cell config sees the rest (its module's
    ``OWN_KEYS``), with their types; ``controller`` is always one."""
    module = importlib.import_module(REGISTRY[name].split(":")[0])
    return dict(getattr(module, "OWN_KEYS", {}))
