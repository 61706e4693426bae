"""Rate limits on commands, per client: a token bucket each.

A client (its token, else its peer address: :func:`client_key`) has a bucket of ``burst``
tokens that refills at ``rate_per_s``; every command (REST or WebSocket alike, through
``server.bus.CommandBus``) takes one. An empty bucket refuses the command with 429 and says
when the next token comes (``Retry-After``, whole seconds, at least 1). Reads (state, health,
telemetry, runs) are not commands and are not limited. Times from ``time.monotonic`` [s].

The table of buckets is bounded (``max_clients``): the buckets idle longest go first (a full
bucket carries no information, so forgetting one is harmless).
"""

from __future__ import annotations

import hashlib
import math
import threading
import time
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass


@dataclass
class _Bucket:
    tokens: float
    t: float


class RateLimiter:
    """Token buckets per client key; thread-safe (REST, WebSocket and the 3D view share it)."""

    def __init__(
        self,
        rate_per_s: float,
        burst: int,
        max_clients: int = 10_000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not rate_per_s > 0 or burst < 1:
            raise ValueError("rate_per_s must be > 0 and burst >= 1")
        self.rate = float(rate_per_s)
        self.burst = int(burst)
        self.max_clients = max_clients
        self._clock = clock
        self._buckets: OrderedDict[str, _Bucket] = OrderedDict()
        self._lock = threading.Lock()

    def acquire(self, key: str) -> float:
        """Take one token for ``key``: 0.0 when granted, else the seconds until one is due."""
        now = self._clock()
        with self._lock:
            b = self._buckets.pop(key, None)
            if b is None:
                b = _Bucket(float(self.burst), now)
            else:
                b.tokens = min(float(self.burst), b.tokens + (now - b.t) * self.rate)
                b.t = now
            self._buckets[key] = b  # most recent last
            while len(self._buckets) > self.max_clients:
                self._buckets.popitem(last=False)
            if b.tokens >= 1.0:
                b.tokens -= 1.0
                return 0.0
            return (1.0 - b.tokens) / self.rate


def retry_after(wait_s: float) -> str:
    """``Retry-After`` in whole seconds (at least 1)."""
    return str(max(1, math.ceil(wait_s)))


def client_key(token: str | None, peer: str | None) -> str:
    """Who a command counts against: its token (hashed: never kept in clear), else the peer's
    address (``"?"`` when unknown)."""
    if token:
        return "token:" + hashlib.sha256(token.encode()).hexdigest()[:16]
    return f"peer:{peer or '?'}"


def bearer(authorization: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (None without one)."""
    if not authorization:
        return None
    scheme, _, value = authorization.partition(" ")
    return value.strip() or None if scheme.lower() == "bearer" else None
