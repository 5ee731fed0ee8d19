"""The dual-rate controller on the virtual clock: rates, determinism, faults, safety."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.headless.runner import replay, run_scenario
from console.runtime.clock import VirtualClock
from console.runtime.commands import (
    AddObstacle,
    AddViaPoints,
    ChangeSettings,
    EStop,
    Execute,
    Rearm,
    ResetFaults,
)
from console.runtime.controller import Controller, ControllerConfig
from console.runtime.live import LiveService
from planner.pose import Pose
from planner.world import Circle, Linear, MovingObstacle, World

SHORT = """
[scenario]
name = "short"
duration = 1.5
seed = 3

[[obstacles]]
kind = "circle"
id = "c"
center = [0.6, 2.0]
radius = 0.1
[obstacles.motion]
kind = "linear"
velocity = [-0.2, 0.0]
start_time = 0.2
stop_time = 1.4
"""


def service(world: World | None = None, **kw) -> LiveService:
    return LiveService(ControllerConfig.testbed(world, **kw), VirtualClock())


def counting(svc: LiveService) -> dict:
    """Wrap the scheduler's ticks to count them."""
    counts = {"servo": 0, "fast": 0, "slow": 0}
    for loop in svc.scheduler.loops:
        tick = loop.tick

        def counted(t, _tick=tick, _name=loop.name):
            counts[_name] += 1
            _tick(t)

        loop.tick = counted
    return counts


def test_loops_run_at_their_configured_rates():
    svc = service(servo_hz=800.0, fast_hz=400.0, sonar_interval_s=0.02)
    counts = counting(svc)
    svc.advance(2.0)
    # Each loop runs at t0, t0 + T, ... up to and including t = 2 s.
    assert counts == {"servo": 1601, "fast": 801, "slow": 101}


def test_each_sonar_is_fired_once_per_sweep_of_eleven_16_ms_slots():
    svc = service()
    svc.advance(0.176 * 3 + 0.001)
    latest = svc.controller.sensing.latest
    us = [int(i) for i in svc.controller.sensors.ids[svc.controller.sensors.us]]
    assert len(us) == 11
    times = sorted(latest[i].t_start for i in us)
    gaps = np.diff(times)
    assert np.allclose(gaps, 0.016, atol=1e-9)


def test_virtual_clock_runs_are_bit_identical(tmp_path):
    a, b = tmp_path / "a.jsonl", tmp_path / "b.jsonl"
    run_scenario(SHORT, record=a)
    run_scenario(SHORT, record=b)
    lines_a, lines_b = a.read_text().splitlines(), b.read_text().splitlines()
    assert lines_a[-1].startswith('{"type":"summary"')  # holds wall time: differs
    assert lines_a[:-1] == lines_b[:-1]
    assert len(lines_a) > 750
    result = replay(a)
    assert result.identical, result.message
    assert result.cycles == 751


def test_replay_detects_a_tampered_recording(tmp_path):
    path = tmp_path / "r.jsonl"
    run_scenario(SHORT, record=path)
    lines = path.read_text().splitlines()
    k = next(i for i, line in enumerate(lines) if '"cycle":400,' in line)
    lines[k] = lines[k].replace('"legs_commanded":[0.', '"legs_commanded":[1.', 1)
    path.write_text("\n".join(lines) + "\n")
    result = replay(path)
    assert not result.identical
    assert result.first_mismatch == 399  # cycles are counted from 1; records from 0


def test_via_point_is_reached_and_end_effector_held():
    svc = service()
    pts = [Pose(0.4, 4.75, 0.15)]
    assert svc.submit(AddViaPoints(points=pts)).ok
    assert svc.submit(Execute()).ok
    snap = svc.advance(20.0)
    assert snap.mode == "idle"
    assert snap.via_index == 1
    assert math.hypot(snap.end_pose[0] - 0.4, snap.end_pose[1] - 4.75) < 2e-3
    assert abs(snap.end_pose[2] - 0.15) < 2e-3


def test_frames_follow_settings_and_target_changes_and_hold_every_field():
    # A frame shares what did not change with the one before (the settings, the target's
    # array); after a change the next frame shows the new values and the old keeps its own.
    from dataclasses import fields

    from console.runtime.publisher import Frame

    svc = service()
    svc.advance(0.1)
    f0 = svc.controller.frame
    assert set(vars(f0)) == {f.name for f in fields(Frame)}
    assert f0.settings == {"fsm": True, "psm": True, "lsrf": "triangle",
                           "fsm_push_gain": 0.05, "safety_distance": 0.10,
                           "psm_push_rate": 0.005, "obstacle_map": True,
                           "obstacle_map_decay_s": 2.0}  # ControllerConfig's defaults  # fmt: skip
    np.testing.assert_array_equal(f0.target, (0.0, 4.88, 0.0))  # the straight arm's end
    assert svc.submit(ChangeSettings(fsm=False, lsrf="cosine", psm_push_rate=0.01)).ok
    assert svc.submit(AddViaPoints(points=[Pose(0.4, 4.75, 0.15)])).ok
    assert svc.submit(Execute()).ok
    svc.advance(1.0)
    f1 = svc.controller.frame
    assert f1.settings == {**f0.settings, "fsm": False, "lsrf": "cosine", "psm_push_rate": 0.01}
    assert f0.settings["fsm"] is True and f0.settings["lsrf"] == "triangle"
    target = svc.controller.task.target
    np.testing.assert_array_equal(f1.target, (target.x, target.y, target.theta))
    assert 0.0 < f1.target[0] < 0.4  # on its way to the via point
    np.testing.assert_array_equal(f0.target, (0.0, 4.88, 0.0))
    with pytest.raises(ValueError):
        f1.target[0] = 1.0  # shared by frames: read-only


def test_a_snapshot_pickles_to_the_dataclasses_state_and_back_unchanged():
    import pickle
    from dataclasses import fields

    from console.runtime.snapshot import LoopTiming, SensorState

    svc = service(World.static(Circle("c", (0.5, 2.0), 0.1)))
    snap = svc.advance(0.6)  # loop statistics after 250 fast cycles
    back = pickle.loads(pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL))
    assert back.to_public() == snap.to_public()
    assert back.sensors == snap.sensors and back.timing == snap.timing
    sensor, timing = snap.sensors[0], snap.timing[0]
    assert isinstance(sensor, SensorState) and isinstance(timing, LoopTiming)
    for record in (sensor, timing, snap.obstacles[0]):  # the state format of dataclasses
        assert record.__getstate__() == [getattr(record, f.name) for f in fields(record)]


def test_unreachable_via_point_is_refused_and_never_queued():
    svc = service()
    ack = svc.submit(AddViaPoints(points=[Pose(6.0, 0.5, 0.0)]))
    assert not ack.ok
    assert "via point 0" in ack.message and "not reachable" in ack.message
    snap = svc.advance(0.1)
    assert snap.via_points.shape == (0, 3)


def test_fast_obstacle_is_answered_within_two_fast_cycles_of_the_ir_detection():
    # An obstacle dashes in toward bay 4's right IR sensor (id 8) at 0.5 m/s.
    s = 4.5 * 0.488
    world = World.of(
        MovingObstacle(Circle("fast", (0.9, s), 0.05), Linear((0.0, 0.0), (-0.5, 0.0), 0.1, 1.3))
    )
    svc = service(world)
    ctl = svc.controller
    seen = responded = None
    while svc.clock.now() < 2.0 and responded is None:
        svc.advance(ctl.config.ir_period_s)
        r = ctl.sensing.latest.get(8)
        if seen is None and r is not None and r.detected:
            seen = ctl.cycle
        if seen is not None and 8 in ctl.snapshot().psm_active:
            responded = ctl.cycle
    assert seen is not None, "the IR sensor never saw the obstacle"
    assert responded is not None and responded - seen <= 2


def test_estop_latches_holds_and_needs_rearm():
    svc = service()
    svc.submit(AddViaPoints(points=[Pose(0.4, 4.75, 0.1)]))
    svc.submit(Execute())
    svc.advance(2.0)
    svc.submit(EStop())
    snap = svc.advance(0.01)
    held = snap.legs_commanded.copy()
    snap = svc.advance(2.0)
    assert snap.estop and snap.mode == "estop"
    assert np.array_equal(snap.legs_commanded, held)
    assert np.abs(snap.legs_measured - held).max() < 1e-3
    assert svc.submit(Rearm()).ok
    snap = svc.advance(0.01)
    assert not snap.estop


def test_removed_interface_module_latches_a_sensor_fault_and_holds():
    svc = service()
    svc.advance(0.5)
    svc.controller.testbed.driver.bus.remove("bay3")
    snap = svc.advance(0.4)
    names = {f.name for f in snap.faults}
    assert "sensor_no_response" in names
    assert snap.mode == "fault"
    held = snap.legs_commanded.copy()
    svc.submit(
        AddObstacle(shape=Circle("new", (0.3, 1.0), 0.1))
    )  # anything that would move the arm
    snap = svc.advance(1.0)
    assert np.array_equal(snap.legs_commanded, held)
    assert not svc.submit(Rearm()).ok  # faults first


def test_stalled_actuator_latches_and_halts():
    svc = service()
    svc.submit(AddViaPoints(points=[Pose(0.5, 4.7, 0.2)]))
    svc.submit(Execute())
    svc.controller.testbed.axes.block(4)
    snap = svc.advance(6.0)
    assert any(f.name == "actuator_stall" and f.source == "axis 4" for f in snap.faults)
    assert 1 in snap.faults[0].bays or any(1 in f.bays for f in snap.faults)
    assert snap.mode == "fault"


def test_nan_from_the_solver_latches_and_never_reaches_an_actuator(monkeypatch):
    import console.runtime.slow_planner as controller_module

    svc = service()
    svc.advance(0.2)
    real = controller_module.fsm_step

    def broken(*args, **kwargs):
        step = real(*args, **kwargs)
        bad = step.state._replace(a=np.full_like(step.state.a, np.nan))
        return step._replace(state=bad)

    monkeypatch.setattr(controller_module, "fsm_step", broken)
    sent = []
    axes = svc.controller.testbed.axes
    original = axes.command
    monkeypatch.setattr(axes, "command", lambda x: sent.append(np.array(x)) or original(x))
    snap = svc.advance(0.5)
    assert any(f.name == "solver_nan" for f in snap.faults)
    assert all(np.all(np.isfinite(x)) for x in sent)
    assert snap.mode == "fault"
    assert svc.submit(ResetFaults()).ok


def test_silent_sensor_latches_after_three_periods():
    svc = service()
    svc.advance(0.3)
    ctl = svc.controller
    # The sonar 25 stops answering: its module still answers other sensors' polls, so the
    # bus sees nothing wrong; only the missing readings reveal it.
    poll = ctl.testbed.driver.poll_block

    def without_25(now):
        items, blocks = poll(now)
        return [r for r in items if r.sensor_id != 25], blocks

    ctl.testbed.driver.poll_block = without_25
    svc.advance(3 * 0.176 - 0.05)
    assert not any(f.source == "sensor 25" for f in ctl.snapshot().faults)
    snap = svc.advance(0.2)
    assert any(f.name == "sensor_silent" and f.source == "sensor 25" for f in snap.faults)


@pytest.mark.parametrize("overruns", [19, 20])
def test_twenty_consecutive_overruns_latch_a_fault(overruns):
    ctl = Controller(ControllerConfig.testbed())
    ctl.t = 2.0  # past the start-up grace period
    for _ in range(overruns):
        ctl.note_timing((), True)
    assert (("loop_overrun", "fast loop") in ctl.latch.faults) == (overruns >= 20)


def test_overruns_during_start_up_never_latch():
    ctl = Controller(ControllerConfig.testbed())
    for _ in range(50):
        ctl.note_timing((), True)
    assert not ctl.latch.faults


# -- the scheduler on a scripted clock: overruns, skipping, servo between stages ---------
class ScriptedClock:
    """A wall-like clock under test control: waits overshoot by ``wake_late`` s and ticks
    advance time by what they are told to take (no real time involved)."""

    def __init__(self, wake_late: float = 0.0):
        self.t = 0.0
        self.wake_late = wake_late

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float, spin_s: float | None = None) -> None:
        if t > self.t:
            self.t = t + self.wake_late

    def work(self, seconds: float) -> None:
        self.t += seconds


class StubController:
    """Ticks that take scripted times; records overrun flags passed to note_timing."""

    def __init__(self, clock: ScriptedClock, fast_work, servo_work: float = 0.0):
        self.clock, self.fast_work, self.servo_work = clock, fast_work, servo_work
        self.timing = ()
        self.overran: list[bool] = []
        self.servo_times: list[float] = []
        self.servo_args: list[float] = []
        self.fast_args: list[float] = []
        self.between_stages = None

    def servo_tick(self, t):
        self.servo_times.append(self.clock.now())
        self.servo_args.append(t)
        self.clock.work(self.servo_work)

    def fast_tick(self, t):
        self.fast_args.append((t, self.clock.now()))
        work = self.fast_work(len(self.overran))
        self.clock.work(work / 2)
        if self.between_stages is not None:
            self.between_stages()
        self.clock.work(work / 2)

    def slow_tick(self, t):
        pass

    def note_timing(self, timing, overran):
        self.overran.append(overran)


def scripted(fast_work, *, wake_late=0.0, servo_work=0.0):
    from console.runtime.scheduler import Scheduler

    clock = ScriptedClock(wake_late)
    ctl = StubController(clock, fast_work, servo_work)
    sch = Scheduler(ctl, clock, servo_hz=1000.0, fast_hz=500.0, slow_period=1.0)
    return clock, ctl, sch


def test_late_wake_ups_and_cycles_ending_a_little_late_are_not_overruns():
    # Every wait ends 400 µs late and the fast work takes 1.8 ms of its 2 ms period: every
    # cycle ends after the next one is due (the old definition's overrun, which latched
    # the fault after 20 cycles), yet no cycle is ever missed.
    _clock, ctl, sch = scripted(lambda k: 1.8e-3, wake_late=4e-4)
    sch.run_until(1.0)
    fast = sch.loops[1]
    assert fast.overruns == 0 and fast.skipped == 0 and not any(ctl.overran)
    assert fast.cycles >= 490  # 500 due in 1 s; the last few start late past t_end
    assert 3e-4 < fast.timing().lateness_max < 2.5e-3


def test_a_cycle_that_takes_two_and_a_half_periods_skips_one_cycle_and_overruns():
    _clock, ctl, sch = scripted(lambda k: 5e-3 if k == 10 else 1e-4)
    sch.run_until(0.1)
    fast = sch.loops[1]
    assert fast.overruns == 1 and fast.skipped == 1
    assert ctl.overran.count(True) == 1 and ctl.overran[10]
    # cycle 10 was due at 20 ms and ended at 25 ms: cycle 11 (22 ms) would have started
    # 3 ms late (> one period) and is skipped; cycle 12 (24 ms) starts 1 ms late.
    assert fast.cycles == 51 - 1


def test_sustained_overruns_are_reported_every_cycle():
    _clock, ctl, sch = scripted(lambda k: 7e-3)  # 3.5 periods per cycle
    sch.run_until(0.2)
    fast = sch.loops[1]
    assert fast.overruns == fast.cycles and all(ctl.overran)


def test_a_late_servo_integrates_to_its_due_time_and_the_fast_tick_sees_its_start():
    # Every wait ends 400 µs late: the servo is still stepped to its due times, exactly one
    # period apart (so the emulated servo takes one 1-ms step per cycle, not two of half),
    # while the fast tick is told the time it starts at.
    _clock, ctl, sch = scripted(lambda k: 1e-4, wake_late=4e-4)
    sch.run_until(0.05)
    assert len(ctl.servo_args) >= 45
    assert ctl.servo_args == [k * 1e-3 for k in range(len(ctl.servo_args))]
    late = [s - t for t, s in zip(ctl.servo_args, ctl.servo_times, strict=True)]
    assert min(late[1:]) >= 3.9e-4  # every cycle after the first started 400 µs late
    for t, now in ctl.fast_args[1:]:
        assert t == now and t % 2e-3 > 3e-4  # its start, 400 µs past an even ms


def test_the_servo_runs_between_the_stages_of_a_long_fast_tick():
    _clock, ctl, sch = scripted(lambda k: 1.6e-3, servo_work=5e-5)
    ctl.between_stages = sch.run_servo_if_due
    sch.run_until(0.1)
    servo = sch.loops[0]
    # Fast ticks start at even ms and reach their middle 0.8 ms later; the servo due at
    # each odd ms waits for the second half (0.8 + 0.05 ms) instead of a whole tick.
    assert servo.overruns == 0
    assert servo.cycles == 101
    assert servo.timing().lateness_max <= 1.0e-3
    assert np.all(np.diff(ctl.servo_times) > 0)


def test_the_latest_value_slot_returns_only_whole_new_payloads(tmp_path):
    from console.runtime.slot import LatestSlot

    writer = LatestSlot.create(size=1024)
    try:
        reader = LatestSlot(writer.path)
        assert reader.read(0) == (0, None)
        writer.write(b"first")
        seq, data = reader.read(0)
        assert data == b"first" and seq > 0
        assert reader.read(seq) == (seq, None)  # nothing newer
        writer.write(b"second payload")
        writer.write(b"third")
        seq2, data = reader.read(seq)
        assert data == b"third" and seq2 > seq
        import struct

        struct.pack_into("<Q", writer._mm, 0, seq2 + 1)  # a write in progress: odd
        assert reader.read(seq2) == (seq2, None)
        struct.pack_into("<Q", writer._mm, 0, seq2 + 2)  # even again, payload not matching
        writer._mm[24] ^= 0xFF
        assert reader.read(seq2) == (seq2, None)
        with pytest.raises(ValueError, match="at most 1024 bytes"):
            writer.write(bytes(2000))
        reader.close()
    finally:
        writer.close(unlink=True)
    assert not writer.path.exists()


def test_an_arm_at_rest_keeps_its_reference_and_a_new_target_rebuilds_it():
    svc = service()
    svc.advance(2.0)
    ref = svc.controller.shape.reference
    svc.advance(1.0)  # 60 slow cycles of an FSM that only chases round-off
    assert svc.controller.shape.reference is ref
    assert svc.submit(AddViaPoints(points=[Pose(0.3, 4.75, 0.1)])).ok
    assert svc.submit(Execute()).ok
    svc.advance(0.1)
    moved = svc.controller.shape.reference
    assert moved is not ref
    assert np.max(np.abs(moved.points - ref.points)) > 1e-6


def test_a_held_psm_push_is_computed_once_and_sent_every_cycle():
    # While a push is held (ir_hold_s after its detection cleared) its deformed shape is
    # computed once, and its legs still go out every fast cycle: the servo estimates its
    # velocity feed-forward from consecutive commands, as if each cycle computed it anew.
    from planner.psm import PSMState

    svc = service()
    ctl = svc.controller
    svc.advance(0.2)
    assert not ctl.shape.psm_active.any()
    amps = np.zeros(ctl.shape.psm_state.amplitudes.size)
    amps[3] = 0.001  # a 1 mm push at one IR sensor, no obstacle in sight
    ctl.shape.psm_state = PSMState(amps)
    ctl.shape.ir_last_detect[3] = ctl.t  # as if it had detected just now
    sent, computed = [], []
    axes, deform = ctl.testbed.axes, ctl.shape.deform_scaled
    command = axes.command
    axes.command = lambda targets: sent.append(ctl.cycle) or command(targets)
    ctl.shape.deform_scaled = lambda planner, a: computed.append(ctl.cycle) or deform(planner, a)
    start = ctl.cycle
    svc.advance(0.4)  # 200 fast cycles, well inside the 1 s hold
    assert ctl.cycle - start == 200
    assert computed == [start + 1]
    assert ctl.shape.psm_active[3] and ctl.shape.psm_state.amplitudes[3] == 0.001
    assert sorted(set(sent)) == list(range(start + 1, ctl.cycle + 1))
    assert not ctl.shape.rate_limited  # the shape was reached: the later sends repeat its legs


def test_a_servo_cycle_alone_waits_with_the_servo_spin_and_a_fast_cycle_with_the_clocks():
    # The scripted clock records the spin each wait asks for: the odd-ms servo cycles (no
    # fast cycle due with them) ask for servo_spin_s, the even ones the clock's own (None).
    from console.runtime.scheduler import Scheduler

    class RecordingClock(ScriptedClock):
        def __init__(self):
            super().__init__(0.0)
            self.asked = []

        def sleep_until(self, t, spin_s=None):
            self.asked.append((round(t * 1e3), spin_s))
            super().sleep_until(t, spin_s)

    clock = RecordingClock()
    ctl = StubController(clock, lambda k: 1e-4)
    sch = Scheduler(ctl, clock, servo_hz=1000.0, fast_hz=500.0, slow_period=1.0,
                    servo_spin_s=0.0)  # fmt: skip
    sch.run_until(0.01)
    alone = {ms: spin for ms, spin in clock.asked if ms % 2 == 1}
    shared = {ms: spin for ms, spin in clock.asked if ms % 2 == 0 and ms > 0}
    assert alone and set(alone.values()) == {0.0}
    assert shared and set(shared.values()) == {None}
