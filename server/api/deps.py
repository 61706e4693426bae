"""Shared route dependencies: the app's runner, command bus and store."""

from __future__ import annotations

from fastapi import Request

from server.bus import CommandBus
from server.ratelimit import bearer, client_key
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


def command_rate_limit(request: Request) -> None:
    """Route dependency of every REST command: one token from the caller's bucket (429)."""
    peer = request.client.host if request.client is not None else None
    get_bus(request).admit(client_key(bearer(request.headers.get("authorization")), peer))
