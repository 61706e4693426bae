"""Scripted runs and sweeps over REST (issue 12): create, get, cancel, delete, export; sweeps.

``POST /api/runs`` → 201 ``{id, status: "queued"}``; the run executes in a worker process and
``GET /api/runs/{id}`` shows its ``status`` (``queued|running|done|failed|cancelled|aborted``),
``progress`` (0-1 while running: the sim time done over what earlier runs like it took, an
estimate held below 1 until it ends; see :mod:`server.run_service`), ``summary`` (what
``cotwin run --json`` prints), config used, seed, versions, wall and sim time (while running:
the sim time done so far). Exports of a recorded run: ``/export.csv``, ``/export.mcap``,
``/summary.png``. ``POST /api/sweeps`` → 201 ``{id, runs}``; ``GET /api/sweeps/{id}`` with its
runs and summary table. The list, ``GET /api/runs``, is in :mod:`server.api.runs`.
"""

from __future__ import annotations

import asyncio
from typing import Any, Literal

from fastapi import APIRouter, Depends, Path, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from server.api.deps import command_rate_limit
from server.api.responses import STORE, responses
from server.auth import authorise
from server.errors import ApiError, field_path
from server.run_service import RunConflict, RunService
from server.schemas import JsonInt
from sim.runs.spec import MAX_SEED, Controller, RunSpec, Scalar, SpecError, SweepSpec

router = APIRouter(tags=["runs"])
RunId = Path(ge=1, le=2**62, description="the run's id")


#: the scenarios a run may name (sim.scenarios.REGISTRY)
ScenarioName = Literal["abuse", "controller-check", "insert", "screw-physics", "two-screws"]


class _Spec(BaseModel):
    """What a run and a sweep both name (validated like ``--set`` by ``sim.runs.spec``)."""

    model_config = ConfigDict(extra="forbid", strict=True)

    scenario: ScenarioName
    controller: Controller | None = None
    overrides: dict[str, Scalar] = Field(default_factory=dict)
    seed: JsonInt = Field(0, ge=0, le=MAX_SEED)
    tags: list[str] = Field(default_factory=list, max_length=16)


class RunCreate(_Spec):
    """A run: scenario + controller + overrides + seed."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {"scenario": "insert", "controller": "adaptive", "overrides": {"kf_z": 0.003},
                 "seed": 0}
            ]
        },
    )  # fmt: skip

    record_hz: float | None = Field(100.0, ge=1.0, le=1000.0, description="telemetry rate")


class RunCreated(BaseModel):
    id: int
    status: Literal["queued"]


RunStatus = Literal["queued", "running", "done", "failed", "cancelled", "aborted"]


class RunOut(BaseModel):
    id: int
    scenario: str
    controller: str | None
    overrides: dict[str, Any]
    seed: int | None
    tags: list[str]
    status: RunStatus
    progress: float | None
    summary: dict[str, Any] | None
    error: str | None
    started_at: float
    ended_at: float | None
    wall_time_s: float | None
    sim_time_s: float | None
    versions: dict[str, Any]
    sweep_id: int | None
    record_hz: float | None
    session_status: Literal["open", "ended", "aborted"] | None = Field(
        None, description="a live session's own state; None for a scripted run"
    )
    end_cause: str | None = None
    meta: dict[str, Any] = Field(default_factory=dict)
    n_events: int = 0


class SweepCreate(_Spec):
    """A sweep: the runs of a grid (or a list of override sets) of one scenario."""

    model_config = ConfigDict(
        extra="forbid",
        strict=True,
        json_schema_extra={
            "examples": [
                {"scenario": "insert", "grid": {"kf_z": [0.001, 0.003], "seed": [0, 1]},
                 "executor": "local"}
            ]
        },
    )  # fmt: skip

    grid: dict[str, list[Scalar]] = Field(default_factory=dict)
    cases: list[dict[str, Scalar]] = Field(default_factory=list, max_length=1000)
    executor: Literal["local", "ray"] = "local"
    record_hz: float | None = Field(None, ge=1.0, le=1000.0)


class SweepCreated(BaseModel):
    id: int
    runs: list[int]


class SweepOut(BaseModel):
    id: int
    created_at: float
    scenario: str
    executor: str
    spec: dict[str, Any]
    status: Literal["running", "done"]
    progress: float
    runs: list[RunOut]
    summary: dict[str, Any]


def get_service(request: Request) -> RunService:
    svc: RunService | None = getattr(request.app.state, "run_service", None)
    if svc is None:
        raise ApiError(404, [{"loc": [], "msg": "the run store is disabled", "type": "not_found"}])
    return svc


def _spec_error(exc: SpecError) -> ApiError:
    return ApiError(422, [{"loc": ["body", *field_path(exc.field)], "msg": exc.reason,
                           "type": "value_error"}])  # fmt: skip


def _invalid(exc: ValidationError) -> ApiError:
    first = exc.errors()[0]
    loc = ["body", *[str(p) for p in first["loc"]]]
    return ApiError(422, [{"loc": loc, "msg": first["msg"], "type": "value_error"}])


def _missing(run_id: int, what: str = "run") -> ApiError:
    return ApiError(404, [{"loc": ["path", "run_id"], "msg": f"no such {what} {run_id}",
                           "type": "not_found"}])  # fmt: skip


def _conflict(exc: RunConflict) -> ApiError:
    return ApiError(409, [{"loc": [], "msg": str(exc), "type": "conflict"}])


#: operator actions that never move the live robot: no control owner needed (claim=False)
_OPERATOR = [Depends(authorise("operator", claim=False)), Depends(command_rate_limit)]
_VIEWER = [Depends(authorise("viewer"))]
_ERRORS = responses(400, 401, 403, 404, 409, 413, 422, 429, 500)


@router.post(
    "/api/runs", status_code=201, response_model=RunCreated, dependencies=_OPERATOR,
    responses=_ERRORS,
)  # fmt: skip
async def create_run(body: RunCreate, svc: RunService = Depends(get_service)) -> dict[str, Any]:
    """Queue a headless run in a worker process (never in the live twin's thread)."""
    fields = body.model_dump(exclude={"record_hz"})
    try:
        spec = RunSpec.model_validate(fields).check()
    except SpecError as exc:
        raise _spec_error(exc) from None
    except ValidationError as exc:  # a value the body's schema lets through, sim refuses
        raise _invalid(exc) from None
    run_id = await asyncio.to_thread(svc.submit, spec, body.record_hz)
    return {"id": run_id, "status": "queued"}


@router.get("/api/runs/{run_id}", response_model=RunOut, dependencies=_VIEWER, responses=STORE)
async def get_run(run_id: int = RunId, svc: RunService = Depends(get_service)) -> dict[str, Any]:
    row = await asyncio.to_thread(svc.records.get, run_id)
    if row is None:
        raise _missing(run_id)
    return row


@router.post(
    "/api/runs/{run_id}/cancel", response_model=RunOut, dependencies=_OPERATOR, responses=_ERRORS
)
async def cancel_run(run_id: int = RunId, svc: RunService = Depends(get_service)) -> dict[str, Any]:
    try:
        await asyncio.to_thread(svc.cancel, run_id)
    except KeyError:
        raise _missing(run_id) from None
    except RunConflict as exc:
        raise _conflict(exc) from None
    row = await asyncio.to_thread(svc.records.get, run_id)
    assert row is not None
    return row


@router.delete("/api/runs/{run_id}", status_code=204, dependencies=_OPERATOR, responses=_ERRORS)
async def delete_run(run_id: int = RunId, svc: RunService = Depends(get_service)) -> Response:
    try:
        await asyncio.to_thread(svc.delete, run_id)
    except KeyError:
        raise _missing(run_id) from None
    except RunConflict as exc:
        raise _conflict(exc) from None
    return Response(status_code=204)


async def _recorded(svc: RunService, run_id: int) -> tuple[bytes, dict[str, Any]]:
    """A run's telemetry blob and its row; 404 when there is no such run or no recording."""
    row = await asyncio.to_thread(svc.records.get, run_id)
    if row is None:
        raise _missing(run_id)
    blob = await asyncio.to_thread(svc.records.telemetry, run_id)
    if blob is None:
        msg = f"run {run_id} has no recorded telemetry (status {row['status']})"
        raise ApiError(404, [{"loc": ["path", "run_id"], "msg": msg, "type": "not_found"}])
    return blob, row


async def _telemetry(svc: RunService, run_id: int) -> tuple[Any, Any, dict[str, Any]]:
    from sim.runs.record import load

    blob, row = await _recorded(svc, run_id)
    cols, meta = await asyncio.to_thread(load, blob)
    return cols, meta, row


def _file(media: str) -> dict[int | str, dict[str, Any]]:
    """The responses of an export route: the file, of this media type, or the store's errors."""
    return {**STORE, 200: {"description": "the file", "content": {media: {}}}}


@router.get("/api/scenarios", dependencies=_VIEWER, responses=STORE)
def list_scenarios() -> list[dict[str, Any]]:
    """The scenarios a run can name, with the keys each reads itself (besides the cell config's
    dotted keys; ``screw-physics`` takes ``rig.*``, ``screw.*``, ``drill.*`` only)."""
    from sim import scenarios

    return [
        {"name": name, "own_keys": sorted(scenarios.own_keys(name)),
         "controller": name != "screw-physics"}
        for name in sorted(scenarios.REGISTRY)
    ]  # fmt: skip


@router.get("/api/runs/{run_id}/telemetry", dependencies=_VIEWER, responses=STORE)
async def telemetry_columns(
    run_id: int = RunId,
    columns: str = Query("t,F_ext_T.z", max_length=2000, description="comma-separated names"),
    max_points: int = Query(2000, ge=10, le=20000),
    svc: RunService = Depends(get_service),
) -> dict[str, Any]:
    """Recorded columns as JSON arrays (every k-th sample, at most ``max_points``; the raw
    samples, not filtered). Names and units: ``GET /api/runs/{id}/telemetry?columns=`` lists
    them under ``available``; NaN (no screw engaged) is null."""
    import math

    from sim.runs.record import COLUMNS

    cols, meta, _row = await _telemetry(svc, run_id)
    want = [c for c in columns.split(",") if c]
    unknown = [c for c in want if c not in cols]
    if unknown:
        msg = f"unknown column(s) {', '.join(unknown)}"
        raise ApiError(422, [{"loc": ["query", "columns"], "msg": msg, "type": "value_error"}])
    n = len(cols["t"])
    k = max(1, math.ceil(n / max_points))
    out: dict[str, Any] = {
        "run_id": run_id,
        "samples": n,
        "stride": k,
        "rate_hz": meta.get("rate_hz"),
        "units": {c: u for c, u in COLUMNS if c in want},
        "available": [c for c, _ in COLUMNS],
        "fsm_states": meta.get("fsm_states", []),
        "columns": {
            c: [None if not math.isfinite(v) else v for v in cols[c][::k].tolist()] for c in want
        },
    }
    return out


async def _export(svc: RunService, run_id: int, fmt: str, suffix: str) -> Response:
    from sim.runs.export import MEDIA, render

    blob, row = await _recorded(svc, run_id)
    title = f"run {run_id}: {row['scenario']} {row['controller'] or ''} seed {row['seed']}"
    data = await asyncio.to_thread(render, blob, fmt, title)
    name = f'attachment; filename="cotwin-run-{run_id}{suffix}"'
    return Response(data, media_type=MEDIA[fmt], headers={"Content-Disposition": name})


@router.get("/api/runs/{run_id}/export.csv", dependencies=_VIEWER, response_class=Response,
            responses=_file("text/csv"))  # fmt: skip
async def export_csv(run_id: int = RunId, svc: RunService = Depends(get_service)) -> Response:
    """One row per sample, a header ``name [unit]`` (frames and units: ``sim.runs.record``)."""
    return await _export(svc, run_id, "csv", ".csv")


@router.get("/api/runs/{run_id}/export.mcap", dependencies=_VIEWER, response_class=Response,
            responses=_file("application/octet-stream"))  # fmt: skip
async def export_mcap(run_id: int = RunId, svc: RunService = Depends(get_service)) -> Response:
    """MCAP with JSON-schema channels (Foxglove opens and plots it)."""
    return await _export(svc, run_id, "mcap", ".mcap")


@router.get("/api/runs/{run_id}/summary.png", dependencies=_VIEWER, response_class=Response,
            responses=_file("image/png"))  # fmt: skip
async def summary_png(run_id: int = RunId, svc: RunService = Depends(get_service)) -> Response:
    """Forces, E and screw depth over time, like the paper's figures."""
    return await _export(svc, run_id, "png", ".png")


@router.post(
    "/api/sweeps", status_code=201, response_model=SweepCreated, dependencies=_OPERATOR,
    responses=_ERRORS,
)  # fmt: skip
async def create_sweep(
    body: SweepCreate, request: Request, svc: RunService = Depends(get_service)
) -> Any:
    """Queue a grid (or list) of runs as one sweep, on the local pool or on Ray."""
    fields = body.model_dump(exclude={"executor", "record_hz"})
    allowed = request.app.state.settings.run_executors
    if body.executor not in allowed:
        msg = f"executor {body.executor!r} is not enabled on this server ({', '.join(allowed)})"
        raise ApiError(422, [{"loc": ["body", "executor"], "msg": msg, "type": "value_error"}])
    try:
        spec = SweepSpec.model_validate(fields)
        spec.expand()
    except SpecError as exc:
        raise _spec_error(exc) from None
    except ValidationError as exc:  # a value the body's schema lets through, sim refuses
        raise _invalid(exc) from None
    try:
        return await asyncio.to_thread(svc.sweep, spec, body.executor, body.record_hz)
    except ValueError as exc:  # the executor could not start (Ray missing or unreachable)
        raise ApiError(
            422, [{"loc": ["body", "executor"], "msg": str(exc), "type": "value_error"}]
        ) from None


@router.get(
    "/api/sweeps/{sweep_id}", response_model=SweepOut, dependencies=_VIEWER, responses=STORE
)
async def get_sweep(
    sweep_id: int = Path(ge=1, le=2**62), svc: RunService = Depends(get_service)
) -> Any:
    out = await asyncio.to_thread(svc.sweep_status, sweep_id)
    if out is None:
        raise ApiError(404, [{"loc": ["path", "sweep_id"], "msg": f"no such sweep {sweep_id}",
                              "type": "not_found"}])  # fmt: skip
    return out
