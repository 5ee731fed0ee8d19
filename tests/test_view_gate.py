"""The browser console behind the API reaches viser only through the API's Origin and
Host checks: a foreign page is refused at the proxy (and viser's own port gives no
panel to a browser that did not come through the proxy: tests/test_browser.py)."""

from __future__ import annotations

import asyncio

import pytest
from _server import ServerProcess
from websockets.asyncio.client import connect
from websockets.exceptions import InvalidStatus


def test_a_foreign_page_never_reaches_the_console():
    """The DNS-rebinding and cross-site shapes, as a browser's handshake would carry them."""
    srv = ServerProcess(service="fake", view_port=0)
    proto = ["viser-v" + __import__("viser").__version__]
    try:

        async def go():
            with pytest.raises(InvalidStatus) as e:
                async with connect(f"{srv.ws_url}/console", origin="http://evil.example",
                                   subprotocols=proto):  # fmt: skip
                    pass
            assert e.value.response.status_code == 403
            with pytest.raises(InvalidStatus) as e:  # Host and Origin both foreign: rebinding
                url = f"ws://evil.example:{srv.port}/console"  # connected to 127.0.0.1
                async with connect(url, origin="http://evil.example", subprotocols=proto,
                                   host="127.0.0.1", port=srv.port):  # fmt: skip
                    pass
            assert e.value.response.status_code == 403

            # The same handshake from the console's own origin is proxied to viser.
            async with connect(f"{srv.ws_url}/console", origin=srv.base_url,
                               subprotocols=proto) as ws:  # fmt: skip
                assert ws.subprotocol == proto[0]
                assert isinstance(await asyncio.wait_for(ws.recv(), 10.0), bytes)

        asyncio.run(go())
    finally:
        srv.close()
