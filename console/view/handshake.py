"""A check on viser's own opening handshake: who may talk to the view's port at all.

viser serves its page and its websocket on a port of its own. Behind the API
(:mod:`console.api.view_proxy`) only the API's ``/console`` proxy may connect to it: the
proxy adds a per-launch secret header to its connection, and a request without it is
answered ``403`` before the handshake completes, so a page or program that talks to
viser's port directly gets no websocket and no message at all (not the scene backlog,
not a panel). A stand-alone view (no proxy) applies the API's ``Origin`` and ``Host``
rules in the same place.

The check sits in the ``process_request`` hook of the websockets server viser runs
(``websockets.asyncio.server.Server.process_request``, called for every request before
the upgrade). viser builds that server inside its own thread and keeps no reference to
it, so :func:`install` finds it among the tasks of viser's event loop (the coroutine that
serves it holds it) and wraps the hook viser passed (its static file server). Installing
is atomic on viser's loop, and every connection accepted before it (none should exist:
the proxy is published only after the view started) is aborted. If the server cannot be
found (another viser layout), :func:`install` raises rather than serve the view unguarded.
"""

from __future__ import annotations

import asyncio
import http
from collections.abc import Callable, Mapping

#: Headers the proxy adds to its connection to viser: the per-launch secret, whether the
#: browser showed the operator cookie ("1" / "0"), and the browser's own address.
PROXY_HEADER = "X-Snakebed-Proxy"
OPERATOR_HEADER = "X-Snakebed-Operator"
CLIENT_HEADER = "X-Snakebed-Client"

#: Longest :func:`install` waits for viser's event loop (s).
INSTALL_TIMEOUT_S = 10.0

#: ``check(headers) -> None`` to admit a request, else the reason it is refused.
Check = Callable[[Mapping[str, str]], "str | None"]


def _websocket_server(infra) -> object:
    """The websockets ``Server`` that viser's ``WebsockServer`` ``infra`` runs (called on
    viser's event loop)."""
    from websockets.asyncio.server import Server

    for task in asyncio.all_tasks():
        frame = getattr(task.get_coro(), "cr_frame", None)
        if frame is None:
            continue
        for value in frame.f_locals.values():
            if isinstance(value, Server) and _serves(value, infra):
                return value
    raise RuntimeError(
        "cannot find the websocket server of this viser version to install the console's "
        "handshake check; refusing to serve the browser view without it"
    )


def _serves(server, infra) -> bool:
    """Whether websockets ``server``'s connection handler is ``infra``'s (its closure)."""
    cells = getattr(server.handler, "__closure__", None) or ()
    return any(_cell(c) is infra for c in cells)


def _cell(cell):
    try:
        return cell.cell_contents
    except ValueError:  # an empty cell
        return None


def install(viser_server, check: Check) -> int:
    """Make viser's handshake refuse (HTTP 403, body: the reason) every request that
    ``check`` refuses, websocket upgrades and page requests alike.

    Parameters
    ----------
    viser_server : viser.ViserServer
        Started (its port bound).
    check : callable
        ``check(headers)`` with the request's headers (case-insensitive mapping); returns
        None to let viser handle the request, else the reason for the refusal.

    Returns
    -------
    int
        How many connections accepted before the check were aborted (normally 0).
    """
    infra = viser_server._websock_server
    loop = infra._background_event_loop
    if loop is None:
        raise RuntimeError("viser's server is not running: start it before install()")

    async def swap() -> int:
        server = _websocket_server(infra)
        inner = server.process_request

        def process_request(connection, request):
            reason = check(request.headers)
            if reason is not None:
                return connection.respond(http.HTTPStatus.FORBIDDEN, f"{reason}\n")
            return inner(connection, request) if inner is not None else None

        server.process_request = process_request
        early = list(server.handlers)
        for connection in early:
            connection.transport.abort()
        return len(early)

    return asyncio.run_coroutine_threadsafe(swap(), loop).result(INSTALL_TIMEOUT_S)
