"""The simulation clock: pause, resume, single-step, speed, reset."""

from __future__ import annotations

from fastapi import APIRouter, Body, Depends

from server.api.deps import Commands, command_rate_limit, get_commands
from server.api.responses import COMMAND
from server.auth import authorise
from server.schemas import (
    CommandResult,
    EmptyRequest,
    ResetRequest,
    SpeedRequest,
    StepRequest,
)

router = APIRouter(
    prefix="/api/sim",
    tags=["sim"],
    dependencies=[Depends(authorise("operator")), Depends(command_rate_limit)],
    responses=COMMAND,
)


@router.post("/pause", response_model=CommandResult)
async def pause(bus: Commands = Depends(get_commands)) -> CommandResult:
    return await bus.run("pause", EmptyRequest(), source="rest")


@router.post("/resume", response_model=CommandResult)
async def resume(bus: Commands = Depends(get_commands)) -> CommandResult:
    return await bus.run("resume", EmptyRequest(), source="rest")


@router.post("/step", response_model=CommandResult)
async def step(
    body: StepRequest | None = Body(None), bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Pause, then advance ``n`` ticks (default 1)."""
    return await bus.run("step", body or StepRequest(), source="rest")


@router.post("/speed", response_model=CommandResult)
async def speed(body: SpeedRequest, bus: Commands = Depends(get_commands)) -> CommandResult:
    """Real-time factor target: 0.1 … 100, or ``"max"``."""
    return await bus.run("speed", body, source="rest")


@router.post("/reset", response_model=CommandResult)
async def reset(
    body: ResetRequest | None = Body(None), bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Reset the cell (new run record); optional ``seed``."""
    return await bus.run("reset", body or ResetRequest(), source="rest")
