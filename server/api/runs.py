"""Run records: ``GET /api/runs`` lists scripted runs and live sessions (scenario ``live``),
newest first, filtered and paginated; ``GET /api/runs/{id}/events`` a run's events. The other
scripted-run routes are in :mod:`server.api.scripted_runs`."""

from __future__ import annotations

import asyncio
from typing import Any, Literal

from fastapi import APIRouter, Depends, Path, Query

from server.api.deps import get_store
from server.api.responses import STORE
from server.api.scripted_runs import RunOut, RunStatus, get_service
from server.auth import authorise
from server.errors import ApiError
from server.run_service import RunService
from server.schemas import EventRecord
from server.store import RunStore

router = APIRouter(
    prefix="/api/runs", tags=["runs"], dependencies=[Depends(authorise("viewer"))], responses=STORE
)
#: ids are SQLite INTEGERs: larger values are refused (422), never passed to SQLite
MAX_ID = 2**63 - 1


def _need(store: RunStore | None) -> RunStore:
    if store is None:
        raise ApiError(404, [{"loc": [], "msg": "recording is disabled", "type": "not_found"}])
    return store


@router.get("", response_model=list[RunOut])
async def list_runs(
    scenario: str | None = Query(None, max_length=64, description="e.g. insert, live"),
    controller: Literal["adaptive", "impedance"] | None = None,
    status: RunStatus | None = None,
    tag: str | None = Query(None, max_length=64),
    sweep_id: int | None = Query(None, ge=1, le=2**62),
    limit: int = Query(50, ge=1, le=1000),
    offset: int = Query(0, ge=0, le=10**9),
    svc: RunService = Depends(get_service),
    store: RunStore | None = Depends(get_store),
) -> list[dict[str, Any]]:
    """The most recent runs first: scripted runs and the live sessions (scenario ``live``:
    ``running`` while open, ``done`` once ended, ``aborted`` after a crash;
    ``session_status`` gives open/ended/aborted)."""
    if store is not None:
        await asyncio.to_thread(store.flush, 1.0)
    return await asyncio.to_thread(
        svc.records.query, scenario, controller, status, tag, sweep_id, limit, offset
    )


@router.get("/{run_id}/events", response_model=list[EventRecord])
def run_events(
    run_id: int = Path(ge=0, le=MAX_ID),
    after: int = Query(0, ge=0, le=MAX_ID, description="only events with a larger id"),
    limit: int = Query(1000, ge=1, le=10000),
    store: RunStore | None = Depends(get_store),
) -> list[dict[str, Any]]:
    s = _need(store)
    s.flush(1.0)
    if not s.run_exists(run_id):
        missing = {"loc": ["path", "run_id"], "msg": "no such run", "type": "not_found"}
        raise ApiError(404, [missing])
    return s.events(run_id, after, limit)
