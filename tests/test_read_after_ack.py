"""Read your writes: once a running service acks a command, a fresh snapshot read after
the ack shows it applied, in the loop thread (LiveService) and across the process boundary
(ProcessService, whose snapshots are published 30 times a second), and so does a REST read
through the server after a line-socket ack (tests/test_line_server.py)."""

from __future__ import annotations

import time

import pytest

from console.runtime.commands import AddViaPoints, ClearViaPoints, RemoveViaPoint
from console.runtime.live import LiveService
from console.runtime.process import ProcessService
from planner.pose import Pose

POINTS = [(0.30 + 0.02 * k, 4.70, 0.05 * k) for k in range(8)]


@pytest.fixture(params=["thread", "process"])
def running(request):
    svc = LiveService() if request.param == "thread" else ProcessService(realtime=None)
    svc.start()
    yield svc
    svc.stop()


def test_a_snapshot_read_after_an_ack_shows_the_command(running):
    svc = running
    assert svc.submit(ClearViaPoints()).ok
    assert svc.fresh_snapshot().via_points.shape == (0, 3)
    for k, (x, y, theta) in enumerate(POINTS):
        ack = svc.submit(AddViaPoints(points=[Pose(x, y, theta)]))
        assert ack.ok, ack.message
        queued = svc.fresh_snapshot().via_points  # read at once, no sleeping in the test
        assert queued.shape == (k + 1, 3)
        assert tuple(queued[-1]) == pytest.approx((x, y, theta))
    assert svc.submit(RemoveViaPoint(index=0)).ok
    assert svc.fresh_snapshot().via_points.shape == (len(POINTS) - 1, 3)


def test_a_refused_command_is_acked_at_once_and_changes_nothing(running):
    svc = running
    before = svc.snapshot().via_points.shape[0]
    ack = svc.submit(AddViaPoints(points=[Pose(6.0, 0.5, 0.0)]))
    assert not ack.ok and "not reachable" in ack.message
    assert svc.fresh_snapshot().via_points.shape[0] == before


def test_a_loop_that_crashes_latches_a_fault_and_refuses_commands(capfd):
    svc = LiveService()

    def broken(t):
        raise RuntimeError("injected fault in the fast tick")

    svc.start()
    try:
        svc.scheduler.loops[1].tick = broken  # the fast loop's tick
        deadline = time.monotonic() + 5.0
        while not svc.crashed and time.monotonic() < deadline:
            time.sleep(0.01)
        assert "injected fault" in svc.crashed
        snap = svc.snapshot()
        assert snap.mode == "fault"
        assert [f.name for f in snap.faults] == ["loop_crashed"]
        assert "injected fault" in snap.faults[0].message
        ack = svc.submit(AddViaPoints(points=[Pose(0.3, 4.7, 0.0)]))
        assert not ack.ok and "control loops have stopped" in ack.message
        assert svc.snapshot().via_points.shape == (0, 3)
        assert "RuntimeError" in capfd.readouterr().err  # the traceback is printed
    finally:
        svc.stop()
