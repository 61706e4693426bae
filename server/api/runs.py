"""Run records: the sessions the store has recorded and their events."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Path, Query

from server.api.deps import get_store
from server.api.responses import STORE
from server.auth import authorise
from server.errors import ApiError
from server.schemas import EventRecord, RunRecord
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


@router.get("", response_model=list[RunRecord])
def list_runs(
    limit: int = Query(50, ge=1, le=1000), store: RunStore | None = Depends(get_store)
) -> list[dict[str, Any]]:
    """The most recent runs first."""
    return _need(store).list_runs(limit)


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
