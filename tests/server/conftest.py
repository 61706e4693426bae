"""Fixtures for the web-service tests: apps on the real Twin, live uvicorn servers on free ports,
and ``FakeTwin``, a tiny stand-in for ``sim.twin.Twin`` used only by the runner's pacing tests
(the Twin's interface and a one-body MuJoCo model, no cell logic), so that they measure the
runner rather than the physics."""

from __future__ import annotations

import copy
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import mujoco
import pytest
import uvicorn
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ServerSettings
from sim import errors as sim_errors
from sim.port import MjArrays
from sim.snapshot import blank

#: The tokens the test servers run with (issue 11's contract: ``COTWIN_OPERATOR_TOKEN`` and
#: ``COTWIN_VIEWER_TOKEN``; REST ``Authorization: Bearer``, WebSocket ``?token=``).
OPERATOR_TOKEN = "test-operator-token"
VIEWER_TOKEN = "test-viewer-token"
OP_HEADERS = {"Authorization": f"Bearer {OPERATOR_TOKEN}"}
VIEWER_HEADERS = {"Authorization": f"Bearer {VIEWER_TOKEN}"}


def with_token(ws_url: str, token: str = OPERATOR_TOKEN) -> str:
    """A WebSocket URL carrying ``?token=``."""
    return f"{ws_url}{'&' if '?' in ws_url else '?'}token={token}"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def real_twin_factory(seed: int = 0) -> Callable[[], Any]:
    def make() -> Any:
        from sim.twin import Twin

        return Twin(seed=seed)

    return make


class LiveServer:
    """uvicorn in a thread on 127.0.0.1:<free port>."""

    def __init__(self, settings: ServerSettings, twin_factory: Callable[[], Any] | None) -> None:
        self.settings = settings
        self.app = create_app(settings, twin_factory=twin_factory)
        self.port = settings.port
        config = uvicorn.Config(
            self.app, host="127.0.0.1", port=self.port, log_level="warning", ws_ping_interval=None
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    @property
    def ws_url(self) -> str:
        """``/ws`` with the operator token (``with_token(plain_ws_url, ...)`` for another)."""
        return with_token(self.plain_ws_url)

    @property
    def plain_ws_url(self) -> str:
        return f"ws://127.0.0.1:{self.port}/ws"

    def __enter__(self) -> LiveServer:
        self.thread.start()
        deadline = time.monotonic() + 120
        while not self.server.started:
            if not self.thread.is_alive() or time.monotonic() > deadline:
                raise RuntimeError("the server did not start")
            time.sleep(0.05)
        return self

    def __exit__(self, *exc: object) -> None:
        self.server.should_exit = True
        self.thread.join(30)


def make_settings(tmp_path: Path, viewer: bool = False, **kw: Any) -> ServerSettings:
    return ServerSettings(
        host="127.0.0.1",
        port=free_port(),
        viser_port=free_port(),
        viewer=viewer,
        db_path=tmp_path / "runs.db",
        **{
            "operator_token": OPERATOR_TOKEN,
            "viewer_token": VIEWER_TOKEN,
            "allowed_hosts": ("testserver",),  # TestClient's Host header
            **kw,
        },
    )


@pytest.fixture(scope="module")
def client(tmp_path_factory: pytest.TempPathFactory) -> Iterator[TestClient]:
    """One app on the real Twin for the whole module (the Twin takes a while to build)."""
    settings = make_settings(tmp_path_factory.mktemp("api"))
    app = create_app(settings, twin_factory=real_twin_factory())
    with TestClient(app, headers=OP_HEADERS) as c:
        yield c


# ---------------------------------------------------------------- FakeTwin
_XML = """
<mujoco><worldbody>
  <site name="X_B" size="0.01"/>
  <body name="ball" pos="0 0 0.5"><joint name="slide" type="slide" axis="0 0 1"/>
    <geom size="0.05"/><site name="X_E" size="0.01"/>
  </body>
  <camera name="d435i" pos="1 0 1" xyaxes="0 1 0 -1 0 1"/>
</worldbody></mujoco>
"""


class CommandError(sim_errors.CommandError):
    """The FakeTwin's refusals: the twin's own kind (a 422)."""


@dataclass(frozen=True)
class Snap:
    """The FakeTwin's snapshot: its own dict on the wire, a blank typed one for the 3D view."""

    data: dict[str, Any]

    def to_dict(self) -> dict[str, Any]:
        return self.data

    def __getattr__(self, name: str) -> Any:
        return getattr(blank(self.data["sim_time_s"]), name)


@dataclass
class _World:
    model: mujoco.MjModel
    data: mujoco.MjData


@dataclass
class FakeTwin:
    seed: int = 0
    tick_cost_s: float = 0.0
    dt: float = 0.001
    ticks: int = 0
    fsm_state: str = "IDLE"
    screws: list[dict[str, Any]] = field(default_factory=list)
    events: list[dict[str, Any]] = field(default_factory=list)
    gains: dict[str, float] = field(default_factory=lambda: {"K_f_z": 0.003})
    pushes: list[tuple[Any, ...]] = field(default_factory=list)

    def __post_init__(self) -> None:
        m = mujoco.MjModel.from_xml_string(_XML)
        self.world = _World(m, mujoco.MjData(m))

    def step(self, n: int = 1) -> Snap:
        for _ in range(n):
            if self.tick_cost_s:
                end = time.perf_counter() + self.tick_cost_s
                while time.perf_counter() < end:
                    pass
            self.ticks += 1
        # Move the ball so that the 3D view has something to stream.
        self.world.data.qpos[0] = 0.1 * math.sin(self.ticks * self.dt)
        return self.snapshot()

    def advance(self, n: int = 1) -> None:
        self.step(n)

    @property
    def n_holes(self) -> int:
        return 6

    def mj_model(self) -> mujoco.MjModel:
        return copy.deepcopy(self.world.model)

    def mj_arrays(self) -> MjArrays:
        d = self.world.data
        return MjArrays(d.qpos.copy(), d.qvel.copy(), d.mocap_pos.copy(), d.mocap_quat.copy())

    def snapshot(self) -> Snap:
        return Snap(
            {
                "sim_time_s": self.ticks * self.dt,
                "fsm_state": self.fsm_state,
                "screws": list(self.screws),
                "events": list(self.events[-20:]),
                "F_ext_T": [0.0] * 6,
                "F_ext_E": [0.0] * 6,
                "F_H": [0.0] * 6,
                "E": 0.0,
                "x": [0.5, 0.0, 0.3],
                "x_c": [0.5, 0.0, 0.3],
                "drill": {"on": False},
                "vision": {},
                "fault": None,
            }
        )

    def reset(self, seed: int | None = None) -> None:
        self.ticks = 0
        self.fsm_state = "IDLE"
        self.screws.clear()
        self.events.clear()

    def _event(self, kind: str, **data: Any) -> None:
        self.events.append(
            {"seq": len(self.events), "t": self.ticks * self.dt, "kind": kind, **data}
        )

    def press(self, button: str, source: str = "api", cmd_id: str | None = None) -> str:
        if button not in {"GO", "REST"}:
            raise CommandError(f"unknown button {button!r}")
        self.fsm_state = "S1" if button == "GO" else "S3"
        self._event("button", button=button, source=source)
        return self.fsm_state

    def place_screw(self, hole: int | None = None, xy: Any = None) -> int:
        if hole is not None and not 0 <= hole < 6:
            err = CommandError(f"hole must be in 0..5, got {hole}")
            err.field = "hole"  # type: ignore[attr-defined]
            raise err
        self.screws.append({"id": len(self.screws), "hole": hole, "status": "holding"})
        return len(self.screws) - 1

    def push(self, point: str, force: Any, torque: Any, duration_s: float) -> None:
        self.pushes.append((point, force, torque, duration_s))

    def set_gains(self, changes: dict[str, Any]) -> dict[str, float]:
        for k, v in changes.items():
            if k not in self.gains:
                raise CommandError(f"unknown gain {k!r}")
            self.gains[k] = float(v)
        return dict(self.gains)

    def get_gains(self) -> dict[str, float]:
        return dict(self.gains)


@pytest.fixture
def fake_twin() -> type[FakeTwin]:
    return FakeTwin


@pytest.fixture
def command_error() -> type[CommandError]:
    return CommandError


@pytest.fixture
def settings_for(tmp_path: Path) -> Callable[..., ServerSettings]:
    """``settings_for(viewer=False, **kw)``: settings on free loopback ports, DB under tmp."""
    return lambda viewer=False, **kw: make_settings(tmp_path, viewer=viewer, **kw)


@pytest.fixture
def live_server() -> Callable[..., LiveServer]:
    """``with live_server(settings, twin_factory) as srv:`` a real uvicorn on 127.0.0.1."""
    return LiveServer


@pytest.fixture
def twin_factory() -> Callable[[], Any]:
    """A factory of the real Twin (seed 0)."""
    return real_twin_factory()


@pytest.fixture(scope="module")
def live_app(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One real uvicorn server on the real Twin for the whole module (viewer off)."""
    with LiveServer(make_settings(tmp_path_factory.mktemp("live")), real_twin_factory()) as srv:
        yield srv
