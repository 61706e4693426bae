"""Access-control wiring of the app (kept out of ``server.app``): tokens, the control owner,
the Host/Origin guard and CORS at build time; the control owner's listeners at start-up; what
``cotwin serve`` prints. The decisions themselves live in ``server.auth`` (tokens, roles),
``server.control`` (one control owner) and ``server.security`` (Host, Origin, headers)."""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from server.auth import AccessControl, Tokens, load_tokens
from server.control import ControlLock
from server.runner import SimRunner
from server.security import HostOriginGuard, middleware_options
from server.settings import ServerSettings
from server.store import RunStore


def install(app: FastAPI, settings: ServerSettings) -> None:
    """Load (or generate) the tokens, make the control owner, add the middleware; sets
    ``app.state.access`` and ``app.state.control``."""
    op, vw = settings.operator_token, settings.viewer_token
    tokens = load_tokens(
        op.get_secret_value() if op is not None else None,
        vw.get_secret_value() if vw is not None else None,
        settings.token_dir,
    )
    app.state.access = AccessControl(tokens)
    app.state.control = ControlLock()
    if settings.cors_origins:
        from fastapi.middleware.cors import CORSMiddleware

        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST", "PATCH"],
            allow_headers=["Authorization", "Content-Type", "X-Cotwin-Client", "X-Cotwin-Cmd-Id"],
        )
    app.add_middleware(HostOriginGuard, **middleware_options(settings))


def attach(app: FastAPI, runner: SimRunner, store: RunStore | None, hub: Any) -> None:
    """At start-up: control changes go to every WebSocket (``hub``) and into the run store,
    stamped with the simulation time; the telemetry carries the owner."""
    control: ControlLock = app.state.control
    hub.control = control
    control.sim_time = lambda: runner.latest.sim_time_s if runner.latest else None
    control.listeners[:] = [hub.broadcast_event, _ControlRecorder(runner, store)]


class _ControlRecorder:
    """Records each change of the control owner in the run store (a ``control`` event)."""

    def __init__(self, runner: SimRunner, store: RunStore | None) -> None:
        self.runner, self.store = runner, store

    def __call__(self, change: dict[str, Any]) -> None:
        frame = self.runner.latest
        if self.store is not None and frame is not None:
            self.store.record_event(
                frame.generation, "control", change, sim_time_s=frame.sim_time_s
            )


def banner(base: str, tokens: Tokens) -> list[str]:
    """What ``cotwin serve`` prints: the GUI URL (with a generated operator token in its
    fragment, which never reaches a server log), the token files, the 3D view, the API docs."""
    if tokens.operator_file is not None:
        lines = [f"cotwin GUI:     {base}/#token={tokens.operator}"]
    else:
        lines = [f"cotwin GUI:     {base}/ (operator token: COTWIN_OPERATOR_TOKEN)"]
    op = tokens.operator_file or "COTWIN_OPERATOR_TOKEN"
    vw = tokens.viewer_file or "COTWIN_VIEWER_TOKEN"
    lines.append(f"cotwin tokens:  operator {op}, viewer {vw}")
    lines.append(f"cotwin 3D view: {base}/viewer/")
    lines.append(f"cotwin API:     {base}/docs")
    return lines
