"""Lease manager, token buckets, settings and bind checks on fake clocks (no server)."""

from __future__ import annotations

import pytest

from console.api.ratelimit import RateLimiter, TokenBucket
from console.control.lease import LeaseError, LeaseManager
from console.serve import banner, check_bind
from console.settings import ConsoleSettings


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_lease_goes_stale_exactly_after_the_timeout():
    clock = Clock()
    m = LeaseManager(1.0, clock=clock)
    g = m.acquire("a")
    clock.t += 0.999
    with pytest.raises(LeaseError):
        m.acquire("b")
    m.check(g.lease_id)  # heartbeat at 0.999 s
    clock.t += 0.999
    assert m.status().held and m.status().expires_in == pytest.approx(0.001)
    clock.t += 0.002
    assert not m.status().held
    with pytest.raises(LeaseError) as e:
        m.check(g.lease_id)
    assert e.value.reason == "lease_expired"
    assert m.acquire("b").lease_id != g.lease_id


def test_release_needs_the_live_id():
    m = LeaseManager(1.0, clock=Clock())
    g = m.acquire("a")
    assert not m.release("someone-else") and not m.release(None)
    assert m.status().held
    assert m.release(g.lease_id) and not m.status().held
    with pytest.raises(LeaseError) as e:
        m.check(None)
    assert e.value.reason == "no_lease"


def test_lease_timeout_must_be_positive():
    with pytest.raises(ValueError, match="timeout_s > 0"):
        LeaseManager(0.0)


def test_token_bucket_refills_at_its_rate():
    clock = Clock()
    b = TokenBucket(10.0, 3, clock=clock)
    assert [b.allow() for _ in range(4)] == [True, True, True, False]
    assert b.retry_after() == pytest.approx(0.1)
    clock.t += 0.1001
    assert b.allow() and not b.allow()
    clock.t += 100.0  # never more than the burst
    assert sum(b.allow() for _ in range(10)) == 3


def test_rate_limiter_table_is_bounded_and_per_key():
    clock = Clock()
    r = RateLimiter(1.0, 1, max_keys=3, clock=clock)
    assert r.allow("a")[0] and not r.allow("a")[0]
    assert r.allow("b")[0]  # its own bucket
    for k in "cdef":
        r.allow(k)
    assert len(r) == 3
    assert r.allow("a")[0]  # forgotten (least recently used), so a fresh bucket


def test_settings_from_environment(monkeypatch):
    monkeypatch.setenv("CONSOLE_PORT", "9001")
    monkeypatch.setenv("CONSOLE_LEASE_TIMEOUT_S", "2.5")
    monkeypatch.delenv("CONSOLE_TOKEN", raising=False)
    s = ConsoleSettings()
    assert (s.host, s.port, s.line_port, s.lease_timeout_s) == ("127.0.0.1", 9001, 8001, 2.5)
    assert not s.token_configured and len(s.token) >= 32
    assert ConsoleSettings().token != s.token  # generated afresh
    monkeypatch.setenv("CONSOLE_TOKEN", "from-env")
    assert ConsoleSettings().token == "from-env" and ConsoleSettings().token_configured


@pytest.mark.parametrize("bad", [{"port": 70000}, {"lease_timeout_s": float("nan")},
                                 {"stream_hz_default": 500.0}, {"rate_limit_hz": -1}])  # fmt: skip
def test_settings_refuse_bad_values(bad):
    with pytest.raises(ValueError):
        ConsoleSettings(**bad)


def test_bind_check(monkeypatch):
    monkeypatch.delenv("CONSOLE_TOKEN", raising=False)
    for host in ("127.0.0.1", "localhost", "::1", "127.1.2.3"):
        check_bind(ConsoleSettings(host=host))
    for host in ("0.0.0.0", "192.168.1.5", "::", "lab-pc"):
        with pytest.raises(ValueError, match="without a configured token"):
            check_bind(ConsoleSettings(host=host))
        with pytest.raises(ValueError, match="shorter than 16"):
            check_bind(ConsoleSettings(host=host, token="short"))
        check_bind(ConsoleSettings(host=host, token="x" * 16))


def test_banner_prints_a_generated_token_only(monkeypatch):
    monkeypatch.delenv("CONSOLE_TOKEN", raising=False)
    s = ConsoleSettings()
    text = banner(s, 8000, 8001)
    assert "http://127.0.0.1:8000/docs" in text and "tcp://127.0.0.1:8001" in text
    assert s.token in text
    assert "secret-token-123" not in banner(ConsoleSettings(token="secret-token-123"), 8000, None)
