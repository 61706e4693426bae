"""Health (open: no token, nothing secret), service info and the latest state snapshot."""

from __future__ import annotations

import json
import math
from typing import Any

from fastapi import APIRouter, Depends, Request, Response

from server.api.deps import get_runner
from server.api.responses import responses
from server.auth import authorise
from server.commands import COMMANDS
from server.errors import ApiError
from server.runner import Frame, SimRunner
from server.schemas import HealthResponse, InfoResponse
from server.ws import dumps, telemetry_message

# 401/403 are added per route by server.auth.document_refusals (health is open)
router = APIRouter(prefix="/api", tags=["system"], responses=responses(413, 422, 500, 503, 504))
_VIEWER = [Depends(authorise("viewer"))]


@router.get("/health", response_model=HealthResponse)
def health(request: Request, runner: SimRunner = Depends(get_runner)) -> dict[str, Any]:
    """Liveness: 200 while the server answers. ``status``: ``ok``; ``fault`` while a reflex is
    latched (``fault`` gives its cause and message; ``POST /api/recover`` clears it);
    ``degraded`` if the simulation thread stopped."""
    status = runner.status()
    store = request.app.state.store
    fault = latched_fault(runner.latest)
    if not status["running"] or status["error"] is not None:
        verdict = "degraded"
    else:
        verdict = "fault" if fault is not None else "ok"
    return {
        "status": verdict,
        "fault": fault,
        "version": request.app.version,
        "viser_port": request.app.state.viser_port,
        "viewer": request.app.state.viewer is not None,
        "runner": status,
        "ws_clients": len(request.app.state.hub.clients),
        "run_id": store.current_run_id if store is not None else None,
        "store": store.stats() if store is not None else None,
    }


def latched_fault(frame: Frame | None) -> dict[str, Any] | None:
    """The latched reflex of the latest frame as ``{cause, message, t, values}`` (None: none).
    The twin gives a dict; a bare string (another twin) is taken as the cause."""
    fault = None if frame is None else frame.data.get("fault")
    if not fault:
        return None
    if isinstance(fault, dict):
        cause = fault.get("cause") or "fault"
        t = fault.get("t")
        values = fault.get("values")
        return {
            "cause": str(cause),
            "message": str(fault.get("message") or cause),
            "t": float(t) if isinstance(t, int | float) and math.isfinite(t) else None,
            # JSON-safe (a non-finite reading becomes null)
            "values": json.loads(dumps(values)) if isinstance(values, dict) else {},
        }
    return {"cause": str(fault), "message": str(fault), "t": None, "values": {}}


@router.get("/info", response_model=InfoResponse, dependencies=_VIEWER)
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


@router.get("/state", response_class=Response, dependencies=_VIEWER)
def state(request: Request, runner: SimRunner = Depends(get_runner)) -> Response:
    """The latest published snapshot (``fsm_state``, ``sim_time_s``, screws, wrenches, ...),
    with the runner's clock and the twin's recent events."""
    frame = runner.latest
    if frame is None:
        raise ApiError(503, [{"loc": [], "msg": "no snapshot yet", "type": "unavailable"}])
    msg = telemetry_message(frame)
    msg["type"] = "state"
    msg["events"] = frame.data.get("events", [])
    msg["control"] = request.app.state.control.state()
    return Response(dumps(msg), media_type="application/json")
