"""Settings of the web service (one typed object, validated at load).

Defaults come from the code, then ``COTWIN_*`` environment variables, then explicit keyword
arguments (the CLI's flags). Nothing here knows about the cell: the twin has its own config.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, SecretStr

_REPO_ROOT = Path(__file__).resolve().parent.parent


def _default_frontend_dir() -> Path:
    """The operator page's folder: $COTWIN_FRONTEND_DIR, next to the package, or ./frontend."""
    env = os.environ.get("COTWIN_FRONTEND_DIR")
    if env:
        return Path(env)
    here = _REPO_ROOT / "frontend"
    return here if here.is_dir() else Path.cwd() / "frontend"


class ServerSettings(BaseModel):
    """How the server runs: addresses, pacing, telemetry rate, 3D viewer, run store."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    host: str = "127.0.0.1"
    port: int = Field(8000, ge=0, le=65535)
    viser_port: int = Field(8080, ge=0, le=65535, description="port of the viser 3D view")
    viewer: bool = Field(True, description="start the viser 3D view")
    vision_worker: bool = Field(
        True, description="screw detections on a worker thread, off the 1 kHz loop"
    )
    viewer_hz: float = Field(30.0, ge=1.0, le=60.0, description="3D view update rate")
    viewer_shadows: bool = Field(
        True,
        description="the 3D view's lights cast shadows (off: more frames a second with "
        "software WebGL, in a browser without a GPU)",
    )
    speed: float = Field(1.0, gt=0.0, description="initial real-time factor target (inf = max)")
    seed: int = 0
    telemetry_hz: float = Field(60.0, ge=50.0, le=200.0, description="WebSocket telemetry rate")
    db_path: Path | None = Field(
        Path("runs/cotwin.db"), description="SQLite run store; None disables recording"
    )
    frontend_dir: Path = Field(default_factory=_default_frontend_dir)
    run_executors: tuple[Literal["local", "ray"], ...] = Field(
        ("local", "ray"), description="executors a sweep may ask for"
    )
    run_workers: int | None = Field(
        None, ge=1, le=256, description="worker processes for scripted runs (default: one a core)"
    )
    # Access control (server.auth, server.security): see server/README.md "Access control".
    operator_token: SecretStr | None = Field(None, description="None: generated and stored")
    viewer_token: SecretStr | None = Field(None, description="None: generated and stored")
    state_dir: Path | None = Field(None, description="generated tokens; None: the store's folder")
    allowed_hosts: tuple[str, ...] = Field((), description="Host names besides the server's own")
    allowed_origins: tuple[str, ...] = Field((), description="Origins besides the server's own")
    cors_origins: tuple[str, ...] = Field((), description="CORS on for these origins only")
    # Bounds (server.bodylimit, server.ratelimit, server.serving): sizes in bytes, times in s.
    max_body_bytes: int = Field(64 * 1024, ge=1024, description="request body limit (413)")
    command_rate_per_s: float = Field(
        20.0, ge=0.0, description="commands per second per client (429); 0 = no limit"
    )
    command_burst: int = Field(100, ge=1, description="commands a client may send at once")
    header_timeout_s: float = Field(10.0, gt=0.0, description="time to send request headers")
    keep_alive_s: int = Field(5, ge=1, description="idle keep-alive connections closed after")
    max_connections: int = Field(512, ge=16, description="connections + tasks, then 503")
    max_header_bytes: int = Field(16 * 1024, ge=1024, description="request line + headers")
    ws_max_bytes: int = Field(1024 * 1024, ge=1024, description="one WebSocket message")

    @classmethod
    def from_env(cls, **overrides: Any) -> ServerSettings:
        """Build settings from ``COTWIN_*`` variables, then ``overrides`` (which win)."""
        env: dict[str, Any] = {}
        names = {
            "COTWIN_HOST": "host",
            "COTWIN_PORT": "port",
            "COTWIN_VISER_PORT": "viser_port",
            "COTWIN_SPEED": "speed",
            "COTWIN_SEED": "seed",
            "COTWIN_TELEMETRY_HZ": "telemetry_hz",
            "COTWIN_VIEWER_HZ": "viewer_hz",
            "COTWIN_DB": "db_path",
            "COTWIN_RUN_WORKERS": "run_workers",
            "COTWIN_OPERATOR_TOKEN": "operator_token",
            "COTWIN_VIEWER_TOKEN": "viewer_token",
            "COTWIN_STATE_DIR": "state_dir",
            "COTWIN_MAX_BODY_BYTES": "max_body_bytes",
            "COTWIN_COMMAND_RATE": "command_rate_per_s",
            "COTWIN_COMMAND_BURST": "command_burst",
        }
        lists = {
            "COTWIN_ALLOWED_HOSTS": "allowed_hosts",
            "COTWIN_ALLOWED_ORIGINS": "allowed_origins",
            "COTWIN_CORS_ORIGINS": "cors_origins",
        }
        for var, field in lists.items():
            if os.environ.get(var):
                env[field] = tuple(x.strip() for x in os.environ[var].split(",") if x.strip())
        for var, field in names.items():
            if var in os.environ:
                env[field] = os.environ[var]
        switches = {  # on unless set to one of OFF
            "COTWIN_VIEWER": "viewer",
            "COTWIN_VIEWER_SHADOWS": "viewer_shadows",
            "COTWIN_VISION_WORKER": "vision_worker",  # off: detections inline in the tick
        }
        for var, field in switches.items():
            if os.environ.get(var, "").lower() in {"0", "false", "no", "off"}:
                env[field] = False
        if env.get("db_path") in {"", "none", "off"}:
            env["db_path"] = None
        env.update(overrides)
        return cls.model_validate(env)

    @property
    def token_dir(self) -> Path:
        """Where generated tokens are kept: ``state_dir``, else the run store's folder, else
        ``./runs``."""
        if self.state_dir is not None:
            return self.state_dir
        return self.db_path.parent if self.db_path is not None else Path("runs")

    @property
    def swagger_dir(self) -> Path:
        """swagger-ui-dist, installed by ``npm ci``: ``/docs`` works without internet."""
        return self.frontend_dir / "node_modules" / "swagger-ui-dist"

    @property
    def uplot_dir(self) -> Path:
        """uPlot's distribution folder, installed by ``npm ci`` (never copied into the repo)."""
        return self.frontend_dir / "node_modules" / "uplot" / "dist"
