"""The dual-rate scheduler: runs the controller's three loops against one clock.

Loops are kept in time order; at equal times the servo runs first, then the fast loop,
then the slow loop, so a run on the :class:`VirtualClock` is deterministic and identical
every time. Cycle ``k`` of a loop is due at ``t0 + k·period`` (no drift). On the
:class:`WallClock` each loop waits for its due time; lateness = start time − due time.

Overruns: a cycle *overruns* when it ends so late that the next cycle could not start
within ``overrun_margin`` periods of its due time. The cycles that could not are skipped
(never run in a burst) and the next one runs at its own due time. A cycle that merely
starts a few hundred µs late, or ends a little after the next due time, is late, not an
overrun: the next cycle starts late and the loop catches up.

The servo's tick is called with its due time (the emulated servo samples at its own
instants, one period apart, however late the thread wakes up), the other loops' with the
time they start at (never before their due time).

Wall clock only:

* idle work (loop statistics, garbage collection, snapshot publication) runs between
  cycles when the time left before the next due cycle exceeds what the work is known to
  take (:meth:`Scheduler.add_idle`), so it never delays a due cycle;
* :meth:`Scheduler.run_servo_if_due` lets a long tick run the servo cycle that fell due
  while it was busy (the controller calls it between the stages of its ticks).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from console.runtime.clock import Clock, VirtualClock
from console.runtime.snapshot import LoopTiming


@dataclass
class Loop:
    """One periodic activity.

    ``window`` lateness samples (s) are kept, newest over oldest, for the statistics.
    """

    name: str
    period: float
    tick: Callable[[float], None]
    t0: float = 0.0
    k: int = 0  # index of the next due cycle: due at t0 + k·period (no drift)
    cycles: int = 0
    overruns: int = 0
    skipped: int = 0
    window: int = 2000
    last_overran: bool = False
    window_start: float = 0.0
    window_cycles: int = 0
    rate_hz: float = 0.0
    _late: np.ndarray = field(init=False, repr=False)
    _n: int = field(default=0, init=False, repr=False)

    def __post_init__(self):
        self._late = np.zeros(self.window)

    @property
    def due(self) -> float:
        """Due time of the next cycle (s)."""
        return self.t0 + self.k * self.period

    def record(self, lateness: float) -> None:
        """Keep one lateness sample (s)."""
        self._late[self._n % self.window] = lateness
        self._n += 1

    @property
    def lateness(self) -> np.ndarray:
        """The kept lateness samples (s), shape (min(cycles, window),), in no fixed order."""
        return self._late[: min(self._n, self.window)].copy()

    def timing(self) -> LoopTiming:
        lat = self._late[: min(self._n, self.window)]
        if lat.size == 0:
            lat = np.zeros(1)
        p50, p99 = np.percentile(lat, (50, 99))
        return LoopTiming(
            self.name, self.period, self.rate_hz, self.cycles, self.overruns,
            float(p50), float(p99), float(lat.max()),
        )  # fmt: skip


@dataclass
class _Idle:
    fn: Callable[[], None]
    every_s: float
    last: float = -math.inf
    cost: float = 0.0  # what it is expected to take (s): see _Idle.took
    recent: list[float] = field(default_factory=list)  # its last durations (s)

    def took(self, seconds: float, keep: int = 9) -> None:
        """Record one run. The expected cost is the second longest of the last ``keep``
        runs: one run stretched by a preemption does not keep the job out of every gap."""
        recent = self.recent
        recent.append(seconds)
        if len(recent) > keep:
            del recent[0]
        self.cost = sorted(recent)[-2] if len(recent) > 1 else seconds


class Scheduler:
    """Run the servo, fast and slow loops of a controller on a clock.

    Parameters
    ----------
    controller : Controller
        Provides ``servo_tick``, ``fast_tick``, ``slow_tick``, ``note_timing`` and
        ``timing``.
    clock : Clock
        Virtual or wall clock.
    servo_hz, fast_hz : float
        Loop rates (Hz).
    slow_period : float
        Period of the slow loop (s).
    timing_every : int
        Fast cycles between two updates of the loop statistics in the snapshots.
    overrun_margin : float
        A cycle overruns when the next one could not start within this many periods of
        its due time (see module docstring).
    window : int
        Lateness samples kept per loop for the statistics.
    idle_min_s : float
        Idle work starts only with at least this much time (s) plus its known cost left
        before the next due cycle.
    servo_spin_s : float or None
        Wall clock: the spin (s) of a wait for a servo cycle that no fast cycle shares
        (every other servo cycle at the default rates); None spins as the clock does. The
        default 0 sleeps all the way: the servo tolerates the OS's wake-up lateness (tens
        of µs with ``SCHED_FIFO``), and half the spinning of an idle console goes.
    servo_timing : callable, optional
        Set when the servo runs elsewhere (wall clock: :mod:`console.runtime.servo_process`):
        the servo loop is then never run here, and this returns its statistics.
    """

    def __init__(self, controller, clock: Clock, *, servo_hz, fast_hz, slow_period,
                 timing_every: int = 250, overrun_margin: float = 1.0, window: int = 2000,
                 idle_min_s: float = 1e-4, servo_timing=None,
                 servo_spin_s: float | None = 0.0):  # fmt: skip
        if not overrun_margin > 0.0:
            raise ValueError(f"Expected `overrun_margin` > 0 periods, got {overrun_margin!r}")
        self.controller = controller
        self.clock = clock
        t0 = clock.now()
        self.loops = [
            Loop("servo", 1.0 / servo_hz, controller.servo_tick, t0, window=window),
            Loop("fast", 1.0 / fast_hz, controller.fast_tick, t0, window=window),
            Loop("slow", slow_period, controller.slow_tick, t0, window=window),
        ]
        for loop in self.loops:
            loop.window_start = t0
        self._servo = self.loops[0]
        self.timing_every = timing_every
        self.overrun_margin = float(overrun_margin)
        self.idle_min_s = float(idle_min_s)
        self.wall = not isinstance(clock, VirtualClock)
        self.servo_timing = servo_timing
        self.servo_spin_s = servo_spin_s
        self._idle: list[_Idle] = []
        self._timing = controller.timing
        self._stop = False
        if self.wall:
            self.add_idle(self._update_timing, timing_every / fast_hz)

    def add_idle(self, fn: Callable[[], None], every_s: float) -> None:
        """Wall clock: run ``fn()`` about every ``every_s`` seconds, between cycles, when
        there is time for it (its cost is measured). Ignored on a virtual clock."""
        if self.wall:
            self._idle.append(_Idle(fn, float(every_s)))

    def rebase(self, t0: float) -> None:
        """Restart every loop's due times from ``t0`` (s), e.g. when a wall-clock thread
        starts some time after the scheduler was built; otherwise the first cycles would
        all count as late and overrun."""
        for loop in self.loops:
            if loop.due < t0:
                loop.t0, loop.k = t0, 0
                loop.window_start = t0

    def stop(self) -> None:
        """Ask :meth:`run_until` to return after the current cycle."""
        self._stop = True

    @property
    def stopped(self) -> bool:
        """:meth:`stop` was called."""
        return self._stop

    def run_until(self, t_end: float = math.inf) -> None:
        """Run every loop due before ``t_end`` (s), waiting on the clock between cycles."""
        clock = self.clock
        servo, fast, slow = self.loops
        local_servo = self.servo_timing is None
        while not self._stop:
            loop, due = fast, fast.due  # ties: servo, fast, slow
            if local_servo:
                d = servo.due
                if d <= due:
                    loop, due = servo, d
            d = slow.due
            if d < due:
                loop, due = slow, d
            if due > t_end:
                return
            if self._idle:
                self._run_idle(due)
            if self.wall and loop is servo and fast.due > due:
                clock.sleep_until(due, self.servo_spin_s)  # a servo cycle alone
            else:
                clock.sleep_until(due)
            self._cycle(loop, due)

    def run_servo_if_due(self) -> None:
        """Wall clock: run the servo cycle now if it is due (called from inside a long tick
        between its stages, so the 1 kHz servo is not held up by a whole fast cycle)."""
        servo = self.loops[0]
        due = servo.due
        if self.servo_timing is None and self.clock.now() >= due:
            self._cycle(servo, due)

    def _cycle(self, loop: Loop, due: float) -> None:
        clock = self.clock
        start = clock.now()
        # The servo is a sampled system: it integrates to its due times, one period a cycle
        # (on the wall clock a start a few µs past the period would split the step in two);
        # the other loops see the time they start at.
        loop.tick(due if loop is self._servo or start <= due else start)
        end = clock.now()
        period = loop.period
        loop.cycles += 1
        loop.window_cycles += 1
        loop.record(start - due if start > due else 0.0)
        # Skip the cycles that could not start within `overrun_margin` periods of their due
        # time: the next one is the first due at or after end - margin·period.
        step = 1
        behind = (end - due) / period - self.overrun_margin
        if behind > 1.0:
            step = math.ceil(behind)
            loop.overruns += 1
            loop.skipped += step - 1
        loop.last_overran = step > 1
        loop.k += step
        if end - loop.window_start >= 1.0:
            loop.rate_hz = loop.window_cycles / (end - loop.window_start)
            loop.window_start, loop.window_cycles = end, 0
        if loop is self.loops[1]:
            if not self.wall and loop.cycles % self.timing_every == 0:
                self._timing = self.timings()
            self.controller.note_timing(self._timing, loop.last_overran)

    def _update_timing(self) -> None:
        self._timing = self.timings()

    def _run_idle(self, due: float) -> None:
        """Run idle work that fits before ``due`` (wall clock)."""
        now = time.perf_counter
        for job in self._idle:
            t = self.clock.now()
            since = t - job.last
            if since < job.every_s:
                continue
            # Wait for a gap it fits in; a job that found none for 5 of its periods runs.
            if due - t < self.idle_min_s + 1.2 * job.cost and since < 5.0 * job.every_s:
                continue
            w0 = now()
            job.fn()
            took = now() - w0
            job.took(took)
            job.last = t

    def timings(self) -> tuple[LoopTiming, ...]:
        """Statistics of every loop (servo, fast, slow)."""
        servo, fast, slow = self.loops
        first = servo.timing() if self.servo_timing is None else self.servo_timing()
        return first, fast.timing(), slow.timing()
