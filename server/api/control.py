"""The control owner: who may act now, and the explicit take-over (``server.control``)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request

from server.api.deps import command_rate_limit
from server.api.responses import COMMAND, responses
from server.auth import authorise

router = APIRouter(prefix="/api/control", tags=["control"], responses=responses(401, 403, 500))


@router.get("", dependencies=[Depends(authorise("viewer"))])
def get_control(request: Request) -> dict[str, Any]:
    """``{owner, since}``: the client id holding control (None: free) and since when (wall
    clock, s). The caller's own client id is its ``X-Cotwin-Client`` header."""
    out: dict[str, Any] = request.app.state.control.state()
    return out


@router.post(
    "/take",
    dependencies=[Depends(authorise("operator", claim=False)), Depends(command_rate_limit)],
    responses=COMMAND,
)
def take_control(request: Request) -> dict[str, Any]:
    """Take control for the caller's client id (``X-Cotwin-Client``); the previous owner's
    commands get 409 from now on, and every client sees a ``control`` event."""
    change: dict[str, Any] = request.app.state.control.take(request.state.client)
    return {"owner": change["owner"], "previous": change["previous"], "since": change["t_wall"]}
