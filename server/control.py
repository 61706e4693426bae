"""The single control owner (like Franka Desk's control token).

Operators are told apart by a client id: the ``X-Cotwin-Client`` header on REST, the
``client`` query parameter on the WebSocket (the operator page makes one per tab and keeps it
in ``sessionStorage``), the ``cotwin_client`` cookie on the proxied 3D view; a caller that
sends none is ``"default"``. The client id is an operator's own label, not a secret: the
operator token is what grants the role; control only keeps two operators from acting at once.

* Free control is claimed by the first operator command.
* Another client's operator command → 409 "control held by <owner>; take over first".
* ``take(client)`` (``POST /api/control/take``, WebSocket command ``take_control``) moves it;
  every listener (the WebSocket hub, the run store) gets the change, so the previous owner
  sees it in the telemetry's ``control`` field and as a ``control`` event.
* When the owner's last WebSocket closes, control becomes free again.

``since`` and an event's ``t_wall`` are wall-clock seconds (``time.time()``); an event's ``t``
is the simulation time (s) when it happened, like the twin's events.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

from server.errors import ApiError

Listener = Callable[[dict[str, Any]], None]


class ControlLock:
    """Who holds control now (None: free), thread-safe."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.owner: str | None = None
        self.since: float | None = None
        self._sockets: dict[str, int] = {}
        self.listeners: list[Listener] = []
        self.sim_time: Callable[[], float | None] | None = None  # stamps events with ``t``

    def state(self) -> dict[str, Any]:
        """``{owner, since}`` (both None while free)."""
        with self._lock:
            return {"owner": self.owner, "since": self.since}

    def claim(self, client: str) -> None:
        """Let ``client`` act: take free control, keep its own, else 409."""
        with self._lock:
            if self.owner == client:
                return
            if self.owner is not None:
                msg = f"control held by {self.owner}; take over first (POST /api/control/take)"
                raise ApiError(409, [{"loc": [], "msg": msg, "type": "control"}])
            change = self._set(client, "claim")
        self._notify(change)

    def take(self, client: str) -> dict[str, Any]:
        """Move control to ``client`` (whoever held it); returns the change."""
        with self._lock:
            change = self._set(client, "take")
        self._notify(change)
        return change

    def release(self, client: str) -> None:
        """Free control if ``client`` holds it."""
        with self._lock:
            if self.owner != client:
                return
            change = self._set(None, "release")
        self._notify(change)

    def socket_opened(self, client: str) -> None:
        with self._lock:
            self._sockets[client] = self._sockets.get(client, 0) + 1

    def socket_closed(self, client: str) -> None:
        """A WebSocket of ``client`` closed: its last one frees the control it holds."""
        with self._lock:
            left = self._sockets.get(client, 1) - 1
            if left > 0:
                self._sockets[client] = left
                return
            self._sockets.pop(client, None)
        self.release(client)

    def _set(self, owner: str | None, how: str) -> dict[str, Any]:
        previous = self.owner
        self.owner = owner
        self.since = time.time() if owner is not None else None
        if owner is None:
            message = f"control released by {previous}"
        elif previous is not None and previous != owner:
            message = f"control taken over by {owner} from {previous}"
        else:
            message = f"control held by {owner}"
        return {
            "kind": "control",
            "message": message,
            "how": how,
            "owner": owner,
            "previous": previous,
            "t": self.sim_time() if self.sim_time is not None else None,
            "t_wall": time.time(),
        }

    def _notify(self, change: dict[str, Any]) -> None:
        for listener in list(self.listeners):
            listener(change)
