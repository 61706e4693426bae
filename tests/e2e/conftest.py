"""End-to-end fixtures: a real ``cotwin serve`` subprocess on free loopback ports and a real
headless Debian Chromium driven by Playwright (never a downloaded browser).

Access control is on: the server gets ``COTWIN_OPERATOR_TOKEN`` / ``COTWIN_VIEWER_TOKEN``; pages
are opened at ``srv.gui(path)`` (the operator token in the ``#token=`` fragment, as
``cotwin serve`` prints it); the browser context's tabs and the test's own REST client share one
client id (``E2E_CLIENT``), so that the test acts as one operator (one control owner)."""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--enable-unsafe-swiftshader",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
REPO = Path(__file__).resolve().parents[2]
#: Playwright's default timeouts for actions and navigations, generous for a loaded machine
#: with software WebGL (they are deadlines for a condition, never a bound on speed)
ACTION_TIMEOUT_MS = 60_000
NAVIGATION_TIMEOUT_MS = 120_000
SERVER_START_S = 180
ARTIFACTS = REPO / "artifacts"
OPERATOR_TOKEN = "e2e-operator-token-0123"
VIEWER_TOKEN = "e2e-viewer-token-456789"
E2E_CLIENT = "e2e-operator"
OP_HEADERS = {"Authorization": f"Bearer {OPERATOR_TOKEN}", "X-Cotwin-Client": E2E_CLIENT}


def until(cond: Callable[[], Any], timeout: float, what: str, every: float = 0.1) -> Any:
    """Poll ``cond`` every ``every`` s until it is truthy (returned) or ``timeout`` s pass (an
    AssertionError naming ``what``): a deadline for a condition, never a bound on speed."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        out = cond()
        if out:
            return out
        time.sleep(every)
    raise AssertionError(f"timed out after {timeout:.0f} s waiting for {what}")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class ServerProcess:
    def __init__(
        self, port: int, viser_port: int, proc: subprocess.Popen[bytes], log_path: Path
    ) -> None:
        self.port = port
        self.viser_port = viser_port
        self.proc = proc
        self.log_path = log_path  # the server's stdout and stderr (uvicorn's and viser's)
        self.url = f"http://127.0.0.1:{port}"
        self.api = httpx.Client(base_url=self.url, timeout=10, headers=OP_HEADERS)

    def gui(self, path: str = "/", token: str = OPERATOR_TOKEN) -> str:
        """The page at ``path`` with the token in the fragment (never sent to the server)."""
        return f"{self.url}{path}#token={token}"

    def state(self) -> dict[str, Any]:
        r = self.api.get("/api/state")
        r.raise_for_status()
        out: dict[str, Any] = r.json()
        return out


#: how long the embedded 3D view may take to make its canvas, per try: a deadline, not a bound
#: on speed (about 3 s here, idle or beside six CPU-bound processes; in one fresh-clone CI run
#: it had none after 60 s and viser had opened no WebSocket, with three runs beside it passing)
VIEW_WAIT_S = 120.0
_VIEW_STATE = """sel => {
  const f = document.querySelector(sel), doc = f && f.contentDocument;
  return {src: f && f.getAttribute("src"), url: doc && doc.location.href,
          ready: doc && doc.readyState, scripts: doc ? doc.scripts.length : null,
          text: doc && doc.body ? doc.body.innerText.slice(0, 300) : null,
          throttle: window.__cotwinView || null};
}"""


def _view_canvas(page: Any, sel: str) -> str | None:
    """None once the view in iframe ``sel`` has a canvas, else why not (within VIEW_WAIT_S)."""
    try:
        page.frame_locator(sel).locator("canvas").first.wait_for(timeout=VIEW_WAIT_S * 1e3)
        return None
    except Exception as exc:  # playwright's TimeoutError (or the page went away)
        return f"{type(exc).__name__}: {str(exc).splitlines()[0]}"


def _view_diagnosis(page: Any, srv: ServerProcess, sel: str, why: str) -> str:
    """What a view without a canvas shows: the iframe's URL, ready state and text, the page's
    view throttle, the server log's last lines (viser logs each WebSocket it opens); and a
    screenshot, ``artifacts/e2e_view_missing.png``."""
    try:
        state = page.evaluate(_VIEW_STATE, sel)
        ARTIFACTS.mkdir(exist_ok=True)
        page.screenshot(path=str(ARTIFACTS / "e2e_view_missing.png"))
    except Exception as exc:
        state = f"(not readable: {type(exc).__name__})"
    tail = " | ".join(srv.log_path.read_text(errors="replace").splitlines()[-15:])
    return f"no canvas in {VIEW_WAIT_S:.0f} s ({why}); iframe: {state}; server log: {tail}"


def wait_for_view(page: Any, srv: ServerProcess, sel: str = "[data-testid=viewer]") -> None:
    """Wait for the operator page's embedded 3D view to make its canvas. A view that has none
    after ``VIEW_WAIT_S`` is reloaded once with the page's own toggle (what an operator would
    do), reported as a warning with its diagnosis; one that has none after that either fails
    the test with both diagnoses."""
    why = _view_canvas(page, sel)
    if why is None:
        return
    first = _view_diagnosis(page, srv, sel, why)
    warnings.warn(f"the embedded 3D view did not load; reloaded it: {first}", stacklevel=2)
    toggle = page.locator("[data-testid=viewer-toggle]")
    toggle.click()
    until(lambda: page.locator(sel).get_attribute("src") is None, 60, "the 3D view to unload")
    toggle.click()
    until(lambda: page.locator(sel).get_attribute("src"), 60, "the 3D view to load again")
    why = _view_canvas(page, sel)
    if why is not None:
        again = _view_diagnosis(page, srv, sel, why)
        raise AssertionError(f"the 3D view did not load, twice: {first} || then: {again}")


@pytest.fixture(scope="session")
def chromium_path() -> str:
    if not os.access(CHROMIUM, os.X_OK):
        pytest.skip(f"{CHROMIUM} is missing: apt-get install chromium (or make system-deps)")
    return CHROMIUM


#: a test module's ``SERVER_ENV`` for a 3D view without shadows (server/settings.py
#: ``viewer_shadows``): software WebGL draws more frames a second without them
#: (bench/viewer_frames.py), for a module that tests what is done through the view, not its
#: shading (with shadows: tests/e2e/test_view_e2e.py)
NO_SHADOWS = {"COTWIN_VIEWER_SHADOWS": "0"}


@pytest.fixture(scope="module")
def server_env(request: pytest.FixtureRequest) -> dict[str, str]:
    """Environment settings of the module's server (server/settings.py) over the default: the
    test module's ``SERVER_ENV``, if it has one."""
    return dict(getattr(request.module, "SERVER_ENV", {}))


@pytest.fixture(scope="module")
def cotwin_server(
    tmp_path_factory: pytest.TempPathFactory, server_env: dict[str, str]
) -> Iterator[ServerProcess]:
    tmp = tmp_path_factory.mktemp("e2e")
    port, viser_port = _free_port(), _free_port()
    env = {**os.environ, "COTWIN_DB": str(tmp / "runs.db"), "PYTHONUNBUFFERED": "1"}
    env.update(server_env)
    env.update(COTWIN_OPERATOR_TOKEN=OPERATOR_TOKEN, COTWIN_VIEWER_TOKEN=VIEWER_TOKEN)
    log = open(tmp / "server.log", "wb")  # noqa: SIM115 - closed below
    cmd = [sys.executable, "-m", "server.cli", "serve", "--host", "127.0.0.1"]
    cmd += ["--port", str(port), "--viser-port", str(viser_port)]
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=log, stderr=subprocess.STDOUT)
    srv = ServerProcess(port, viser_port, proc, tmp / "server.log")
    deadline = time.monotonic() + SERVER_START_S
    try:
        while True:
            if proc.poll() is not None:
                raise RuntimeError(f"server exited: {(tmp / 'server.log').read_text()[-2000:]}")
            try:
                if srv.api.get("/api/health").status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            if time.monotonic() > deadline:
                raise RuntimeError(f"server did not come up in {SERVER_START_S} s")
            time.sleep(0.2)
        info = srv.api.get("/api/info").json()
        srv.viser_port = info["viser_port"] or viser_port
        yield srv
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
        log.close()


class _Browser:
    """The session's one Chromium (a persistent context): launched by the first e2e test that
    needs it, closed after the last e2e test (``pytest_runtest_teardown``), not at session end,
    so that it does not idle beside the rest of the suite."""

    def __init__(self) -> None:
        self.pw: Any = None
        self.ctx: Any = None

    def open(self, chromium_path: str, profile: Path) -> Any:
        if self.ctx is None:
            from playwright.sync_api import sync_playwright

            self.pw = sync_playwright().start()
            self.ctx = self.pw.chromium.launch_persistent_context(
                str(profile),
                executable_path=chromium_path,
                headless=True,
                args=CHROMIUM_ARGS,
                viewport={"width": 1440, "height": 1000},
            )
            # Every tab of this context is the same operator as the test's REST client (a tab
            # that has an id already keeps it: a test may give one tab another operator's).
            # Token and client id live in sessionStorage, one per tab: tabs of two tests (and
            # two modules' servers, on other ports) share nothing.
            self.ctx.add_init_script(
                f"if (!sessionStorage.getItem('cotwin-client'))"
                f" sessionStorage.setItem('cotwin-client', '{E2E_CLIENT}');"
            )
            self.ctx.set_default_timeout(ACTION_TIMEOUT_MS)
            self.ctx.set_default_navigation_timeout(NAVIGATION_TIMEOUT_MS)
        return self.ctx

    def close(self) -> None:
        ctx, pw = self.ctx, self.pw
        self.ctx = self.pw = None
        try:
            if ctx is not None:
                ctx.close()
        finally:
            if pw is not None:
                pw.stop()


_BROWSER = _Browser()


@pytest.fixture(scope="session")
def chromium_profile(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("chromium-profile")


@pytest.fixture(scope="module")
def browser_context(chromium_path: str, chromium_profile: Path) -> Any:
    """The one Chromium, shared by the e2e modules (each test opens its own tab): opened by
    the first module that needs it, closed by the teardown hook below after the last e2e test
    in a row (``make test`` runs them all in a row on one worker: tests/conftest.py), and
    opened again by an e2e module that comes after other tests."""
    return _BROWSER.open(chromium_path, chromium_profile)


@pytest.hookimpl(trylast=True)  # after the module fixtures (their pages) are torn down
def pytest_runtest_teardown(item: pytest.Item, nextitem: pytest.Item | None) -> None:
    """After the last e2e test: close the browser (the rest of the suite does not need it)."""
    e2e = Path(__file__).parent
    if _BROWSER.ctx is not None and (nextitem is None or e2e not in Path(nextitem.path).parents):
        _BROWSER.close()


@pytest.fixture(scope="session")
def artifacts() -> Path:
    ARTIFACTS.mkdir(exist_ok=True)
    return ARTIFACTS
