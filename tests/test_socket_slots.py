"""Connections that never authenticate cannot keep the operator out, and nesting or size
never costs a connection.

Against a real server (subprocess, fake service): 64 junk connections of the kinds seen
(tests/_junk.py: idle, trickling, 70 KB never finished; on the websocket also slow
headers), from the operator's own address or from eight others, are open when the
operator connects; its ``auth`` is answered ``auth_ok``, not ``busy``, within the issue's
1 s (#15 item 2; the latencies themselves: benchmarks/bench_auth.py). In process: 30,000
nested ``[`` and an oversized message get an ``error`` on the line socket and the control
websocket, and the connection answers the next command; REST answers 400.
"""

from __future__ import annotations

import json
import time

import pytest
from _fake_service import FakeService
from _junk import JUNK, line_junk, line_login, ws_junk, ws_login
from _server import ServerProcess
from fastapi.testclient import TestClient
from test_line_server import Line

from console.api import create_app
from console.settings import ConsoleSettings

TOKEN = "slots-test-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
#: The operator authenticates within this long of connecting, junk or not (s; #15 item 2).
AUTH_BOUND_S = 1.0
NESTED = "[" * 30_000


@pytest.fixture(scope="module")
def server():
    # A long auth deadline: junk that is only ended by its deadline would hold its place
    # for the whole test.
    srv = ServerProcess(service="fake", token=TOKEN, auth_timeout_s=60.0, view_enabled=False)
    yield srv
    srv.close()


def _ended_with(s, marker: bytes) -> bool:
    """Whether the server wrote ``marker`` to junk socket ``s`` before ending it."""
    s.settimeout(10.0)
    seen = b""
    while marker not in seen:
        try:
            chunk = s.recv(4096)
        except OSError:
            break
        if not chunk:
            break
        seen += chunk
    return marker in seen


@pytest.mark.parametrize("addresses", [1, 8], ids=["operator's address", "eight others"])
def test_line_junk_never_keeps_the_operator_out(server, addresses):
    """64 junk connections (idle, a blank line every 2 s, 70 KB without a newline), all
    from the operator's own address or from eight others: the operator's ``auth`` is
    answered ``auth_ok`` within the issue's 1 s (#15 item 2), and the lease is its."""
    junk = line_junk(server.line_port, JUNK, addresses)
    try:
        time.sleep(0.5)  # the server has taken them all in
        took, reply = line_login(server.line_port, TOKEN)
        assert reply.get("type") == "auth_ok", reply
        assert took < AUTH_BOUND_S, f"auth_ok after {took:.3f} s with {JUNK} junk connections"
        op = Line(server.line_port)
        assert op.ask({"type": "auth", "token": TOKEN})["type"] == "auth_ok"
        assert op.ask({"type": "lease_acquire"})["held"] is True
        assert op.ask({"type": "lease_release"})["held"] is False
        op.close()
        # The oldest junk (idle) was ended to make room, and told why.
        kind, oldest = junk.sockets[0]
        assert kind == "idle" and _ended_with(oldest, b'"evicted"')
    finally:
        junk.close()


@pytest.mark.parametrize("addresses", [1, 8], ids=["operator's address", "eight others"])
def test_websocket_junk_never_keeps_the_operator_out(server, addresses):
    """64 junk connections on the control websocket (upgraded and idle, a ping every 2 s,
    70 KB of a message that never ends, the upgrade's headers one line every 2 s): the
    operator's ``auth`` is answered ``auth_ok`` within 1 s, and the lease is its."""
    from websockets.sync.client import connect

    junk = ws_junk(server.port, JUNK, addresses)
    try:
        time.sleep(0.5)
        took, reply = ws_login(server.port, TOKEN)
        assert reply.get("type") == "auth_ok", reply
        assert took < AUTH_BOUND_S, f"auth_ok after {took:.3f} s with {JUNK} junk connections"
        with connect(f"{server.ws_url}/ws/control", open_timeout=10.0) as ws:
            ws.send(json.dumps({"type": "auth", "token": TOKEN}))
            assert json.loads(ws.recv(timeout=10.0))["type"] == "auth_ok"
            ws.send(json.dumps({"type": "lease_acquire"}))
            assert json.loads(ws.recv(timeout=10.0))["held"] is True
        if addresses == 1:  # over the per-address cap: the oldest was ended to make room
            kind, oldest = junk.sockets[0]
            assert kind == "idle" and _ended_with(oldest, b"evicted")  # in the close frame
    finally:
        junk.close()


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
