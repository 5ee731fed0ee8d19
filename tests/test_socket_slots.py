"""Connections that never authenticate cannot keep the operator out, and nesting or size
never costs a connection.

Against a real server (subprocess, fake service): 64 junk connections on the line socket
(some sending a blank line now and then, some 70 KB without a newline) and 64 on the
control websocket (upgraded, then silent) are open when the operator connects; its
``auth`` is answered ``auth_ok``, not ``busy``. In process: 30,000 nested ``[`` and an
oversized message get an ``error`` on the line socket and the control websocket, and the
connection answers the next command; REST answers 400.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import time

import pytest
from _fake_service import FakeService
from _server import ServerProcess
from fastapi.testclient import TestClient
from test_line_server import Line

from console.api import create_app
from console.settings import ConsoleSettings

TOKEN = "slots-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
JUNK = 64
NESTED = "[" * 30_000


def _junk_ws(port: int) -> socket.socket:
    """A control-websocket upgrade with no token, then nothing."""
    s = socket.create_connection(("127.0.0.1", port), timeout=10.0)
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET /ws/control HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n"
            "Sec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    return s


@pytest.fixture(scope="module")
def server():
    # A long auth deadline: junk that is only ended by its deadline would hold its place
    # for the whole test.
    srv = ServerProcess(service="fake", token=TOKEN, auth_timeout_s=60.0, view_enabled=False)
    yield srv
    srv.close()


def test_line_junk_never_keeps_the_operator_out(server):
    junk = []
    try:
        for i in range(JUNK):
            s = socket.create_connection(("127.0.0.1", server.line_port), timeout=10.0)
            s.sendall(b"\n" if i % 2 else b"x" * 70_000)
            junk.append(s)
        time.sleep(0.5)  # let the server take them all in
        op = Line(server.line_port)
        t0 = time.monotonic()
        reply = op.ask({"type": "auth", "token": TOKEN})
        took = time.monotonic() - t0
        assert reply["type"] == "auth_ok", reply
        assert op.ask({"type": "lease_acquire"})["held"] is True
        assert op.ask({"type": "lease_release"})["held"] is False
        assert took < 30.0  # far below the junk's 60 s deadline: it never waited for it
        op.close()
        # The oldest junk was told why it was ended.
        first = junk[1].makefile("rb").readline()
        assert json.loads(first)["error"] == "evicted", first
    finally:
        for s in junk:
            s.close()


def test_websocket_junk_never_keeps_the_operator_out(server):
    from websockets.sync.client import connect

    junk = [_junk_ws(server.port) for _ in range(JUNK)]
    try:
        time.sleep(0.5)
        with connect(f"{server.ws_url}/ws/control", open_timeout=10.0) as ws:
            ws.send(json.dumps({"type": "auth", "token": TOKEN}))
            reply = json.loads(ws.recv(timeout=10.0))
            assert reply["type"] == "auth_ok", reply
            ws.send(json.dumps({"type": "lease_acquire"}))
            assert json.loads(ws.recv(timeout=10.0))["held"] is True
    finally:
        for s in junk:
            s.close()


def test_line_deadline_counts_from_connecting():
    """A blank line now and then does not keep an unauthenticated connection open."""
    service = FakeService(rate_hz=0)
    app = create_app(service, ConsoleSettings(token=TOKEN, line_port=0, auth_timeout_s=1.0))
    with TestClient(app, base_url="http://127.0.0.1"):
        c = Line(app.state.console.line_port)
        for _ in range(10):  # 3 s of blank lines, each well within 1 s of the last
            try:
                c.send(b"\n")
            except OSError:  # closed already
                break
            time.sleep(0.3)
        c.sock.settimeout(0.5)  # a per-line deadline would only expire 1 s from now
        reply = c.reply()
        assert reply["code"] == 401 and reply["message"] == "auth timeout", reply
        assert c.closed()
        c.close()


@pytest.fixture
def app_env():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_port=0, line_max_bytes=2048,
                               ws_max_message_bytes=2048)  # fmt: skip
    app = create_app(service, settings)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        yield service, app, client


def test_line_nesting_and_size_get_errors_and_keep_the_connection(app_env):
    _, app, _ = app_env
    c = Line(app.state.console.line_port)
    assert c.ask({"type": "auth", "token": TOKEN})["type"] == "auth_ok"
    reply = c.ask(NESTED[:2000])  # fits in the line limit
    assert (reply["code"], reply["error"]) == (400, "malformed_json"), reply
    assert "nested too deeply" in reply["message"]
    reply = c.ask(json.dumps({"type": "estop", "pad": "x" * 5000}))
    assert reply["code"] == 413
    assert c.ask({"type": "estop", "id": "after"})["id"] == "after"
    c.close()


def test_line_deep_nesting_within_the_limit():
    """30,000 nested ``[`` (under 64 KiB): an error line, and the connection stays."""
    service = FakeService(rate_hz=0)
    app = create_app(service, ConsoleSettings(token=TOKEN, line_port=0))
    with TestClient(app, base_url="http://127.0.0.1"):
        c = Line(app.state.console.line_port)
        assert c.ask({"type": "auth", "token": TOKEN})["type"] == "auth_ok"
        reply = c.ask(NESTED)
        assert (reply["code"], reply["error"]) == (400, "malformed_json"), reply
        assert c.ask({"type": "estop", "id": "after"})["id"] == "after"
        c.close()


def test_websocket_nesting_and_size_get_errors_and_keep_the_connection():
    service = FakeService(rate_hz=0)
    app = create_app(service, ConsoleSettings(token=TOKEN, line_enabled=False))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        with client.websocket_connect("/ws/control", headers=AUTH) as ws:
            ws.send_text(NESTED)
            reply = json.loads(ws.receive_text())
            assert (reply["code"], reply["error"]) == (400, "malformed_json"), reply
            ws.send_text(json.dumps({"type": "estop", "pad": "x" * 70_000}))
            reply = json.loads(ws.receive_text())
            assert (reply["code"], reply["error"]) == (413, "too_large"), reply
            ws.send_text(json.dumps({"type": "estop", "id": "after"}))
            assert json.loads(ws.receive_text())["id"] == "after"
        with client.websocket_connect("/ws/state?hz=10&detail=false") as ws:
            ws.receive_text()
            ws.send_text(NESTED)
            for _ in range(20):  # frames keep coming; the refusal is among them
                msg = json.loads(ws.receive_text())
                if msg.get("type") == "error":
                    break
            assert msg.get("type") == "error" and msg["code"] == 422, msg
            ws.receive_text()  # still streaming


def test_rest_nesting_is_a_400():
    app = create_app(FakeService(rate_hz=0), ConsoleSettings(token=TOKEN, line_enabled=False))
    with TestClient(app, base_url="http://127.0.0.1") as client:
        r = client.post("/api/estop", content=NESTED,
                        headers={**AUTH, "content-type": "application/json"})  # fmt: skip
        assert r.status_code == 400, r.text
