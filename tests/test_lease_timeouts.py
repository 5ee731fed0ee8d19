"""The lease for scripted clients: a longer timeout on request (bounded), and a 409 that
says whether the lease expired or is held by another client (fake clocks, no server)."""

from __future__ import annotations

import pytest
from _fake_service import LOOPBACK, FakeService
from fastapi.testclient import TestClient

from console.api import create_app
from console.control.lease import MAX_LEASE_TIMEOUT_S, LeaseError, LeaseManager
from console.settings import ConsoleSettings

TOKEN = "lease-timeout-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def test_a_requested_timeout_sets_when_the_lease_goes_stale():
    now = [0.0]
    m = LeaseManager(1.0, clock=lambda: now[0])
    g = m.acquire("script", timeout_s=5.0)
    assert g.timeout_s == 5.0 and m.status().timeout_s == 5.0
    now[0] = 4.9
    m.check(g.lease_id)  # a heartbeat 4.9 s later: still live (1 s would have gone stale)
    now[0] = 9.8
    assert m.status().held
    now[0] = 10.0
    assert not m.status().held
    assert m.acquire("other").timeout_s == 1.0  # the default stays the server's


@pytest.mark.parametrize("bad", [0.0, -1.0, MAX_LEASE_TIMEOUT_S + 0.1, float("nan")])
def test_the_requested_timeout_is_bounded(bad):
    with pytest.raises(ValueError, match=r"lease timeout in \(0, 10\] s"):
        LeaseManager(1.0).acquire("script", timeout_s=bad)


def test_a_refusal_says_expired_or_held_by_another_client():
    now = [0.0]
    m = LeaseManager(1.0, clock=lambda: now[0])
    first = m.acquire("a")
    now[0] = 1.5  # stale
    second = m.acquire("b")
    with pytest.raises(LeaseError) as e:
        m.check(first.lease_id)
    assert e.value.reason == "lease_expired" and "expired" in e.value.message
    with pytest.raises(LeaseError) as e:
        m.check("never-granted")
    assert e.value.reason == "lease_busy" and "held by another client (b)" in e.value.message
    m.release(second.lease_id)
    with pytest.raises(LeaseError) as e:
        m.check(second.lease_id)
    assert e.value.reason == "lease_lost"  # released: not expired, nobody else holds it


def test_rest_lease_with_a_longer_timeout_and_the_expired_409():
    now = [0.0]
    service = FakeService(rate_hz=0)
    app = create_app(service, ConsoleSettings(token=TOKEN, line_enabled=False))
    app.state.console.lease = LeaseManager(1.0, clock=lambda: now[0])
    with TestClient(app, base_url=LOOPBACK) as client:
        assert client.post("/api/lease?timeout_s=11", headers=AUTH).status_code == 422
        r = client.post("/api/lease?timeout_s=5", headers=AUTH)
        assert r.status_code == 200 and r.json()["timeout_s"] == 5.0
        holder = {**AUTH, "X-Lease-Id": r.json()["lease_id"]}
        assert client.get("/api/lease").json()["timeout_s"] == 5.0
        now[0] = 4.0
        assert client.post("/api/lease/heartbeat", headers=holder).status_code == 200
        now[0] = 9.5  # 5.5 s after the heartbeat
        r = client.post("/api/jog", json={"vx": 0.1}, headers=holder)
        assert r.status_code == 409 and "expired" in r.json()["detail"]
        other = client.post("/api/lease", headers=AUTH).json()
        assert other["timeout_s"] == 1.0
        r = client.post("/api/lease/heartbeat", headers=holder)
        assert r.status_code == 409 and "expired" in r.json()["detail"]
        stranger = {**AUTH, "X-Lease-Id": "not-a-lease"}
        r = client.post("/api/jog", json={"vx": 0.1}, headers=stranger)
        assert r.status_code == 409 and "held by another client" in r.json()["detail"]
