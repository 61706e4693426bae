"""Health, service info and the latest state snapshot."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request, Response

from server.api.deps import get_runner
from server.auth import authorise
from server.commands import COMMANDS
from server.errors import ApiError
from server.runner import SimRunner
from server.schemas import HealthResponse, InfoResponse
from server.ws import dumps, telemetry_message

router = APIRouter(prefix="/api", tags=["system"], dependencies=[Depends(authorise("viewer"))])


@router.get("/health", response_model=HealthResponse)
def health(request: Request, runner: SimRunner = Depends(get_runner)) -> dict[str, Any]:
    """Liveness: 200 while the server answers; ``status`` is ``degraded`` if the sim stopped."""
    status = runner.status()
    store = request.app.state.store
    return {
        "status": "ok" if status["running"] and status["error"] is None else "degraded",
        "version": request.app.version,
        "viser_port": request.app.state.viser_port,
        "viewer": request.app.state.viewer is not None,
        "runner": status,
        "ws_clients": len(request.app.state.hub.clients),
        "run_id": store.current_run_id if store is not None else None,
    }


@router.get("/info", response_model=InfoResponse)
def info(request: Request, runner: SimRunner = Depends(get_runner)) -> dict[str, Any]:
    """What a client needs to connect: the 3D view's port, telemetry rate, command names."""
    return {
        "version": request.app.version,
        "viser_port": request.app.state.viser_port,
        "telemetry_hz": request.app.state.hub.telemetry_hz,
        "dt": runner.dt,
        "n_holes": request.app.state.n_holes,
        "commands": sorted(COMMANDS),
    }


@router.get("/state", response_class=Response)
def state(runner: SimRunner = Depends(get_runner)) -> Response:
    """The latest published snapshot (``fsm_state``, ``sim_time_s``, screws, wrenches, ...),
    with the runner's clock and the twin's recent events."""
    frame = runner.latest
    if frame is None:
        raise ApiError(503, [{"loc": [], "msg": "no snapshot yet", "type": "unavailable"}])
    msg = telemetry_message(frame)
    msg["type"] = "state"
    msg["events"] = frame.data.get("events", [])
    return Response(dumps(msg), media_type="application/json")
