"""uvicorn as the service runs it: connection limits and timeouts (``serve()`` and the tests).

* ``timeout_keep_alive``: an idle keep-alive connection is closed after ``keep_alive_s``;
* a header-read timeout (uvicorn has none): a connection whose request line and headers are not
  complete ``header_timeout_s`` after it opened, or after its previous response, is closed
  (300 half-sent requests no longer stay open). Built on uvicorn's httptools protocol (the one
  ``uvicorn[standard]`` picks); with only h11 installed the timeout is off and a warning says so;
* ``limit_concurrency``: more than ``max_connections`` connections and tasks → 503;
* ``h11_max_incomplete_event_size``: the request line and headers at most ``max_header_bytes``
  (with the h11 protocol; httptools keeps its own bound);
* ``ws_max_size``: a WebSocket message at most ``ws_max_bytes`` (the connection is closed with
  1009 otherwise); HTTP bodies are bounded by ``server.bodylimit``.

Times in seconds, sizes in bytes.
"""

from __future__ import annotations

import asyncio
import logging
from typing import Any

import uvicorn

from server.settings import ServerSettings

log = logging.getLogger("cotwin.server")


def header_timeout_protocol(timeout_s: float) -> type[asyncio.Protocol] | None:
    """uvicorn's httptools protocol with a header-read timeout (None without httptools)."""
    try:
        from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
    except ImportError:  # pragma: no cover - uvicorn[standard] brings httptools
        return None

    class HeaderTimeoutProtocol(HttpToolsProtocol):
        _header_timer: asyncio.TimerHandle | None = None

        def _arm(self) -> None:
            self._disarm()
            self._header_timer = self.loop.call_later(timeout_s, self._headers_too_slow)

        def _disarm(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _headers_too_slow(self) -> None:
            self._header_timer = None
            if not self.transport.is_closing():
                log.debug("closing %s: request headers not complete in %gs", self.client, timeout_s)
                self.transport.close()

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm()

        def on_headers_complete(self) -> None:
            self._disarm()
            super().on_headers_complete()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()  # the next request on this keep-alive connection: same rule

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return HeaderTimeoutProtocol


def uvicorn_config(app: Any, settings: ServerSettings, **overrides: Any) -> uvicorn.Config:
    """The ``uvicorn.Config`` of the service for ``app`` (``overrides``: e.g. the log level)."""
    kw: dict[str, Any] = {
        "host": settings.host,
        "port": settings.port,
        "log_level": "warning",
        "ws_ping_interval": 20,
        "timeout_keep_alive": settings.keep_alive_s,
        "limit_concurrency": settings.max_connections,
        "h11_max_incomplete_event_size": settings.max_header_bytes,
        "ws_max_size": settings.ws_max_bytes,
    }
    proto = header_timeout_protocol(settings.header_timeout_s)
    if proto is not None:
        kw["http"] = proto
    else:  # pragma: no cover
        log.warning("httptools missing: no header-read timeout (install uvicorn[standard])")
    kw.update(overrides)
    return uvicorn.Config(app, **kw)
