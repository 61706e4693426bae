"""The one place where requests are authorised: two roles, two bearer tokens.

Roles: ``viewer`` may read state, telemetry, gains, runs and the 3D view; ``operator`` may also
press buttons, place screws, push the robot, change gains and drive the simulation clock.

Tokens (:class:`Tokens`): ``COTWIN_OPERATOR_TOKEN`` / ``COTWIN_VIEWER_TOKEN`` (or the settings'
``operator_token`` / ``viewer_token``) when given; otherwise each is generated on first start
(``secrets.token_urlsafe(32)``), written to ``<state_dir>/operator.token`` /
``viewer.token`` with mode 0600 and read back on the next start. There is no default secret.
A given token must have at least :data:`MIN_TOKEN_LEN` characters and the two must differ.

Where a token comes from: REST ``Authorization: Bearer <token>``; the WebSocket ``?token=``;
the proxied 3D view the ``cotwin_token`` cookie or ``?token=``. Tokens are compared in constant
time (``hmac.compare_digest``). No token → 401 (``WWW-Authenticate: Bearer``); a token of too
low a role → 403; both in the project's error shape.

REST routes depend on ``authorise(role)``; an operator route also claims the single control
(``server.control``) for the caller's client id (``X-Cotwin-Client`` header), except the
take-over route itself (``claim=False``). The WebSocket and the command bus call
:meth:`AccessControl.check` / :meth:`AccessControl.require`.
"""

from __future__ import annotations

import hmac
import logging
import os
import secrets
import stat
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from fastapi import Request

from server.errors import ApiError

log = logging.getLogger("cotwin.auth")

Role = Literal["viewer", "operator"]
_RANK: dict[str, int] = {"viewer": 1, "operator": 2}
MIN_TOKEN_LEN = 16
CLIENT_HEADER = "x-cotwin-client"
DEFAULT_CLIENT = "default"
TOKEN_COOKIE = "cotwin_token"
CLIENT_COOKIE = "cotwin_client"
_MAX_CLIENT_LEN = 64


@dataclass(frozen=True)
class Tokens:
    """The two secrets, and whether each was generated (and where it is stored)."""

    operator: str
    viewer: str
    operator_file: Path | None = None
    viewer_file: Path | None = None

    def __repr__(self) -> str:  # never print a secret by accident
        return f"Tokens(operator_file={self.operator_file}, viewer_file={self.viewer_file})"


def _validate(name: str, token: str) -> str:
    token = token.strip()
    if len(token) < MIN_TOKEN_LEN:
        raise ValueError(f"the {name} token must have at least {MIN_TOKEN_LEN} characters")
    return token


def stored_token(path: Path) -> str:
    """The token in ``path``, created (0600, ``secrets.token_urlsafe(32)``) if missing. A file
    readable by others is tightened to 0600 (with a warning)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
    except FileExistsError:
        return _read_stored(path)
    token = secrets.token_urlsafe(32)
    with os.fdopen(fd, "w") as f:
        f.write(token + "\n")
    log.info("generated a token in %s", path)
    return token


def _read_stored(path: Path) -> str:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        log.warning("%s was readable by others (mode %o): set to 0600", path, mode)
        path.chmod(0o600)
    token = path.read_text().strip()
    if len(token) < MIN_TOKEN_LEN:
        raise ValueError(f"{path} holds no usable token: delete it to generate a new one")
    return token


def load_tokens(operator: str | None, viewer: str | None, state_dir: Path) -> Tokens:
    """The tokens given, else those stored in ``state_dir`` (generated on first start)."""
    op_file = vw_file = None
    if operator:
        op = _validate("operator", operator)
    else:
        op_file = state_dir / "operator.token"
        op = stored_token(op_file)
    if viewer:
        vw = _validate("viewer", viewer)
    else:
        vw_file = state_dir / "viewer.token"
        vw = stored_token(vw_file)
    if hmac.compare_digest(op.encode(), vw.encode()):
        raise ValueError("the operator and viewer tokens must differ")
    return Tokens(op, vw, op_file, vw_file)


def bearer(header: str | None) -> str | None:
    """The token of an ``Authorization: Bearer <token>`` header (None if absent)."""
    if not header:
        return None
    scheme, _, value = header.strip().partition(" ")
    if scheme.lower() != "bearer":
        return None
    return value.strip() or None


def client_id(value: str | None) -> str:
    """A caller's client id (header/query/cookie), cleaned: printable, at most 64 chars."""
    text = "".join(ch for ch in (value or "") if ch.isprintable()).strip()[:_MAX_CLIENT_LEN]
    return text or DEFAULT_CLIENT


def _error(status: int, msg: str, kind: str) -> ApiError:
    headers = {"WWW-Authenticate": 'Bearer realm="cotwin"'} if status == 401 else None
    return ApiError(
        status, [{"loc": ["header", "authorization"], "msg": msg, "type": kind}], headers=headers
    )


class AccessControl:
    """Maps a token to its role, in constant time."""

    def __init__(self, tokens: Tokens) -> None:
        self.tokens = tokens
        self._table = ((tokens.operator.encode(), "operator"), (tokens.viewer.encode(), "viewer"))

    def role_of(self, token: str | None) -> Role | None:
        """``operator``, ``viewer`` or None (no or an unknown token)."""
        if not token:
            return None
        given = token.encode()
        found: Role | None = None
        for secret, role in self._table:  # compare with every secret: no early exit
            if hmac.compare_digest(given, secret):
                found = "operator" if role == "operator" else "viewer"
        return found

    def check(self, token: str | None, role: Role) -> bool:
        """Whether a caller holding ``token`` may act as ``role``."""
        have = self.role_of(token)
        return have is not None and _RANK[have] >= _RANK[role]

    def require(self, token: str | None, role: Role) -> Role:
        """The caller's role, or :class:`ApiError` 401 (no/unknown token) / 403 (too low)."""
        have = self.role_of(token)
        if have is None:
            msg = "a token is required" if not token else "unknown token"
            raise _error(401, f"{msg}: send 'Authorization: Bearer <token>'", "auth")
        if _RANK[have] < _RANK[role]:
            raise _error(403, f"the {have} token may not do this: needs the {role} role", "role")
        return have


def request_token(request: Request) -> str | None:
    """The token of a REST request: the Bearer header (the cookie only for the 3D view)."""
    return bearer(request.headers.get("authorization"))


def document_refusals(routes: Iterable[Any]) -> None:
    """Add 401/403 (and 409 for an operator route that claims control) to the OpenAPI
    answers of every route that depends on :func:`authorise`."""
    from server.schemas import ErrorResponse

    texts = {401: "no or an unknown token", 403: "the token's role is too low"}
    for route in routes:
        dependant = getattr(route, "dependant", None)
        if dependant is None:
            continue
        names = {getattr(d.call, "__name__", "") for d in dependant.dependencies}
        if not any(n.startswith("authorise_") for n in names):
            continue
        answers = dict(texts)
        if "authorise_operator" in names and getattr(route, "path", "") != "/api/control/take":
            answers[409] = "another client holds control (or the cell's state refuses it)"
        for status, text in answers.items():
            route.responses.setdefault(status, {"model": ErrorResponse, "description": text})


def authorise(role: Role, claim: bool = True) -> Callable[[Request], None]:
    """A FastAPI dependency that lets a request through if it may act as ``role``; an operator
    route (``claim``) also needs the control (``server.control``): 409 while another client
    holds it."""

    def _dependency(request: Request) -> None:
        access: AccessControl = request.app.state.access
        have = access.require(request_token(request), role)
        request.state.role = have
        request.state.client = client_id(request.headers.get(CLIENT_HEADER))
        if role == "operator" and claim:
            request.app.state.control.claim(request.state.client)

    _dependency.__name__ = f"authorise_{role}"
    return _dependency
