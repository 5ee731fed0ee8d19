"""REST routes in-process (TestClient over the fake service): token, lease, validation,
refusals, rate limit, body size, OpenAPI, metrics.

The fake service records every command it receives, so "nothing invalid reaches the
controller" is checked directly.
"""

from __future__ import annotations

import json
import math
import re

import pytest
from _fake_service import LOOPBACK, FakeService
from fastapi.testclient import TestClient
from hypothesis import given
from hypothesis import strategies as st

from console.api import create_app
from console.control.lease import LeaseManager
from console.protocol import MAX_COORD_M
from console.settings import ConsoleSettings

TOKEN = "rest-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
POINT = {"x": 0.5, "y": 4.5, "theta": 0.1}

# Every mutating route with a valid body; e-stop is the one that needs no lease.
MUTATING = [
    ("POST", "/api/via-points", {"points": [POINT]}),
    ("DELETE", "/api/via-points", None),
    ("PUT", "/api/via-points/0", POINT),
    ("DELETE", "/api/via-points/0", None),
    ("POST", "/api/execute", None),
    ("POST", "/api/pause", None),
    ("POST", "/api/resume", None),
    ("POST", "/api/home", None),
    ("POST", "/api/jog", {"vx": 0.1}),
    ("POST", "/api/obstacles", {"type": "add_circle", "x": 1.0, "y": 2.0, "radius": 0.2}),
    ("PUT", "/api/obstacles/o1", {"x": 1.0, "y": 2.0}),
    ("DELETE", "/api/obstacles/o1", None),
    ("POST", "/api/scenario", {"name": "default"}),
    ("PUT", "/api/planner-settings", {"psm": False}),
    ("POST", "/api/rearm", None),
    ("POST", "/api/reset-faults", None),
    ("POST", "/api/commands", {"type": "home"}),
    ("POST", "/api/recorder/start", None),
    ("POST", "/api/recorder/stop", None),
]
ESTOP = ("POST", "/api/estop", None)


def make(**overrides):
    service = FakeService(rate_hz=0)
    # Leases only go stale where a test says so: a loaded CI machine can pause for over
    # the 1 s default between two requests of one test.
    overrides.setdefault("lease_timeout_s", 30.0)
    settings = ConsoleSettings(token=TOKEN, line_enabled=False, **overrides)
    return service, create_app(service, settings)


@pytest.fixture
def env():
    service, app = make(rate_limit_hz=1000, rate_limit_burst=1000)
    with TestClient(app, base_url=LOOPBACK) as client:
        yield service, app, client


def lease(client) -> dict:
    r = client.post("/api/lease", headers=AUTH)
    assert r.status_code == 200, r.text
    return {**AUTH, "X-Lease-Id": r.json()["lease_id"]}


def test_every_mutating_route_is_listed():
    # The lists above must cover the app's mutating routes, or the token tests miss some.
    _, app = make()
    found = {
        (method.upper(), path)
        for path, ops in app.openapi()["paths"].items()
        for method in ops
        if method in {"post", "put", "delete"} and not path.startswith("/api/lease")
    }
    templated = {"0": "{index}", "o1": "{obstacle_id}"}
    listed = {
        (m, re.sub(r"(?<=/)(0|o1)$", lambda g: templated[g[1]], p))
        for m, p, _ in [*MUTATING, ESTOP]
    }
    assert found == listed


def test_reading_state_needs_no_token(env):
    _, _, client = env
    body = client.get("/api/state").json()
    for key in ("t", "end_effector", "backbone", "legs", "sensors", "mode", "faults"):
        assert key in body
    assert set(body["end_effector"]) == {"x", "y", "theta"}
    assert len(body["legs"]) == 10 and all(len(row) == 3 for row in body["legs"])
    light = client.get("/api/state", params={"detail": False}).json()
    assert "backbone" not in light and light["t"] >= 0
    for path in ("/api/sensors", "/api/via-points", "/api/obstacles", "/api/scenarios",
                 "/api/planner-settings", "/api/health", "/api/lease", "/api/clients"):  # fmt: skip
        assert client.get(path).status_code == 200, path


@pytest.mark.parametrize(("method", "path", "body"), [*MUTATING, ESTOP])
@pytest.mark.parametrize(
    "headers", [{}, {"Authorization": "Bearer wrong"}, {"Authorization": TOKEN}], ids=str
)
def test_mutating_routes_need_the_token(env, method, path, body, headers):
    service, _, client = env
    r = client.request(method, path, json=body, headers=headers)
    assert r.status_code == 401
    assert r.headers["www-authenticate"] == "Bearer"
    assert service.commands == []


@pytest.mark.parametrize(("method", "path", "body"), MUTATING)
def test_mutating_routes_need_the_lease(env, method, path, body):
    service, _, client = env
    assert client.request(method, path, json=body, headers=AUTH).status_code == 409
    bogus = {**AUTH, "X-Lease-Id": "not-the-lease"}
    assert client.request(method, path, json=body, headers=bogus).status_code == 409
    assert service.commands == []


def test_estop_needs_no_lease_and_latches_until_rearm(env):
    _service, _, client = env
    holder = lease(client)  # someone else holds the lease
    r = client.post("/api/estop", headers=AUTH)
    assert r.status_code == 200 and r.json()["ok"] and r.json()["command"] == "estop"
    assert client.get("/api/state").json()["estop"] is True
    assert client.post("/api/commands", json={"type": "estop"}, headers=AUTH).status_code == 200
    r = client.post("/api/execute", headers=holder)
    assert r.status_code == 422  # refused by the controller while latched
    assert client.post("/api/rearm", headers=AUTH).status_code == 409  # re-arm needs the lease
    assert client.post("/api/rearm", headers=holder).status_code == 200
    assert client.get("/api/state").json()["estop"] is False


def test_one_lease_at_a_time_and_release(env):
    _, _, client = env
    first = lease(client)
    r = client.post("/api/lease", headers=AUTH)
    assert r.status_code == 409 and "held by another client" in r.json()["detail"]
    again = client.post("/api/lease", headers=first)  # the holder re-acquiring just refreshes
    assert again.json()["lease_id"] == first["X-Lease-Id"]
    assert client.get("/api/lease").json()["held"] is True
    assert "lease_id" not in client.get("/api/lease").json() or (
        client.get("/api/lease").json()["lease_id"] is None
    )
    assert client.delete("/api/lease", headers=first).json()["held"] is False
    assert (
        client.post("/api/via-points", json={"points": [POINT]}, headers=first).status_code == 409
    )
    lease(client)  # now free for another client


def test_stale_lease_is_released():
    now = [0.0]
    service, app = make()
    app.state.console.lease = LeaseManager(1.0, clock=lambda: now[0])
    with TestClient(app, base_url=LOOPBACK) as client:
        holder = lease(client)
        now[0] = 0.9
        assert client.post("/api/lease/heartbeat", headers=holder).status_code == 200
        now[0] = 1.8  # 0.9 s after the heartbeat: still live
        assert client.post("/api/jog", json={"vx": 0.1}, headers=holder).status_code == 200
        now[0] = 2.9  # 1.1 s after the last command: stale
        assert client.post("/api/jog", json={"vx": 0.1}, headers=holder).status_code == 409
        other = lease(client)
        assert other["X-Lease-Id"] != holder["X-Lease-Id"]
    assert [c.type for c in service.commands] == ["jog"]


BAD_POINTS = [
    {"x": "NaN", "y": 1.0},
    {"x": float("inf"), "y": 1.0},
    {"x": 1e300, "y": 1.0},
    {"x": MAX_COORD_M * 1.01, "y": 1.0},
    {"x": 0.5},
    {"x": "half a metre", "y": 1.0},
    {"x": 0.5, "y": 1.0, "extra": 3},
    {"x": 0.5, "y": 1.0, "theta": -1e9},
]


@pytest.mark.parametrize("point", BAD_POINTS, ids=str)
def test_malformed_via_points_are_422_and_never_reach_the_service(env, point):
    service, _, client = env
    headers = lease(client)
    text = json.dumps({"points": [point]}).replace('"NaN"', "NaN")
    r = client.post(
        "/api/via-points", content=text, headers={**headers, "content-type": "application/json"}
    )
    assert r.status_code == 422
    assert service.commands == []


@pytest.mark.parametrize(
    "body",
    ["{", "[]", '{"points": []}', '{"points": ' + json.dumps([POINT] * 257) + "}", "null"],
    ids=["truncated", "list", "empty", "too-many", "null"],
)
def test_malformed_bodies_are_422(env, body):
    service, _, client = env
    headers = {**lease(client), "content-type": "application/json"}
    assert client.post("/api/via-points", content=body, headers=headers).status_code == 422
    assert service.commands == []


def test_unreachable_via_point_is_422_naming_it(env):
    _service, _, client = env
    headers = lease(client)
    r = client.post(
        "/api/via-points", json={"points": [POINT, {"x": 9.0, "y": 1.0}]}, headers=headers
    )
    assert r.status_code == 422
    assert "via point 1" in r.json()["detail"] and "(9, 1)" in r.json()["detail"]
    assert client.get("/api/via-points").json()["points"] == []


def test_commands_reach_the_service_as_sent(env):
    service, _, client = env
    headers = lease(client)
    for method, path, body in MUTATING:
        client.request(method, path, json=body, headers=headers)
    got = [c.type for c in service.commands]
    assert got == [
        "via_points", "clear_via_points", "move_via_point", "remove_via_point", "execute",
        "pause", "resume", "home", "jog", "add_circle", "move_obstacle", "remove_obstacle",
        "load_scenario", "planner_settings", "rearm", "reset_faults", "home",
    ]  # fmt: skip
    moved = service.commands[2]
    assert moved.index == 0 and moved.point.x == POINT["x"]
    assert service.commands[13].psm is False and service.commands[13].fsm is None


def test_rate_limit_is_429_and_spares_the_service():
    service, app = make(rate_limit_hz=0.001, rate_limit_burst=5)
    with TestClient(app, base_url=LOOPBACK) as client:
        headers = lease(client)  # takes one token
        codes = [
            client.post("/api/jog", json={"vx": 0.1}, headers=headers).status_code for _ in range(8)
        ]
        assert codes == [200] * 4 + [429] * 4
        r = client.post("/api/jog", json={"vx": 0.1}, headers=headers)
        assert int(r.headers["retry-after"]) >= 1
        assert client.post("/api/estop", headers=AUTH).status_code == 200  # never limited
        assert client.get("/api/state").status_code == 200  # reads are not limited
    assert [c.type for c in service.commands] == ["jog"] * 4 + ["estop"]


def test_oversized_body_is_413(env):
    service, app, client = env
    limit = app.state.console.settings.http_max_body_bytes
    headers = {**lease(client), "content-type": "application/json"}
    r = client.post("/api/via-points", content=b" " * (limit + 1), headers=headers)
    assert r.status_code == 413
    assert service.commands == []


def test_openapi_and_docs(env):
    _, _, client = env
    spec = client.get("/openapi.json").json()
    assert "/api/via-points" in spec["paths"] and "/api/estop" in spec["paths"]
    schemas = spec["components"]["schemas"]
    assert "AddViaPoints" in schemas and "Ack" in schemas
    assert client.get("/docs").status_code == 200


def test_metrics_are_prometheus_text(env):
    _, _, client = env
    headers = lease(client)
    client.post("/api/jog", json={"vx": 0.1}, headers=headers)
    client.post("/api/execute", headers=headers)  # refused: nothing queued
    r = client.get("/api/metrics")
    assert r.headers["content-type"].startswith("text/plain")
    sample = re.compile(r'^[a-z_]+(\{[a-z_]+="[^"]*"(,[a-z_]+="[^"]*")*\})? -?[0-9.e+-]+$')
    for line in r.text.strip().splitlines():
        assert line.startswith("# ") or sample.match(line), line
    assert 'console_commands_total{transport="rest",result="ok"} 1' in r.text
    assert 'console_commands_total{transport="rest",result="refused"} 1' in r.text
    assert 'console_loop_rate_hz{loop="fast"} 500' in r.text
    assert "console_lease_held 1" in r.text


def test_lifespan_starts_and_stops_the_service():
    service, app = make()
    with TestClient(app, base_url=LOOPBACK):
        assert (service.started, service.stopped) == (1, 0)
    assert (service.started, service.stopped) == (1, 1)


finite = st.floats(allow_nan=True, allow_infinity=True)
anything = st.one_of(finite, st.text(max_size=5), st.none(), st.integers(), st.booleans())


@pytest.fixture(scope="module")
def fuzz_env():
    service, app = make(rate_limit_hz=1e5, rate_limit_burst=100_000, lease_timeout_s=3600)
    with TestClient(app, base_url=LOOPBACK) as client:
        yield service, {**lease(client), "content-type": "application/json"}, client


@given(
    x=anything,
    y=anything,
    theta=anything,
    extra=st.dictionaries(st.sampled_from(["replace", "id", "type", "junk"]), anything, max_size=2),
)
def test_fuzzed_via_point_bodies_never_5xx_and_never_pass_invalid(fuzz_env, x, y, theta, extra):
    service, headers, client = fuzz_env
    body = {"points": [{"x": x, "y": y, "theta": theta}], **extra}
    r = client.post("/api/via-points", content=json.dumps(body), headers=headers)
    assert r.status_code in (200, 422)
    for c in service.commands:
        for p in c.points:
            assert all(math.isfinite(v) and abs(v) <= MAX_COORD_M for v in (p.x, p.y, p.theta))
