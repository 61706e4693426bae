"""The FastAPI application: lifespan (sim thread, 3D view, run store), routers, static GUI.

``create_app(settings)`` builds the app; the lifespan starts the simulation thread (one
``sim.twin.Twin``), the WebSocket hub, the SQLite run store and the viser 3D view, and stops
them in the reverse order on shutdown. ``serve(host, port, viser_port, speed)`` is what
``cotwin serve`` calls.

Layout: ``/`` the operator page (``frontend/index.html``), ``/src/*`` its ES modules,
``/vendor/uplot/*`` uPlot and ``/vendor/swagger-ui/*`` swagger-ui-dist from
``frontend/node_modules`` (installed by npm), ``/api/*`` REST (OpenAPI at ``/docs``, served
offline), ``/ws`` the telemetry/command WebSocket, ``/viewer/`` the 3D view (viser on
127.0.0.1 only, proxied here). Access control: ``server.auth`` (tokens, roles),
``server.control`` (one control owner), ``server.security`` (Host/Origin, headers).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import sys
from collections.abc import AsyncIterator, Callable
from importlib import metadata
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import FileResponse, JSONResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException as StarletteHTTPException

from server import access, errors, viewer_proxy, ws
from server.api import ROUTERS
from server.auth import document_refusals
from server.bodylimit import BodySizeLimit
from server.bus import CommandBus
from server.errors import ApiError
from server.openapi import install_openapi
from server.ratelimit import RateLimiter
from server.runner import START_TIMEOUT_S, Frame, SimRunner, TwinLike
from server.serving import uvicorn_config
from server.settings import ServerSettings
from server.store import RunStore

log = logging.getLogger("cotwin.server")

try:
    VERSION = metadata.version("cotwin")
except metadata.PackageNotFoundError:  # pragma: no cover - running from a bare checkout
    VERSION = "0.0.0"


def default_twin_factory(settings: ServerSettings) -> Callable[[], TwinLike]:
    """The real cell: ``sim.twin.Twin`` on ``sim.config.load_config()`` (the CLI's loader:
    defaults, then ``COTWIN_SET``), seed ``settings.seed`` (imported in the sim thread), its
    screw detections on the vision worker (``server.live_vision``) unless turned off."""

    def make() -> TwinLike:
        from server.live_vision import live_cell_config, share_the_gil
        from sim.config import load_config
        from sim.twin import Twin

        config = load_config()
        if settings.vision_worker:
            share_the_gil()
            config = live_cell_config(config)
        twin: TwinLike = Twin(config, seed=settings.seed)
        return twin

    return make


class _StoreRecorder:
    """Sim-thread subscriber: opens a run per generation and queues the twin's events."""

    def __init__(self, store: RunStore, settings: ServerSettings) -> None:
        self.store = store
        self.settings = settings
        self.generation: int | None = None

    def __call__(self, frame: Frame) -> None:
        if frame.generation != self.generation:
            self.generation = frame.generation
            seed = self.settings.seed if frame.seed is None else frame.seed  # the seed used
            self.store.start_run(frame.generation, seed=seed, version=VERSION, source="live")
        for ev in frame.events:
            kind = str(ev.get("kind") or ev.get("type") or ev.get("name") or "event")
            t = ev.get("t", ev.get("sim_time_s", frame.sim_time_s))
            self.store.record_event(
                frame.generation,
                kind,
                ev,
                sim_time_s=t if isinstance(t, int | float) else frame.sim_time_s,
            )


def create_app(
    settings: ServerSettings | None = None,
    twin_factory: Callable[[], TwinLike] | None = None,
) -> FastAPI:
    """Build the app. ``twin_factory`` defaults to the real Twin (tests may pass their own)."""
    settings = settings or ServerSettings.from_env()
    factory = twin_factory or default_twin_factory(settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        # Short GIL slices: the 1 kHz sim thread must not wait 5 ms behind JSON encoding.
        previous_switch = sys.getswitchinterval()
        sys.setswitchinterval(0.0005)
        runner = SimRunner(factory, speed=settings.speed, publish_hz=settings.telemetry_hz)
        store = RunStore(settings.db_path) if settings.db_path is not None else None
        if store is not None:
            runner.subscribe(_StoreRecorder(store, settings))
        await asyncio.to_thread(runner.start)
        hub = ws.TelemetryHub(runner, settings.telemetry_hz)
        hub.attach(asyncio.get_running_loop())
        app.state.runner = runner
        app.state.store = store
        app.state.hub = hub
        rate, burst = settings.command_rate_per_s, settings.command_burst
        limiter = RateLimiter(rate, burst) if rate > 0 else None
        app.state.bus = CommandBus(runner, store, app.state.access, app.state.control, limiter)
        if store is not None:  # what the previous server did with each cmd_id (server.outcomes)
            app.state.bus.outcomes.seed(await asyncio.to_thread(store.recent_commands))
        access.attach(app, runner, store, hub)
        app.state.run_service = None
        app.state.live_recording = None
        if settings.db_path is not None:  # scripted runs live in the same store file
            from server.run_records import RunRecords
            from server.run_service import RunService

            records = await asyncio.to_thread(RunRecords, settings.db_path)
            app.state.run_service = RunService(records, workers=settings.run_workers)
            app.state.run_service.listeners.append(hub.broadcast)
            from server.live_recording import LiveRecording

            app.state.live_recording = LiveRecording(runner, records)
        app.state.viewer = None
        app.state.viser_port = None
        from server.replay_viewer import ReplayService

        # its viser starts on the first replay opened
        app.state.replay = ReplayService(shadows=settings.viewer_shadows)
        # the first command runs after the first tick (kernels compiled there on a cold cache)
        app.state.n_holes = await runner.call(lambda twin: twin.n_holes, START_TIMEOUT_S)
        if settings.viewer:
            from server.viewer import ViewerService

            viewer = ViewerService(
                runner,
                "127.0.0.1",  # never reachable from outside: /viewer proxies it
                settings.viser_port,
                settings.viewer_hz,
                bus=app.state.bus,
                shadows=settings.viewer_shadows,
                loop=asyncio.get_running_loop(),
            )
            try:
                await asyncio.to_thread(viewer.start)
            except Exception as exc:  # the GUI still works without the 3D view
                log.warning("3D view disabled: %s", exc)
            else:
                app.state.viewer = viewer
                app.state.viser_port = viewer.port
        try:
            yield
        finally:
            if app.state.viewer is not None:
                await asyncio.to_thread(app.state.viewer.stop)
            await asyncio.to_thread(app.state.replay.stop)
            live_rec = getattr(app.state, "live_recording", None)
            if live_rec is not None and live_rec.status()["active"]:
                await asyncio.to_thread(live_rec.stop)  # a recording running at shutdown is kept
            if app.state.run_service is not None:
                await asyncio.to_thread(app.state.run_service.shutdown)
            hub.detach()
            await asyncio.to_thread(runner.stop)
            if store is not None:
                await asyncio.to_thread(store.close)
            sys.setswitchinterval(previous_switch)

    app = FastAPI(
        title="cotwin",
        version=VERSION,
        description="Digital twin of the collaborative screwing cell: REST, WebSocket `/ws`, "
        "operator GUI at `/`, 3D view on the viser port.",
        lifespan=lifespan,
        docs_url=None,  # served below from the local swagger-ui-dist (no CDN)
    )
    app.state.settings = settings
    access.install(app, settings)  # tokens, control owner, Host/Origin guard (server.access)

    @app.exception_handler(ApiError)
    async def _api_error(_request: Request, exc: ApiError) -> JSONResponse:
        return JSONResponse(exc.body(), status_code=exc.status, headers=exc.headers)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(_request: Request, exc: StarletteHTTPException) -> JSONResponse:
        """Starlette's own refusals (404, 405, 400 unreadable body) in the same shape."""
        body = errors.error(exc.status_code, str(exc.detail), "http").body()
        return JSONResponse(body, status_code=exc.status_code, headers=exc.headers)

    @app.exception_handler(Exception)
    async def _internal_error(request: Request, exc: Exception) -> JSONResponse:
        err = errors.internal(exc, f"{request.method} {request.url.path}")
        return JSONResponse(err.body(), status_code=500)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
        items = [
            {"loc": list(e.get("loc", [])), "msg": e.get("msg", ""), "type": e.get("type", "")}
            for e in exc.errors()
        ]
        return JSONResponse({"detail": items}, status_code=422)

    for router in ROUTERS:
        document_refusals(router.routes)
        app.include_router(router)
    app.include_router(ws.router)
    app.include_router(viewer_proxy.router)
    _mount_frontend(app, settings)
    app.add_middleware(BodySizeLimit, max_bytes=settings.max_body_bytes)
    install_openapi(app)
    return app


def _mount_frontend(app: FastAPI, settings: ServerSettings) -> None:
    front = settings.frontend_dir
    index = front / "index.html"

    @app.get("/", include_in_schema=False)
    def _index() -> Any:
        if not index.is_file():
            return JSONResponse({"detail": f"no GUI at {index}"}, status_code=404)
        return FileResponse(index, headers={"Cache-Control": "no-cache"})

    runs_page = front / "runs.html"

    @app.get("/runs", include_in_schema=False)
    def _runs_page() -> Any:
        """The Runs page: scripted runs and sweeps (frontend/runs.html)."""
        if not runs_page.is_file():
            return JSONResponse({"detail": f"no runs page at {runs_page}"}, status_code=404)
        return FileResponse(runs_page, headers={"Cache-Control": "no-cache"})

    if (front / "src").is_dir():
        app.mount("/src", StaticFiles(directory=front / "src"), name="src")
    if settings.uplot_dir.is_dir():
        app.mount("/vendor/uplot", StaticFiles(directory=settings.uplot_dir), name="uplot")
    else:
        log.warning("uPlot missing at %s: run `make install` (npm ci)", settings.uplot_dir)
    swagger = settings.swagger_dir
    if swagger.is_dir():
        app.mount("/vendor/swagger-ui", StaticFiles(directory=swagger), name="swagger-ui")
    else:
        log.warning("swagger-ui-dist missing at %s: run `make install` (npm ci)", swagger)

    @app.get("/docs", include_in_schema=False)
    def _docs() -> Any:
        """Swagger UI from the local swagger-ui-dist: the API docs work offline."""
        return get_swagger_ui_html(
            openapi_url=app.openapi_url or "/openapi.json",
            title="cotwin API",
            swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
            swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
            swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png",
        )


def serve(host: str, port: int, viser_port: int, speed: float = 1.0) -> None:
    """Run the server until Ctrl-C: the GUI on ``port``, the 3D view on ``viser_port``."""
    import uvicorn

    settings = ServerSettings.from_env(host=host, port=port, viser_port=viser_port, speed=speed)
    app = create_app(settings)
    shown = "localhost" if host in {"0.0.0.0", "::", ""} else host
    for line in access.banner(f"http://{shown}:{port}", app.state.access.tokens):
        print(line, flush=True)
    server = uvicorn.Server(uvicorn_config(app, settings))
    with contextlib.suppress(KeyboardInterrupt):
        server.run()
    print("cotwin: stopped", flush=True)
