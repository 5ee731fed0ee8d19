"""The actuator servo in a process of its own: the paper's servo processor.

"One processor is dedicated to the closed loop feedback control of the actuator positions.
The other processor is dedicated to processing of sensor data and real time computation
of the PSM algorithms" (§4.1). On the wall clock the emulated servo can run that way
(``LiveService(servo_process=True)``, ``CONSOLE_SERVO_PROCESS``; off by default, since on
two cores its spinning real-time process slows command acks and viewers): a child
process steps :class:`LeadScrewAxes` at ``servo_hz``, so no fast or slow tick, garbage
collection or snapshot publication of the control loops ever delays a servo cycle (in one
thread the servo could only run between the stages of those ticks). On a virtual clock
the servo stays a loop of the scheduler, deterministic as before.

Two latest-value slots (:class:`LatestSlot`) connect the processes; only the newest value
of each matters, and neither side ever waits for the other:

* commands (control → servo): target legs (m, shape (n_axes,)) and how many commands were
  sent (each is applied once), how many fault clears were asked so far, the jammed-axis
  mask (test hook), and stop;
* state (servo → control), after every cycle: time (s), measured legs (m), true legs (m)
  and velocities (m/s), targets (m), the faulted mask, the latched faults, how many clears
  were done, and the servo loop's timing.

The child is started with ``python -m console.runtime.servo_process`` (a process started
by :mod:`multiprocessing` as a daemon may not start processes of its own) and reads its
start-up record, pickled, from standard input. It stops when asked, and by itself when
its parent is gone.
"""

from __future__ import annotations

import gc
import math
import os
import pickle
import subprocess
import sys
import time
from dataclasses import dataclass, replace

import numpy as np

from console.runtime.clock import WallClock
from console.runtime.realtime import RealtimeSettings
from console.runtime.slot import LatestSlot
from console.runtime.snapshot import LoopTiming
from console.testbed.actuators import ActuatorFault, LeadScrewAxes, check_axis, check_targets

START_WAIT_S = 30.0  # longest the parent waits for the child's first state (s)
STOP_WAIT_S = 5.0  # longest it waits for the child to stop when asked (s)
WINDOW = 2000  # lateness samples kept for the statistics (2 s at 1 kHz)
TIMING_EVERY = 250  # cycles between two updates of the statistics
PARENT_CHECK_EVERY = 100  # cycles between two checks that the parent is alive
GC_EVERY_S = 0.05  # the child's young-generation collections, after a cycle's work (s)
SLOT_BYTES = 1 << 20  # room for the pickled axes handed back at stop


class ServoStopped(RuntimeError):
    """The servo process has died: the arm cannot be commanded until a restart."""


@dataclass(frozen=True)
class ServoStart:
    """What the child needs: the axes (their whole state), the period (s), the control
    clock's origin (a ``time.perf_counter`` value: both processes read the same monotonic
    clock), the OS settings, the two slot paths and the parent's process id."""

    axes: LeadScrewAxes
    period: float
    origin: float
    realtime: RealtimeSettings | None
    commands: str
    state: str
    parent: int


@dataclass(frozen=True)
class ServoState:
    """One cycle's outcome, as the child publishes it. Arrays have shape (n_axes,)."""

    t: float
    measured: np.ndarray
    true_lengths: np.ndarray
    true_velocities: np.ndarray
    targets: np.ndarray
    faulted: np.ndarray
    faults: tuple[ActuatorFault, ...]
    clears: int
    timing: LoopTiming
    status: str


def serve(start: ServoStart) -> None:
    """The child's loop: step the axes every ``start.period`` until told to stop."""
    axes, period, origin = start.axes, start.period, start.origin
    commands, state = LatestSlot(start.commands), LatestSlot(start.state)
    realtime = start.realtime
    status = realtime.apply_to_current_thread() if realtime is not None else ""
    spin = realtime.spin_s if realtime is not None else 0.0
    gc.collect()
    gc.freeze()
    gc.disable()
    wall = WallClock(spin_s=spin)
    clock = time.perf_counter
    late = np.zeros(WINDOW)
    cycles = overruns = clears = applied = 0
    seen = 0
    blocked = np.zeros(axes.spec.n_axes, dtype=bool)
    timing = LoopTiming("servo", period, 0.0, 0, 0, 0.0, 0.0, 0.0)
    t_start = clock()
    rate_from, rate_cycles = t_start, 0
    last_gc = t_start
    k = 0
    while True:
        due = t_start + k * period
        wall.sleep_until(due - wall.origin)
        now = clock()
        seq, data = commands.read(seen)
        if data is not None:
            seen = seq
            targets, commanded, asked_clears, mask, stop = pickle.loads(data)
            if stop:  # hand the axes back: a later start continues from here
                state.write(pickle.dumps(axes, protocol=pickle.HIGHEST_PROTOCOL))
                return
            if asked_clears > clears:
                axes.clear_faults()
                clears = asked_clears
            if not np.array_equal(mask, blocked):
                for axis in np.flatnonzero(mask != blocked):
                    axes.block(int(axis), bool(mask[axis]))
                blocked = mask
            if commanded > applied:  # a clear or a jam re-sends the targets: not again
                axes.command(targets)
                applied = commanded
        axes.update(due - origin)  # sampled at its due times: one period per cycle
        late[cycles % WINDOW] = max(now - due, 0.0)
        cycles += 1
        rate_cycles += 1
        if cycles % TIMING_EVERY == 0:
            window = late[: min(cycles, WINDOW)]
            p50, p99 = np.percentile(window, (50, 99))
            rate = rate_cycles / max(now - rate_from, 1e-9)
            rate_from, rate_cycles = now, 0
            timing = LoopTiming("servo", period, rate, cycles, overruns, float(p50),
                                float(p99), float(window.max()))  # fmt: skip
        out = ServoState(
            axes.t, axes.measured_lengths(), axes.true_lengths, axes.true_velocities,
            axes.targets, axes.faulted, axes.faults, clears, timing, status,
        )  # fmt: skip
        state.write(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
        end = clock()
        if end - last_gc >= GC_EVERY_S and end < due + 0.5 * period:
            gc.collect(0)
            last_gc = end
        if cycles % PARENT_CHECK_EVERY == 0 and os.getppid() != start.parent:
            return  # the control process is gone
        # A cycle that ends so late that the next could not start within one period of
        # its due time overruns; the cycles that could not are skipped, never run in a burst.
        k += 1
        behind = (clock() - t_start) / period - k - 1.0
        if behind > 0.0:
            skip = math.ceil(behind)
            k += skip
            overruns += 1


class RemoteAxes:
    """The control side of the servo process: what the controller uses of
    :class:`LeadScrewAxes`, answered from the child's newest state.

    ``update(t)`` does not step anything (the child runs by itself); it raises
    ``RuntimeError`` once the child has died, which the loops report as a crash.
    """

    def __init__(self, link: ServoProcess, spec, first: ServoState):
        self._link = link
        self.spec = spec
        self._state = first
        self._seq = 0
        self._targets: np.ndarray | None = None
        self._commanded = 0  # commands sent: the child applies each one once
        self._clears = 0
        self._blocked = np.zeros(spec.n_axes, dtype=bool)

    # -- commands ------------------------------------------------------------------------
    def command(self, targets) -> bool:
        """As :meth:`LeadScrewAxes.command`; the child applies it at its next cycle.
        Returns False (the child latches the non-finite axes) when any entry is
        non-finite."""
        arr = check_targets(targets, self.spec.n_axes).copy()
        self._targets = arr
        self._commanded += 1
        self._send()
        return bool(np.isfinite(arr).all())

    def block(self, axis: int, blocked: bool = True) -> None:
        """Test hook: jam (or free) ``axis`` (applied by the child at its next cycle)."""
        self._blocked = self._blocked.copy()
        self._blocked[check_axis(axis, self.spec.n_axes)] = bool(blocked)
        self._send()

    def clear_faults(self) -> None:
        """Ask the child to forget its latched faults (at its next cycle)."""
        self._clears += 1
        self._send()

    def _send(self) -> None:
        self._link.send((self._targets, self._commanded, self._clears, self._blocked, False))

    # -- time and read-back --------------------------------------------------------------
    def update(self, t: float) -> None:
        """Check that the child is alive (it steps the axes by itself)."""
        self._link.check()

    def _newest(self) -> ServoState:
        seq, state = self._link.read(self._seq)
        if state is not None:
            self._seq, self._state = seq, state
        return self._state

    @property
    def state(self) -> ServoState:
        """The child's newest published state."""
        return self._newest()

    @property
    def t(self) -> float:
        return self._newest().t

    def measured_lengths(self) -> np.ndarray:
        return self._newest().measured.copy()

    @property
    def true_lengths(self) -> np.ndarray:
        return self._newest().true_lengths.copy()

    @property
    def true_velocities(self) -> np.ndarray:
        return self._newest().true_velocities.copy()

    @property
    def targets(self) -> np.ndarray:
        return self._newest().targets.copy()

    @property
    def faulted(self) -> np.ndarray:
        return self._newest().faulted.copy()

    @property
    def faults(self) -> tuple[ActuatorFault, ...]:
        state = self._newest()
        # Faults the child had before the newest clear it has not yet done are stale.
        return state.faults if state.clears >= self._clears else ()


class ServoProcess:
    """Start the servo child on ``axes`` (their state is handed over) and talk to it.

    Parameters
    ----------
    axes : LeadScrewAxes
        The emulated actuators; from here on the child owns them.
    period : float
        Servo period (s).
    origin : float
        ``time.perf_counter()`` value at the control clock's zero.
    realtime : RealtimeSettings, optional
        The child's OS settings; its ``SCHED_FIFO`` priority is raised by
        ``priority_above`` over the control loops' so a servo cycle preempts them.
    """

    def __init__(self, axes: LeadScrewAxes, period: float, origin: float,
                 realtime: RealtimeSettings | None = None, priority_above: int = 10):  # fmt: skip
        if not (period > 0.0 and math.isfinite(period)):
            raise ValueError(f"Expected `period` > 0 s, got {period!r}")
        if realtime is not None and realtime.priority is not None:
            realtime = replace(realtime, priority=min(99, realtime.priority + priority_above))
        self._commands = LatestSlot.create(SLOT_BYTES)
        self._state = LatestSlot.create(SLOT_BYTES)
        paths = str(self._commands.path), str(self._state.path)
        start = ServoStart(axes, float(period), float(origin), realtime, *paths, os.getpid())
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "console.runtime.servo_process"], stdin=subprocess.PIPE
        )
        try:
            self._proc.stdin.write(pickle.dumps(start, protocol=pickle.HIGHEST_PROTOCOL))
            self._proc.stdin.close()
        except OSError:
            pass  # the child died at once: reported below
        deadline = time.monotonic() + START_WAIT_S
        seq, first = self.read(0)
        while first is None:
            if self._proc.poll() is not None or time.monotonic() > deadline:
                code = self._proc.poll()
                self.stop()
                raise RuntimeError(f"the servo process failed to start (exit code {code})")
            time.sleep(0.005)
            seq, first = self.read(0)
        for slot in (self._commands, self._state):  # the child has both open: it wrote
            slot.unlink()
        self.axes = RemoteAxes(self, axes.spec, first)
        self.axes._seq = seq

    def send(self, command: tuple) -> None:
        self._commands.write(pickle.dumps(command, protocol=pickle.HIGHEST_PROTOCOL))

    def read(self, after: int) -> tuple[int, ServoState | None]:
        """The child's newest state if its sequence number is past ``after``."""
        seq, data = self._state.read(after)
        state = pickle.loads(data) if data is not None else None
        return (seq, state) if isinstance(state, ServoState) else (after, None)

    @property
    def alive(self) -> bool:
        return self._proc.poll() is None

    def check(self) -> None:
        """Raise :class:`ServoStopped` if the child has died."""
        code = self._proc.poll()
        if code is not None:
            raise ServoStopped(f"the servo process has stopped (exit code {code})")

    def timing(self) -> LoopTiming:
        """The servo loop's statistics, as the child measured them."""
        return self.axes.state.timing

    def status(self) -> str:
        """What the child obtained from the OS (priority, spin)."""
        return self.axes.state.status

    def stop(self) -> LeadScrewAxes | None:
        """Stop the child (asked, then killed) and remove the slots; the axes as the child
        left them, or None if it did not stop when asked."""
        axes = None
        if self._proc.poll() is None:
            try:
                self.send((None, 0, 0, np.zeros(0, dtype=bool), True))
                self._proc.wait(timeout=STOP_WAIT_S)
                _, data = self._state.read(0)
                last = pickle.loads(data) if data is not None else None
                axes = last if isinstance(last, LeadScrewAxes) else None
            except (subprocess.TimeoutExpired, ValueError, OSError):
                self._proc.kill()
                self._proc.wait(timeout=STOP_WAIT_S)
        for slot in (self._commands, self._state):
            slot.close(unlink=True)
        return axes


if __name__ == "__main__":
    # Run the imported module's serve(), so that what it pickles names its classes by the
    # module (console.runtime.servo_process), not by __main__.
    from console.runtime import servo_process

    servo_process.serve(pickle.load(sys.stdin.buffer))
