"""The commands clients may send, shared by the REST routes and the WebSocket.

Each command validates its arguments with a pydantic schema, then runs in the simulation thread
(``SimRunner.submit``) as a call on the Twin, or drives the runner's clock. No cell logic here:
what a button press or a push *does* is decided by the Twin.
"""

from __future__ import annotations

import asyncio
import contextlib
import contextvars
import math
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from typing import Any, TypeVar

from pydantic import BaseModel, ValidationError

from server import errors
from server.auth import Role
from server.frames import TwinLike
from server.runner import SimRunner
from server.schemas import (
    ButtonRequest,
    CommandResult,
    CoupleRequest,
    EmptyRequest,
    EstopRequest,
    HumanForceRequest,
    PlaceScrewRequest,
    ResetRequest,
    SpeedRequest,
    StepRequest,
)
from sim.errors import CommandError, ConflictError

T = TypeVar("T")

#: the ``cmd_id`` of the command being executed (``execute`` sets it for its task): a GO/REST
#: hands it to ``Twin.press``, so that the FSM's decision event carries it
CURRENT_CMD_ID: contextvars.ContextVar[str | None] = contextvars.ContextVar("cmd_id", default=None)

CommandTimeout = 10.0
#: a step waits longer: its chunks share the sim thread with every other command and step
StepTimeout = 60.0


class GainChanges(BaseModel):
    """Free-form gain changes: the Twin's ``set_gains`` validates names and values.

    Keys are the twin's dotted config keys (``impedance.K_trans``, ``controller.…``,
    ``planner.kf_S``, aliases such as ``kf_z``); nested objects are flattened into dotted keys
    (``{"impedance": {"K_trans": 800}}`` → ``impedance.K_trans``), lists stay values.
    """

    model_config = {"extra": "allow"}

    def changes(self) -> dict[str, Any]:
        out: dict[str, Any] = {}

        def walk(prefix: str, node: Any) -> None:
            if isinstance(node, dict) and node:
                for k, v in node.items():
                    walk(f"{prefix}{k}.", v)
            else:
                out[prefix[:-1]] = node

        walk("", self.model_dump())
        return out


@dataclass(frozen=True)
class CommandSpec:
    name: str
    args: type[BaseModel]
    run: Callable[[SimRunner, Any], Awaitable[CommandResult]]
    #: the REST route that runs it: (method, path)
    rest: tuple[str, str]
    role: Role = "operator"
    doc: str = ""
    #: the twin queues it for the FSM, which decides at the next tick (GO, REST)
    fsm_decides: bool = False


async def _fresh_frame(runner: SimRunner, after_seq: int, timeout: float = 0.1) -> None:
    """Wait (briefly) for a frame published after the command, so that the reply shows the
    state the twin reached on the tick after it (e.g. the FSM's answer to GO). Paused, no tick
    publishes one: publish the twin's snapshot now (an E-stop shows while paused)."""
    if runner.status()["paused"]:
        await asyncio.wait_for(asyncio.wrap_future(runner.publish_now()), timeout=CommandTimeout)
        return
    loop = asyncio.get_running_loop()
    end = loop.time() + timeout
    while loop.time() < end:
        frame = runner.latest
        if frame is not None and frame.seq > after_seq:
            return
        await asyncio.sleep(0.004)


async def _twin_call(runner: SimRunner, fn: Callable[[TwinLike], T]) -> T:
    """Run ``fn(twin)`` in the sim thread, then wait for the next frame (paused: publish it
    in the same trip, so that a command is not queued twice behind a chunked step)."""
    if runner.status()["paused"]:
        return await runner.call_published(fn, CommandTimeout)
    frame = runner.latest
    seq = frame.seq if frame is not None else -1
    out = await runner.call(fn, CommandTimeout)
    await _fresh_frame(runner, seq)
    return out


def _result(name: str, runner: SimRunner, result: Any = None, **extra: Any) -> CommandResult:
    frame = runner.latest
    data = frame.data if frame is not None else {}
    return CommandResult(
        command=name,
        result=_jsonable(result),
        fsm_state=data.get("fsm_state"),
        sim_time_s=data.get("sim_time_s"),
        **extra,
    )


def _jsonable(value: Any) -> Any:
    """Command results as JSON-safe values (numpy scalars/arrays, pydantic models, tuples)."""
    if value is None or isinstance(value, str | bool | int):
        return value
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, BaseModel):
        return value.model_dump(mode="json")
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    tolist = getattr(value, "tolist", None)
    if callable(tolist):
        return _jsonable(tolist())
    return str(value)


async def _press(runner: SimRunner, button: str, args: ButtonRequest) -> CommandResult:
    cmd_id = CURRENT_CMD_ID.get()
    await _twin_call(runner, lambda twin: twin.press(button, source=args.source, cmd_id=cmd_id))
    return _result(button.lower(), runner, None, confirmed=f"BUTTON_{button}")


async def _go(runner: SimRunner, args: ButtonRequest) -> CommandResult:
    return await _press(runner, "GO", args)


async def _rest(runner: SimRunner, args: ButtonRequest) -> CommandResult:
    return await _press(runner, "REST", args)


async def _place_screw(runner: SimRunner, args: PlaceScrewRequest) -> CommandResult:
    xy = (args.x, args.y) if args.x is not None and args.y is not None else None
    out = await _twin_call(runner, lambda twin: twin.place_screw(hole=args.hole, xy=xy))
    return _result("place_screw", runner, out)


async def _push(runner: SimRunner, args: HumanForceRequest) -> CommandResult:
    def run(twin: TwinLike) -> None:
        twin.push(args.point, args.force, args.torque, args.duration_s)

    await runner.call(run, CommandTimeout)
    return _result("push", runner)


async def _couple(runner: SimRunner, args: CoupleRequest) -> CommandResult:
    out = await _twin_call(runner, lambda twin: twin.couple(args.hole))
    return _result("couple", runner, out)


async def _recover(runner: SimRunner, _args: EmptyRequest) -> CommandResult:
    await _twin_call(runner, lambda twin: twin.recover())
    return _result("recover", runner)


async def _estop(runner: SimRunner, args: EstopRequest) -> CommandResult:
    await _twin_call(runner, lambda twin: twin.estop(source=args.source))
    return _result("estop", runner)


async def _set_gains(runner: SimRunner, args: GainChanges) -> CommandResult:
    changes = args.changes()
    if not changes:
        raise errors.ApiError(422, [{"loc": ["body"], "msg": "no gains given", "type": "missing"}])
    try:
        out = await _twin_call(runner, lambda twin: twin.set_gains(changes))
    except ConflictError:
        raise
    except CommandError as exc:
        if exc.field is None:  # an unknown key: nothing to respell
            raise
        raise CommandError(str(exc), tuple(_gain_loc(str(exc.field), changes))) from exc
    return _result("set_gains", runner, out)


def _gain_loc(field: str, changes: dict[str, Any]) -> list[str | int]:
    """``loc`` of the twin's dotted ``field`` in the client's own spelling of the key (bare
    controller keys, ``controller.…``, ``planner.…``, aliases such as ``kf_z``): the refusal's
    ``loc`` is ``["impedance", "K_trans"]`` for ``{"impedance": {"K_trans": 1e7}}``."""
    from sim.config import ALIASES

    for key in changes:
        for spelled in (key, f"controller.{key}", ALIASES.get(key, key)):
            if field == spelled or field.startswith(spelled + "."):
                rest = field[len(spelled) :].lstrip(".")
                return [*errors.field_path(key), *errors.field_path(rest)]
    return errors.field_path(field)


async def _get_gains(runner: SimRunner, _args: EmptyRequest) -> CommandResult:
    """The gains ``set_gains`` accepts, as now in force (``Twin.get_gains``)."""
    return _result("get_gains", runner, await runner.call(lambda t: t.get_gains(), CommandTimeout))


async def _clock(
    runner: SimRunner, name: str, fut: Any, timeout: float = CommandTimeout
) -> CommandResult:
    await asyncio.wait_for(asyncio.wrap_future(fut), timeout)
    return _result(name, runner, runner.status())


async def _pause(runner: SimRunner, _a: EmptyRequest) -> CommandResult:
    return await _clock(runner, "pause", runner.pause())


async def _resume(runner: SimRunner, _a: EmptyRequest) -> CommandResult:
    return await _clock(runner, "resume", runner.resume())


async def _step(runner: SimRunner, args: StepRequest) -> CommandResult:
    return await _clock(runner, "step", runner.step(args.n), StepTimeout)


async def _speed(runner: SimRunner, args: SpeedRequest) -> CommandResult:
    return await _clock(runner, "speed", runner.set_speed(args.as_float()))


async def _reset(runner: SimRunner, args: ResetRequest) -> CommandResult:
    return await _clock(runner, "reset", runner.reset(args.seed))


COMMANDS: dict[str, CommandSpec] = {
    c.name: c
    for c in (
        CommandSpec(
            "go", ButtonRequest, _go, ("POST", "/api/buttons/go"), doc="press GO", fsm_decides=True
        ),
        CommandSpec(
            "rest",
            ButtonRequest,
            _rest,
            ("POST", "/api/buttons/rest"),
            doc="press REST",
            fsm_decides=True,
        ),
        CommandSpec(
            "place_screw",
            PlaceScrewRequest,
            _place_screw,
            ("POST", "/api/screws"),
            doc="place a screw",
        ),
        CommandSpec(
            "push",
            HumanForceRequest,
            _push,
            ("POST", "/api/human/force"),
            doc="apply a human wrench",
        ),
        CommandSpec(
            "couple",
            CoupleRequest,
            _couple,
            ("POST", "/api/human/couple"),
            doc="the simulated hand couples the bit",
        ),
        CommandSpec(
            "recover",
            EmptyRequest,
            _recover,
            ("POST", "/api/recover"),
            doc="clear a latched reflex (fault)",
        ),
        CommandSpec(
            "estop",
            EstopRequest,
            _estop,
            ("POST", "/api/estop"),
            doc="emergency stop: trip the estop reflex",
        ),
        CommandSpec(
            "set_gains",
            GainChanges,
            _set_gains,
            ("PATCH", "/api/config/gains"),
            doc="change controller gains",
        ),
        CommandSpec(
            "get_gains",
            EmptyRequest,
            _get_gains,
            ("GET", "/api/config/gains"),
            role="viewer",
            doc="read gains",
        ),
        CommandSpec(
            "pause", EmptyRequest, _pause, ("POST", "/api/sim/pause"), doc="pause the clock"
        ),
        CommandSpec(
            "resume", EmptyRequest, _resume, ("POST", "/api/sim/resume"), doc="resume the clock"
        ),
        CommandSpec(
            "step", StepRequest, _step, ("POST", "/api/sim/step"), doc="advance n ticks (pauses)"
        ),
        CommandSpec(
            "speed",
            SpeedRequest,
            _speed,
            ("POST", "/api/sim/speed"),
            doc="set the real-time factor",
        ),
        CommandSpec(
            "reset", ResetRequest, _reset, ("POST", "/api/sim/reset"), doc="reset the cell"
        ),
    )
}


def parse_args(name: str, raw: Any, prefix: tuple[str | int, ...] = ("body",)) -> BaseModel:
    """Validate a command's arguments; raise :class:`errors.ApiError` (422) when they are bad."""
    spec = COMMANDS.get(name)
    if spec is None:
        msg = f"unknown command {name!r}; one of {sorted(COMMANDS)}"
        raise errors.ApiError(422, [{"loc": ["name"], "msg": msg, "type": "value_error"}])
    try:
        return spec.args.model_validate(raw if raw is not None else {})
    except ValidationError as exc:
        raise errors.from_validation(exc, prefix) from exc


async def execute(
    runner: SimRunner,
    name: str,
    args: BaseModel,
    prefix: tuple[str | int, ...] = ("body",),
    cmd_id: str | None = None,
) -> CommandResult:
    """Run a validated command; every failure comes back as :class:`errors.ApiError`."""
    spec = COMMANDS[name]
    token = CURRENT_CMD_ID.set(cmd_id)
    try:
        return await spec.run(runner, args)
    except errors.ApiError:
        raise
    except Exception as exc:
        raise errors.from_exception(exc, prefix, where=f"command {name!r}") from exc
    finally:
        # closed unfinished from another context (a discarded coroutine's GeneratorExit, e.g. at
        # shutdown): reset refuses a token of another context; its own is gone, nothing to undo
        with contextlib.suppress(ValueError):
            CURRENT_CMD_ID.reset(token)
