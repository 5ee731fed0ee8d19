"""Via points anywhere in the plane: the real controller (``LiveService`` on a virtual clock)
behind the app answers every one with 200 or a 4xx that says why, never a 5xx.

Regression: (−0.71516, −3.70521, 1.30040) once made the modal IK converge on a shape with
l(s) ≤ 0 (2.2), and building its backbone for the stroke check raised: HTTP 500.
"""

from __future__ import annotations

import math

import pytest
from fastapi.testclient import TestClient
from hypothesis import example, given, settings
from hypothesis import strategies as st

from console.api import create_app
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.settings import ConsoleSettings
from planner.pose import Pose

#: Base URL of the in-process client: the app answers loopback Host names only.
LOOPBACK = "http://127.0.0.1"

TOKEN = "via-point-plane-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
REPRO = (-0.71516, -3.70521, 1.30040)


@pytest.fixture(scope="module")
def live():
    """The real controller behind the app, with an operator lease held for the module."""
    service = LiveService(ControllerConfig.testbed(), VirtualClock())
    settings_ = ConsoleSettings(
        token=TOKEN,
        line_enabled=False,
        lease_timeout_s=600.0,
        rate_limit_hz=10_000,
        rate_limit_burst=10_000,
    )
    app = create_app(service, settings_)
    # A server error must come back as a response to assert on, not as an exception.
    with TestClient(app, raise_server_exceptions=False, base_url=LOOPBACK) as client:
        service.advance(0.1)
        r = client.post("/api/lease", headers=AUTH)
        assert r.status_code == 200, r.text
        yield service, client, {**AUTH, "X-Lease-Id": r.json()["lease_id"]}


coord = st.floats(-50.0, 50.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(x=coord, y=coord, theta=coord)
@example(*REPRO)
def test_a_via_point_anywhere_in_the_plane_never_gives_a_server_error(live, x, y, theta):
    _, client, headers = live
    body = {"points": [{"x": x, "y": y, "theta": theta}], "replace": True}
    r = client.post("/api/via-points", json=body, headers=headers)
    assert r.status_code < 500, (x, y, theta, r.status_code, r.text)
    if r.status_code == 200:
        assert r.json()["ok"] is True
    else:
        assert r.status_code == 422, r.text
        assert "via point 0" in r.json()["detail"] and "not reachable" in r.json()["detail"]


def test_the_reproduction_point_gets_an_answer(live):
    _, client, headers = live
    x, y, theta = REPRO
    body = {"points": [{"x": x, "y": y, "theta": theta}], "replace": True}
    r = client.post("/api/via-points", json=body, headers=headers)
    assert r.status_code in (200, 422), r.text


@settings(max_examples=60, deadline=None)
@given(r=st.floats(0.0, 1.0), phi=st.floats(-math.pi, math.pi), theta=coord)
@example(
    r=math.hypot(*REPRO[:2]) / (1.2 * 4.88), phi=math.atan2(REPRO[1], REPRO[0]), theta=REPRO[2]
)
def test_reachability_returns_a_reason_and_never_raises(live, r, phi, theta):
    service, _, _ = live
    controller = service.controller
    radius = 1.2 * controller.length * math.sqrt(r)  # uniform in area over 1.2 L
    why, _ = controller.reach.check(Pose(radius * math.cos(phi), radius * math.sin(phi), theta))
    assert isinstance(why, str)
    assert why == "" or why.startswith("is not reachable")
