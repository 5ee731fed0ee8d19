"""console.client against a real server subprocess (fake service), and in-process."""

from __future__ import annotations

import asyncio

import httpx
import pytest
from _fake_service import FakeService
from _server import ServerProcess
from pydantic import ValidationError

from console.api import create_app
from console.client import AsyncConsoleClient, ConsoleClient, ConsoleError
from console.settings import ConsoleSettings


@pytest.fixture(scope="module")
def server():
    s = ServerProcess(service="fake")
    yield s
    s.close()


def test_sync_client_operations(server):
    with ConsoleClient(server.base_url, server.token) as c:
        assert set(c.state()["end_effector"]) == {"x", "y", "theta"}
        assert "backbone" not in c.state(detail=False)
        assert len(c.sensors()) == 8 and c.scenarios() == ["default", "obstacle_course"]
        with pytest.raises(ConsoleError) as e:
            c.jog(vx=0.1)
        assert e.value.status == 409
        with c.lease() as lease_id:
            assert lease_id and c.lease_status()["held"]
            assert c.add_via_points([(0.5, 4.5, 0.1), {"x": 0.2, "y": 4.0}], replace=True).ok
            assert [p["x"] for p in c.via_points()["points"]] == [0.5, 0.2]
            with pytest.raises(ConsoleError) as e:
                c.add_via_points([(9.0, 1.0)])
            assert e.value.status == 422 and "via point 0" in e.value.detail
            assert c.execute().ok and c.pause().ok and c.resume().ok
            assert c.add_circle(1.0, 2.0, 0.3, obstacle_id="rock").message == "rock"
            assert c.move_obstacle("rock", 1.5, 2.0).ok
            assert c.obstacles()[0]["points"] == [[1.5, 2.0]]
            assert c.remove_obstacle("rock").ok and c.obstacles() == []
            assert c.set_planner(psm=False).ok and c.load_scenario("default").ok
            assert c.send({"type": "home"}).command == "home"
            assert c.jog(vx=0.1).command == "jog"
            assert c.estop().ok and c.rearm().ok
            with c.control() as ch:
                assert ch.send({"type": "estop"}).command == "estop"
                with pytest.raises(ConsoleError) as e:
                    ch.send({"type": "jog", "vx": 0.1})  # the REST lease is not this socket's
                assert e.value.status == 409
        assert not c.lease_status()["held"]
        assert "console_clients" in c.metrics() and c.health()["status"] == "ok"


def test_client_validates_before_sending():
    with ConsoleClient("http://127.0.0.1:9", "t") as c:  # nothing listens there
        with pytest.raises(ValidationError):
            c.add_via_points([(float("nan"), 1.0)])
        with pytest.raises(ValidationError):
            c.jog(vx=5.0)


def test_async_client_stream_and_control(server):
    async def go():
        async with AsyncConsoleClient(server.base_url, server.token) as c:
            frames = []
            async for state in c.stream(hz=50, detail=False):
                frames.append(state)
                if len(frames) == 5:
                    break
            assert all("end_effector" in f for f in frames)
            assert frames[-1]["t"] > frames[0]["t"]
            async with c.control() as ch:
                lease_id = await ch.acquire_lease()
                assert lease_id
                assert (await ch.send({"type": "rearm"})).ok  # the sync test left it latched
                ack = await ch.send({"type": "via_points", "points": [{"x": 0.1, "y": 4.0}]})
                assert ack.ok and ack.id
                await ch.heartbeat()
                with pytest.raises(ConsoleError) as e:
                    await c.jog(vx=0.1)  # REST client without the lease
                assert e.value.status == 409
                await ch.release_lease()
            async with c.lease():
                assert (await c.jog(vx=0.1)).ok
                assert (await c.add_wall((0, 1), (1, 1), obstacle_id="w")).ok

    asyncio.run(go())


def test_async_client_in_process():
    service = FakeService(rate_hz=0)
    app = create_app(service, ConsoleSettings(token="tok", line_enabled=False))

    async def go():
        transport = httpx.ASGITransport(app=app)
        async with AsyncConsoleClient("http://127.0.0.1", "tok", transport=transport) as c:
            assert (await c.state())["mode"] == "idle"
            await c.acquire_lease()
            assert (await c.add_polygon([(0, 1), (1, 1), (1, 2)], obstacle_id="p")).ok
            assert (await c.estop()).ok
            await c.release_lease()

    asyncio.run(go())
    assert [cmd.type for cmd in service.commands] == ["add_polygon", "estop"]
