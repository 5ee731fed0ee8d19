"""The safety latch's state machine and the e-stop lane, on their own (no controller)."""

from __future__ import annotations

import multiprocessing as mp

import pytest

from console.runtime.safety import EStopLane, SafetyLatch, SafetyState


class Arm:
    """Records the latch's hold / release calls."""

    def __init__(self):
        self.holds = self.releases = 0

    def hold(self):
        self.holds += 1

    def release(self):
        self.releases += 1


def latch_and_arm():
    arm = Arm()
    return SafetyLatch(EStopLane(), arm.hold, arm.release, lambda: 1.5), arm


def test_starts_armed_and_allows_motion():
    latch, arm = latch_and_arm()
    assert latch.state is SafetyState.ARMED and not latch.holding
    assert latch.refuse_motion() == ""
    assert arm.holds == 0


def test_estop_holds_once_refuses_motion_and_rearm_leaves_it_held():
    latch, arm = latch_and_arm()
    latch.trip_estop()
    latch.trip_estop()
    assert latch.state is SafetyState.ESTOPPED and arm.holds == 1
    assert "e-stop is latched" in latch.refuse_motion()
    assert not latch.release()  # a motion command cannot end an e-stop
    assert latch.rearm() == ""
    assert latch.state is SafetyState.HELD and latch.holding
    assert latch.refuse_motion() == ""  # motion may be commanded again ...
    assert arm.releases == 0  # ... but nothing moves until one is
    assert latch.release() and latch.state is SafetyState.ARMED and arm.releases == 1


def test_a_fault_blocks_rearm_until_reset_and_reset_leaves_it_held():
    latch, arm = latch_and_arm()
    latch.latch("sensor_silent", "sensor 3", "no reading")
    latch.latch("sensor_silent", "sensor 3", "no reading again")  # once per name and source
    assert len(latch.faults) == 1 and latch.faults["sensor_silent", "sensor 3"].t == 1.5
    assert latch.state is SafetyState.FAULTED
    assert "reset_faults" in latch.rearm()
    assert "sensor_silent" in latch.refuse_motion()
    latch.reset_faults()
    assert latch.state is SafetyState.HELD and arm.holds == 1
    assert latch.release() and not latch.holding


def test_estop_and_fault_together_need_both_cleared():
    latch, _ = latch_and_arm()
    latch.trip_estop()
    latch.latch("actuator_stall", "axis 4", "stalled", (1,))
    assert latch.state is SafetyState.ESTOPPED
    assert latch.rearm() != ""  # faults first
    latch.reset_faults()
    assert latch.state is SafetyState.ESTOPPED  # still e-stopped
    assert latch.rearm() == "" and latch.state is SafetyState.HELD


def test_generation_changes_on_every_hold_and_release():
    latch, _ = latch_and_arm()
    g0 = latch.generation
    latch.trip_estop()
    g1 = latch.generation
    latch.rearm()
    assert latch.generation == g1  # still holding: planning made before stays void
    latch.release()
    assert g0 < g1 < latch.generation


def test_lane_request_is_applied_by_poll_and_counted():
    latch, arm = latch_and_arm()
    assert not latch.poll_lane()
    seq = latch.lane.request()
    assert latch.lane.pending() == seq
    assert latch.poll_lane() and latch.estop and arm.holds == 1
    assert latch.lane.applied == seq == latch.estops_applied
    assert latch.lane.pending() == 0 and not latch.poll_lane()


def test_lane_wait_applied_times_out_when_nobody_polls():
    lane = EStopLane()
    seq = lane.request()
    assert not lane.wait_applied(seq, 0.01)
    lane.mark_applied(seq)
    assert lane.wait_applied(seq, 0.0)


def _child_polls(buffer, done):
    latch = SafetyLatch(EStopLane(buffer), lambda: None, lambda: None, lambda: 0.0)
    while not latch.poll_lane():
        pass
    done.set()


def test_lane_crosses_processes_through_shared_memory():
    ctx = mp.get_context("spawn")
    buffer = ctx.RawArray("q", 2)
    done = ctx.Event()
    proc = ctx.Process(target=_child_polls, args=(buffer, done))
    proc.start()
    try:
        lane = EStopLane(buffer)
        seq = lane.request()
        assert lane.wait_applied(seq, 30.0)
        assert done.wait(30.0)
    finally:
        proc.join(10.0)
        if proc.is_alive():
            proc.terminate()


def test_lane_refuses_a_buffer_of_the_wrong_size():
    with pytest.raises(ValueError, match="2 int64 counters"):
        EStopLane(bytearray(24))
