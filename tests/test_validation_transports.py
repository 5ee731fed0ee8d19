"""One validation on every transport: the same malformed commands sent over REST, the
control websocket and the line socket get the same code and the same message, with
strict types (a boolean or a string is not a number, a number is not a boolean)."""

from __future__ import annotations

import json

import pytest
from _fake_service import FakeService
from fastapi.testclient import TestClient
from test_line_server import Line

from console.api import create_app
from console.settings import ConsoleSettings

TOKEN = "validation-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}

#: (malformed command, the field the error must name).
MALFORMED = [
    ({"type": "jog", "vx": True}, "vx"),
    ({"type": "jog", "vx": "0.3"}, "vx"),
    ({"type": "jog", "omega": False}, "omega"),
    ({"type": "jog", "vx": None}, "vx"),
    ({"type": "jog", "vx": 5.0}, "vx"),
    ({"type": "jog", "vx": 0.1, "bogus": 1}, "bogus"),
    ({"type": "add_circle", "x": 0.0, "y": "1", "radius": 0.1}, "y"),
    ({"type": "add_circle", "x": True, "y": 1.0, "radius": 0.1}, "x"),
    ({"type": "remove_via_point", "index": 1.5}, "index"),
    ({"type": "remove_via_point", "index": True}, "index"),
    ({"type": "remove_via_point", "index": "2"}, "index"),
    ({"type": "via_points", "points": [{"x": 1.0, "y": False}]}, "points.0.y"),
    ({"type": "via_points", "points": [{"x": "1", "y": 0.0}]}, "points.0.x"),
    ({"type": "via_points", "points": [{"x": 1.0, "y": 0.0}], "replace": 1}, "replace"),
    ({"type": "planner_settings", "fsm": 1}, "fsm"),
    ({"type": "planner_settings", "psm": "true"}, "psm"),
    ({"type": "planner_settings", "fsm_push_gain": True}, "fsm_push_gain"),
    ({"type": "move_obstacle", "obstacle_id": 7, "x": 0.0, "y": 0.0}, "obstacle_id"),
    ({"type": "load_scenario", "name": 5}, "name"),
]


@pytest.fixture(scope="module")
def env():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token=TOKEN, line_port=0, lease_timeout_s=60.0,
                               rate_limit_hz=1000.0, rate_limit_burst=1000)  # fmt: skip
    app = create_app(service, settings)
    with TestClient(app, base_url="http://127.0.0.1") as client:
        lease = client.post("/api/lease", headers=AUTH).json()["lease_id"]
        line = Line(app.state.console.line_port)
        assert line.ask({"type": "auth", "token": TOKEN})["type"] == "auth_ok"
        with client.websocket_connect("/ws/control", headers=AUTH) as ws:
            yield service, client, {**AUTH, "X-Lease-Id": lease}, ws, line
        line.close()


def _rest(client, headers, cmd) -> tuple[int, str]:
    r = client.post("/api/commands", json=cmd, headers=headers)
    return r.status_code, r.json().get("message")


def _ws(ws, cmd) -> tuple[int, str]:
    ws.send_text(json.dumps(cmd))
    reply = json.loads(ws.receive_text())
    assert reply["type"] == "error", reply
    return reply["code"], reply["message"]


def _line(line, cmd) -> tuple[int, str]:
    reply = line.ask(cmd)
    assert reply["type"] == "error", reply
    return reply["code"], reply["message"]


@pytest.mark.parametrize(("cmd", "field"), MALFORMED, ids=[json.dumps(c) for c, _ in MALFORMED])
def test_same_refusal_on_every_transport(env, cmd, field):
    service, client, headers, ws, line = env
    before = len(service.commands)
    answers = {
        "rest": _rest(client, headers, cmd),
        "ws": _ws(ws, cmd),
        "line": _line(line, cmd),
    }
    assert len(set(answers.values())) == 1, answers
    code, message = answers["rest"]
    assert code == 422
    assert message.startswith(f"{field}: "), message
    assert len(service.commands) == before  # nothing malformed reached the service


def test_rest_routes_are_strict_too(env):
    """The dedicated routes take the same models: a boolean is not a speed."""
    _, client, headers, _, _ = env
    r = client.post("/api/jog", json={"vx": True}, headers=headers)
    assert r.status_code == 422
    assert r.json()["message"].startswith("vx: ")
    r = client.post("/api/via-points", json={"points": [{"x": "0.3", "y": 1.0}]}, headers=headers)
    assert r.status_code == 422
    assert r.json()["message"].startswith("points.0.x: ")
    ok = client.post("/api/jog", json={"vx": 0, "vy": 0.1}, headers=headers)  # ints are numbers
    assert ok.status_code == 200, ok.text
