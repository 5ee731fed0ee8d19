"""The ``Host`` check of loopback binds and the HTTP header read timeout.

DNS rebinding: a web page on ``evil.example`` whose name is made to resolve to 127.0.0.1
talks to the loopback server as its own origin (``Origin`` and ``Host`` both say
``evil.example``), so an Origin check alone lets it through. A server bound to loopback
therefore answers only requests whose ``Host`` is a loopback name or address (127.0.0.1,
localhost, ::1) or one of the configured ``allowed_hosts``; anything else gets 403, on
HTTP and on websocket upgrades alike.

Slow headers: uvicorn (h11) waits for a request's headers without a deadline, so a
client sending one header line every few seconds holds its connection forever.
:func:`header_timeout_protocol` gives uvicorn a protocol class that closes a connection
whose request headers are not complete within ``timeout_s`` of the connection (or of the
previous response on a kept-alive connection).
"""

from __future__ import annotations

import json
from collections.abc import Iterable

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from console.api.security import _hostname, is_loopback


def host_allowed(host_header: str | None, extra: Iterable[str] = ()) -> bool:
    """Whether a request's ``Host`` names this loopback server: a loopback name or
    address, or one of ``extra`` (names, compared without port and case)."""
    if not host_header:
        return False
    name = _hostname(host_header.strip())
    if not name:
        return False
    return is_loopback(name) or name in {e.strip().lower() for e in extra}


class HostCheck:
    """ASGI middleware: 403 for HTTP requests and websocket upgrades with a foreign Host.

    Parameters
    ----------
    app : ASGI app
    allowed : iterable of str
        Host names accepted besides the loopback ones.
    """

    def __init__(self, app, allowed: Iterable[str] = ()) -> None:
        self.app = app
        self.allowed = tuple(allowed)

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] in ("http", "websocket"):
            host = dict(scope.get("headers", ())).get(b"host", b"").decode("latin-1")
            if not host_allowed(host, self.allowed):
                return await self._refuse(scope, send, host)
        await self.app(scope, receive, send)

    @staticmethod
    async def _refuse(scope, send, host: str) -> None:
        detail = (
            f"Host {host[:100]!r} refused: this server is bound to loopback and answers "
            "loopback names and the configured allowed_hosts only"
        )
        body = json.dumps({"detail": detail}).encode()
        headers = [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
        if scope["type"] == "http":
            await send({"type": "http.response.start", "status": 403, "headers": headers})
            await send({"type": "http.response.body", "body": body})
        elif "websocket.http.response" in scope.get("extensions", {}):
            start = {"type": "websocket.http.response.start", "status": 403, "headers": headers}
            await send(start)
            await send({"type": "websocket.http.response.body", "body": body})
        else:
            await send({"type": "websocket.close", "code": 1008})


def header_timeout_protocol(timeout_s: float) -> type[H11Protocol]:
    """uvicorn's h11 protocol, closing connections whose request headers take longer
    than ``timeout_s`` (s) to arrive (pass it as ``uvicorn.Config(http=...)``)."""
    if not timeout_s > 0.0:
        raise ValueError(f"expected timeout_s > 0, got {timeout_s!r}")

    class HeaderTimeoutH11Protocol(H11Protocol):
        _header_timer = None

        def _arm_header_timer(self) -> None:
            self._cancel_header_timer()
            self._header_timer = self.loop.call_later(timeout_s, self._header_deadline)

        def _cancel_header_timer(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _header_deadline(self) -> None:
            self._header_timer = None
            waiting = self.conn.their_state is h11.IDLE  # no complete request head yet
            if waiting and not self.transport.is_closing():
                self.transport.close()

        def connection_made(self, transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            self._arm_header_timer()

        def handle_events(self) -> None:
            super().handle_events()
            if self.conn.their_state is not h11.IDLE:
                self._cancel_header_timer()

        def handle_websocket_upgrade(self, event) -> None:
            self._cancel_header_timer()
            super().handle_websocket_upgrade(event)

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm_header_timer()

        def connection_lost(self, exc) -> None:
            self._cancel_header_timer()
            super().connection_lost(exc)

    return HeaderTimeoutH11Protocol
