"""The browser console behind the API reaches viser only through the API's Origin and
Host checks: a foreign page is refused at the proxy, and viser's own port refuses, at its
opening handshake, every request that did not come through the proxy (no websocket, not
one message: not the scene backlog, not a panel)."""

from __future__ import annotations

import asyncio
import io
import socket

import httpx
import pytest
import viser
from _fake_service import FakeService
from _server import ServerProcess
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from console.view.app import ConsoleView
from console.view.handshake import PROXY_HEADER

PROTO = [f"viser-v{viser.__version__}"]
#: How long a direct connection that was let in is read for messages (s).
READ_S = 3.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


async def _direct(port: int, origin: str, headers: dict | None = None) -> tuple[int, int]:
    """(HTTP status of the handshake, messages received) of a websocket straight to
    viser's port, as a browser page would open it."""
    received = 0
    try:
        async with connect(f"ws://127.0.0.1:{port}/", origin=origin, subprotocols=PROTO,
                           additional_headers=headers, open_timeout=10.0,
                           max_size=None) as ws:  # fmt: skip
            try:
                while True:
                    await asyncio.wait_for(ws.recv(), READ_S)
                    received += 1
            except (ConnectionClosed, TimeoutError):
                pass
    except InvalidStatus as e:
        return e.response.status_code, received
    return 101, received


@pytest.fixture(scope="module")
def served():
    port = _free_port()
    srv = ServerProcess(service="fake", view_port=port)
    yield srv, port
    srv.close()


def test_a_foreign_page_never_reaches_the_console(served):
    """The DNS-rebinding and cross-site shapes, as a browser's handshake would carry them."""
    srv, _ = served

    async def go():
        with pytest.raises(InvalidStatus) as e:
            async with connect(f"{srv.ws_url}/console", origin="http://evil.example",
                               subprotocols=PROTO):  # fmt: skip
                pass
        assert e.value.response.status_code == 403
        with pytest.raises(InvalidStatus) as e:  # Host and Origin both foreign: rebinding
            url = f"ws://evil.example:{srv.port}/console"  # connected to 127.0.0.1
            async with connect(url, origin="http://evil.example", subprotocols=PROTO,
                               host="127.0.0.1", port=srv.port):  # fmt: skip
                pass
        assert e.value.response.status_code == 403

        # The same handshake from the console's own origin is proxied to viser.
        async with connect(f"{srv.ws_url}/console", origin=srv.base_url,
                           subprotocols=PROTO) as ws:  # fmt: skip
            assert ws.subprotocol == PROTO[0]
            assert isinstance(await asyncio.wait_for(ws.recv(), 10.0), bytes)

    asyncio.run(go())


def test_viser_port_refuses_a_direct_connection_at_the_handshake(served):
    """A loopback page (the Origin passes every Origin rule) connecting to viser's own
    port, without the proxy's secret or with a guessed one: 403, zero messages."""
    _, port = served
    origin = f"http://127.0.0.1:{port}"
    assert asyncio.run(_direct(port, origin)) == (403, 0)
    assert asyncio.run(_direct(port, origin, {PROXY_HEADER: "guess"})) == (403, 0)
    # Nor does it serve its page past the proxy.
    assert httpx.get(f"http://127.0.0.1:{port}/", timeout=10.0).status_code == 403


def test_a_stand_alone_view_applies_the_origin_and_host_rules_at_the_handshake():
    """Without a proxy (a view on its own), viser's handshake applies the API's rules: a
    foreign Origin or Host gets 403 and no message; the view's own origin connects."""
    service = FakeService(rate_hz=0)
    view = ConsoleView(service, port=0, host="127.0.0.1", out=io.StringIO())
    view.start()
    try:
        port = view.port
        assert asyncio.run(_direct(port, "http://evil.example")) == (403, 0)
        assert asyncio.run(_direct(port, "null")) == (403, 0)
        r = httpx.get(f"http://127.0.0.1:{port}/", headers={"Host": "evil.example"}, timeout=10)
        assert r.status_code == 403
        status, received = asyncio.run(_direct(port, f"http://127.0.0.1:{port}"))
        assert status == 101 and received > 0
    finally:
        view.stop()


def test_connections_accepted_before_the_check_are_ended():
    """A connection that reached viser before the check was installed (the instant
    between viser binding its port and the check) is aborted by ``install``."""
    from console.view import handshake

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    port = server.get_port()

    async def go() -> tuple[int, bool]:
        async with connect(f"ws://127.0.0.1:{port}/", subprotocols=PROTO,
                           open_timeout=10.0, max_size=None) as ws:  # fmt: skip
            await asyncio.wait_for(ws.recv(), 10.0)  # in: viser sends its backlog
            aborted = await asyncio.to_thread(handshake.install, server, lambda h: "no")
            try:
                while True:
                    await asyncio.wait_for(ws.recv(), 10.0)
            except ConnectionClosed:
                return aborted, True
            except TimeoutError:
                return aborted, False

    try:
        assert asyncio.run(go()) == (1, True)
        assert asyncio.run(_direct(port, f"http://127.0.0.1:{port}")) == (403, 0)
    finally:
        server.stop()
