"""The WebSocket protocol (``/ws``) as models: every message, both directions, written once.

``GET /api/schema/ws`` serves :func:`ws_schema`, the JSON Schema (draft 2020-12) of every
message: a client's message is one of :data:`ClientMessage` (a ``command`` — one
model per entry of ``server.commands.COMMANDS``, its ``args`` the REST body — or a ``ping``), the
server's one of :data:`ServerMessage` (``hello``, ``telemetry``, ``event``, ``ack``, ``run``,
``pong``, ``error``). The schema's ``x-commands`` lists each command's role and REST route;
``frontend/src/protocol.js`` is generated from it (``python -m server.protocol_js``) and a test
checks the page against the served schema.

Units are SI (m, s, N, N·m, rad); vectors are resolved in the robot base frame X_B; a pose is
``p`` (3, m) then the quaternion ``w x y z`` (4) of X_C (the bit tip) in X_B; a wrench is force
(3, N) then torque (3, N·m).
"""

from __future__ import annotations

from typing import Annotated, Any, Literal, Union

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, create_model

from server.commands import COMMANDS
from server.schemas import CmdId, CommandResult, ErrorItem, FaultInfo

Pose7 = Annotated[list[float | None], Field(min_length=7, max_length=7)]
Vec6 = Annotated[list[float | None], Field(min_length=6, max_length=6)]
Vec3 = Annotated[list[float], Field(min_length=3, max_length=3)]


class _Msg(BaseModel):
    """A message: its fields are the ones listed, no others (drift shows in the tests)."""

    model_config = ConfigDict(extra="forbid")


# ---------------------------------------------------------------------------- client → server


class PingMessage(_Msg):
    """A ping: the server answers ``pong`` with ``t`` echoed."""

    type: Literal["ping"]
    t: float | None = Field(None, description="the client's clock, echoed [any unit]")


CMD_ID_DOC = (
    "the command's idempotency key (server.outcomes): a repeat is not run again but answered with"
    " the recorded outcome; the twin's decision event on a GO/REST carries it; a bad one: an ack"
    " with status 422 on cmd_id"
)
#: validates a command message's ``cmd_id`` (the WebSocket handler reads messages field by field)
CMD_ID_ADAPTER: TypeAdapter[str | None] = TypeAdapter(CmdId | None)


def _command_model(name: str) -> type[BaseModel]:
    spec = COMMANDS[name]
    command: Any = Literal["command"]
    named: Any = Literal[name]
    model: type[BaseModel] = create_model(
        f"Command_{name}",
        __base__=_Msg,
        __doc__=f"Command ``{name}``: {spec.doc} (role {spec.role}).",
        type=(command, ...),
        id=(str | int | None, Field(None, description="echoed in the ack")),
        cmd_id=(CmdId | None, Field(None, description=CMD_ID_DOC)),
        name=(named, ...),
        args=(spec.args, Field(default_factory=dict, description="the REST body")),
    )
    return model


_COMMAND_MODELS = tuple(_command_model(n) for n in COMMANDS)
#: a client's message: one model per command (``type`` "command", told apart by ``name``) or a
#: ping (a plain union: its JSON Schema is an ``anyOf``)
ClientMessage = Union[(*_COMMAND_MODELS, PingMessage)]  # type: ignore[valid-type]


# ---------------------------------------------------------------------------- server → client


class ControlState(_Msg):
    """Who holds the control (``server.control``)."""

    owner: str | None = Field(description="the client id holding control; null: free")
    since: float | None = Field(description="wall time it was taken [s since the epoch]")


class HelloMessage(_Msg):
    """Once, on connect."""

    type: Literal["hello"]
    version: str
    telemetry_hz: float = Field(description="telemetry messages per second [Hz]")
    viser_port: int | None
    n_holes: int = Field(description="threaded holes in the plate (valid ``hole`` values)")
    commands: list[str] = Field(description="the command names this server runs")
    role: Literal["operator", "viewer"]
    client: str = Field(description="this connection's client id (``?client=``)")
    control: ControlState


class DrillTelemetry(_Msg):
    on: bool
    speed_rpm: float | None = Field(description="spindle speed [rpm]")
    motor_torque_nm: float | None = Field(description="motor torque [N·m]")
    clutch_slipping: bool
    engaged_screw: int | None = Field(description="hole of the screw the bit drives")
    cam_out_count: int = Field(description="cam-outs since the reset")


class ScrewTelemetry(_Msg):
    hole: int
    id: str = Field(description="``screw-<hole>``")
    placed: bool
    depth_mm: float | None = Field(description="thread depth [mm]")
    angle_rad: float | None = Field(description="turned angle [rad]")
    engaged: bool
    seated: bool
    torque_nm: float | None = Field(description="thread torque [N·m]")
    axial_force_n: float | None = Field(description="axial force on the screw [N]")


class DetectionTelemetry(_Msg):
    position: Vec3 = Field(description="detected screw origin X_S in X_B [m]")
    normal: Vec3 = Field(description="detected screw axis z_S in X_B")
    skeleton_error_mm: float
    detection_error_mm: float
    normal_error_deg: float
    hole: int
    t: float = Field(description="sim time of the detection [s]")


class VisionTelemetry(_Msg):
    hold_state: str
    hold_countdown_s: float | None
    hold_progress: float = Field(description="0..1 of the hold that triggers detection")
    waiting_for_camera: bool
    detections: list[DetectionTelemetry] = Field(description="the last six")
    last_error: str | None
    buttons: dict[str, float] = Field(description="virtual button press progress 0..1")
    markers: dict[str, Vec3] = Field(description="virtual button markers in X_B [m]")


class TelemetryMessage(_Msg):
    """The twin's snapshot (``sim.snapshot.Snapshot.to_dict`` without its event log) plus the
    runner's clock and the control owner; non-finite numbers (a diverged twin) are null."""

    type: Literal["telemetry"]
    seq: int = Field(description="publication number (increasing)")
    generation: int = Field(description="increments on every reset")
    t_wall_tick: float = Field(description="wall time of the tick [s since the epoch]")
    t_wall_sent: float | None = Field(None, description="wall time sent [s since the epoch]")
    paused: bool
    speed: float | None = Field(description="target real-time factor; null: max")
    rtf: float = Field(description="measured real-time factor")
    control: ControlState | None = None
    sim_time_s: float = Field(description="sim time [s]")
    fsm_state: str
    fsm_phase: str
    instruction: str
    current_screw: str | None
    queue: list[str]
    q: list[float | None] = Field(description="joint positions (7) [rad]")
    x: Pose7 = Field(description="measured X_C pose in X_B")
    x_c: Pose7 = Field(description="commanded pose x_c = x_p ⊕ x_d ⊕ x_q")
    x_p: Pose7 = Field(description="planned pose")
    E: Vec6 = Field(description="pose error (m ×3, rad ×3)")
    x_d: Vec6 = Field(description="adaptive offset x_d (m ×3, rad ×3)")
    x_q: Vec6 = Field(description="adaptive offset x_q (m ×3, rad ×3)")
    F_ext_T: Vec6 = Field(description="external wrench from the F/T sensor, in X_B")
    F_ext_E: Vec6 = Field(description="external wrench from the joint torques, in X_B")
    F_H: Vec6 = Field(description="the human's wrench estimate, in X_B")
    tau: list[float | None] = Field(description="commanded joint torques (7) [N·m]")
    drill: DrillTelemetry
    screws: list[ScrewTelemetry] = Field(description="the placed screws")
    vision: VisionTelemetry
    fault: FaultInfo | None = Field(description="the latched reflex")
    controller_mode: Literal["adaptive", "impedance"]
    planned_path: list[Vec3] = Field(description="21 points of the active plan in X_B [m]")


class TwinEventPayload(BaseModel):
    """One event: ``seq``/``t``/``kind``/``message`` plus the kind's own fields."""

    model_config = ConfigDict(extra="allow")

    kind: str
    message: str = ""
    seq: int | None = Field(None, description="per twin since its reset (de-duplicate on it)")
    t: float | None = Field(None, description="sim time [s]")


class EventMessage(_Msg):
    """Each new twin event once; a change of control owner too (``generation`` null)."""

    type: Literal["event"]
    generation: int | None
    event: TwinEventPayload


class AckError(_Msg):
    status: int = Field(description="the HTTP status the REST route would give")
    detail: list[ErrorItem]
    retry_after_s: int | None = None
    trace_id: str | None = None


class AckMessage(_Msg):
    """The answer to a ``command``: ``result`` when ``ok``, else ``error``."""

    type: Literal["ack"]
    id: str | int | None
    cmd_id: str | None = Field(None, description="the command's cmd_id, echoed")
    ok: bool
    name: Any = Field(description="the command's name as sent")
    result: CommandResult | None = None
    error: AckError | None = None


class RunMessage(_Msg):
    """A scripted run changed state (``server.run_service``)."""

    type: Literal["run"]
    id: int
    status: str
    progress: float | None
    sweep_id: int | None


class PongMessage(_Msg):
    type: Literal["pong"]
    t: Any = Field(description="the ping's ``t``")
    t_server: float = Field(description="server wall time [s since the epoch]")


class ErrorMessage(_Msg):
    """A message the server could not read (not JSON, not an object, unknown type)."""

    type: Literal["error"]
    error: str


ServerMessage = Annotated[
    HelloMessage
    | TelemetryMessage
    | EventMessage
    | AckMessage
    | RunMessage
    | PongMessage
    | ErrorMessage,
    Field(discriminator="type"),
]

CLIENT_ADAPTER: TypeAdapter[Any] = TypeAdapter(ClientMessage)
SERVER_ADAPTER: TypeAdapter[Any] = TypeAdapter(ServerMessage)


def ws_schema() -> dict[str, Any]:
    """The JSON Schema of every WebSocket message, both directions (``GET /api/schema/ws``)."""
    client = CLIENT_ADAPTER.json_schema(ref_template="#/$defs/{model}")
    server = SERVER_ADAPTER.json_schema(ref_template="#/$defs/{model}")
    defs = {**client.pop("$defs", {}), **server.pop("$defs", {})}
    defs["ClientMessage"] = client
    defs["ServerMessage"] = server
    return {
        "$schema": "https://json-schema.org/draft/2020-12/schema",
        "title": "cotwin WebSocket /ws messages",
        "description": (__doc__ or "").strip(),
        "oneOf": [{"$ref": "#/$defs/ClientMessage"}, {"$ref": "#/$defs/ServerMessage"}],
        "$defs": defs,
        "x-commands": {
            name: {
                "role": spec.role,
                "doc": spec.doc,
                "rest": list(spec.rest),
                "args": {"$ref": f"#/$defs/{spec.args.__name__}"},
            }
            for name, spec in COMMANDS.items()
        },
    }
