"""The actuator servo in a process of its own (console.runtime.servo_process): it follows
commands, latches and clears faults, hands its axes back when stopped, and a dead servo
process is reported, by the axes and by the control loops (a latched `loop_crashed`)."""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

from console.runtime.clock import WallClock
from console.runtime.commands import AddViaPoints, Jog
from console.runtime.live import LiveService
from console.runtime.process import ProcessService
from console.runtime.servo_process import ServoProcess, ServoStopped
from console.testbed.actuators import ActuatorSpec, LeadScrewAxes
from planner.pose import Pose

SPEC = ActuatorSpec.from_leg_limits([0.40] * 3, [0.60] * 3, n_axes=6, adc_bits=16)
START = np.full(6, 0.50)
LSB = float(SPEC.lsb.max())  # m


def settled(axes, target) -> bool:
    """On the target within the servo's deadband (a few LSB), and at rest."""
    near = np.abs(axes.true_lengths - target).max() < 5 * LSB
    return bool(near and np.abs(axes.true_velocities).max() < 1e-5)


def wait_for(predicate, timeout: float = 10.0, poll: float = 0.01) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll)
    return predicate()


@pytest.fixture
def servo():
    clock = WallClock()
    axes = LeadScrewAxes(SPEC, initial=START, t0=clock.now(), seed=3)
    link = ServoProcess(axes, 1e-3, clock.origin)
    yield link
    link.stop()


def test_the_servo_process_moves_the_axes_to_their_targets(servo):
    axes = servo.axes
    target = START + np.array([5e-3, -5e-3, 2e-3, 0.0, 1e-2, -1e-2])
    assert axes.command(target)
    assert wait_for(lambda: settled(axes, target))
    assert np.abs(axes.measured_lengths() - target).max() < 10 * LSB
    np.testing.assert_array_equal(axes.targets, target)
    assert axes.faults == ()
    t_before = axes.t
    assert wait_for(lambda: axes.t > t_before)  # the child keeps stepping by itself
    assert servo.timing().cycles > 0


def test_a_jammed_axis_stalls_and_a_clear_frees_it(servo):
    axes = servo.axes
    axes.block(2)
    target = START.copy()
    target[2] += 0.02
    axes.command(target)
    wait = SPEC.stall_time_s + 5.0
    assert wait_for(lambda: len(axes.faults) == 1, timeout=wait)
    (fault,) = axes.faults
    assert fault.axis == 2 and fault.cause.value == "stall"
    assert axes.faulted[2] and not axes.faulted[[0, 1, 3, 4, 5]].any()
    axes.block(2, False)
    axes.clear_faults()
    assert axes.faults == ()  # a clear not yet done by the child hides the stale faults
    assert wait_for(lambda: not axes.faulted.any())
    assert axes.faults == ()


def refuse(axes, axis: int, value: float) -> None:
    """Command ``value`` on ``axis`` (the rest at START): refused, and latched there."""
    bad = START.copy()
    bad[axis] = value
    assert axes.command(bad) is False
    assert wait_for(lambda: [f.axis for f in axes.faults] == [axis])


def test_a_non_finite_command_is_refused_and_latched(servo):
    axes = servo.axes
    refuse(axes, 4, np.nan)
    with pytest.raises(ValueError, match="shape"):
        axes.command(START[:3])


def test_a_clear_after_a_refused_command_does_not_send_it_again(servo):
    axes = servo.axes
    refuse(axes, 1, np.inf)
    axes.clear_faults()  # re-sends the standing command record: its targets are not re-applied
    assert wait_for(lambda: axes.state.clears == 1)
    time.sleep(0.05)  # dozens of servo cycles
    assert axes.faults == () and not axes.faulted.any()


def test_stopping_hands_back_the_axes_as_they_were():
    clock = WallClock()
    link = ServoProcess(LeadScrewAxes(SPEC, initial=START, t0=clock.now()), 1e-3, clock.origin)
    target = START + 3e-3
    link.axes.command(target)
    assert wait_for(lambda: settled(link.axes, target))
    last = link.axes.state
    back = link.stop()
    assert isinstance(back, LeadScrewAxes)
    assert back.t >= last.t
    np.testing.assert_allclose(back.true_lengths, target, atol=5 * LSB)
    np.testing.assert_array_equal(back.targets, target)


def test_a_dead_servo_process_is_reported(servo):
    servo._proc.kill()
    servo._proc.wait(timeout=5.0)
    with pytest.raises(ServoStopped, match="servo process has stopped"):
        servo.axes.update(0.0)


def test_wrong_period_is_refused():
    with pytest.raises(ValueError, match="period"):
        ServoProcess(LeadScrewAxes(SPEC, initial=START), 0.0, 0.0)


@pytest.fixture
def live():
    svc = LiveService(servo_process=True)
    svc.start()
    yield svc
    svc.stop()


def test_the_loops_drive_the_arm_through_the_servo_process(live):
    assert live.controller.servo_remote
    before = live.controller.testbed.axes.true_lengths
    for _ in range(20):  # a jog must be re-sent to persist
        assert live.submit(Jog(vx=0.05)).ok
        time.sleep(0.02)
    assert wait_for(lambda: live.snapshot().end_pose[0] > 0.005)
    moved = live.controller.testbed.axes.true_lengths
    assert np.abs(moved - before).max() > 1e-4
    # The snapshot's servo statistics are the servo process's own.
    assert wait_for(lambda: bool(live.snapshot().timing) and live.snapshot().timing[0].cycles > 0)
    servo = live.snapshot().timing[0]
    assert servo.name == "servo" and servo.rate_hz > 0.0 and servo.period == 1e-3
    # A restart continues from where the servo process left the axes.
    live.stop()
    live.start()
    np.testing.assert_allclose(live.controller.testbed.axes.true_lengths, moved, atol=1e-3)


def test_a_dead_servo_process_latches_a_fault_that_health_reports(live):
    live._servo._proc.kill()
    assert wait_for(lambda: any(f.name == "servo_stopped" for f in live.snapshot().faults))
    snap = live.snapshot()
    assert snap.mode == "fault" and "servo process has stopped" in snap.faults[0].message
    health = live.health()
    assert health["status"] == "unhealthy" and "restart" in " ".join(health["reasons"])
    assert not live.submit(Jog(vx=0.05)).ok  # the loops go on and refuse motion


def test_the_process_service_runs_the_servo_process_when_asked():
    svc = ProcessService(realtime=None, servo_process=True)
    svc.start()
    try:
        assert svc.submit(AddViaPoints(points=[Pose(0.3, 4.7, 0.0)])).ok
        assert svc.fresh_snapshot().via_points.shape == (1, 3)

        # The snapshot's servo statistics come from the servo process: its cycles count up
        # (the first snapshots carry no statistics yet).
        def cycles() -> int:
            timing = svc.snapshot().timing
            return timing[0].cycles if timing else 0

        assert wait_for(lambda: cycles() > 0)
        first = cycles()
        assert wait_for(lambda: cycles() > first)
    finally:
        svc.stop()


def test_the_setting_reaches_the_service(monkeypatch):
    from console.serve import build_service
    from console.settings import ConsoleSettings

    monkeypatch.setenv("CONSOLE_SERVO_PROCESS", "true")
    assert build_service(ConsoleSettings()).servo_process is True
    monkeypatch.setenv("CONSOLE_SERVO_PROCESS", "maybe")
    with pytest.raises(ValueError, match="servo_process"):
        ConsoleSettings()


def test_the_slots_have_no_file_once_both_sides_hold_them(servo):
    # Anonymous, or deleted as soon as the child has them open: a killed process leaves no
    # file behind,
    # and the commands and the state still flow.
    for slot in (servo._commands, servo._state):  # anonymous (memfd): never a file at all
        assert slot.anonymous or not slot.path.exists()
    target = START + 3e-3
    assert servo.axes.command(target)
    assert wait_for(lambda: settled(servo.axes, target))


def test_a_killed_server_leaves_no_shared_memory_behind(tmp_path):
    shm = Path("/dev/shm") if Path("/dev/shm").is_dir() else Path(tempfile.gettempdir())
    before = set(shm.glob("snakebed-slot-*"))
    script = (
        "import sys, time\n"
        "from console.runtime.process import ProcessService\n"
        "if __name__ == '__main__':\n"
        "    svc = ProcessService(realtime=None, servo_process=True)\n"
        "    svc.start()\n"
        "    assert svc.snapshot().timing is not None\n"
        "    print(svc._proc.pid, flush=True)\n"
        "    time.sleep(60)\n"
    )
    path = tmp_path / "server.py"
    path.write_text(script)
    proc = subprocess.Popen([sys.executable, str(path)], stdout=subprocess.PIPE, text=True)
    try:
        child = int(proc.stdout.readline())
        assert set(shm.glob("snakebed-slot-*")) <= before  # running: no file of its own
    finally:
        proc.kill()
        proc.wait(timeout=10)
    # Its control process sees the pipe close and stops (and with it the servo process).
    assert wait_for(lambda: not _running(child), timeout=20.0)
    assert set(shm.glob("snakebed-slot-*")) <= before


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return Path(f"/proc/{pid}").exists() and "zombie" not in _state(pid)


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/status").read_text().lower()
    except OSError:
        return "zombie"
