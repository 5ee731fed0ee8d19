"""The Python client under trouble: Retry-After on reads, no blind retry of commands,
a state stream that reconnects with backoff and says so, the lease kept alive."""

from __future__ import annotations

import asyncio
import json
import logging
import time

import httpx
import pytest
from _fake_service import FakeService

from console import client as client_mod
from console.api import create_app
from console.client import AsyncConsoleClient, ConsoleClient, ConsoleError
from console.settings import ConsoleSettings


def _counting_transport(status_then_ok: int, retry_after: str | None, body: dict):
    calls: list[tuple[str, str]] = []

    def handler(request: httpx.Request) -> httpx.Response:
        calls.append((request.method, request.url.path))
        if len(calls) == 1:
            headers = {"Retry-After": retry_after} if retry_after is not None else {}
            return httpx.Response(status_then_ok, json={"detail": "slow down"}, headers=headers)
        return httpx.Response(200, json=body)

    return httpx.MockTransport(handler), calls


def test_a_read_waits_for_retry_after_and_tries_again(monkeypatch):
    slept: list[float] = []
    monkeypatch.setattr(client_mod.time, "sleep", slept.append)
    transport, calls = _counting_transport(429, "0.5", {"status": "ok"})
    with ConsoleClient("http://127.0.0.1", "t", transport=transport) as c:
        assert c.health() == {"status": "ok"}
    assert calls == [("GET", "/api/health")] * 2 and slept == [0.5]


def test_a_long_retry_after_is_capped_and_retries_are_bounded(monkeypatch):
    slept: list[float] = []
    monkeypatch.setattr(client_mod.time, "sleep", slept.append)
    transport = httpx.MockTransport(
        lambda r: httpx.Response(503, json={"detail": "busy"}, headers={"Retry-After": "3600"})
    )
    with (
        ConsoleClient("http://127.0.0.1", "t", transport=transport) as c,
        pytest.raises(ConsoleError) as e,
    ):
        c.state()
    assert e.value.status == 503
    assert slept == [client_mod.MAX_RETRY_AFTER_S] * client_mod.READ_RETRIES


def test_a_429_without_retry_after_is_raised_at_once():
    transport, calls = _counting_transport(429, None, {})
    with (
        ConsoleClient("http://127.0.0.1", "t", transport=transport) as c,
        pytest.raises(ConsoleError),
    ):
        c.health()
    assert len(calls) == 1


def test_a_motion_command_is_never_retried(monkeypatch):
    monkeypatch.setattr(client_mod.time, "sleep", lambda s: None)
    transport, calls = _counting_transport(429, "0.1", {})
    with (
        ConsoleClient("http://127.0.0.1", "t", transport=transport) as c,
        pytest.raises(ConsoleError) as e,
    ):
        c.execute()
    assert e.value.status == 429 and calls == [("POST", "/api/execute")]


def test_the_lease_block_heartbeats_past_the_timeout_and_releases():
    service = FakeService(rate_hz=0)
    settings = ConsoleSettings(token="tok", line_enabled=False, lease_timeout_s=0.2)
    app = create_app(service, settings)

    async def go():
        transport = httpx.ASGITransport(app)
        async with app.router.lifespan_context(app):
            async with AsyncConsoleClient("http://127.0.0.1", "tok", transport=transport) as c:
                async with c.lease(timeout_s=0.4) as lease_id:
                    assert (await c.lease_status())["timeout_s"] == 0.4
                    await asyncio.sleep(1.0)  # 2.5 timeouts: only the heartbeats keep it
                    assert (await c.jog(vx=0.1)).ok  # a 409 if the lease had gone stale
                assert lease_id and not (await c.lease_status())["held"]

    asyncio.run(go())


def test_the_state_stream_reconnects_with_backoff_and_says_so(caplog, monkeypatch):
    from websockets.asyncio.server import serve

    monkeypatch.setattr(client_mod, "STREAM_BACKOFF_S", 0.05)
    connections: list[float] = []

    async def handler(ws):
        connections.append(time.monotonic())
        n = len(connections)
        for k in range(2):
            await ws.send(json.dumps({"connection": n, "k": k}))
        await ws.close()  # the server goes away after two frames, every time

    async def go():
        async with serve(handler, "127.0.0.1", 0) as server:
            port = server.sockets[0].getsockname()[1]
            async with AsyncConsoleClient(f"http://127.0.0.1:{port}") as c:
                frames = []
                async for frame in c.stream(hz=10):
                    frames.append((frame["connection"], frame["k"]))
                    if len(frames) == 6:
                        break
        return frames

    with caplog.at_level(logging.WARNING, logger="console.client"):
        frames = asyncio.run(go())
    assert frames == [(1, 0), (1, 1), (2, 0), (2, 1), (3, 0), (3, 1)]
    lost = [r for r in caplog.records if "state stream lost" in r.getMessage()]
    assert len(lost) == 2 and "reconnecting in 0.05 s" in lost[0].getMessage()


def test_a_stream_without_reconnect_ends_when_the_server_closes():
    from websockets.asyncio.server import serve

    async def handler(ws):
        await ws.send(json.dumps({"k": 0}))
        await ws.close()

    async def go():
        async with serve(handler, "127.0.0.1", 0) as server:
            port = server.sockets[0].getsockname()[1]
            async with AsyncConsoleClient(f"http://127.0.0.1:{port}") as c:
                return [f async for f in c.stream(reconnect=False)]

    assert asyncio.run(go()) == [{"k": 0}]
