"""Recording the live twin: ``GET /api/recording``, ``POST /api/recording/start``,
``POST /api/recording/stop`` (:mod:`server.live_recording`). The recording is a run of
scenario ``live-recording`` (``GET /api/runs/{id}``, its exports)."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, Depends, Request
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import command_rate_limit
from server.api.responses import STORE, responses
from server.auth import authorise
from server.errors import ApiError
from server.live_recording import LiveRecording, RecordingConflict

router = APIRouter(prefix="/api/recording", tags=["runs"])
_OPERATOR = [Depends(authorise("operator", claim=False)), Depends(command_rate_limit)]


class RecordingStart(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)

    rate_hz: float = Field(100.0, ge=1.0, le=1000.0, description="samples per second of sim time")
    tags: list[str] = Field(default_factory=list, max_length=16)


class RecordingStatus(BaseModel):
    active: bool
    id: int | None
    rate_hz: float | None
    samples: int
    ended: str | None
    since: float | None


def _live(request: Request) -> LiveRecording:
    rec: LiveRecording | None = getattr(request.app.state, "live_recording", None)
    if rec is None:
        raise ApiError(404, [{"loc": [], "msg": "the run store is disabled", "type": "not_found"}])
    return rec


def _conflict(exc: RecordingConflict) -> ApiError:
    return ApiError(409, [{"loc": [], "msg": str(exc), "type": "conflict"}])


@router.get("", response_model=RecordingStatus, dependencies=[Depends(authorise("viewer"))],
            responses=STORE)  # fmt: skip
def recording_status(rec: LiveRecording = Depends(_live)) -> dict[str, Any]:
    return rec.status()


_ERRS = responses(400, 401, 403, 404, 409, 413, 422, 429, 500, 503, 504)


@router.post("/start", status_code=201, response_model=RecordingStatus, dependencies=_OPERATOR,
             responses=_ERRS)  # fmt: skip
async def start_recording(
    body: RecordingStart | None = None, rec: LiveRecording = Depends(_live)
) -> dict[str, Any]:
    """Record the live twin's telemetry from now on (a run of scenario ``live-recording``)."""
    b = body or RecordingStart()
    try:
        return await asyncio.to_thread(rec.start, b.rate_hz, tuple(b.tags))
    except RecordingConflict as exc:
        raise _conflict(exc) from None


@router.post("/stop", response_model=RecordingStatus, dependencies=_OPERATOR, responses=_ERRS)
async def stop_recording(rec: LiveRecording = Depends(_live)) -> dict[str, Any]:
    """Stop and store the recording: its run is then ``done``, with its exports."""
    try:
        return await asyncio.to_thread(rec.stop)
    except RecordingConflict as exc:
        raise _conflict(exc) from None
