"""Which of a snapshot's events are new since the previous publication.

The twin's snapshot carries its recent events (a bounded log); the runner publishes ~60 times
a second while the twin ticks 1000 times, so a frame must forward each event exactly once.
An event with a ``seq`` (or ``id``) is new when that number is above the last one seen;
otherwise its JSON text is remembered in a bounded window.
"""

from __future__ import annotations

import collections
import json
from typing import Any


class EventTracker:
    """Remembers which events were already forwarded (one per twin generation)."""

    def __init__(self, window: int = 4096) -> None:
        self._last_seq: float = -1.0
        self._seen: set[str] = set()
        self._order: collections.deque[str] = collections.deque()
        self._window = window

    def new_events(self, data: dict[str, Any]) -> list[dict[str, Any]]:
        events = data.get("events") or []
        fresh: list[dict[str, Any]] = []
        for ev in events:
            if not isinstance(ev, dict):
                ev = {"kind": "event", "text": str(ev)}
            seq = ev.get("seq", ev.get("id"))
            if isinstance(seq, int | float) and not isinstance(seq, bool):
                if seq > self._last_seq:
                    self._last_seq = float(seq)
                    fresh.append(ev)
                continue
            key = json.dumps(ev, sort_keys=True, default=str)
            if key in self._seen:
                continue
            self._seen.add(key)
            self._order.append(key)
            if len(self._order) > self._window:
                self._seen.discard(self._order.popleft())
            fresh.append(ev)
        return fresh
