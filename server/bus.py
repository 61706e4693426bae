"""The command bus: validate → authorise → run in the sim thread → record, for REST and WS alike.

A command sent with a ``cmd_id`` (the client's idempotency key) is run once: its outcome is kept
in :class:`server.outcomes.OutcomeTable` (and in its run-store record), a repeat is answered
from there; a GO/REST waits (briefly) for the FSM's decision, linked to it by the ``cmd_id``
that the twin's ``fsm``/``ignored`` event carries."""

from __future__ import annotations

import asyncio
import time
from typing import Any

from pydantic import BaseModel

from server import auth, commands, errors
from server.control import ControlLock
from server.outcomes import OutcomeTable, args_key
from server.ratelimit import RateLimiter, client_key, retry_after
from server.runner import SimRunner
from server.schemas import CommandResult
from server.store import RunStore

#: the longest a command's reply waits for its record to be committed [s]
ACK_WAIT_S = 2.0
#: the longest a GO/REST's reply waits for the FSM's decision (at the next tick) [s]
DECISION_WAIT_S = 1.0


def _retrieve(task: asyncio.Task[Any]) -> None:
    """Done callback of a shielded command: read its exception (the caller may be gone)."""
    if not task.cancelled():
        task.exception()


class CommandBus:
    """Runs commands on the live twin and records each one (and its outcome) in the store."""

    def __init__(
        self,
        runner: SimRunner,
        store: RunStore | None,
        access: auth.AccessControl | None = None,
        control: ControlLock | None = None,
        limiter: RateLimiter | None = None,
    ) -> None:
        """``access``: the tokens ``run_raw`` checks (None: it refuses every command that needs
        a role); ``control``: the control owner operator commands claim; ``limiter``: the
        per-client command rate (None: no limit)."""
        self.runner = runner
        self.store = store
        self.access = access
        self.control = control if control is not None else ControlLock()
        self.limiter = limiter
        self.outcomes = OutcomeTable()
        self._unsubscribe = runner.subscribe(self.outcomes.on_frame)

    def admit(self, client: str) -> None:
        """Count a command against ``client`` (``server.ratelimit.client_key``); 429 with
        ``Retry-After`` when its bucket is empty. REST routes call it as a dependency, the
        WebSocket in :meth:`run_ws`."""
        wait = self.limiter.acquire(client) if self.limiter is not None else 0.0
        if wait > 0:
            after = retry_after(wait)
            msg = f"too many commands from this client: retry in {after} s"
            exc = errors.error(429, msg, "rate_limited")
            exc.headers["Retry-After"] = after
            raise exc

    async def run(
        self,
        name: str,
        args: BaseModel,
        source: str,
        prefix: tuple[str | int, ...] = ("body",),
        cmd_id: str | None = None,
    ) -> CommandResult:
        """Run an already-validated command; raise :class:`errors.ApiError` on failure. With a
        ``cmd_id`` seen before: nothing runs, the recorded outcome comes back.

        The run and its bookkeeping (outcome table, run store) are shielded from the caller's
        cancellation: a WebSocket that closes mid-command cancels its handler, but a command
        that reached the sim thread may still run there, and its outcome must be recorded."""
        task = asyncio.ensure_future(self._run(name, args, source, prefix, cmd_id))
        task.add_done_callback(_retrieve)
        return await asyncio.shield(task)

    async def _run(
        self,
        name: str,
        args: BaseModel,
        source: str,
        prefix: tuple[str | int, ...],
        cmd_id: str | None,
    ) -> CommandResult:
        if cmd_id is None:
            try:
                result = await commands.execute(self.runner, name, args, prefix)
            except errors.ApiError as exc:
                await self._record(name, args, source, ok=False, error=exc.detail)
                raise
            await self._record(name, args, source, ok=True, result=result.result)
            return result
        table = self.outcomes
        fsm = commands.COMMANDS[name].fsm_decides
        entry, new = table.begin(cmd_id, name, args_key(args), fsm)
        if not new:  # a repeat: the first send's outcome (once it has one)
            await table.settled(entry, commands.StepTimeout)
            refusal = table.repeat_error(entry)
            if refusal is not None:
                raise refusal
            return table.stamp(entry, entry.result or CommandResult(command=name), repeated=True)
        try:
            result = await commands.execute(self.runner, name, args, prefix, cmd_id=cmd_id)
        except errors.ApiError as exc:
            table.refused(entry, exc)
            await self._record(name, args, source, ok=False, error=exc.detail, cmd_id=cmd_id,
                               outcome=table.record(entry))  # fmt: skip
            raise
        frame = self.runner.latest
        table.ran(entry, result, frame.generation if frame is not None else None)
        if fsm and not self.runner.status()["paused"]:
            await table.decision(entry, DECISION_WAIT_S)
        result = table.stamp(entry, result)
        await self._record(name, args, source, ok=True, result=result.result, cmd_id=cmd_id,
                           outcome=table.record(entry))  # fmt: skip
        return result

    async def run_raw(
        self,
        name: Any,
        raw_args: Any,
        source: str,
        token: str | None = None,
        prefix: tuple[str | int, ...] = ("args",),
        client: str = auth.DEFAULT_CLIENT,
        cmd_id: str | None = None,
    ) -> CommandResult:
        """A command by name with unvalidated arguments (WebSocket, 3D view): authorise (the
        token's role: 401/403; an operator command claims the control for ``client``: 409),
        validate, run and record; raise :class:`errors.ApiError` on failure."""
        if not isinstance(name, str):
            raise errors.ApiError(
                422, [{"loc": ["name"], "msg": "a command name is required", "type": "missing"}]
            )
        spec = commands.COMMANDS.get(name)
        if spec is not None:
            if self.access is None:
                msg = "no access control configured: commands refused"
                raise errors.ApiError(403, [{"loc": [], "msg": msg, "type": "role"}])
            self.access.require(token, spec.role)
            if spec.role == "operator":
                self.control.claim(client)
        args = commands.parse_args(name, raw_args, prefix=prefix)
        return await self.run(name, args, source=source, prefix=prefix, cmd_id=cmd_id)

    async def run_ws(
        self,
        name: Any,
        raw_args: Any,
        token: str | None,
        client: str = auth.DEFAULT_CLIENT,
        peer: str | None = None,
        cmd_id: str | None = None,
    ) -> tuple[bool, Any]:
        """A WebSocket command: ``(True, result)`` or ``(False, {status, detail})``; rate
        limited per client like REST (reads such as ``get_gains`` are not counted)."""
        try:
            spec = commands.COMMANDS.get(name) if isinstance(name, str) else None
            if spec is None or spec.role != "viewer":
                self.admit(client_key(token, peer))
            result = await self.run_raw(name, raw_args, "ws", token, ("args",), client, cmd_id)
        except errors.ApiError as exc:
            out: dict[str, Any] = {"status": exc.status, "detail": exc.detail}
            if "Retry-After" in exc.headers:  # 429: when to try again [s]
                out["retry_after_s"] = int(exc.headers["Retry-After"])
            if exc.trace_id is not None:
                out["trace_id"] = exc.trace_id
            return False, out
        return True, result.model_dump(mode="json")

    async def _record(self, name: str, args: BaseModel, source: str, **outcome: Any) -> None:
        """Record the command and wait (at most ``ACK_WAIT_S``) until the record is committed:
        a command acknowledged to its client is on disk and survives a kill -9 (a late or
        dropped record is counted in health's ``store``)."""
        if self.store is None or name == "get_gains":
            return
        frame = self.runner.latest
        written = self.store.record_event(
            frame.generation if frame is not None else 0,
            "command",
            {"name": name, "args": args.model_dump(mode="json"), "source": source, **outcome},
            sim_time_s=frame.sim_time_s if frame is not None else None,
            t_wall=time.time(),
            wait=True,
        )
        if written is None:  # pragma: no cover - wait=True always gives a future
            return
        try:
            await asyncio.wait_for(asyncio.shield(asyncio.wrap_future(written)), ACK_WAIT_S)
        except TimeoutError:
            self.store.note_late_ack()
