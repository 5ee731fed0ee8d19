"""Websockets in-process (TestClient over the fake service): Origin, token, lease, errors,
size limit, stream rate changes, pipelined commands on the control lane; plus the Origin
rule, the per-iteration send budget and the control lane themselves."""

from __future__ import annotations

import asyncio
import json
import threading

import pytest
from _fake_service import LOOPBACK, FakeService
from fastapi.testclient import TestClient
from starlette.testclient import WebSocketDenialResponse
from starlette.websockets import WebSocketDisconnect

from console.api import create_app
from console.api.context import ControlLane
from console.api.security import origin_allowed
from console.api.ws import PIPELINE_DEPTH
from console.settings import ConsoleSettings

TOKEN = "ws-test-token"
VIA = {"type": "via_points", "id": "v1", "points": [{"x": 0.5, "y": 4.5, "theta": 0.1}]}


@pytest.fixture
def env():
    service = FakeService(rate_hz=500)
    app = create_app(
        service,
        ConsoleSettings(
            token=TOKEN, line_enabled=False, ws_max_message_bytes=4096, lease_timeout_s=30.0
        ),
    )
    with TestClient(app, base_url=LOOPBACK) as client:
        yield service, client


def ask(ws, msg) -> dict:
    ws.send_text(msg if isinstance(msg, str) else json.dumps(msg))
    return json.loads(ws.receive_text())


@pytest.mark.parametrize(
    ("origin", "host", "ok"),
    [
        (None, "127.0.0.1:8000", True),
        ("http://127.0.0.1:8000", "127.0.0.1:8000", True),
        ("http://localhost:3000", "127.0.0.1:8000", True),
        ("http://[::1]:8000", "[::1]:8000", True),
        ("http://lab-pc:8000", "lab-pc:8000", True),
        ("https://evil.example", "127.0.0.1:8000", False),
        ("http://127.0.0.1.evil.example", "127.0.0.1:8000", False),
        ("null", "127.0.0.1:8000", False),
        ("file://", "127.0.0.1:8000", False),
        ("http://lab-pc:8000", "other-pc:8000", False),
    ],
)
def test_origin_rule(origin, host, ok):
    assert origin_allowed(origin, host, []) is ok


def test_listed_origin_is_allowed():
    assert origin_allowed(
        "https://console.lab.example", "127.0.0.1", ["https://console.lab.example"]
    )


@pytest.mark.parametrize("path", ["/ws/state", f"/ws/control?token={TOKEN}"])
def test_foreign_origin_is_refused_with_403(env, path):
    _, client = env
    with pytest.raises(WebSocketDenialResponse) as e:
        with client.websocket_connect(path, headers={"Origin": "https://evil.example"}):
            pass
    assert e.value.status_code == 403
    with client.websocket_connect(path, headers={"Origin": "http://localhost:5173"}):
        pass


def test_state_stream_sends_public_snapshots_and_changes_rate(env):
    _, client = env
    with client.websocket_connect("/ws/state?hz=100&detail=false") as ws:
        first = json.loads(ws.receive_text())
        assert {"t", "end_effector", "legs", "mode"} <= set(first) and "backbone" not in first
        ws.send_text(json.dumps({"type": "subscribe", "detail": True, "hz": 50}))
        for _ in range(20):
            frame = json.loads(ws.receive_text())
            if "backbone" in frame:
                break
        assert "backbone" in frame
    stats = client.get("/api/clients").json()["clients"]
    assert stats == []  # closed connections are unregistered


@pytest.mark.parametrize("query", ["hz=0", "hz=1e9", "hz=nan", "hz=fast", "detail=maybe"])
def test_bad_stream_parameters_are_refused(env, query):
    _, client = env
    with pytest.raises(WebSocketDenialResponse) as e:
        with client.websocket_connect(f"/ws/state?{query}"):
            pass
    assert e.value.status_code == 422


@pytest.mark.parametrize(
    "how",
    ["header", "query", "message"],
)
def test_control_token_three_ways(env, how):
    service, client = env
    headers = {"Authorization": f"Bearer {TOKEN}"} if how == "header" else {}
    path = f"/ws/control?token={TOKEN}" if how == "query" else "/ws/control"
    with client.websocket_connect(path, headers=headers) as ws:
        if how == "message":
            assert ask(ws, {"type": "auth", "token": TOKEN, "id": "a"})["type"] == "auth_ok"
        ack = ask(ws, {"type": "estop", "id": "e1"})
        assert ack == {**ack, "type": "ack", "id": "e1", "command": "estop", "ok": True}
    assert [c.type for c in service.commands] == ["estop"]


def test_control_wrong_token_is_refused(env):
    service, client = env
    with pytest.raises(WebSocketDenialResponse) as e:
        with client.websocket_connect("/ws/control?token=nope"):
            pass
    assert e.value.status_code == 401
    with client.websocket_connect("/ws/control") as ws:
        reply = ask(ws, {"type": "auth", "token": "nope"})
        assert reply["type"] == "error" and reply["code"] == 401
        with pytest.raises(WebSocketDisconnect):
            ws.receive_text()
    with client.websocket_connect("/ws/control") as ws:  # a command before auth
        assert ask(ws, {"type": "estop"})["code"] == 401
    assert service.commands == []


def test_control_errors_keep_the_connection_usable(env):
    service, client = env
    with client.websocket_connect(
        "/ws/control", headers={"Authorization": f"Bearer {TOKEN}"}
    ) as ws:
        assert ask(ws, "{not json")["error"] == "malformed_json"
        assert ask(ws, "[1, 2]")["error"] == "malformed_json"
        unknown = ask(ws, {"type": "fly", "id": "u"})
        assert unknown["error"] == "unknown_type" and unknown["id"] == "u"
        bad = ask(ws, {"type": "via_points", "id": "n", "points": [{"x": 1e308 * 10, "y": 0}]})
        assert bad["code"] == 422 and "points.0.x" in bad["message"]
        nolease = ask(ws, VIA)
        assert nolease["code"] == 409 and nolease["id"] == "v1"
        lease = ask(ws, {"type": "lease_acquire", "id": "l"})
        assert lease["held"] and lease["lease_id"]
        far = ask(ws, {**VIA, "id": "far", "points": [{"x": 9.0, "y": 1.0}]})
        assert far["type"] == "ack" and not far["ok"] and "via point 0" in far["message"]
        ack = ask(ws, VIA)
        assert ack["ok"] and ack["id"] == "v1"
        auto = ask(ws, {"type": "execute"})
        assert auto["ok"] and auto["id"]  # the server names commands sent without an id
        # Checked before the socket closes: a dropped lease holder's socket pauses the
        # trajectory (a 'pause' the server may submit as soon as it sees the close).
        assert [c.type for c in service.commands] == ["via_points", "via_points", "execute"]


def test_lease_is_exclusive_and_released_on_disconnect(env):
    _service, client = env
    hdr = {"Authorization": f"Bearer {TOKEN}"}
    with client.websocket_connect("/ws/control", headers=hdr) as a:
        assert ask(a, {"type": "lease_acquire"})["held"]
        with client.websocket_connect("/ws/control", headers=hdr) as b:
            assert ask(b, {"type": "lease_acquire"})["code"] == 409
            assert ask(b, {"type": "jog", "vx": 0.1})["code"] == 409
            assert ask(b, {"type": "estop"})["ok"]  # e-stop without the lease
            assert client.post("/api/lease", headers=hdr).status_code == 409
    assert client.get("/api/lease").json()["held"] is False
    assert client.post("/api/lease", headers=hdr).status_code == 200


def test_oversized_frame_gets_an_error_and_keeps_the_connection(env):
    service, client = env
    with client.websocket_connect(
        "/ws/control", headers={"Authorization": f"Bearer {TOKEN}"}
    ) as ws:
        reply = ask(ws, json.dumps({"type": "estop", "pad": "x" * 5000}))
        assert reply["code"] == 413
        assert service.commands == []
        assert ask(ws, {"type": "estop", "id": "next"})["id"] == "next"


def test_socket_rate_limit():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(
        token=TOKEN, line_enabled=False, rate_limit_hz=0.001, rate_limit_burst=5
    )
    with TestClient(create_app(service, settings), base_url=LOOPBACK) as client:
        hdr = {"Authorization": f"Bearer {TOKEN}"}
        with client.websocket_connect("/ws/control", headers=hdr) as ws:
            assert ask(ws, {"type": "lease_acquire"})["held"]  # takes one token
            codes = [ask(ws, {"type": "jog", "vx": 0.1}).get("code") for _ in range(8)]
            assert codes == [None] * 4 + [429] * 4
            assert ask(ws, {"type": "estop"})["ok"]  # never limited
        with client.websocket_connect("/ws/control", headers=hdr) as ws:  # its own bucket
            assert ask(ws, {"type": "lease_acquire"})["held"]
    assert [c.type for c in service.commands] == ["jog"] * 4 + ["estop"]


class _ThreadRecording(FakeService):
    """Records which thread each command was submitted from."""

    def __init__(self, **kw) -> None:
        super().__init__(**kw)
        self.threads: list[str] = []

    def submit(self, command):
        self.threads.append(threading.current_thread().name)
        return super().submit(command)


def test_pipelined_commands_reach_the_service_in_order_on_the_control_lane():
    service = _ThreadRecording(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_enabled=False, rate_limit_burst=1000)
    n = 3 * PIPELINE_DEPTH  # more than the pipeline holds: reading must wait, nothing lost
    with TestClient(create_app(service, settings), base_url=LOOPBACK) as client:
        hdr = {"Authorization": f"Bearer {TOKEN}"}
        with client.websocket_connect("/ws/control", headers=hdr) as ws:
            assert ask(ws, {"type": "lease_acquire", "id": "l"})["held"]
            for i in range(n):  # all sent before any reply is read
                ws.send_text(json.dumps({"type": "planner_settings", "id": f"c{i}", "fsm": True}))
            ws.send_text("{not json")  # an error reply keeps its place in the order
            replies = [json.loads(ws.receive_text()) for _ in range(n + 1)]
    assert [r.get("id") for r in replies[:n]] == [f"c{i}" for i in range(n)]
    assert all(r["type"] == "ack" and r["ok"] for r in replies[:n])
    assert replies[n]["error"] == "malformed_json"
    assert [c.id for c in service.commands] == [f"c{i}" for i in range(n)]
    assert set(service.threads) == {"control-lane"}
    with TestClient(
        create_app(service, settings), base_url=LOOPBACK
    ) as client:  # health says what it got
        lane = client.get("/api/health").json()["control_lane"]
    assert lane == "nice -10" or lane.startswith("nice -10 refused")


def test_control_lane_runs_coroutines_on_its_own_thread():
    lane = ControlLane(nice=None)
    lane.start()
    try:

        async def where() -> tuple[str, bool]:
            return threading.current_thread().name, lane.is_current()

        async def main():
            return await lane.run(where())

        assert asyncio.run(main()) == ("control-lane", True)
        assert not lane.is_current()
    finally:
        lane.stop()
    assert lane.loop is None
