"""The JSON-lines socket: in-process over the fake service, and the C client round trip
against a real server subprocess."""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import threading

import pytest
from _fake_service import LOOPBACK, FakeService
from _server import ServerProcess
from fastapi.testclient import TestClient

from console.api import create_app
from console.settings import ConsoleSettings

TOKEN = "line-test-token"
EXAMPLE = os.path.join(os.path.dirname(__file__), "..", "examples", "line_client.c")
TIMEOUT_S = 5.0


class Line:
    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=TIMEOUT_S)
        self.file = self.sock.makefile("rb")

    def send(self, raw: bytes | str) -> None:
        self.sock.sendall(raw if isinstance(raw, bytes) else raw.encode())

    def ask(self, msg) -> dict:
        self.send((msg if isinstance(msg, str) else json.dumps(msg)) + "\n")
        return self.reply()

    def reply(self) -> dict:
        line = self.file.readline()
        assert line.endswith(b"\n"), line
        return json.loads(line)

    def closed(self) -> bool:
        return self.file.readline() == b""

    def close(self) -> None:
        self.file.close()
        self.sock.close()


@pytest.fixture
def env():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_port=0, line_max_bytes=2048)
    app = create_app(service, settings)
    with TestClient(app, base_url=LOOPBACK):
        lines: list[Line] = []

        def connect() -> Line:
            lines.append(Line(app.state.console.line_port))
            return lines[-1]

        yield service, connect
        for line in lines:
            line.close()


def test_auth_lease_and_commands(env):
    service, connect = env
    c = connect()
    assert c.ask({"type": "auth", "token": TOKEN, "id": "a"}) == {
        "type": "auth_ok",
        "id": "a",
        "lease_timeout_s": 1.0,
    }
    assert c.ask({"type": "via_points", "points": [{"x": 0.5, "y": 4.0}]})["code"] == 409
    assert c.ask({"type": "lease_acquire"})["held"]
    ack = c.ask({"type": "via_points", "id": "q", "points": [{"x": 0.5, "y": 4.0}]})
    assert ack["type"] == "ack" and ack["ok"] and ack["id"] == "q"
    assert [cmd.type for cmd in service.commands] == ["via_points"]


def test_first_line_must_authenticate(env):
    service, connect = env
    c = connect()
    assert c.ask({"type": "estop"})["code"] == 401
    assert c.closed()
    c = connect()
    assert c.ask({"type": "auth", "token": "wrong"})["code"] == 401
    assert c.closed()
    assert service.commands == []


def test_errors_keep_the_connection_usable(env):
    service, connect = env
    c = connect()
    c.ask({"type": "auth", "token": TOKEN})
    assert c.ask("{oops")["error"] == "malformed_json"
    assert c.ask('"just a string"')["error"] == "malformed_json"
    assert c.ask({"type": "teleport"})["error"] == "unknown_type"
    assert c.ask('{"type": "jog", "vx": NaN}')["code"] == 422
    assert c.ask({"type": "jog", "vx": 1e9})["code"] == 422
    c.send(b"\n\r\n")  # blank lines are ignored
    c.send(b'{"type": "estop", "pad": "' + b"x" * 5000 + b'"}\n')
    assert c.reply()["code"] == 413
    c.send(b'{"type": "estop", "id": "split')  # a message may arrive in pieces
    c.send(b'"}\n')
    assert c.reply()["id"] == "split"
    assert [cmd.type for cmd in service.commands] == ["estop"]


def test_disconnect_releases_the_lease(env):
    _, connect = env
    a = connect()
    a.ask({"type": "auth", "token": TOKEN})
    assert a.ask({"type": "lease_acquire"})["held"]
    b = connect()
    b.ask({"type": "auth", "token": TOKEN})
    assert b.ask({"type": "lease_acquire"})["code"] == 409
    a.close()
    for _ in range(50):  # the server notices the close asynchronously
        reply = b.ask({"type": "lease_acquire"})
        if reply.get("held"):
            break
    assert reply["held"] and reply["lease_id"]


@pytest.fixture(scope="module")
def live_server():
    server = ServerProcess(service="live")
    yield server
    server.close()


def test_c_client_round_trip(live_server, tmp_path):
    gcc = shutil.which("gcc")
    if gcc is None:
        if os.environ.get("CI") == "true":
            pytest.fail("gcc is required in CI")
        pytest.skip("gcc not installed")
    exe = tmp_path / "line_client"
    subprocess.run([gcc, "-O2", "-Wall", "-Werror", "-o", str(exe), EXAMPLE], check=True)
    s = live_server
    run = subprocess.run(
        [str(exe), "127.0.0.1", str(s.line_port), s.token, "0.5", "4.6", "0.2"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    replies = [json.loads(line) for line in run.stdout.splitlines()]
    assert [r["type"] for r in replies] == ["auth_ok", "lease", "ack", "lease"]
    ack = replies[2]
    assert ack["ok"] and ack["id"] == "c1" and ack["command"] == "via_points"
    import httpx

    queued = httpx.get(f"{s.base_url}/api/via-points", timeout=TIMEOUT_S).json()["points"]
    assert queued[-1] == pytest.approx({"x": 0.5, "y": 4.6, "theta": 0.2})
    bad = subprocess.run(
        [str(exe), "127.0.0.1", str(s.line_port), "wrong-token", "0.5", "4.6", "0.2"],
        capture_output=True,
        text=True,
        timeout=20,
    )
    assert bad.returncode == 1 and '"code":401' in bad.stdout


def test_line_socket_is_served_on_the_control_lane():
    service = FakeService(rate_hz=0)
    threads: list[str] = []
    submit = service.submit

    def recording_submit(command):
        threads.append(threading.current_thread().name)
        return submit(command)

    service.submit = recording_submit
    app = create_app(service, ConsoleSettings(token=TOKEN, line_port=0))
    with TestClient(app, base_url=LOOPBACK):
        c = Line(app.state.console.line_port)
        try:
            assert c.ask({"type": "auth", "token": TOKEN})["type"] == "auth_ok"
            assert c.ask({"type": "estop", "id": "e"})["ok"]
        finally:
            c.close()
    assert threads == ["control-lane"]
