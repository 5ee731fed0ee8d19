"""End to end against a real uvicorn subprocess running the live wall-clock service:
via points reached, slow viewers, Origin and frame limits on the wire, clean Ctrl-C,
and the refusal to expose the server without a configured token."""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import time

import httpx
import pytest
from _server import ServerProcess, stalled_viewer
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

TIMEOUT_S = 5.0
REACH_TIMEOUT_S = 40.0
POS_TOL_M = 0.005
ANGLE_TOL_RAD = 0.01


@pytest.fixture(scope="module")
def server():
    s = ServerProcess(service="live")
    yield s
    s.close()


@pytest.fixture
def http(server):
    with httpx.Client(base_url=server.base_url, timeout=TIMEOUT_S) as c:
        yield c


def operator(http, server) -> dict:
    auth = {"Authorization": f"Bearer {server.token}"}
    for _ in range(50):  # a previous test's lease may still be live for up to its timeout
        r = http.post("/api/lease", headers=auth)
        if r.status_code == 200:
            return {**auth, "X-Lease-Id": r.json()["lease_id"]}
        time.sleep(0.1)
    raise AssertionError(r.text)


def test_via_points_over_the_api_are_reached_in_the_live_loop(http, server):
    h = operator(http, server)
    http.post("/api/reset-faults", headers=h)
    start = http.get("/api/state").json()["end_effector"]
    target = {"x": start["x"] + 0.1, "y": start["y"] - 0.02, "theta": start["theta"] + 0.04}
    r = http.post("/api/via-points", json={"points": [target], "replace": True}, headers=h)
    assert r.status_code == 200, r.text
    assert http.post("/api/execute", headers=h).status_code == 200
    deadline = time.monotonic() + REACH_TIMEOUT_S
    while time.monotonic() < deadline:
        state = http.get("/api/state", params={"detail": False}).json()
        ee = state["end_effector"]
        dist = math.hypot(ee["x"] - target["x"], ee["y"] - target["y"])
        if dist < POS_TOL_M and abs(ee["theta"] - target["theta"]) < ANGLE_TOL_RAD:
            break
        http.post("/api/lease/heartbeat", headers=h)
        time.sleep(0.1)
    else:
        pytest.fail(f"end effector at {ee}, target {target}, mode {state['mode']}, "
                    f"faults {state['faults']}")  # fmt: skip
    assert state["t"] > 0 and not state["estop"]
    http.delete("/api/lease", headers=h)


#: Most bytes a never-reading viewer may have been written: its 4 KiB receive buffer (the
#: kernel doubles it), the 16 KiB unsent-bytes limit of the server's socket, and the frame
#: (~11 kB with detail) that found the socket full, with room to spare.
STALLED_BYTES_BOUND = 128 * 1024


def _slow_stats(http) -> dict:
    clients = http.get("/api/clients").json()["clients"]
    return max((c for c in clients if c["kind"] == "state"), key=lambda c: c["hz"])


async def _receive_rate(url: str, seconds: float) -> float:
    async with connect(url, max_size=None, open_timeout=TIMEOUT_S) as ws:
        await ws.recv()
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < seconds:
            await asyncio.wait_for(ws.recv(), TIMEOUT_S)
            n += 1
        return n / (time.monotonic() - t0)


def test_stalled_viewer_holds_bounded_memory_and_delays_no_one(http, server):
    stalled = stalled_viewer(server.port, "/ws/state?hz=120&detail=true")
    try:
        # Wait until the server has stopped writing to it (its socket buffers are full).
        previous, deadline = -1, time.monotonic() + 15.0
        while time.monotonic() < deadline:
            time.sleep(0.5)
            sent = _slow_stats(http)["bytes_sent"]
            if sent == previous:
                break
            previous = sent
        else:
            pytest.fail(f"server kept writing to a stalled reader: {sent} bytes")
        before, rss_before = _slow_stats(http), server.rss_bytes()
        rate = asyncio.run(_receive_rate(f"{server.ws_url}/ws/state?hz=30&detail=true", 2.0))
        after, rss_after = _slow_stats(http), server.rss_bytes()
    finally:
        stalled.close()
    # Per-connection bound: nothing more was written while it stalled, ticks coalesced; and
    # only what its socket took at once was ever written (the kernel's unsent queue is held
    # to 16 KiB, its receive buffer is 4 KiB): a few frames, not megabytes of backlog.
    assert after["bytes_sent"] == before["bytes_sent"] < STALLED_BYTES_BOUND
    assert after["frames_sent"] == before["frames_sent"]
    assert after["send_waiting_s"] > before["send_waiting_s"] + 1.5  # one frame, waiting
    # 2 s at 120 Hz of ~20 kB frames would be ~5 MB if they were queued.
    assert rss_after - rss_before < 2 * 2**20
    assert rate > 0.5 * 30  # the other viewer still gets its rate


def test_origin_and_frame_limits_on_the_wire(server):
    async def go():
        with pytest.raises(InvalidStatus) as e:
            async with connect(
                f"{server.ws_url}/ws/control", origin="https://evil.example", open_timeout=TIMEOUT_S
            ):
                pass
        assert e.value.response.status_code == 403
        with pytest.raises(InvalidStatus) as e:
            async with connect(f"{server.ws_url}/ws/control?token=wrong", open_timeout=TIMEOUT_S):
                pass
        assert e.value.response.status_code == 401
        hdr = {"Authorization": f"Bearer {server.token}"}
        async with connect(
            f"{server.ws_url}/ws/control", additional_headers=hdr, open_timeout=TIMEOUT_S
        ) as ws:
            # Over the app's 64 KiB limit: an error, and the connection stays usable.
            await ws.send(json.dumps({"type": "estop", "id": "x" * 100_000}))
            reply = json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))
            assert (reply["code"], reply["error"]) == (413, "too_large")
            await ws.send(json.dumps({"type": "lease_heartbeat", "id": "next"}))
            assert json.loads(await asyncio.wait_for(ws.recv(), TIMEOUT_S))["id"] == "next"
            # Over the transport's limit (4 times the app's): closed.
            await ws.send(json.dumps({"type": "estop", "id": "x" * 300_000}))
            with pytest.raises(ConnectionClosed) as closed:
                await asyncio.wait_for(ws.recv(), TIMEOUT_S)
            assert closed.value.rcvd.code == 1009

    asyncio.run(go())


def test_ctrl_c_shuts_down_cleanly():
    s = ServerProcess(service="live")
    assert httpx.get(f"{s.base_url}/api/health", timeout=TIMEOUT_S).json()["status"] == "ok"
    assert s.interrupt() == 0
    out = "".join(s.output)
    assert "console stopped" in out and "Traceback" not in out


def test_refuses_a_public_bind_without_a_configured_token():
    env = {k: v for k, v in os.environ.items() if k != "CONSOLE_TOKEN"}
    code = (
        "import sys; from console.serve import serve; from console.settings import ConsoleSettings;"
        "sys.exit(serve(ConsoleSettings(host='0.0.0.0', port=0, line_port=0)))"
    )
    run = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=30
    )
    assert run.returncode == 2
    assert "refusing to bind non-loopback host '0.0.0.0'" in run.stderr
