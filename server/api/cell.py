"""The operator's actions on the cell: GO/REST buttons, placing screws, pushing the robot, the
emergency stop and the recover from a reflex."""

from __future__ import annotations

from fastapi import APIRouter, Body, Depends

from server.api.deps import Commands, command_rate_limit, get_commands
from server.api.responses import COMMAND
from server.auth import authorise
from server.schemas import (
    ButtonRequest,
    CommandResult,
    CoupleRequest,
    EmptyRequest,
    EstopRequest,
    HumanForceRequest,
    PlaceScrewRequest,
)

router = APIRouter(
    prefix="/api",
    tags=["cell"],
    dependencies=[Depends(authorise("operator")), Depends(command_rate_limit)],
    responses=COMMAND,
)


@router.post("/buttons/go", response_model=CommandResult)
async def press_go(
    body: ButtonRequest | None = Body(None), bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Press GO (the paper's BUTTON_GO): start the next screw (S1) or insert it (S2)."""
    return await bus.run("go", body or ButtonRequest(), source="rest")


@router.post("/buttons/rest", response_model=CommandResult)
async def press_rest(
    body: ButtonRequest | None = Body(None), bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Press REST (BUTTON_REST): send the robot to its rest pose (S3)."""
    return await bus.run("rest", body or ButtonRequest(), source="rest")


@router.post("/screws", response_model=CommandResult)
async def place_screw(
    body: PlaceScrewRequest, bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Place a screw, hand-mated, in hole ``hole`` or at table point (``x``, ``y``) [m]; the
    simulated operator holds it until the vision detects it. ``result`` is the screw's id."""
    return await bus.run("place_screw", body, source="rest")


@router.post("/human/couple", response_model=CommandResult)
async def human_couple(body: CoupleRequest, bus: Commands = Depends(get_commands)) -> CommandResult:
    """The simulated operator couples the bit with the screw by touch (paper, step 4)."""
    return await bus.run("couple", body, source="rest")


@router.post("/human/force", response_model=CommandResult)
async def human_force(
    body: HumanForceRequest, bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Apply a human wrench (N, N·m, base frame) at the flange or on the tool for a while."""
    return await bus.run("push", body, source="rest")


@router.post("/estop", response_model=CommandResult)
async def estop(
    body: EstopRequest | None = Body(None), bus: Commands = Depends(get_commands)
) -> CommandResult:
    """Emergency stop: trips the ``estop`` reflex at once (drill off, arm braked, FSM
    ``FAULT``) until ``POST /api/recover``. Pressing it while stopped keeps the first cause."""
    return await bus.run("estop", body or EstopRequest(), source="rest")


@router.post("/recover", response_model=CommandResult)
async def recover(bus: Commands = Depends(get_commands)) -> CommandResult:
    """Clear a latched reflex (``fault`` in ``/api/state``): the robot resumes from where it
    stopped, the FSM waits in IDLE. 409 when nothing is latched."""
    return await bus.run("recover", EmptyRequest(), source="rest")
