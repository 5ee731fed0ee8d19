"""``serve(settings)``: run the operator server with uvicorn until Ctrl-C.

Prints the URLs and the operator token once the sockets are bound. Refuses to bind a
non-loopback address unless the token was configured (``CONSOLE_TOKEN``), so a server on
the network never runs with a token nobody chose; the live Foxglove server
(``--foxglove``) binds the same host, so the same rule covers it. Ctrl-C (SIGINT) or SIGTERM stops
uvicorn gracefully; the app's lifespan then closes the line socket and stops the loops
(which closes the recorder).
"""

from __future__ import annotations

import asyncio
import gc
import io
import secrets
import sys
from typing import TextIO

import uvicorn

from console.api.app import create_app
from console.api.hostcheck import header_timeout_protocol
from console.api.security import is_loopback
from console.runtime.service import ControlService
from console.settings import MIN_PUBLIC_TOKEN_LENGTH, ConsoleSettings

#: Seconds uvicorn waits for open connections on shutdown before closing them.
GRACEFUL_SHUTDOWN_S = 3.0
#: ``sys.setswitchinterval`` of the server process (s): the longest a thread that wants the
#: interpreter lock (the worker handing a command to the service, the event loop taking
#: its ack back) waits for the thread holding it. Python's default is 5 ms, paid on every
#: hop of a command's round trip while the event loop is busy with viewers.
SWITCH_INTERVAL_S = 5e-4
#: uvicorn closes a websocket whose message exceeds this many times
#: ``ws_max_message_bytes``; up to there the app answers an oversized message with a 413
#: ``error`` and the connection stays usable.
WS_TRANSPORT_SIZE_FACTOR = 4


def check_bind(settings: ConsoleSettings) -> None:
    """Raise ValueError if ``settings`` would expose the server without a chosen token."""
    if is_loopback(settings.host):
        return
    if not settings.token_configured:
        raise ValueError(
            f"refusing to bind non-loopback host {settings.host!r} without a configured token: "
            "set CONSOLE_TOKEN (or bind 127.0.0.1)"
        )
    if len(settings.token) < MIN_PUBLIC_TOKEN_LENGTH:
        raise ValueError(
            f"refusing to bind non-loopback host {settings.host!r} with a token shorter than "
            f"{MIN_PUBLIC_TOKEN_LENGTH} characters, got {len(settings.token)}"
        )


def build_service(settings: ConsoleSettings) -> ControlService:
    """The live service on the wall clock, on ``settings.scenario`` (name or TOML path).

    The control loops run in their own process (:class:`ProcessService`) so that the
    server's work never delays them through the interpreter lock.
    """
    from console.headless.library import ScenarioLibrary
    from console.runtime.process import DEFAULT_REALTIME, ProcessService

    realtime = DEFAULT_REALTIME if settings.realtime else None
    servo = settings.servo_process
    return ProcessService(start_config(settings), realtime=realtime, servo_process=servo,
                          scenarios=ScenarioLibrary())  # fmt: skip


def start_config(settings: ConsoleSettings):
    """The controller configuration the live service starts on: ``settings.scenario``'s
    (default the testbed's), with ``settings.sensor_layout`` if given."""
    from console.headless.scenario import load_scenario
    from console.headless.scenario_build import controller_config
    from console.runtime.controller_config import ControllerConfig

    if settings.scenario is None:
        config = ControllerConfig.testbed()
    else:
        config = controller_config(load_scenario(settings.scenario))
    if settings.sensor_layout is not None:
        config = config.with_layout(settings.sensor_layout)
    return config


def _base_url(settings: ConsoleSettings, port: int) -> str:
    return f"http://{_url_host(settings.host)}:{port}"


def _start_view(service, settings: ConsoleSettings, app, port: int):
    """Start the viser browser console on loopback (``view_port``), reached through the
    API's ``/console`` proxy only (:mod:`console.api.view_proxy`), sharing its lease."""
    from console.api.view_proxy import ViewGate
    from console.view.app import ConsoleView

    secret = secrets.token_urlsafe(32)
    view = ConsoleView(
        service,
        host="127.0.0.1",
        port=settings.view_port,
        lease=app.state.console.lease,
        token=settings.token,
        api_url=_base_url(settings, port),
        out=io.StringIO(),
        proxy_secret=secret,
        audit=app.state.console.audit,
    )
    view.start()
    app.state.view_gate = ViewGate(view.port, secret)
    return view


def _start_foxglove(service, settings: ConsoleSettings, out: TextIO) -> None:
    """Serve the live Foxglove channels on ``settings.foxglove`` (in the control process,
    where the frames are), bound to ``settings.host``; say where, or why not."""
    from console.resources import MissingExtraError

    try:
        from console.recording.foxglove_bridge import StartFoxglove
        from console.recording.live import control
    except MissingExtraError as exc:
        print(f"foxglove    not served: {exc}", file=out, flush=True)
        return
    reply = control(service, StartFoxglove(settings.host, settings.foxglove))
    if reply.get("ok"):
        h = _url_host(settings.host)
        print(f"foxglove    ws://{h}:{reply['port']}  (read-only)", file=out, flush=True)
    else:
        print(f"foxglove    not served: {reply.get('message')}", file=out, flush=True)


def console_url(settings: ConsoleSettings, port: int) -> str:
    """The browser console's URL; a generated token rides along once (the page stores
    it in a cookie and drops it from the address bar). A configured token is not echoed:
    append ``?token=...`` or type it into the page."""
    url = f"{_base_url(settings, port)}/console/"
    return url if settings.token_configured else f"{url}?token={settings.token}"


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host else host


def banner(settings: ConsoleSettings, http_port: int, line_port: int | None) -> str:
    """The start-up text: URLs and the token (a configured token is not echoed)."""
    h = _url_host(settings.host)
    base = f"http://{h}:{http_port}"
    lines = [
        f"console     {base}/",
        f"API docs    {base}/docs",
        f"state       ws://{h}:{http_port}/ws/state",
        f"control     ws://{h}:{http_port}/ws/control",
    ]
    if line_port is not None:
        lines.append(f"line socket tcp://{h}:{line_port}")
    if settings.token_configured:
        lines.append("token       (from CONSOLE_TOKEN)")
    else:
        lines.append(f"token       {settings.token}")
    return "\n".join(lines)


def serve(
    settings: ConsoleSettings | None = None,
    *,
    service: ControlService | None = None,
    out: TextIO | None = None,
) -> int:
    """Run the server until interrupted; returns the process exit code.

    Parameters
    ----------
    settings : ConsoleSettings, optional
        Bind addresses, token, limits (default: from the environment).
    service : ControlService, optional
        Default :func:`build_service` (the live emulated testbed).
    out : text stream, optional
        Where the banner goes (stdout).

    Returns
    -------
    int
        0 after a clean shutdown, 2 if the settings, the scenario or the package's
        data files were refused.
    """
    settings = settings if settings is not None else ConsoleSettings()
    out = out if out is not None else sys.stdout
    try:
        check_bind(settings)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from console.headless.scenario import ScenarioError
    from console.resources import PackageDataError

    try:
        if service is None:
            service = build_service(settings)
        app = create_app(service, settings)
    except (ScenarioError, PackageDataError) as e:
        print(f"error: {e}", file=sys.stderr)
        if service is not None:
            service.stop()
        return 2
    config = uvicorn.Config(
        app,
        host=settings.host,
        port=settings.port,
        ws_max_size=WS_TRANSPORT_SIZE_FACTOR * settings.ws_max_message_bytes,
        ws_per_message_deflate=settings.ws_compression,
        access_log=settings.access_log,
        log_level="warning",
        lifespan="on",
        timeout_graceful_shutdown=GRACEFUL_SHUTDOWN_S,
        http=header_timeout_protocol(settings.http_header_timeout_s),
    )
    server = uvicorn.Server(config)
    sys.setswitchinterval(SWITCH_INTERVAL_S)

    views = []

    async def main() -> None:
        task = asyncio.create_task(server.serve())
        while not server.started and not task.done():
            await asyncio.sleep(0.02)
        if server.started:
            # What exists now (modules, app, routes) lives as long as the process: keep it
            # out of the cyclic collector's full passes, which otherwise stall the loop.
            gc.freeze()
            port = server.servers[0].sockets[0].getsockname()[1]
            if settings.view_enabled:
                views.append(_start_view(service, settings, app, port))
            print(banner(settings, port, app.state.console.line_port), file=out, flush=True)
            if settings.foxglove is not None:
                await asyncio.to_thread(_start_foxglove, service, settings, out)
            if views:
                print(f"browser     {console_url(settings, port)}", file=out, flush=True)
        await task

    try:
        asyncio.run(main())
    except KeyboardInterrupt:
        pass
    finally:
        for view in views:
            view.stop()
        service.stop()
    print("console stopped", file=out, flush=True)
    return 0 if server.started else 1
