"""Command outcomes by ``cmd_id``, the client's idempotency key, for REST and WebSocket alike.

A client may send a ``cmd_id`` with any command (WS: the message's ``cmd_id``; REST: the
``X-Cotwin-Cmd-Id`` header; :data:`server.schemas.CmdId`). The bus (:mod:`server.bus`) keeps
what became of each in an :class:`OutcomeTable`:

* ``pending``: received, running in the sim thread;
* ``queued``: run, and a GO/REST waits for the FSM's decision at the next tick (paused);
* ``accepted``: done (a GO/REST: the FSM acted on it, ``event_seq`` of its ``fsm`` event);
* ``refused``: the server or the twin refused it (``http_status``, ``detail``: a 409, a 422);
* ``ignored``: the FSM ignored a GO/REST (``reason``, ``event_seq`` of the twin's ``ignored``
  event, which carries the same ``cmd_id``: the twin threads it from ``Twin.press``; a reset's
  new twin ignores so every press its old one had not decided, ``sim.twin.RESET_CAUSE``);
* ``error``: the server failed (5xx): it cannot tell whether it ran.

A command whose ``cmd_id`` is in the table is not run again: the bus answers with the recorded
outcome (``repeated``); the same id with another command or other arguments is a 409. The table
is bounded (the last :data:`MAX_ENTRIES`); at start-up it is seeded from the run store's last
command records, so that a restarted server still knows what the previous one did
(``previous_server``). A GO/REST recorded while it still waited for the FSM (``queued``) takes
the decision that came after its record (the twin's event in the store); one whose decision is
not in the store (the old server stopped first, or the event was lost) is left out: its twin
is gone, and the client's one retry with the same ``cmd_id`` runs it on this one (a GO pressed
before the restart is pressed again on the new twin: at most once a twin).
``GET /api/commands/{cmd_id}`` serves :meth:`OutcomeTable.get`.

Threads: :meth:`OutcomeTable.on_frame` runs in the sim thread (a frame's events decide the
GO/REST waiting on them); everything else in the event loop; one lock between them.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, cast

from pydantic import BaseModel, Field

from server import errors
from server.frames import Frame
from server.schemas import CommandResult, ErrorItem, OutcomeStatus

#: how many outcomes the table keeps (the oldest go first)
MAX_ENTRIES = 256
_STATUSES = ("pending", "queued", "accepted", "refused", "ignored", "error")


class CommandOutcome(BaseModel):
    """What became of the command sent with ``cmd_id`` (``GET /api/commands/{cmd_id}``)."""

    cmd_id: str
    command: str = Field(description="the command's name")
    status: OutcomeStatus
    reason: str | None = Field(None, description="why it was ignored or refused")
    http_status: int | None = Field(None, description="the refusal's HTTP status")
    detail: list[ErrorItem] | None = Field(None, description="the refusal's errors")
    event_seq: int | None = Field(None, description="seq of the twin event that decided it")
    generation: int | None = Field(None, description="the twin generation it ran in")
    t_wall: float = Field(description="when it was received [s since the epoch]")
    result: CommandResult | None = Field(None, description="its answer, once run")
    previous_server: bool = Field(
        False, description="recorded by an earlier server process (from the run store)"
    )


@dataclass
class _Entry:
    cmd_id: str
    command: str
    args_key: str
    fsm: bool  # a GO/REST: the FSM decides it at the next tick
    t_wall: float = field(default_factory=time.time)
    status: OutcomeStatus = "pending"
    reason: str | None = None
    http_status: int | None = None
    detail: list[dict[str, Any]] | None = None
    event_seq: int | None = None
    generation: int | None = None
    result: CommandResult | None = None
    decided: bool = False  # the FSM's decision arrived
    previous_server: bool = False
    loop: asyncio.AbstractEventLoop | None = None
    done: asyncio.Event | None = None  # not pending any more
    decision: asyncio.Event | None = None  # the FSM decided


def args_key(args: BaseModel) -> str:
    """What two sends of one command must share: its arguments, as JSON."""
    return json.dumps(args.model_dump(mode="json"), sort_keys=True, separators=(",", ":"))


class OutcomeTable:
    """The bounded ``cmd_id`` → outcome table (see the module docstring)."""

    def __init__(self, max_entries: int = MAX_ENTRIES) -> None:
        self.max_entries = max_entries
        self._entries: collections.OrderedDict[str, _Entry] = collections.OrderedDict()
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return len(self._entries)

    # ------------------------------------------------------------------ the bus (event loop)

    def begin(self, cmd_id: str, command: str, key: str, fsm: bool) -> tuple[_Entry, bool]:
        """The entry of ``cmd_id`` and whether it is new (then: pending, to be run). A known id
        with another command or other arguments: 409 on ``cmd_id`` (that id is taken)."""
        with self._lock:
            old = self._entries.get(cmd_id)
            if old is not None:
                if (old.command, old.args_key) != (command, key):
                    msg = f"cmd_id {cmd_id!r} was used for another command ({old.command})"
                    raise errors.error(409, msg, "conflict", ["cmd_id"])
                return old, False
            loop = asyncio.get_running_loop()
            entry = _Entry(cmd_id, command, key, fsm, loop=loop)
            entry.done, entry.decision = asyncio.Event(), asyncio.Event()
            self._entries[cmd_id] = entry
            self._evict()
        return entry, True

    def _evict(self) -> None:
        """Down to ``max_entries``: the oldest finished entries first (one still pending or
        queued goes only when every other is too). Under the lock."""
        while len(self._entries) > self.max_entries:
            done = next((k for k, e in self._entries.items()
                         if e.status not in ("pending", "queued")), None)  # fmt: skip
            if done is None:
                self._entries.popitem(last=False)
            else:
                del self._entries[done]

    def ran(self, entry: _Entry, result: CommandResult, generation: int | None) -> None:
        """The command ran; a GO/REST stays ``queued`` until the FSM's decision arrives."""
        with self._lock:
            entry.result = result
            entry.generation = entry.generation if entry.decided else generation
            if not entry.decided:
                entry.status = "queued" if entry.fsm else "accepted"
        if entry.done is not None:
            entry.done.set()

    def refused(self, entry: _Entry, exc: errors.ApiError) -> None:
        """The command was refused (4xx) or failed (5xx: ``error``); a 503 (the sim is not
        running: nothing ran) forgets the id, so that a retry runs it."""
        with self._lock:
            if exc.status == 503:
                self._entries.pop(entry.cmd_id, None)
            entry.status = "refused" if exc.status < 500 else "error"
            entry.http_status = exc.status
            entry.detail = exc.detail
            entry.reason = "; ".join(str(d.get("msg", "")) for d in exc.detail) or None
        if entry.done is not None:
            entry.done.set()

    async def decision(self, entry: _Entry, timeout: float) -> None:
        """Wait (at most ``timeout`` s) for the FSM's decision on a GO/REST."""
        if entry.decision is not None and not entry.decided:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(entry.decision.wait(), timeout)

    async def settled(self, entry: _Entry, timeout: float) -> None:
        """Wait (at most ``timeout`` s) until ``entry`` is no longer pending (a repeat sent
        while the first send still runs)."""
        if entry.status == "pending" and entry.done is not None:
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(entry.done.wait(), timeout)

    def stamp(self, entry: _Entry, result: CommandResult, repeated: bool = False) -> CommandResult:
        """``result`` with the entry's outcome."""
        with self._lock:
            return result.model_copy(
                update={
                    "cmd_id": entry.cmd_id,
                    "outcome": entry.status,
                    "reason": entry.reason if entry.status == "ignored" else None,
                    "event_seq": entry.event_seq,
                    "repeated": repeated,
                }
            )

    # ------------------------------------------------------------------ the sim thread

    def on_frame(self, frame: Frame) -> None:
        """Runner subscriber: the twin's ``fsm``/``ignored`` events that carry a ``cmd_id``
        decide the GO/REST sent with it."""
        for ev in frame.events:
            cid = ev.get("cmd_id")
            kind = ev.get("kind")
            if not isinstance(cid, str) or kind not in ("fsm", "ignored"):
                continue
            with self._lock:
                entry = self._entries.get(cid)
                if entry is None or not entry.fsm or entry.decided:
                    continue
                entry.decided = True
                entry.status = "accepted" if kind == "fsm" else "ignored"
                entry.reason = str(ev.get("cause") or ev.get("message") or "") or None
                seq = ev.get("seq")
                entry.event_seq = seq if isinstance(seq, int) else None
                entry.generation = frame.generation
                loop, decision = entry.loop, entry.decision
            if loop is not None and decision is not None and not loop.is_closed():
                with contextlib.suppress(RuntimeError):  # the loop closing
                    loop.call_soon_threadsafe(decision.set)

    # ------------------------------------------------------------------ reads and the store

    def get(self, cmd_id: str) -> CommandOutcome | None:
        with self._lock:
            e = self._entries.get(cmd_id)
            if e is None:
                return None
            return CommandOutcome(
                cmd_id=e.cmd_id,
                command=e.command,
                status=e.status,
                reason=e.reason,
                http_status=e.http_status,
                detail=[ErrorItem.model_validate(d) for d in e.detail] if e.detail else None,
                event_seq=e.event_seq,
                generation=e.generation,
                t_wall=e.t_wall,
                result=e.result,
                previous_server=e.previous_server,
            )

    def record(self, entry: _Entry) -> dict[str, Any]:
        """The outcome part of the command's run-store record (what :meth:`seed` reads)."""
        with self._lock:
            return {
                "status": entry.status,
                "reason": entry.reason,
                "http_status": entry.http_status,
                "event_seq": entry.event_seq,
                "generation": entry.generation,
                "t_wall": entry.t_wall,
            }

    def seed(self, records: Iterable[dict[str, Any]]) -> int:
        """Fill the table from the run store's command records, oldest first (the ones with a
        ``cmd_id``); returns how many were taken."""
        n = 0
        with self._lock:
            for rec in records:
                cid, out = rec.get("cmd_id"), rec.get("outcome")
                if not isinstance(cid, str) or not isinstance(out, dict):
                    continue
                queued = out.get("status") in ("pending", "queued")
                decision = rec.get("decision") if queued else None
                # forgotten, so that a retry runs it here: nothing ran (503), or that twin never
                # decided it; the newest record of an id decides, so an older entry goes too
                if out.get("http_status") == 503 or (queued and not isinstance(decision, dict)):
                    self._entries.pop(cid, None)
                    continue
                name = str(rec.get("name", ""))
                args = rec.get("args") if isinstance(rec.get("args"), dict) else {}
                key = json.dumps(args, sort_keys=True, separators=(",", ":"))
                e = _Entry(cid, name, key, fsm=False, previous_server=True, decided=True)
                status = out.get("status")
                e.status = cast(OutcomeStatus, status if status in _STATUSES else "error")
                e.reason, e.http_status = out.get("reason"), out.get("http_status")
                e.event_seq, e.generation = out.get("event_seq"), out.get("generation")
                e.t_wall = float(out.get("t_wall") or 0.0)
                if isinstance(decision, dict):  # decided after its record was written
                    e.status = "accepted" if decision.get("kind") == "fsm" else "ignored"
                    why = decision.get("cause") or decision.get("message") or ""
                    e.reason = str(why) or None
                    seq = decision.get("seq")
                    e.event_seq = seq if isinstance(seq, int) else None
                err = rec.get("error")
                e.detail = err if isinstance(err, list) else None
                if rec.get("ok"):
                    e.result = CommandResult(command=name, result=rec.get("result"))
                self._entries[cid] = e
                n += 1
            self._evict()
        return n

    def repeat_error(self, entry: _Entry) -> errors.ApiError | None:
        """The recorded refusal of ``entry`` as an error to raise again, if it was refused."""
        if entry.status not in ("refused", "error"):
            return None
        detail = entry.detail or [{"loc": [], "msg": entry.reason or "refused", "type": "repeat"}]
        return errors.ApiError(entry.http_status or 500, detail)
