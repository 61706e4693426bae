"""Controller gains: read them, change some of them (the twin validates)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Body, Depends

from server.api.deps import Commands, command_rate_limit, get_bus, get_commands
from server.api.responses import COMMAND, READ
from server.auth import authorise
from server.bus import CommandBus
from server.commands import GainChanges
from server.schemas import CommandResult, EmptyRequest

router = APIRouter(prefix="/api/config", tags=["config"])


@router.get("/gains", dependencies=[Depends(authorise("viewer"))], responses=READ)
async def get_gains(bus: CommandBus = Depends(get_bus)) -> Any:
    """The controller's current gains (K_d, D_d, K_f, K_f1 … K_f4, as the twin names them)."""
    out = await bus.run("get_gains", EmptyRequest(), source="rest")
    return out.result


@router.patch(
    "/gains",
    response_model=CommandResult,
    dependencies=[Depends(authorise("operator")), Depends(command_rate_limit)],
    responses=COMMAND,
)
async def patch_gains(
    body: dict[str, Any] = Body(
        ...,
        min_length=1,
        examples=[{"K_f": {"z": 0.003}}, {"impedance": {"K_trans": 800}}, {"kf_z": 0.002}],
    ),
    bus: Commands = Depends(get_commands),
) -> CommandResult:
    """Change some gains; the body holds only the fields to change. ``result`` is the twin's
    answer (the gains now in force)."""
    return await bus.run("set_gains", GainChanges.model_validate(body), source="rest")
