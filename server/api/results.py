"""``GET /api/screws/results``: the live twin's per-screw results and the run summary
(:mod:`server.screw_results`: the twin's own, accumulated at every 1 kHz tick)."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Request

from server.api.responses import responses
from server.auth import authorise
from server.errors import ApiError
from server.screw_results import ScrewResultsResponse, results_of

router = APIRouter(prefix="/api/screws", tags=["cell"], responses=responses(500))


@router.get(
    "/results",
    response_model=ScrewResultsResponse,
    dependencies=[Depends(authorise("viewer"))],
    responses=responses(503),
)
def screw_results(request: Request) -> dict[str, Any]:
    """Per placed screw, measured in the sim at every 1 kHz tick of its drive: peak ‖F_ext^T‖
    raw and filtered (the controller's first-order low-pass at ``filter_hz``, 5 Hz by default)
    [N], time to seat [s], final depth [mm], cam-outs and outcome; ``summary.done`` once every
    placed screw is seated or failed."""
    runner = getattr(request.app.state, "runner", None)
    frame = runner.latest if runner is not None else None
    if frame is None:
        raise ApiError(503, [{"loc": [], "msg": "the twin is not running", "type": "unavailable"}])
    return results_of(frame)
