"""Security beyond the per-transport tests: every mutating operation of the OpenAPI document
and every command type on both sockets refused without the token, and a lost operator
lease (stale after 1 s without a heartbeat, or its socket dropped) holding the arm of the
real controller (``LiveService`` on a virtual clock).

Already covered elsewhere: the hand-listed REST routes (test_api_rest), Origin refusal
(test_api_ws, test_api_live), the non-loopback bind refusal (test_api_lease, test_api_live).
"""

from __future__ import annotations

import json
import re
import time

import numpy as np
import pytest
from _fake_service import LOOPBACK, FakeService
from fastapi.testclient import TestClient
from test_line_server import Line

from console.api import create_app
from console.control.lease import LeaseManager
from console.protocol import COMMAND_TYPES
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.settings import ConsoleSettings

TOKEN = "security-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
#: Wall-clock wait for the server's lease watcher (it checks every 50 ms).
WATCH_WAIT_S = 5.0


@pytest.fixture(scope="module")
def fake():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_port=0, lease_timeout_s=30.0)
    app = create_app(service, settings)
    with TestClient(app, base_url=LOOPBACK) as client:
        yield service, app, client


def mutating_operations(app) -> list[tuple[str, str]]:
    """(method, path) of every POST/PUT/DELETE in the app's OpenAPI, path params filled."""
    ops = []
    for path, item in app.openapi()["paths"].items():
        for method in item:
            if method in {"post", "put", "delete", "patch"}:
                ops.append((method.upper(), re.sub(r"\{[^}]+\}", "0", path)))
    return ops


@pytest.mark.parametrize("headers", [{}, {"Authorization": "Bearer wrong"}], ids=["none", "wrong"])
@pytest.mark.parametrize("body", [None, "{}", '{"type": "estop"}'], ids=["empty", "obj", "estop"])
def test_every_mutating_operation_needs_the_token(fake, headers, body):
    service, app, client = fake
    ops = mutating_operations(app)
    assert len(ops) >= 20  # the document lists the command routes and the lease routes
    before = len(service.commands)
    for method, path in ops:
        r = client.request(
            method, path, content=body, headers={**headers, "content-type": "application/json"}
        )
        assert r.status_code == 401, (method, path, r.status_code, r.text)
    assert len(service.commands) == before
    assert client.get("/api/lease").json()["held"] is False  # no lease was taken either


@pytest.mark.parametrize("kind", (*COMMAND_TYPES, "lease_acquire"))
def test_control_websocket_refuses_every_message_before_auth(fake, kind):
    service, _, client = fake
    before = len(service.commands)
    with client.websocket_connect("/ws/control") as ws:
        ws.send_text(json.dumps({"type": kind, "id": "x"}))
        reply = json.loads(ws.receive_text())
        assert (reply["type"], reply["code"]) == ("error", 401)
        assert ws.receive()["type"] == "websocket.close"
    assert len(service.commands) == before


@pytest.mark.parametrize("kind", (*COMMAND_TYPES, "lease_acquire"))
def test_line_socket_refuses_every_message_before_auth(fake, kind):
    service, app, _ = fake
    before = len(service.commands)
    line = Line(app.state.console.line_port)
    try:
        reply = line.ask({"type": kind, "id": "x"})
        assert (reply["type"], reply["code"]) == ("error", 401)
        assert line.closed()
    finally:
        line.close()
    assert len(service.commands) == before


def test_lease_manager_records_lost_leases_not_released_ones():
    now = [0.0]
    leases = LeaseManager(1.0, clock=lambda: now[0])
    first = leases.acquire("a")
    assert leases.release(first.lease_id)  # given back: not lost
    second = leases.acquire("b")
    now[0] = 0.999
    assert leases.status().held and leases.take_lost() == []
    now[0] = 1.0
    assert not leases.status().held
    assert leases.take_lost() == [(second, "stale")]
    third = leases.acquire("c")
    assert leases.release(third.lease_id, lost=True)
    assert leases.take_lost() == [(third, "disconnected")] and leases.take_lost() == []


# -- a lost lease holds the real controller ---------------------------------------------


@pytest.fixture
def live():
    """The real controller on a virtual clock behind the app, its lease on a fake clock."""
    service = LiveService(ControllerConfig.testbed(), VirtualClock())
    app = create_app(service, ConsoleSettings(token=TOKEN, line_enabled=False))
    ctx = app.state.console
    assert ctx.lease.timeout_s == 1.0  # the default: stale 1 s after the last heartbeat
    now = [0.0]
    ctx.lease = LeaseManager(ctx.settings.lease_timeout_s, clock=lambda: now[0])
    with TestClient(app, base_url=LOOPBACK) as client:
        service.advance(0.1)
        yield service, ctx, client, now


def start_trajectory(service, client, headers) -> None:
    """Queue a reachable via point 0.1 m aside and execute it; the target starts moving."""
    x, y, theta = service.snapshot().end_pose
    point = {"x": x + 0.1, "y": y - 0.02, "theta": theta + 0.04}
    r = client.post("/api/via-points", json={"points": [point]}, headers=headers)
    assert r.status_code == 200, r.text
    assert client.post("/api/execute", headers=headers).status_code == 200
    service.advance(0.2)
    assert service.snapshot().mode == "executing"


def target_speed(service, seconds: float = 0.2) -> float:
    """End-pose target speed over the next ``seconds`` of controller time (m/s)."""
    a = service.snapshot().end_target[:2].copy()
    service.advance(seconds)
    return float(np.hypot(*(service.snapshot().end_target[:2] - a)) / seconds)


def wait_for(predicate, timeout_s: float = WATCH_WAIT_S) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_stale_lease_holds_a_running_trajectory(live):
    service, ctx, client, now = live
    r = client.post("/api/lease", headers=AUTH)
    headers = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
    start_trajectory(service, client, headers)  # last command at lease time 0
    now[0] = 0.9  # 0.9 s without a heartbeat: still live, still moving
    time.sleep(0.2)  # the watcher looks several times
    assert ctx.holds == 0 and client.get("/api/lease").json()["held"]
    assert target_speed(service) > 0.02  # the trajectory runs (task speed 0.05 m/s)
    now[0] = 1.0  # 1 s after the last command: stale
    assert wait_for(lambda: ctx.holds == 1)
    assert client.get("/api/lease").json()["held"] is False
    service.advance(0.05)  # the hold command applies at the next fast cycle
    assert service.snapshot().mode == "paused"
    assert target_speed(service, 0.5) == 0.0
    health = client.get("/api/health").json()
    assert health["lease_holds"] == 1 and health["mode"] == "paused"
    assert (
        'console_commands_total{transport="lease",result="hold"} 1'
        in client.get("/api/metrics").text
    )
    # The holder's next command is refused; a new operator resumes explicitly.
    assert client.post("/api/resume", headers=headers).status_code == 409
    r = client.post("/api/lease", headers=AUTH)
    again = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
    assert client.post("/api/resume", headers=again).status_code == 200
    service.advance(0.05)
    assert service.snapshot().mode == "executing" and ctx.holds == 1


def test_heartbeats_keep_the_trajectory_running(live):
    # The control case: the same run with heartbeats is never held.
    service, ctx, client, now = live
    r = client.post("/api/lease", headers=AUTH)
    headers = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
    start_trajectory(service, client, headers)
    for step in range(1, 6):
        now[0] = 0.8 * step
        assert client.post("/api/lease/heartbeat", headers=headers).status_code == 200
        time.sleep(0.06)
    assert ctx.holds == 0
    assert service.snapshot().mode == "executing" and target_speed(service) > 0.02


def test_stale_lease_stops_homing(live):
    service, ctx, client, now = live
    r = client.post("/api/lease", headers=AUTH)
    headers = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
    start_trajectory(service, client, headers)
    service.advance(1.0)  # bend the arm a little
    now[0] = 0.5
    assert client.post("/api/home", headers=headers).status_code == 200
    service.advance(0.1)
    assert service.snapshot().mode == "homing" and target_speed(service, 0.1) > 0.0
    now[0] = 1.5  # 1 s after the home command
    assert wait_for(lambda: ctx.holds == 1)
    service.advance(0.05)
    held = service.snapshot().end_target.copy()
    service.advance(0.5)
    assert np.array_equal(service.snapshot().end_target, held)
    assert service.snapshot().mode == "idle"  # the zero jog ran out; nothing moves


def test_dropped_control_socket_holds_the_arm(live):
    service, ctx, client, _ = live
    with client.websocket_connect("/ws/control", headers=AUTH) as ws:
        ws.send_text(json.dumps({"type": "lease_acquire"}))
        lease_id = json.loads(ws.receive_text())["lease_id"]
        start_trajectory(service, client, {**AUTH, "X-Lease-Id": lease_id})
    assert wait_for(lambda: ctx.holds == 1)  # the socket closed with the lease
    service.advance(0.05)
    assert service.snapshot().mode == "paused" and target_speed(service) == 0.0


def test_explicit_release_does_not_hold(live):
    service, ctx, client, _ = live
    r = client.post("/api/lease", headers=AUTH)
    headers = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
    start_trajectory(service, client, headers)
    assert client.delete("/api/lease", headers=headers).json()["held"] is False
    time.sleep(0.2)
    assert ctx.holds == 0 and service.snapshot().mode == "executing"
