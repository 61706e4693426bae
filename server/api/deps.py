"""Shared route dependencies: the app's runner, command bus and store."""

from __future__ import annotations

from typing import Annotated

from fastapi import Header, Request
from pydantic import BaseModel

from server.bus import CommandBus
from server.ratelimit import bearer, client_key
from server.runner import SimRunner
from server.schemas import CMD_ID_RULES, CommandResult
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


#: the REST header of a command's ``cmd_id`` (``server.outcomes``)
CMD_ID_HEADER = "X-Cotwin-Cmd-Id"


class Commands:
    """The command bus bound to one request's ``cmd_id`` (its ``X-Cotwin-Cmd-Id`` header)."""

    def __init__(self, bus: CommandBus, cmd_id: str | None) -> None:
        self.bus = bus
        self.cmd_id = cmd_id

    async def run(self, name: str, args: BaseModel, source: str = "rest") -> CommandResult:
        return await self.bus.run(name, args, source=source, cmd_id=self.cmd_id)


def get_commands(
    request: Request,
    cmd_id: Annotated[
        str | None,
        Header(
            alias=CMD_ID_HEADER,
            **CMD_ID_RULES,
            description="the command's idempotency key: a repeat is not run again, it gets the"
            " recorded outcome (GET /api/commands/{cmd_id})",
        ),
    ] = None,
) -> Commands:
    """Route dependency of every REST command: the bus, with the request's ``cmd_id``."""
    return Commands(get_bus(request), cmd_id)
