"""No accepted command can kill the loops: what the planner raises inside a tick is a
latched, named fault; the loops keep cycling holding the arm, and reset + re-arm + a
motion command recover without a restart."""

from __future__ import annotations

import numpy as np
import pytest

from console.runtime import commands as c
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from planner.pose import Pose


@pytest.fixture
def svc():
    return LiveService(ControllerConfig.testbed(), VirtualClock())


def test_zero_push_gain_is_refused_by_the_planners_own_rule_and_the_loops_go_on(svc):
    # On the old code this was acked and then crashed the loops for good (loop_crashed).
    reply = svc.submit(c.ChangeSettings(fsm_push_gain=0.0))
    assert not reply.ok and "push_gain" in reply.message
    before = svc.snapshot().cycle
    snap = svc.advance(0.2)
    assert snap.cycle > before and snap.faults == () and snap.safety == "armed"
    assert snap.settings["fsm_push_gain"] > 0.0


@pytest.mark.parametrize("part", ["shape", "planner"])
def test_an_exception_in_a_tick_latches_a_named_fault_and_the_loops_keep_cycling(svc, part):
    ctl = svc.controller
    target = ctl.shape if part == "shape" else ctl.planner
    name = "step" if part == "shape" else "plan"
    original = getattr(target, name)

    def broken(*args, **kwargs):
        raise RuntimeError("a bug in the planner")

    setattr(target, name, broken)
    snap = svc.advance(0.1)
    assert snap.safety == "faulted" and snap.mode == "fault"
    (fault,) = snap.faults
    assert fault.name == "internal_error" and "a bug in the planner" in fault.message
    cycles, legs = snap.cycle, snap.legs_commanded  # held at the measured legs
    snap = svc.advance(0.1)
    assert snap.cycle > cycles  # still cycling
    np.testing.assert_array_equal(snap.legs_commanded, legs)  # holding
    assert not svc.submit(c.Jog(vx=0.01)).ok  # motion refused while faulted
    setattr(target, name, original)  # the cause is gone
    assert svc.submit(c.ResetFaults()).ok
    assert svc.snapshot().safety == "held" or svc.advance(0.01).safety == "held"
    assert svc.submit(c.AddViaPoints(points=(Pose(0.15, 4.8, 0.05),))).ok
    assert svc.submit(c.Execute()).ok
    snap = svc.advance(1.0)
    assert snap.faults == () and snap.safety == "armed" and snap.mode == "executing"
    assert not np.array_equal(snap.legs_commanded, legs)  # it moves again


def test_an_exception_in_a_command_handler_is_refused_and_latched(svc, monkeypatch):
    def broken(cmd, t):
        raise KeyError("boom")

    monkeypatch.setattr(svc.controller.handlers, "pause", broken)
    reply = svc.submit(c.Pause())
    assert not reply.ok and "internal error" in reply.message
    assert svc.advance(0.05).faults[0].name == "internal_error"
