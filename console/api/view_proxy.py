"""The browser console behind the API: ``/console`` serves viser's page and proxies its
websocket to the viser server, which listens on loopback only.

So the view obeys the API's rules. Its websocket passes the API's ``Origin`` check (and,
on a loopback bind, the ``Host`` check of :mod:`console.api.hostcheck`) before anything
reaches viser; viser itself refuses every connection that does not carry the proxy's
secret at its opening handshake (:mod:`console.view.handshake`), so a page or program
that talks to viser's port directly is answered 403 and gets no message at all.

Slow browsers stay current without a backlog: the proxy forwards viser's next message only
once the previous one has all gone to the browser's socket (its transport reports itself
unwritable while anything is buffered, :func:`~console.api.fanout.tighten_writes`), and it
reads at most ``UPSTREAM_QUEUE`` messages ahead from viser over a socket with a small
receive buffer, so a slow browser pushes back on viser itself. viser then coalesces that
browser's pending scene updates to the newest of each (its per-message redundancy keys)
and sends them in one window when the browser catches up.

The operator token, the way Jupyter does it: the URL printed at start-up,
``/console/?token=...``, sets an ``HttpOnly``, ``SameSite=Strict`` cookie holding a
value derived from the token, and redirects to ``/console/``, so the token leaves the
address bar (and the history). A browser with the cookie is the operator's: its panel
can take control, press E-STOP and every button. A page opened without it is read-only
and says so; its panel has a field to type the token in.
"""

from __future__ import annotations

import asyncio
import contextlib
import hashlib
import hmac
import socket
from importlib.resources import files

from fastapi import APIRouter, Request, WebSocket, WebSocketDisconnect
from fastapi.responses import HTMLResponse, JSONResponse, RedirectResponse, Response

from console.api.fanout import TRANSPORT_KEY, limit_unsent, tighten_writes
from console.api.security import origin_allowed, token_matches
from console.api.tasks import cancel_and_wait
from console.view.handshake import CLIENT_HEADER, OPERATOR_HEADER, PROXY_HEADER

router = APIRouter()

#: viser messages the proxy reads ahead of a browser (then viser's sends wait).
UPSTREAM_QUEUE = 1
#: Receive buffer of the proxy's socket to viser (bytes): little to hold stale updates.
UPSTREAM_RCVBUF = 64 * 1024
#: Cookie holding the browser's proof of the operator token.
COOKIE = "snakebed_console"


async def _upstream_socket(port: int) -> socket.socket:
    """A TCP socket connected to viser on 127.0.0.1:``port`` with a small receive buffer
    (set before connecting, so the window is small from the start)."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, UPSTREAM_RCVBUF)
        sock.setblocking(False)
        await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", port))
    except BaseException:
        sock.close()
        raise
    return sock


def cookie_value(token: str) -> str:
    """What the cookie holds: an HMAC of a fixed label under the token (not the token)."""
    return hmac.new(token.encode(), b"snakebed console cookie", hashlib.sha256).hexdigest()


def _viser_page() -> str:
    return (files("viser") / "client" / "build" / "index.html").read_text(encoding="utf-8")


class ViewGate:
    """Where the proxy reaches viser: ``port`` on 127.0.0.1 and the shared ``secret``."""

    def __init__(self, port: int, secret: str) -> None:
        self.port = port
        self.secret = secret
        self._page: str | None = None

    def page(self) -> str:
        if self._page is None:
            self._page = _viser_page()
        return self._page


def _gate(request_or_ws) -> ViewGate | None:
    return getattr(request_or_ws.app.state, "view_gate", None)


@router.get("/console", include_in_schema=False)
@router.get("/console/", include_in_schema=False)
def console_page(request: Request) -> Response:
    """Viser's page; with ``?token=`` set the operator cookie and strip the token."""
    gate = _gate(request)
    if gate is None:
        return JSONResponse({"detail": "the browser console is not running"}, 404)
    token = request.app.state.console.settings.token
    given = request.query_params.get("token")
    if given is not None:
        response = RedirectResponse("/console/", status_code=303)
        if token_matches(given, token):
            response.set_cookie(COOKIE, cookie_value(token), httponly=True, samesite="strict",
                                path="/console")  # fmt: skip
        return response
    if not request.url.path.endswith("/"):
        return RedirectResponse("/console/", status_code=307)
    return HTMLResponse(gate.page(), headers={"Cache-Control": "no-store"})


@router.websocket("/console")
async def console_socket(websocket: WebSocket) -> None:
    """Viser's websocket, forwarded to viser after the API's Origin check."""
    from websockets.asyncio.client import connect

    gate = _gate(websocket)
    ctx = websocket.app.state.console
    origin = websocket.headers.get("origin")
    if gate is None or not origin_allowed(origin, websocket.headers.get("host"),
                                          ctx.settings.allowed_origins):  # fmt: skip
        resp = JSONResponse({"detail": "foreign Origin refused"}, status_code=403)
        return await websocket.send_denial_response(resp)
    cookie = websocket.cookies.get(COOKIE, "")
    operator = hmac.compare_digest(cookie.encode(), cookie_value(ctx.settings.token).encode())
    asked = websocket.headers.get("sec-websocket-protocol", "")
    protocols = [p.strip() for p in asked.split(",") if p.strip().startswith("viser-v")]
    peer = f"{websocket.client.host}:{websocket.client.port}" if websocket.client else "?"
    headers = {PROXY_HEADER: gate.secret, OPERATOR_HEADER: "1" if operator else "0",
               CLIENT_HEADER: peer}  # fmt: skip
    try:
        sock = await _upstream_socket(gate.port)
        upstream = await connect(f"ws://127.0.0.1:{gate.port}/", subprotocols=protocols or None,
                                 additional_headers=headers, max_size=None, compression=None,
                                 open_timeout=10.0, max_queue=UPSTREAM_QUEUE,
                                 sock=sock)  # fmt: skip
    except (OSError, TimeoutError, Exception):
        resp = JSONResponse({"detail": "the browser console is not reachable"}, status_code=502)
        return await websocket.send_denial_response(resp)
    async with upstream:
        await websocket.accept(subprotocol=upstream.subprotocol)
        transport = websocket.scope.get(TRANSPORT_KEY)
        tighten_writes(transport)  # a send waits until the previous message is all out
        limit_unsent(transport)

        async def down() -> None:
            async for message in upstream:
                if isinstance(message, bytes):
                    await websocket.send_bytes(message)
                else:
                    await websocket.send_text(message)

        async def up() -> None:
            while True:
                msg = await websocket.receive()
                if msg["type"] == "websocket.disconnect":
                    return
                data = msg.get("bytes") if msg.get("bytes") is not None else msg.get("text")
                if data is not None:
                    await upstream.send(data)

        tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
        try:
            await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        finally:
            await cancel_and_wait(tasks)
    with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
        await websocket.close()
