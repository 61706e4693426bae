"""WebSocket ``/ws``: telemetry out, commands in.

Server → client messages (JSON objects, each with a ``type``):

* ``hello``: once, on connect: ``{type, version, telemetry_hz, viser_port, n_holes,
  commands, role, client, control}``;
* ``telemetry``: about ``telemetry_hz`` a second: ``{type, seq, generation, t_wall_tick,
  t_wall_sent, sim_time_s, paused, speed, rtf, fsm_state, screws, vision, F_ext_T, F_ext_E,
  F_H, E, x, x_c, drill, fault, control, ...}``: the twin's snapshot (without its event log)
  plus the runner's clock and the control owner (``{owner, since}``, ``server.control``);
  ``t_wall_tick`` is the wall-clock time (``time.time()``, s) of the tick that produced it,
  so ``now − t_wall_tick`` is the sim-to-client latency;
* ``event``: each new twin event once: ``{type: "event", generation, event: {...}}``; a
  change of the control owner is one too (``generation`` null, ``event.kind`` "control");
* ``ack``: the answer to a command: ``{type, id, ok, result | error}``, where ``error`` is
  ``{status, detail: [{loc, msg, type}]}`` (the REST error shape);
* ``run``: a scripted run changed state: ``{type, id, status, progress, sweep_id}``
  (:mod:`server.run_service`);
* ``pong``: answer to ``{type: "ping", t}``: ``{type, t, t_server}``.

Access (``server.auth``): ``?token=`` is checked before the socket is accepted (no or an
unknown token: accepted only to be closed at once with 1008 and the reason); each command is
checked against its role (a viewer's command → an ack with ``status`` 403) and the control
owner (409); ``?client=`` names the caller for the control owner.

Client → server: ``{type: "command", id, cmd_id, name, args}`` (``cmd_id``: the idempotency key
of :mod:`server.outcomes`, optional, echoed in the ack) with the REST commands' names and
bodies (``go``, ``rest``, ``place_screw``, ``push``, ``couple``, ``estop``, ``recover``,
``set_gains``, ``pause``, ``resume``, ``step``, ``speed``, ``reset``, ...), and ``ping``.

Back-pressure: each client has a one-frame telemetry slot (a newer frame replaces a stale one),
a bounded deque for events and acks, and its own sender task. The hub serialises each frame
once and never awaits a client, so a slow client only loses its own stale frames.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import math
import threading
import time
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from pydantic import ValidationError

from server import auth, errors
from server.errors import ApiError
from server.protocol import CMD_ID_ADAPTER
from server.runner import Frame, SimRunner

router = APIRouter()

_TELEMETRY_DROP = ("events",)


def _default(obj: Any) -> Any:
    """numpy arrays/scalars and other odd values in a snapshot, as JSON."""
    tolist = getattr(obj, "tolist", None)
    if callable(tolist):
        return tolist()
    return str(obj)


def dumps(obj: Any) -> str:
    """JSON text; NaN/inf (a faulted twin) become null rather than invalid JSON."""
    try:
        return json.dumps(obj, separators=(",", ":"), allow_nan=False, default=_default)
    except ValueError:
        clean = _sanitize(json.loads(json.dumps(obj, default=_default)))
        return json.dumps(clean, separators=(",", ":"), allow_nan=False)


def _sanitize(obj: Any) -> Any:
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _sanitize(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_sanitize(v) for v in obj]
    return obj


def telemetry_message(frame: Frame) -> dict[str, Any]:
    """The ``telemetry`` message of a frame (also what ``GET /api/state`` returns)."""
    msg: dict[str, Any] = {k: v for k, v in frame.data.items() if k not in _TELEMETRY_DROP}
    msg.update(
        type="telemetry",
        seq=frame.seq,
        generation=frame.generation,
        t_wall_tick=frame.t_wall_tick,
        sim_time_s=frame.sim_time_s,
        paused=frame.paused,
        speed=None if math.isinf(frame.speed) else frame.speed,
        rtf=round(frame.rtf, 4),
    )
    return msg


class _Client:
    """One connection's outbox: a latest-frame slot plus a bounded deque of other messages."""

    def __init__(self, ws: WebSocket, max_messages: int = 512) -> None:
        self.ws = ws
        self.frame: str | None = None
        self.messages: collections.deque[str] = collections.deque(maxlen=max_messages)
        self.wake = asyncio.Event()
        self.sent = 0
        self.dropped = 0

    def offer_frame(self, text: str) -> None:
        if self.frame is not None:
            self.dropped += 1
        self.frame = text
        self.wake.set()

    def offer(self, text: str) -> None:
        self.messages.append(text)
        self.wake.set()

    async def sender(self) -> None:
        while True:
            await self.wake.wait()
            self.wake.clear()
            while self.messages:
                await self.ws.send_text(self.messages.popleft())
            text, self.frame = self.frame, None
            if text is not None:
                # Stamp the send time without re-serialising the whole frame.
                await self.ws.send_text(f'{text[:-1]},"t_wall_sent":{time.time():.6f}}}')
                self.sent += 1


class TelemetryHub:
    """Fans the runner's frames out to every connected WebSocket client."""

    def __init__(self, runner: SimRunner, telemetry_hz: float) -> None:
        self.runner = runner
        self.telemetry_hz = telemetry_hz
        self.clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._lock = threading.Lock()
        self._pending: Frame | None = None
        self._pending_events: list[tuple[int, dict[str, Any]]] = []
        self._scheduled = False
        self._unsubscribe: Any = None
        self.control: Any = None  # server.control.ControlLock: its state rides on telemetry

    def broadcast_event(self, event: dict[str, Any]) -> None:
        """Send a server event (a control change) to every client; any thread."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        text = dumps({"type": "event", "generation": None, "event": event})

        def offer() -> None:
            for c in self.clients:
                c.offer(text)

        with contextlib.suppress(RuntimeError):  # loop closing
            loop.call_soon_threadsafe(offer)

    def attach(self, loop: asyncio.AbstractEventLoop) -> None:
        self._loop = loop
        self._unsubscribe = self.runner.subscribe(self._on_frame)

    def detach(self) -> None:
        if self._unsubscribe is not None:
            self._unsubscribe()
            self._unsubscribe = None

    def broadcast(self, msg: dict[str, Any]) -> None:
        """Any thread: send ``msg`` once to every client (a scripted run's progress)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        text = dumps(msg)

        def send() -> None:
            for c in list(self.clients):
                c.offer(text)

        with contextlib.suppress(RuntimeError):  # loop closing
            loop.call_soon_threadsafe(send)

    def _on_frame(self, frame: Frame) -> None:
        """Sim thread: hand the frame to the loop (at most one wake-up pending at a time)."""
        loop = self._loop
        if loop is None or loop.is_closed():
            return
        with self._lock:
            self._pending = frame
            self._pending_events.extend((frame.generation, ev) for ev in frame.events)
            if self._scheduled:
                return
            self._scheduled = True
        with contextlib.suppress(RuntimeError):  # loop closing
            loop.call_soon_threadsafe(self._dispatch)

    def _dispatch(self) -> None:
        with self._lock:
            frame, self._pending = self._pending, None
            events, self._pending_events = self._pending_events, []
            self._scheduled = False
        if not self.clients:
            return
        for gen, ev in events:
            text = dumps({"type": "event", "generation": gen, "event": ev})
            for c in self.clients:
                c.offer(text)
        if frame is not None:
            msg = telemetry_message(frame)
            if self.control is not None:
                msg["control"] = self.control.state()
            text = dumps(msg)
            for c in self.clients:
                c.offer_frame(text)


async def _handle_message(
    hub: TelemetryHub, client: _Client, raw: str, token: str | None, who: str
) -> None:
    try:
        msg = json.loads(raw)
    except ValueError:
        client.offer(dumps({"type": "error", "error": "not JSON"}))
        return
    if not isinstance(msg, dict):
        client.offer(dumps({"type": "error", "error": "expected an object"}))
        return
    kind = msg.get("type")
    if kind == "ping":
        client.offer(dumps({"type": "pong", "t": msg.get("t"), "t_server": time.time()}))
        return
    if kind != "command":
        client.offer(dumps({"type": "error", "error": f"unknown message type {kind!r}"}))
        return
    ack: dict[str, Any] = {"type": "ack", "id": msg.get("id"), "ok": False, "name": msg.get("name")}
    try:
        cmd_id = CMD_ID_ADAPTER.validate_python(msg.get("cmd_id"))
    except ValidationError as exc:  # never run: a 422 on cmd_id
        ack["error"] = {"status": 422, "detail": errors.from_validation(exc, ("cmd_id",)).detail}
        client.offer(dumps(ack))
        return
    bus = client.ws.app.state.bus
    peer = client.ws.client.host if client.ws.client is not None else None
    ok, payload = await bus.run_ws(msg.get("name"), msg.get("args"), token, who, peer, cmd_id)
    ack.update(ok=ok, cmd_id=cmd_id)
    ack["result" if ok else "error"] = payload
    client.offer(dumps(ack))


@router.websocket("/ws")
async def websocket_endpoint(ws: WebSocket) -> None:
    token = ws.query_params.get("token") or auth.bearer(ws.headers.get("authorization"))
    who = auth.client_id(ws.query_params.get("client"))
    try:
        role = ws.app.state.access.require(token, "viewer")
    except ApiError as exc:  # accepted only to say why (1008 policy violation + reason)
        await ws.accept()
        await ws.close(code=1008, reason=f"{exc.status}: {exc.detail[0]['msg']}"[:120])
        return
    hub: TelemetryHub = ws.app.state.hub
    control = ws.app.state.control
    await ws.accept()
    control.socket_opened(who)
    client = _Client(ws)
    from server.commands import COMMANDS

    client.offer(
        dumps(
            {
                "type": "hello",
                "version": ws.app.version,
                "telemetry_hz": hub.telemetry_hz,
                "viser_port": ws.app.state.viser_port,
                "n_holes": ws.app.state.n_holes,
                "commands": sorted(COMMANDS),
                "role": role,
                "client": who,
                "control": control.state(),
            }
        )
    )
    if hub.runner.latest is not None:
        client.offer_frame(dumps(telemetry_message(hub.runner.latest)))
    hub.clients.add(client)
    sender = asyncio.create_task(client.sender())
    tasks: set[asyncio.Task[None]] = set()
    try:
        while True:
            receive = asyncio.ensure_future(ws.receive_text())
            done, _ = await asyncio.wait({receive, sender}, return_when=asyncio.FIRST_COMPLETED)
            if sender in done:
                receive.cancel()
                break
            raw = receive.result()
            task = asyncio.create_task(_handle_message(hub, client, raw, token, who))
            tasks.add(task)
            task.add_done_callback(tasks.discard)
    except WebSocketDisconnect:
        pass
    except Exception:  # a malformed frame (binary, bad UTF-8): drop this client only
        with contextlib.suppress(Exception):
            await ws.close(code=1003)
    finally:
        control.socket_closed(who)
        hub.clients.discard(client)
        sender.cancel()
        for t in list(tasks):
            t.cancel()
        with contextlib.suppress(BaseException):
            await sender
