"""The dual-rate scheduler: runs the controller's three loops against one clock.

Loops are kept in time order; at equal times the servo runs first, then the fast loop,
then the slow loop, so a run on the :class:`VirtualClock` is deterministic and identical
every time. On the :class:`WallClock` each loop waits for its due time; a cycle that
finishes after the loop's next due time counts as an overrun, and missed cycles are
skipped (never run in a burst). Lateness = start time − due time.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from console.runtime.clock import Clock
from console.runtime.snapshot import LoopTiming


@dataclass
class Loop:
    """One periodic activity."""

    name: str
    period: float
    tick: Callable[[float], None]
    t0: float = 0.0
    k: int = 0  # index of the next due cycle: due at t0 + k·period (no drift)
    cycles: int = 0
    overruns: int = 0
    skipped: int = 0
    lateness: deque = field(default_factory=lambda: deque(maxlen=1000))
    last_overran: bool = False
    window_start: float = 0.0
    window_cycles: int = 0
    rate_hz: float = 0.0

    def timing(self) -> LoopTiming:
        lat = np.fromiter(self.lateness, float) if self.lateness else np.zeros(1)
        return LoopTiming(
            self.name,
            self.period,
            self.rate_hz,
            self.cycles,
            self.overruns,
            float(np.percentile(lat, 50)),
            float(np.percentile(lat, 99)),
            float(lat.max()),
        )


class Scheduler:
    """Run the servo, fast and slow loops of a controller on a clock.

    Parameters
    ----------
    controller : Controller
        Provides ``servo_tick``, ``fast_tick``, ``slow_tick`` and ``note_timing``.
    clock : Clock
        Virtual or wall clock.
    servo_hz, fast_hz : float
        Loop rates (Hz).
    slow_period : float
        Period of the slow loop (s).
    timing_every : int
        Fast cycles between two updates of the loop statistics in the snapshots.
    """

    def __init__(self, controller, clock: Clock, *, servo_hz, fast_hz, slow_period,
                 timing_every: int = 250):  # fmt: skip
        self.controller = controller
        self.clock = clock
        t0 = clock.now()
        self.loops = [
            Loop("servo", 1.0 / servo_hz, controller.servo_tick, t0),
            Loop("fast", 1.0 / fast_hz, controller.fast_tick, t0),
            Loop("slow", slow_period, controller.slow_tick, t0),
        ]
        for loop in self.loops:
            loop.window_start = t0
        self.timing_every = timing_every
        self._stop = False

    def rebase(self, t0: float) -> None:
        """Restart every loop's due times from ``t0`` (s), e.g. when a wall-clock thread
        starts some time after the scheduler was built; otherwise the first cycles would
        all count as late and overrun."""
        for loop in self.loops:
            if loop.t0 + loop.k * loop.period < t0:
                loop.t0, loop.k = t0, 0
                loop.window_start = t0

    def stop(self) -> None:
        """Ask :meth:`run_until` to return after the current cycle."""
        self._stop = True

    def run_until(self, t_end: float = math.inf) -> None:
        """Run every loop due before ``t_end`` (s), waiting on the clock between cycles."""
        clock = self.clock
        fast = self.loops[1]
        while not self._stop:
            loop = min(self.loops, key=lambda lp: lp.t0 + lp.k * lp.period)  # ties: list order
            due = loop.t0 + loop.k * loop.period
            if due > t_end:
                return
            clock.sleep_until(due)
            start = clock.now()
            loop.tick(start if start > due else due)
            end = clock.now()
            loop.cycles += 1
            loop.window_cycles += 1
            loop.lateness.append(max(start - due, 0.0))
            loop.last_overran = end > due + loop.period
            step = 1
            if loop.last_overran:  # skip the cycles it missed: the next one is due after `end`
                loop.overruns += 1
                step = math.floor((end - due) / loop.period) + 1
                loop.skipped += step - 1
            loop.k += step
            if end - loop.window_start >= 1.0:
                loop.rate_hz = loop.window_cycles / (end - loop.window_start)
                loop.window_start, loop.window_cycles = end, 0
            if loop is fast:
                if fast.cycles % self.timing_every == 0 or fast.last_overran:
                    self.controller.note_timing(self.timings(), fast.last_overran)
                elif fast.last_overran is False and self.controller._overruns_in_a_row:
                    self.controller.note_timing(self.controller.timing, False)

    def timings(self) -> tuple[LoopTiming, ...]:
        """Statistics of every loop."""
        return tuple(lp.timing() for lp in self.loops)
