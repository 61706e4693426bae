"""The error statuses each kind of route documents in the OpenAPI (``responses=``), all in the
one shape of ``server.errors`` (:class:`server.schemas.ErrorResponse`)."""

from __future__ import annotations

from typing import Any

from server.schemas import ErrorResponse

_WHY: dict[int, str] = {
    400: "the body could not be read",
    401: "no token, or an unknown one",
    403: "the token's role may not do this",
    404: "no such resource",
    409: "not allowed in the cell's current state",
    413: "the request body is over the size limit",
    422: "invalid request (field and reason)",
    429: "too many commands from this client (see Retry-After)",
    500: "internal error, logged under the body's trace_id",
    503: "the simulation is not running",
    504: "the simulation did not answer in time",
}

Responses = dict[int | str, dict[str, Any]]


def responses(*codes: int) -> Responses:
    """``responses=`` for these status codes."""
    out: Responses = {}
    for code in codes:
        entry: dict[str, Any] = {"model": ErrorResponse, "description": _WHY[code]}
        if code == 429:
            entry["headers"] = {
                "Retry-After": {"description": "seconds", "schema": {"type": "integer"}}
            }
        out[code] = entry
    return out


#: a command (POST/PATCH that acts on the cell or its clock)
COMMAND = responses(400, 401, 403, 409, 413, 422, 429, 500, 503, 504)
#: a read of the live twin
READ = responses(401, 403, 413, 422, 500, 503, 504)
#: a read of the run store
STORE = responses(401, 403, 404, 413, 422, 500)
