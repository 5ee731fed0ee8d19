"""The control core's promises, through the REST API on the real service (wall clock).

Each test here failed on the code before the control-core redesign: commands acked while
e-stopped ran on re-arm; a schema-valid setting killed the loops while health said ok; an
e-stop waited behind a via-point batch's reachability check."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest
from fastapi.testclient import TestClient

from console.api import create_app
from console.runtime.live import LiveService
from console.settings import ConsoleSettings

#: Base URL of the in-process client: the app answers loopback Host names only.
LOOPBACK = "http://127.0.0.1"

TOKEN = "core-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
POINT = {"x": 0.3, "y": 4.7, "theta": 0.1}


@pytest.fixture
def api():
    service = LiveService()
    settings = ConsoleSettings(token=TOKEN, line_enabled=False, lease_timeout_s=30.0,
                               rate_limit_hz=1000, rate_limit_burst=1000)  # fmt: skip
    with TestClient(create_app(service, settings), base_url=LOOPBACK) as client:
        r = client.post("/api/lease", headers=AUTH)
        assert r.status_code == 200, r.text
        yield service, client, {**AUTH, "X-Lease-Id": r.json()["lease_id"]}


def legs(client) -> np.ndarray:
    return np.array(client.get("/api/state", params={"detail": False}).json()["legs_commanded"])


def test_motion_sent_while_estopped_is_refused_and_nothing_runs_after_rearm(api):
    _, client, op = api
    assert client.post("/api/via-points", json={"points": [POINT]}, headers=op).status_code == 200
    assert client.post("/api/estop", headers=AUTH).status_code == 200
    for path in ("/api/execute", "/api/home", "/api/resume"):
        r = client.post(path, headers=op)
        assert r.status_code == 422, (path, r.text)
        assert "e-stop" in r.json()["detail"]
    r = client.post("/api/jog", json={"vx": 0.05}, headers=op)
    assert r.status_code == 422 and "e-stop" in r.json()["detail"]
    held = legs(client)
    assert client.post("/api/rearm", headers=op).status_code == 200
    time.sleep(0.4)
    state = client.get("/api/state", params={"detail": False}).json()
    assert state["safety"] == "held" and state["mode"] != "executing"
    np.testing.assert_array_equal(legs(client), held)  # re-armed, still held
    assert client.post("/api/execute", headers=op).status_code == 200  # the explicit command
    deadline = time.monotonic() + 5.0
    while np.array_equal(legs(client), held) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not np.array_equal(legs(client), held)


def test_a_refused_setting_leaves_the_loops_running_and_health_ok(api):
    _, client, op = api
    r = client.put("/api/planner-settings", json={"fsm_push_gain": 0}, headers=op)
    assert r.status_code == 422
    c0 = client.get("/api/health").json()["cycle"]
    time.sleep(0.3)
    h = client.get("/api/health")
    assert h.status_code == 200 and h.json()["status"] == "ok" and h.json()["cycle"] > c0


def test_health_is_503_with_the_reason_when_the_loops_are_dead(api):
    service, client, _ = api
    service.scheduler.stop()  # the loop thread ends as a crash would end it
    deadline = time.monotonic() + 5.0
    while service.running and time.monotonic() < deadline:
        time.sleep(0.01)
    h = client.get("/api/health")
    assert h.status_code == 503
    assert "not running" in " ".join(h.json()["reasons"])


def test_health_is_503_when_the_loops_stall(api, monkeypatch):
    service, client, _ = api
    gate = threading.Event()
    original = service.controller.fast_tick

    def stuck(t):
        gate.wait(10.0)
        original(t)

    monkeypatch.setattr(service.scheduler.loops[1], "tick", stuck)
    client.get("/api/health")
    deadline = time.monotonic() + 5.0
    h = client.get("/api/health")
    while h.status_code == 200 and time.monotonic() < deadline:
        time.sleep(0.2)
        h = client.get("/api/health")
    gate.set()
    assert h.status_code == 503 and "stalled" in " ".join(h.json()["reasons"])


def test_estop_does_not_wait_behind_a_via_point_batch(api, monkeypatch):
    # Every reachability solve is made 3 ms slower, so the batch's check takes > 0.7 s
    # (warm-started solves of neighbouring points are otherwise quick).
    import console.runtime.controller as controller_module
    import console.runtime.reachability as reach_module
    import planner.ik

    real = planner.ik.solve_ik

    def slow(*args, **kwargs):
        time.sleep(0.003)
        return real(*args, **kwargs)

    for module in (reach_module, controller_module):
        monkeypatch.setattr(module, "solve_ik", slow, raising=False)
    _, client, op = api
    batch = {"points": [{"x": 0.3 * np.sin(k / 40), "y": 4.7, "theta": 0.0} for k in range(256)]}
    done = {}

    def send_batch():
        done["batch"] = client.post("/api/via-points", json=batch, headers=op)
        done["batch_at"] = time.monotonic()

    worker = threading.Thread(target=send_batch)
    worker.start()
    time.sleep(0.1)  # the batch's reachability check is under way
    r = client.post("/api/estop", headers=AUTH)
    estop_at = time.monotonic()
    worker.join(60.0)
    assert r.status_code == 200
    assert done["batch"].status_code in (200, 422), done["batch"].text
    assert "batch_at" in done and estop_at < done["batch_at"], "the e-stop waited for the batch"
