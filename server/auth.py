"""The one place where requests are authorised.

Every REST route depends on ``authorise(role)`` and the WebSocket calls ``check(token, role)``
before it accepts a connection or applies a command. Today both allow everything (the cell runs
on a trusted network). Operator/viewer tokens go here later: read the ``Authorization: Bearer``
header (or the WebSocket's ``?token=`` query), look the token's role up, and raise
``HTTPException(403)`` when the role is lower than the one the route asks for. Nothing else in
the server checks permissions.

Roles: ``viewer`` may read state and telemetry; ``operator`` may also press buttons, place
screws, push the robot, change gains and drive the simulation clock.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal

from fastapi import Request

Role = Literal["viewer", "operator"]


def check(token: str | None, role: Role) -> bool:
    """Whether a caller holding ``token`` may act as ``role`` (stub: always True)."""
    del token, role
    return True


def authorise(role: Role) -> Callable[[Request], None]:
    """A FastAPI dependency that lets a request through if it may act as ``role``."""

    def _dependency(request: Request) -> None:
        header = request.headers.get("authorization", "")
        token = header.removeprefix("Bearer ").strip() or None
        if not check(token, role):  # pragma: no cover - the stub allows everything
            from fastapi import HTTPException

            raise HTTPException(status_code=403, detail=f"needs role {role!r}")

    _dependency.__name__ = f"authorise_{role}"
    return _dependency
