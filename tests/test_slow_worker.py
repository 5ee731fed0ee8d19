"""The slow loop's planning on a thread of its own (console.runtime.slow_worker)."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from console.runtime.clock import VirtualClock, WallClock
from console.runtime.commands import AddViaPoints, EStop, Execute, Rearm, Resume
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.runtime.slow_planner import SlowPlanner
from console.runtime.slow_worker import SlowWorker
from planner.pose import Pose


def wait_for(predicate, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while not predicate() and time.monotonic() < deadline:
        time.sleep(0.001)
    return predicate()


def test_one_job_at_a_time_each_result_taken_once():
    gate = threading.Event()
    worker = SlowWorker(lambda job: (gate.wait(5.0), job * 2)[1])
    try:
        assert not worker.busy and worker.take() is None
        assert worker.submit(21)
        assert worker.busy
        assert not worker.submit(5)  # busy: refused
        assert worker.take() is None  # still planning
        gate.set()
        assert wait_for(lambda: worker._result is not None)
        assert worker.take() == 42
        assert worker.take() is None and not worker.busy
        assert worker.submit(1)
        assert wait_for(lambda: worker._result is not None) and worker.take() == 2
    finally:
        worker.stop()


def test_an_error_in_planning_reaches_the_loop_thread():
    worker = SlowWorker(lambda job: 1 / job)
    try:
        worker.submit(0)
        assert wait_for(lambda: worker._error is not None)
        with pytest.raises(ZeroDivisionError):
            worker.take()
        assert not worker.busy  # and it plans again
        worker.submit(4)
        assert wait_for(lambda: worker._result is not None) and worker.take() == 0.25
    finally:
        worker.stop()


class HandWorker:
    """A SlowWorker whose jobs are planned when the test says so (deterministic)."""

    def __init__(self, plan):
        self.plan, self.jobs, self.done, self.skipped = plan, [], [], 0

    @property
    def busy(self) -> bool:
        return bool(self.jobs or self.done)

    def submit(self, job) -> bool:
        self.jobs.append(job)
        return True

    def finish(self) -> None:
        self.done.append(self.plan(self.jobs.pop()))

    def take(self):
        return self.done.pop() if self.done else None


def executing_by_hand():
    """A virtual service whose slow loop plans by hand, executing one via point, after
    its first two slow ticks (t = 0 and 16 ms): one job, the second tick skipped."""
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    ctl = svc.controller
    ctl.attach_slow_worker(HandWorker)
    hand = ctl.slow_worker
    svc.submit(AddViaPoints(points=[Pose(0.3, 4.7, 0.1)]))
    svc.submit(Execute())
    svc.advance(0.017)
    return svc, ctl, hand


def test_a_result_is_applied_by_the_next_fast_cycle_and_busy_slow_ticks_are_skipped():
    svc, ctl, hand = executing_by_hand()
    assert len(hand.jobs) == 1 and hand.skipped == 1
    before = ctl.shape.reference
    hand.finish()
    svc.advance(0.002)  # the next fast cycle applies it
    assert ctl.shape.reference is not before and not hand.busy
    # Planning every slow tick, the arm reaches the via point (in place: 437 slow ticks).
    for _ in range(1000):
        svc.advance(0.016)
        if hand.jobs:
            hand.finish()
        if ctl.task.mode == "idle":
            break
    end = svc.snapshot().end_pose
    assert ctl.task.mode == "idle" and np.hypot(end[0] - 0.3, end[1] - 4.7) < 5e-3


def test_a_result_planned_across_a_hold_is_dropped():
    svc, ctl, hand = executing_by_hand()
    assert len(hand.jobs) == 1
    svc.submit(EStop())
    svc.advance(0.002)
    svc.submit(Rearm())
    svc.advance(0.002)
    assert ctl.holding  # re-armed, held until told to move
    assert svc.submit(Resume()).ok  # the explicit command that moves it again
    assert not ctl.holding
    state, reference = ctl.fsm_state, ctl.shape.reference
    hand.finish()  # planned for the arm as it was before the e-stop
    svc.advance(0.002)
    assert ctl.fsm_state is state and ctl.shape.reference is reference  # dropped
    assert not hand.busy


def slow_plans(monkeypatch, seconds: float) -> None:
    """Make every slow-loop planning take ``seconds`` longer (the lock is released)."""
    plan = SlowPlanner.plan

    def slow(self, job, *between):
        time.sleep(seconds)
        return plan(self, job, *between)

    monkeypatch.setattr(SlowPlanner, "plan", slow)


def _fast_cycles_while_planning(slow_thread: bool) -> tuple[int, int]:
    """Fast and slow cycles in 1 s of wall clock while the arm moves (plannings slowed)."""
    svc = LiveService(ControllerConfig.testbed(), WallClock(), slow_thread=slow_thread)
    svc.start()
    try:
        svc.submit(AddViaPoints(points=[Pose(0.3, 4.7, 0.1)]))
        svc.submit(Execute())
        time.sleep(0.3)
        fast_loop, slow_loop = svc.scheduler.loops[1:]
        fast0, slow0 = fast_loop.cycles, slow_loop.cycles
        time.sleep(1.0)
        return fast_loop.cycles - fast0, slow_loop.cycles - slow0
    finally:
        svc.stop()


def test_a_long_planning_holds_up_the_fast_loop_only_in_place(monkeypatch):
    # Each planning takes 30 ms (15 fast periods). On its own thread the fast loop keeps
    # (nearly) its 500 Hz; planned in place, every slow tick costs the fast loop 15 cycles.
    # Both are measured in one test, so a busy machine slows both alike: the assertions
    # compare them, and bound only what load cannot raise.
    slow_plans(monkeypatch, 0.03)
    threaded, threaded_slow = _fast_cycles_while_planning(True)
    in_place, in_place_slow = _fast_cycles_while_planning(False)
    assert in_place < 0.5 * 500  # the fast loop waits behind each planning
    assert threaded > 1.5 * in_place  # on its thread, the planning does not hold it up
    assert threaded_slow > 5 and in_place_slow > 5


def test_an_arm_at_rest_is_planned_in_place_and_a_moving_one_on_the_worker():
    # The worker is woken only for real planning: an arm at rest (rest shape on the target,
    # no obstacle point, no PSM push, no leg near its stroke) is one cheap FSM step.
    svc = LiveService(ControllerConfig.testbed(), VirtualClock())
    ctl = svc.controller
    ctl.attach_slow_worker(HandWorker)
    hand = ctl.slow_worker
    svc.advance(0.02)
    assert len(hand.jobs) == 1  # the very first: the rest shape has not been placed yet
    hand.finish()
    svc.advance(0.5)
    assert hand.jobs == []  # then at rest: every slow cycle planned in place
    svc.submit(AddViaPoints(points=[Pose(0.3, 4.7, 0.1)]))
    svc.submit(Execute())
    svc.advance(0.017)
    assert len(hand.jobs) == 1  # the target moves: the worker plans
    job = hand.jobs[0]
    assert not ctl.planner.is_light(job)
    echo = np.full_like(job.distances, np.inf)
    echo[0] = 0.4  # a sonar range: an obstacle point
    assert job.state.rest_pose is not None  # the arm was at rest on its old target
    rest = Pose(*(float(v) for v in job.state.rest_pose))
    assert ctl.planner.is_light(replace(job, target=rest))
    assert not ctl.planner.is_light(replace(job, target=rest, distances=echo))
