"""How errors come back to clients: one shape for REST and WebSocket.

Every refusal is ``{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}`` (FastAPI's own
validation shape), with the HTTP status saying why:

* 422: the request is malformed (pydantic) or the twin refused its values
  (:class:`sim.errors.CommandError`; its ``field``, a dotted key, becomes a path in ``loc``);
* 409: the request is well formed but the cell's state does not allow it now
  (:class:`sim.errors.ConflictError`);
* 413: the body is over the size limit; 429: too many commands from this client;
* 503: the simulation thread is not running; 504: it did not answer in time;
* 500: anything else (a ``TypeError``, ``KeyError``, any bug): logged with its traceback under
  a trace id, which the body carries (``trace_id``) so that a report can be matched to the log.

The mapping is by class only: never by a class name or the words of a message.
"""

from __future__ import annotations

import concurrent.futures
import logging
import uuid
from typing import Any

from pydantic import ValidationError

from server.runner import RunnerStopped
from sim.errors import CommandError, ConflictError

log = logging.getLogger("cotwin.server")


class ApiError(Exception):
    """An error with an HTTP status and FastAPI-style ``detail`` items."""

    def __init__(
        self,
        status: int,
        detail: list[dict[str, Any]],
        trace_id: str | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(detail[0]["msg"] if detail else str(status))
        self.status = status
        self.detail = detail
        self.trace_id = trace_id
        self.headers = headers or {}

    def body(self) -> dict[str, Any]:
        out: dict[str, Any] = {"detail": self.detail}
        if self.trace_id is not None:
            out["trace_id"] = self.trace_id
        return out


def error(status: int, msg: str, kind: str, loc: list[str | int] | None = None) -> ApiError:
    """A one-item :class:`ApiError`."""
    return ApiError(status, [{"loc": loc or [], "msg": msg, "type": kind}])


def field_path(field: str) -> list[str | int]:
    """A dotted key as a ``loc`` path: ``"impedance.tau_max.0"`` → ``["impedance", "tau_max",
    0]`` (a twin names a config value by its dotted key)."""
    return [int(p) if p.isascii() and p.isdigit() else p for p in field.split(".") if p]


def from_validation(exc: ValidationError, prefix: tuple[str | int, ...]) -> ApiError:
    """A pydantic error → 422 with each field named."""
    items = [
        {"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]}
        for e in exc.errors(include_url=False, include_context=False)
    ]
    return ApiError(422, items)


def internal(exc: BaseException, where: str) -> ApiError:
    """A 500 for an unexpected exception: logged with its traceback under a new trace id."""
    trace_id = uuid.uuid4().hex[:16]
    log.error("internal error in %s [trace %s]", where, trace_id, exc_info=exc)
    msg = f"internal error (trace id {trace_id}); the server log has the details"
    return ApiError(500, [{"loc": [], "msg": msg, "type": "internal"}], trace_id=trace_id)


def from_exception(
    exc: BaseException, prefix: tuple[str | int, ...] = ("body",), where: str = "command"
) -> ApiError:
    """Map what a command raised to an :class:`ApiError` (see the module docstring)."""
    if isinstance(exc, ApiError):
        return exc
    if isinstance(exc, ValidationError):
        return from_validation(exc, prefix)
    if isinstance(exc, RunnerStopped):
        return error(503, str(exc), "unavailable")
    if isinstance(exc, TimeoutError | concurrent.futures.TimeoutError):
        return error(504, "the simulation did not answer in time", "timeout")
    if isinstance(exc, CommandError):
        status = 409 if isinstance(exc, ConflictError) else 422
        loc = list(prefix) if exc.field is None else [*prefix, *_loc(exc.field)]
        kind = "conflict" if status == 409 else "value_error"
        return error(status, str(exc), kind, loc)
    return internal(exc, where)


def _loc(field: Any) -> list[str | int]:
    if isinstance(field, list | tuple):
        return list(field)
    return field_path(str(field))
