"""``GET /api/commands/{cmd_id}``: what became of the command sent with that ``cmd_id``
(:mod:`server.outcomes`): a page asks it after a reconnect for each command it had in flight."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Path

from server import errors
from server.api.deps import get_bus
from server.api.responses import responses
from server.auth import authorise
from server.bus import CommandBus
from server.outcomes import CommandOutcome
from server.schemas import CMD_ID_RULES

router = APIRouter(prefix="/api/commands", tags=["cell"], responses=responses(401, 403, 500))


@router.get(
    "/{cmd_id}",
    response_model=CommandOutcome,
    dependencies=[Depends(authorise("viewer"))],
    responses=responses(404, 422),
)
def command_outcome(
    cmd_id: Annotated[
        str,
        Path(**CMD_ID_RULES, description="the id the command was sent with"),
    ],
    bus: CommandBus = Depends(get_bus),
) -> CommandOutcome:  # fmt: skip
    """The outcome of the command sent with ``cmd_id``: ``pending``, ``queued``, ``accepted``,
    ``refused`` (``http_status``, ``detail``), ``ignored`` by the FSM (``reason``,
    ``event_seq`` of the twin's ``ignored`` event) or ``error``; 404 when this server (nor the
    previous one, from the run store) has no record of it: it never arrived, or is too old
    (the last 256 are kept)."""
    out = bus.outcomes.get(cmd_id)
    if out is None:
        raise errors.error(404, f"no command with cmd_id {cmd_id!r}", "not_found", ["cmd_id"])
    return out
