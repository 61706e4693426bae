"""How errors come back to clients: one shape for REST and WebSocket.

Every refusal is ``{"detail": [{"loc": [...], "msg": "...", "type": "..."}]}`` (FastAPI's own
validation shape), with the HTTP status saying why:

* 422: the request is malformed (pydantic) or the twin refused its values (``ValueError``);
* 409: the request is well formed but the cell's state does not allow it now (an exception
  flagged as a conflict: ``status_code = 409``, ``conflict = True`` or "Conflict"/"State" in
  its class name);
* 503: the simulation thread is not running; 504: it did not answer in time.

A twin exception may carry ``field`` (or ``loc``) to name the offending field (a dotted key
such as ``controller.impedance.K_trans`` becomes a path in ``loc``); otherwise the field is the
first of the request's own field names that the message names ("hole must be in
0..5" → ``["body", "hole"]``), else the whole body. A message saying "already" (a hole that
already has a screw) reads as a conflict (409).
"""

from __future__ import annotations

import concurrent.futures
import re
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from server.runner import RunnerStopped


class ApiError(Exception):
    """An error with an HTTP status and FastAPI-style ``detail`` items."""

    def __init__(
        self, status: int, detail: list[dict[str, Any]], headers: dict[str, str] | None = None
    ) -> None:
        super().__init__(detail[0]["msg"] if detail else str(status))
        self.status = status
        self.detail = detail
        self.headers = headers

    def body(self) -> dict[str, Any]:
        return {"detail": self.detail}


def _is_conflict(exc: BaseException) -> bool:
    if getattr(exc, "status_code", None) == 409 or getattr(exc, "conflict", False) is True:
        return True
    name = type(exc).__name__
    return "Conflict" in name or "State" in name or " already " in f" {exc} "


def _loc(
    exc: BaseException, prefix: tuple[str | int, ...], fields: Sequence[str] = ()
) -> list[str | int]:
    field = getattr(exc, "loc", None) or getattr(exc, "field", None)
    if field is None:
        text = str(exc)
        named = [(m.start(), f) for f in fields if (m := re.search(rf"\b{re.escape(f)}\b", text))]
        if not named:
            return list(prefix)
        field = min(named)[1]
    if isinstance(field, list | tuple):
        return [*prefix, *field]
    return [*prefix, *field_path(str(field))]


def field_path(field: str) -> list[str | int]:
    """A dotted key as a ``loc`` path: ``"impedance.tau_max.0"`` → ``["impedance", "tau_max",
    0]`` (a twin names a config value by its dotted key)."""
    return [int(p) if p.isdigit() else p for p in field.split(".") if p]


def from_validation(exc: ValidationError, prefix: tuple[str | int, ...]) -> ApiError:
    """A pydantic error → 422 with each field named."""
    items = [
        {"loc": [*prefix, *e["loc"]], "msg": e["msg"], "type": e["type"]}
        for e in exc.errors(include_url=False, include_context=False)
    ]
    return ApiError(422, items)


def from_exception(
    exc: BaseException, prefix: tuple[str | int, ...] = ("body",), fields: Sequence[str] = ()
) -> ApiError:
    """Map what a command raised to an :class:`ApiError` (``fields``: the request's fields)."""
    if isinstance(exc, ApiError):
        return exc
    if isinstance(exc, ValidationError):
        return from_validation(exc, prefix)
    if isinstance(exc, RunnerStopped):
        return ApiError(503, [{"loc": [], "msg": str(exc), "type": "unavailable"}])
    if isinstance(exc, TimeoutError | concurrent.futures.TimeoutError):
        msg = "the simulation did not answer in time"
        return ApiError(504, [{"loc": [], "msg": msg, "type": "timeout"}])
    if isinstance(exc, ValueError | KeyError | TypeError):
        msg = str(exc.args[0]) if isinstance(exc, KeyError) and exc.args else str(exc)
        status = 409 if _is_conflict(exc) else 422
        kind = "conflict" if status == 409 else "value_error"
        return ApiError(status, [{"loc": _loc(exc, prefix, fields), "msg": msg, "type": kind}])
    msg = f"{type(exc).__name__}: {exc}"
    return ApiError(500, [{"loc": [], "msg": msg, "type": "internal"}])
