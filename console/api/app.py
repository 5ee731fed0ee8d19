"""``create_app(service, settings)``: the FastAPI app over one ControlService."""

from __future__ import annotations

import asyncio
import contextlib
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from html import escape

import anyio.to_thread
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import HTMLResponse, JSONResponse
from fastapi.routing import APIRoute
from fastapi.staticfiles import StaticFiles

from console import __version__
from console.api import (
    routes_audit,
    routes_lease,
    routes_motion,
    routes_recorder,
    routes_safety,
    routes_settings,
    routes_state,
    routes_world,
    view_proxy,
    ws,
)
from console.api.audit import AuditContext
from console.api.context import ConsoleContext, ControlLane
from console.api.fanout import TransportProbe
from console.api.hostcheck import HostCheck
from console.api.limits import BodySizeLimit
from console.api.line_server import LineServer
from console.api.security import is_loopback
from console.protocol import describe_errors
from console.resources import package_dir, read_text
from console.runtime.service import ControlService
from console.settings import ConsoleSettings

DESCRIPTION = """\
Operator console of the emulated snake-arm testbed.

Reading needs nothing. Changing anything needs the operator token
(`Authorization: Bearer <token>`) and, except for e-stop, the operator lease
(`POST /api/lease`, then `X-Lease-Id: <lease_id>` on every request, heartbeat
more often than `timeout_s`). Websockets: `/ws/state` (telemetry) and `/ws/control`
(commands). See docs/API.md.
"""


async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
    """422 listing where and what, without echoing the input (it may hold NaN, or be huge);
    ``message`` is the one-line summary the sockets send for the same mistake."""
    errors = exc.errors()
    ctx = request.app.state.console
    client = f"{request.client.host}:{request.client.port}" if request.client else "?"
    ctx.audit_refused("rest", client, 422, "invalid", describe_errors(errors))
    detail = [
        {"loc": [str(p) for p in e.get("loc", ())], "msg": str(e.get("msg")), "type": e.get("type")}
        for e in errors
    ]
    return JSONResponse(
        status_code=422, content={"detail": detail, "message": describe_errors(errors)}
    )


#: The lease watcher checks this often, as a fraction of the lease timeout (and at most
#: every ``LEASE_WATCH_MAX_S``): a lost lease holds the arm within that of going stale.
LEASE_WATCH_FRACTION = 0.05
LEASE_WATCH_MAX_S = 0.05


def _landing(app: FastAPI) -> None:
    """The landing page at ``/`` and its assets under ``/static`` (``/console`` is the
    viser view, :mod:`console.api.view_proxy`)."""
    static_dir = package_dir("static")  # PackageDataError if the install lost it
    index = read_text("static", "index.html")
    app.mount("/static", StaticFiles(directory=static_dir), name="static")

    @app.get("/", include_in_schema=False)
    def landing() -> HTMLResponse:
        html = index
        url = "/console/" if getattr(app.state, "view_gate", None) is not None else ""
        html = html.replace('<meta name="console-url" content="">',
                            f'<meta name="console-url" content="{escape(url)}">')  # fmt: skip
        return HTMLResponse(html)


def _operation_id(route: APIRoute) -> str:
    """Operation ids are the route functions' names (``get_state``, ``acquire_lease``), so
    a generated client reads like this API, not like ``get_state_api_state_get``."""
    return route.name


def create_app(service: ControlService, settings: ConsoleSettings | None = None) -> FastAPI:
    """Build the app. Its lifespan starts the service, the control lane (the thread that
    handles operator commands) and the line socket, and stops them.

    Parameters
    ----------
    service : ControlService
        The controller (``LiveService`` in production, a test double in transport tests).
    settings : ConsoleSettings, optional
        Defaults to ``ConsoleSettings()`` (environment ``CONSOLE_*``).

    Returns
    -------
    FastAPI
        ``app.state.console`` is the shared :class:`~console.api.context.ConsoleContext`;
        its ``line_port`` is the bound line-socket port once the app has started.
    """
    settings = settings if settings is not None else ConsoleSettings()
    ctx = ConsoleContext.from_settings(service, settings)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(service.start)
        lane = ControlLane()
        lane.start()
        ctx.lane = lane
        line: LineServer | None = None
        period = min(LEASE_WATCH_MAX_S, LEASE_WATCH_FRACTION * settings.lease_timeout_s)
        watcher = asyncio.create_task(ctx.watch_lease(period), name="lease-watch")
        try:
            if settings.line_enabled:
                line = LineServer(ctx)
                ctx.line_port = await line.start(settings.host, settings.line_port)
            yield
        finally:
            watcher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await watcher
            if line is not None:
                await line.stop()
            await ctx.fanout.close()
            ctx.lane = None
            lane.stop()
            await anyio.to_thread.run_sync(service.stop)
            await anyio.to_thread.run_sync(ctx.audit.flush)  # the writer lives on

    app = FastAPI(
        generate_unique_id_function=_operation_id,
        title="Snake-arm operator console",
        version=__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        docs_url="/docs",
        openapi_url="/openapi.json",
    )
    app.state.console = ctx
    app.add_exception_handler(RequestValidationError, _validation_error)
    app.add_middleware(AuditContext)
    app.add_middleware(BodySizeLimit, max_bytes=settings.http_max_body_bytes)
    if is_loopback(settings.host):  # DNS rebinding: answer loopback names only
        app.add_middleware(HostCheck, allowed=settings.allowed_hosts)
    app.add_middleware(TransportProbe)  # outermost: it sees the server's own ``send``
    _landing(app)
    for module in (
        routes_state,
        routes_motion,
        routes_world,
        routes_settings,
        routes_safety,
        routes_lease,
        routes_recorder,
        routes_audit,
        ws,
        view_proxy,
    ):
        app.include_router(module.router)
    app.include_router(routes_state.root_router)
    return app
