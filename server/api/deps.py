"""Shared route dependencies: the app's runner, command bus and store."""

from __future__ import annotations

from fastapi import Request

from server.bus import CommandBus
from server.runner import SimRunner
from server.store import RunStore


def get_runner(request: Request) -> SimRunner:
    runner: SimRunner = request.app.state.runner
    return runner


def get_bus(request: Request) -> CommandBus:
    bus: CommandBus = request.app.state.bus
    return bus


def get_store(request: Request) -> RunStore | None:
    store: RunStore | None = request.app.state.store
    return store
