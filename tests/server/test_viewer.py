"""The viser 3D view: serves its client, follows the sim from a copy, and hand-guides."""

from __future__ import annotations

import asyncio
import contextlib
import time
from types import SimpleNamespace
from typing import Any

import httpx
import numpy as np
import pytest
import viser
from websockets.asyncio.client import connect

from bench.live import viser_camera_hello
from server.auth import AccessControl, Tokens
from server.bus import CommandBus
from server.runner import SimRunner
from server.viewer import ViewerService
from tests.server.conftest import OPERATOR_TOKEN, VIEWER_TOKEN


@pytest.fixture
def viewer_and_twin(twin_factory: Any) -> Any:
    twins: list[Any] = []

    def make() -> Any:
        twins.append(twin_factory())
        return twins[-1]

    runner = SimRunner(make)
    runner.start()
    access = AccessControl(Tokens(OPERATOR_TOKEN, VIEWER_TOKEN))
    viewer = ViewerService(runner, "127.0.0.1", 0, hz=30, bus=CommandBus(runner, None, access))
    viewer.start()
    try:
        yield viewer, twins[0], runner
    finally:
        viewer.stop()
        runner.stop()


def _wait(cond: Any, timeout: float = 60.0) -> bool:
    """Poll ``cond`` until it holds; the deadline is generous (a loaded machine), never a
    bound on how fast it happened."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_viewer_serves_and_streams(viewer_and_twin: Any) -> None:
    viewer, twin, _runner = viewer_and_twin
    assert viewer.port > 0
    r = httpx.get(f"http://127.0.0.1:{viewer.port}/", timeout=10)
    assert r.status_code == 200 and "<html" in r.text.lower()
    # Nobody watching: the published frames are left undrawn.
    n0, k0 = viewer.frames_rendered, viewer.frames_skipped
    assert _wait(lambda: viewer.frames_skipped >= k0 + 10)
    assert viewer.frames_rendered == n0
    # Its MjData is its own (a copy of the published state), never the live one.
    assert viewer.data is not twin.world.data and viewer.model is not twin.world.model

    async def client() -> tuple[int, int]:
        """Messages a viser client gets: it keeps getting them (up to 20, 60 s deadline); and
        the frames drawn while it watches (up to 10, the same deadline)."""
        proto = f"viser-v{viser.__version__}"
        async with connect(f"ws://127.0.0.1:{viewer.port}", subprotocols=[proto]) as ws:  # type: ignore[list-item]
            await ws.send(viser_camera_hello())  # as viser's browser client does on connect
            got = 0
            end = time.monotonic() + 60.0
            while got < 20 and (left := end - time.monotonic()) > 0:
                try:
                    await asyncio.wait_for(ws.recv(), left)
                    got += 1
                except TimeoutError:
                    break
            while viewer.frames_rendered < n0 + 10 and time.monotonic() < end:
                with contextlib.suppress(TimeoutError):  # keep reading while it draws
                    await asyncio.wait_for(ws.recv(), 0.05)
            return got, viewer.frames_rendered - n0

    got, drawn = asyncio.run(client())
    assert got >= 20  # the scene, then the stream of poses
    assert drawn >= 10  # drawn while the client watched
    assert viewer.clients() == 0 or viewer.clients() == 1


def test_drag_handle_pulls_the_flange_with_a_spring(viewer_and_twin: Any) -> None:
    viewer, twin, runner = viewer_and_twin
    pushes: list[tuple[Any, ...]] = []
    original = twin.push

    def spy(point: str, force: Any, torque: Any, duration_s: float) -> Any:
        pushes.append((point, np.asarray(force, float), duration_s))
        return original(point, force, torque, duration_s)

    runner.call_sync(lambda t: setattr(t, "push", spy))
    p = viewer.overlays.flange_position(viewer.data)
    target = SimpleNamespace(position=p + np.array([0.0, 0.0, 0.05]))
    viewer.grant_drag(OPERATOR_TOKEN, "test-operator")  # as the /viewer proxy does
    viewer._on_drag(SimpleNamespace(phase="start", target=target))
    assert _wait(lambda: len(pushes) >= 3)
    point, force, duration = pushes[-1]
    assert point == "flange" and duration > 0
    assert force[2] > 5.0 and abs(force[0]) < force[2] and np.linalg.norm(force) <= 60.0 + 1e-9
    viewer._on_drag(SimpleNamespace(phase="end", target=target))
    time.sleep(0.2)
    n = len(pushes)
    time.sleep(0.3)
    assert len(pushes) == n


@pytest.mark.parametrize(("env", "shadows"), [(None, True), ("0", False), ("off", False)])
def test_the_views_shadows_follow_the_setting(
    twin_factory: Any, monkeypatch: pytest.MonkeyPatch, env: str | None, shadows: bool
) -> None:
    """``COTWIN_VIEWER_SHADOWS`` reaches viser's default lights (cast_shadow) of the live view."""
    from server.settings import ServerSettings

    if env is None:
        monkeypatch.delenv("COTWIN_VIEWER_SHADOWS", raising=False)
    else:
        monkeypatch.setenv("COTWIN_VIEWER_SHADOWS", env)
    settings = ServerSettings.from_env(db_path=None)
    assert settings.viewer_shadows is shadows
    calls: list[bool] = []
    orig = viser.SceneApi.configure_default_lights

    def spy(self: Any, enabled: bool = True, cast_shadow: bool = True) -> None:
        calls.append(cast_shadow)
        orig(self, enabled, cast_shadow)

    monkeypatch.setattr(viser.SceneApi, "configure_default_lights", spy)
    runner = SimRunner(twin_factory)
    runner.start()
    viewer = ViewerService(runner, "127.0.0.1", 0, shadows=settings.viewer_shadows)
    try:
        viewer.start()
    finally:
        viewer.stop()
        runner.stop()
    assert calls == [shadows]


def test_the_app_gives_the_setting_to_the_live_view_and_the_replay(
    twin_factory: Any, tmp_path: Any
) -> None:
    from fastapi.testclient import TestClient

    from server.app import create_app
    from tests.server.conftest import make_settings

    settings = make_settings(tmp_path, viewer=True, viewer_shadows=False)
    with TestClient(create_app(settings, twin_factory=twin_factory)) as c:
        app: Any = c.app
        assert app.state.viewer.shadows is False and app.state.replay.shadows is False
