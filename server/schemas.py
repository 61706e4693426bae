"""Pydantic schemas of everything that goes in or out of the web service (REST and WebSocket).

Units are SI: N, N·m, m, s. Vectors are resolved in the robot base frame X_B. The bounds on a
push (force, torque, duration) are the twin's own (``sim.operator.PUSH_MAX_*``), shown here in
the JSON Schema and checked once, by the twin (``Twin.push``: a ``CommandError`` naming the
field, mapped to a 422 by ``server.errors``); the schemas check only the shape of a request.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    field_validator,
    model_validator,
)

from sim.operator import PUSH_MAX_N, PUSH_MAX_NM, PUSH_MAX_S

FiniteFloat = Annotated[float, Field(allow_inf_nan=False)]


def _json_int(v: Any) -> Any:
    """An integer as JSON has it: ``3`` or ``3.0`` (JSON Schema's "integer"), never a boolean
    or a string (the models are strict: no other coercion)."""
    if isinstance(v, float) and v.is_integer():
        return int(v)
    return v


#: an integer field of a request (see :func:`_json_int`)
JsonInt = Annotated[int, BeforeValidator(_json_int)]
Vec3 = Annotated[list[FiniteFloat], Field(min_length=3, max_length=3)]

MAX_STEP_TICKS = 5_000  # 5 s of sim time per step command
#: the static bound of ``hole``; the OpenAPI shows the model's own (``server.openapi``: n_holes-1)
MAX_HOLE = 255
HOLE_DOC = "threaded hole index, 0 .. n_holes-1 (GET /api/info)"
HoleIndex = Annotated[int, Field(ge=0, le=MAX_HOLE), BeforeValidator(_json_int)]
MIN_SPEED = 0.1
MAX_SPEED = 100.0
#: a command's idempotency key (``server.outcomes``): 1-64 of letters, digits and ``._:-``,
#: wherever it comes (body field, header, path)
CMD_ID_RULES: dict[str, Any] = {"min_length": 1, "max_length": 64, "pattern": r"^[A-Za-z0-9._:-]+$"}
CmdId = Annotated[
    str,
    Field(
        **CMD_ID_RULES,
        description="the client's id of this command (idempotency key): a repeat with the same"
        " id is not run again but answered with the recorded outcome (GET /api/commands/{id})",
        examples=["tab-3f2a-17"],
    ),
]


class _Strict(BaseModel):
    """Requests: unknown fields refused, no coercion (``false`` is not 0, ``"1"`` not 1)."""

    model_config = ConfigDict(extra="forbid", strict=True)


# ---------------------------------------------------------------------------- requests


class ButtonRequest(_Strict):
    """A press on the GUI's GO or REST button (body optional)."""

    source: Literal["gui", "api"] = Field("gui", description="who pressed: the GUI or a script")


_HOLE_OR_XY: dict[str, Any] = {
    "oneOf": [
        {"required": ["hole"], "properties": {"hole": {"type": "integer"}, "x": {"type": "null"},
                                              "y": {"type": "null"}}},
        {"required": ["x", "y"], "properties": {"hole": {"type": "null"}, "x": {"type": "number"},
                                                "y": {"type": "number"}}},
    ]
}  # fmt: skip


class PlaceScrewRequest(_Strict):
    """Place a screw in a threaded hole (``hole``) or at a table position (``x``, ``y``) [m]:
    one or the other; a table position must be within 10 mm of a hole (else 422 on ``xy``)."""

    model_config = ConfigDict(json_schema_extra=_HOLE_OR_XY)

    hole: HoleIndex | None = Field(None, description=HOLE_DOC)
    x: FiniteFloat | None = Field(None, ge=-5.0, le=5.0)
    y: FiniteFloat | None = Field(None, ge=-5.0, le=5.0)

    @model_validator(mode="after")
    def _one_target(self) -> PlaceScrewRequest:
        has_xy = self.x is not None or self.y is not None
        if self.hole is None and not has_xy:
            raise ValueError("give either 'hole' or both 'x' and 'y'")
        if self.hole is not None and has_xy:
            raise ValueError("give 'hole' or 'x'/'y', not both")
        if has_xy and (self.x is None or self.y is None):
            raise ValueError("'x' and 'y' go together")
        return self


class CoupleRequest(_Strict):
    """The simulated operator couples the bit with the screw in ``hole`` by touch (pushing the
    robot at X_E until the bit is in the socket); ``hole`` None: the screw the robot waits at."""

    hole: HoleIndex | None = Field(None, description=HOLE_DOC)


class HumanForceRequest(_Strict):
    """A wrench the (simulated) human applies for ``duration_s`` seconds, in X_B.

    ``point = "flange"``: contact on the robot body (seen by the joint torques only, so it is
    the human's wrench F_H: hand guiding). ``point = "tool"``: contact on the bit (seen by the
    F/T sensor too, like the screw's reaction). A new push at a touch point replaces the one it
    had (no queue). Limits: ``sim.operator.PUSH_MAX_N`` / ``PUSH_MAX_NM`` / ``PUSH_MAX_S``.
    """

    point: Literal["flange", "tool"]
    force: Vec3 = Field(
        description="force [N] in X_B", json_schema_extra={"x-max-norm": PUSH_MAX_N}
    )
    torque: Vec3 = Field(
        default_factory=lambda: [0.0, 0.0, 0.0],
        description="torque [N·m] in X_B",
        json_schema_extra={"x-max-norm": PUSH_MAX_NM},
    )
    duration_s: FiniteFloat = Field(
        description="how long [s]",
        json_schema_extra={"exclusiveMinimum": 0.0, "maximum": PUSH_MAX_S},
    )


class SpeedRequest(_Strict):
    """Target real-time factor: a number in [0.1, 100] or ``"max"`` (as fast as possible)."""

    factor: (
        Annotated[float, Field(ge=MIN_SPEED, le=MAX_SPEED, allow_inf_nan=False)] | Literal["max"]
    ) = Field(examples=[1.0, "max"])

    @field_validator("factor", mode="before")
    @classmethod
    def _number_or_max(cls, v: Any) -> float | str:
        """One error naming the field (not one per member of the union)."""
        msg = f"factor must be a number in [{MIN_SPEED:g}, {MAX_SPEED:g}] or 'max'"
        if v == "max":
            return "max"
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise ValueError(msg)
        if not math.isfinite(v) or not MIN_SPEED <= v <= MAX_SPEED:
            raise ValueError(msg)
        return float(v)

    def as_float(self) -> float:
        return math.inf if self.factor == "max" else float(self.factor)


class StepRequest(_Strict):
    """Advance ``n`` 1-ms ticks (the simulation is paused first if it is running)."""

    n: JsonInt = Field(1, ge=1, le=MAX_STEP_TICKS)


class ResetRequest(_Strict):
    """Reset the cell (a new run record starts); ``seed`` None keeps the current one."""

    model_config = ConfigDict(json_schema_extra={"examples": [{"seed": 7}]})

    seed: Annotated[int, Field(ge=0, le=2**31 - 1), BeforeValidator(_json_int)] | None = None


class EstopRequest(_Strict):
    """The emergency stop (body optional): trips the ``estop`` reflex at once."""

    source: Literal["gui", "api"] = Field("api", description="who pressed it")


class EmptyRequest(_Strict):
    """No arguments."""


class WsCommand(BaseModel):
    """A command over the WebSocket: the same names and arguments as the REST routes."""

    type: Literal["command"]
    id: str | int | None = None
    name: str = Field(max_length=64)
    args: dict[str, Any] = Field(default_factory=dict)


# ---------------------------------------------------------------------------- responses


OutcomeStatus = Literal["pending", "queued", "accepted", "refused", "ignored", "error"]


class CommandResult(BaseModel):
    """What a command did. ``confirmed`` echoes the paper GUI's "BUTTON_GO"/"BUTTON_REST".

    With a ``cmd_id``: ``outcome`` ``accepted``, ``ignored`` (GO/REST the FSM ignored, with its
    ``reason`` and the ``event_seq`` of its ``ignored`` event) or ``queued`` (paused: the FSM
    decides at the next tick); ``repeated``: the id was seen before, nothing ran again."""

    ok: bool = True
    command: str
    result: Any = None
    confirmed: str | None = None
    fsm_state: str | None = None
    sim_time_s: float | None = None
    cmd_id: str | None = None
    outcome: OutcomeStatus | None = None
    reason: str | None = Field(None, description="why the FSM ignored it (outcome ignored)")
    event_seq: int | None = Field(None, description="seq of the twin event that decided it")
    repeated: bool = False


class RunnerStatus(BaseModel):
    """The pacing thread's own figures."""

    running: bool
    paused: bool
    speed: float | None = Field(description="target real-time factor; null = max")
    rtf: float = Field(description="measured real-time factor over the last ~1 s of wall time")
    sim_time_s: float
    ticks: int
    generation: int = Field(description="increments on every reset")
    overruns: int = Field(description="times the thread fell behind and dropped the lag")
    late_loops: int = Field(
        0, description="loops that found the sim more than max_catchup_s (50 ms) behind"
    )
    max_lag_ms: float = Field(0.0, description="the largest lag behind the schedule seen [ms]")
    step_cost_ms: float = Field(description="mean wall time of one Twin tick")
    error: str | None = None


class FaultInfo(BaseModel):
    """A latched reflex (``/api/state``'s ``fault``): what tripped, when, and the values."""

    cause: str = Field(
        description="non_finite, joint_position_limit, joint_velocity_limit, cartesian_speed, "
        "torque_limit, collision, ft_range or estop"
    )
    message: str = ""
    t: float | None = Field(None, description="sim time of the trip [s]")
    values: dict[str, Any] = Field(default_factory=dict)


class StoreHealth(BaseModel):
    queue_depth: int = Field(description="records queued, not yet written")
    lag_s: float = Field(description="age of the oldest record not yet committed [s] (0: none)")
    written: int = Field(description="event rows written since start")
    collapsed: int = Field(description="events counted as a repeat of an identical row")
    truncated: int = Field(description="events cut to the bounded record size")
    dropped: int = Field(description="writes dropped (queue full)")
    failed: int = Field(description="event writes that failed (SQLite error)")
    late_acks: int = Field(description="commands acknowledged before their record was committed")
    aborted_at_start: int = Field(description="runs a dead server left open, marked aborted")
    writer_alive: bool


class HealthResponse(BaseModel):
    status: Literal["ok", "fault", "degraded"] = Field(
        description="ok; fault: a reflex is latched (POST /api/recover clears it); degraded: "
        "the simulation thread stopped"
    )
    fault: FaultInfo | None = Field(None, description="the latched reflex, if any")
    version: str
    viser_port: int | None
    viewer: bool
    runner: RunnerStatus
    ws_clients: int
    run_id: int | None
    store: StoreHealth | None = Field(None, description="the run store's lag; null: recording off")


class InfoResponse(BaseModel):
    version: str
    viser_port: int | None
    telemetry_hz: float
    dt: float
    n_holes: int = Field(description="threaded holes in the plate (valid `hole` values)")
    commands: list[str]


class ErrorItem(BaseModel):
    loc: list[str | int]
    msg: str
    type: str


class ErrorResponse(BaseModel):
    """Every refusal (``server.errors``); ``trace_id`` on a 500, to find it in the log."""

    detail: list[ErrorItem]
    trace_id: str | None = None


class RunRecord(BaseModel):
    id: int
    started_at: float
    ended_at: float | None
    seed: int | None
    n_events: int
    meta: dict[str, Any]
    status: Literal["open", "ended", "aborted"] = Field(
        description="aborted: the server died with the run open (marked at the next start)"
    )
    end_cause: str | None = None


class EventRecord(BaseModel):
    id: int
    run_id: int
    t_wall: float
    sim_time_s: float | None
    kind: str
    data: dict[str, Any] = Field(
        description="the event, of bounded size (`_truncated: true` when it was cut)"
    )
    repeat: int = Field(1, description="occurrences of this identical event (collapsed)")
    t_wall_last: float | None = Field(None, description="Unix time of the last repeat")
