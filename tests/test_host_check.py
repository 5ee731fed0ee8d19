"""The Host check of a loopback bind (DNS rebinding) and the HTTP header read timeout."""

from __future__ import annotations

import socket
import time

import pytest
from _fake_service import LOOPBACK, FakeService
from _server import ServerProcess
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse

from console.api import create_app
from console.api.hostcheck import header_timeout_protocol, host_allowed
from console.settings import ConsoleSettings

TOKEN = "host-check-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


@pytest.mark.parametrize(
    ("host", "ok"),
    [
        ("127.0.0.1:8000", True),
        ("127.0.0.1", True),
        ("localhost:8000", True),
        ("LOCALHOST", True),
        ("[::1]:8000", True),
        ("127.1.2.3", True),
        ("evil.example", False),
        ("evil.example:8000", False),
        ("127.0.0.1.evil.example", False),
        ("", False),
        (None, False),
        ("lab.local", True),  # listed
    ],
)
def test_host_rule(host, ok):
    assert host_allowed(host, ["lab.local"]) is ok


@pytest.fixture(scope="module")
def app():
    settings = ConsoleSettings(token=TOKEN, line_enabled=False, allowed_hosts=["lab.local"])
    return create_app(FakeService(rate_hz=0), settings)


def test_rest_refuses_a_foreign_host(app):
    with TestClient(app, base_url="http://evil.example") as client:
        r = client.get("/api/state")
        assert r.status_code == 403 and "loopback" in r.json()["detail"]
        assert client.post("/api/estop", headers=AUTH).status_code == 403
    for base in (LOOPBACK, "http://localhost:8000", "http://lab.local"):
        with TestClient(app, base_url=base) as client:
            assert client.get("/api/health").status_code in (200, 503), base


@pytest.mark.parametrize("path", ["/ws/state", "/ws/control"])
def test_websocket_refuses_the_dns_rebinding_shape(app, path):
    """Host and Origin both evil.example: the Origin matches the Host, the Host is foreign."""
    with TestClient(app, base_url="http://evil.example") as client:
        with pytest.raises(WebSocketDenialResponse) as e:
            with client.websocket_connect(path, headers={"Origin": "http://evil.example"}):
                pass
        assert e.value.status_code == 403


def test_a_public_bind_has_no_host_check():
    settings = ConsoleSettings(token=TOKEN * 2, host="0.0.0.0", line_enabled=False)
    app = create_app(FakeService(rate_hz=0), settings)
    with TestClient(app, base_url="http://console.lab.example") as client:
        assert client.get("/api/lease").status_code == 200


def test_header_timeout_checks_its_argument():
    with pytest.raises(ValueError, match="timeout_s"):
        header_timeout_protocol(0.0)


def test_slow_headers_are_dropped():
    """20 connections each sending one header line every 0.5 s are closed by the server
    once ``http_header_timeout_s`` (1 s) has passed, not kept open while they trickle."""
    server = ServerProcess(service="fake", token=TOKEN, view_enabled=False,
                           http_header_timeout_s=1.0)  # fmt: skip
    socks = []
    try:
        for _ in range(20):
            s = socket.create_connection(("127.0.0.1", server.port), timeout=10.0)
            s.sendall(b"GET /api/health HTTP/1.1\r\nHost: 127.0.0.1\r\n")
            socks.append(s)
        closed = set()
        deadline = time.monotonic() + 8.0  # 16 header lines each: far past the timeout
        while time.monotonic() < deadline and len(closed) < len(socks):
            time.sleep(0.5)
            for i, s in enumerate(socks):
                if i in closed:
                    continue
                try:
                    s.sendall(b"X-Slow: 1\r\n")
                except OSError:
                    closed.add(i)
        for i, s in enumerate(socks):
            if i in closed:
                continue
            s.settimeout(0.1)
            try:
                if s.recv(1024) == b"":
                    closed.add(i)
            except (TimeoutError, OSError) as e:
                if not isinstance(e, TimeoutError):
                    closed.add(i)
        assert len(closed) == len(socks), f"{len(socks) - len(closed)} slow clients still open"
        # A normal request is still served.
        with socket.create_connection(("127.0.0.1", server.port), timeout=10.0) as s:
            s.sendall(b"GET /api/lease HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n")
            assert s.recv(64).startswith(b"HTTP/1.1 200")
    finally:
        for s in socks:
            s.close()
        server.close()
