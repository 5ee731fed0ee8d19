"""The safety latch cannot leak: random sequences of every command, e-stops, faults,
re-arms and lease losses never move the arm unless an explicit motion command was
accepted while armed (or held after a re-arm) since the last hold began."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, invariant, precondition, rule

from console.runtime import commands as c
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from planner.pose import Pose

#: Poses the straight arm (tip at (0, 4.88)) reaches within its strokes.
VIA = st.sampled_from([Pose(0.15, 4.8, 0.05), Pose(-0.2, 4.75, -0.08), Pose(0.0, 4.7, 0.0)])
MOTION = (c.Execute, c.Resume, c.Home, c.Jog)


class LatchMachine(RuleBasedStateMachine):
    def __init__(self):
        super().__init__()
        self.svc = LiveService(ControllerConfig.testbed(), VirtualClock())
        self.ctl = self.svc.controller
        self.may_move = False  # an accepted motion command since the last hold began
        self.legs = self._legs()
        self.queued: list = []  # commands queued before the next fast tick

    def _legs(self) -> np.ndarray:
        return np.array(self.ctl.shape.legs_cmd, copy=True)

    def _submit(self, command) -> c.Reply:
        before = self.ctl.latch.state.value
        reply = self.svc.submit(command)
        if isinstance(command, MOTION):
            if before in ("estopped", "faulted"):
                assert not reply.ok, f"{command.kind} acked while {before}"
                assert reply.message, "a refusal says why"
            if reply.ok:
                self.may_move = True
        return reply

    @rule(points=st.lists(VIA, min_size=1, max_size=3), replace=st.booleans())
    def via_points(self, points, replace):
        reply = self._submit(c.AddViaPoints(points=tuple(points), replace=replace))
        assert reply.ok, reply.message

    @rule()
    def clear(self):
        self._submit(c.ClearViaPoints())

    @rule(kind=st.sampled_from(MOTION))
    def motion(self, kind):
        self._submit(kind(vx=0.02) if kind is c.Jog else kind())

    @rule(kind=st.sampled_from(MOTION))
    def queue_motion_unhandled(self, kind):
        """A motion command waiting in the inbox when the next rule (maybe an e-stop) runs."""
        cmd = kind(vx=-0.02) if kind is c.Jog else kind()
        self.queued.append(self.ctl.enqueue(cmd, self.svc.clock.now()))

    @rule()
    def pause_as_on_lease_loss(self):
        self._submit(c.Pause())

    @rule()
    def estop(self):
        assert self._submit(c.EStop()).ok
        self.may_move = False
        self.legs = self._legs()

    @rule()
    def fault(self):
        self.ctl.latch.latch("sensor_silent", "sensor 7", "injected by the test")
        self.may_move = False
        self.legs = self._legs()

    @rule()
    def rearm(self):
        reply = self._submit(c.Rearm())
        if reply.ok:
            assert self.ctl.latch.state.value in ("held", "armed")

    @rule()
    def reset(self):
        self._submit(c.ResetFaults())

    @rule(dt=st.sampled_from([0.02, 0.1, 0.3]))
    def advance(self, dt):
        state_before = self.ctl.latch.state.value
        self.svc.advance(dt)
        for pending in self.queued:
            assert pending.done.is_set()
            if pending.reply.ok:
                assert state_before not in ("estopped", "faulted"), pending.reply
                self.may_move = True
        self.queued = []
        legs = self._legs()
        if not self.may_move:
            np.testing.assert_array_equal(legs, self.legs, err_msg="the arm moved by itself")
        self.legs = legs

    @precondition(lambda self: not self.may_move)
    @invariant()
    def held_arm_is_not_commanded_elsewhere(self):
        np.testing.assert_array_equal(self._legs(), self.legs)


LatchMachine.TestCase.settings = settings(
    max_examples=25,
    stateful_step_count=25,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
test_latch_never_leaks = LatchMachine.TestCase
