"""Clocks read by every loop: a deterministic virtual clock and the monotonic wall clock.

Loops never call ``time`` themselves: they ask a :class:`Clock` for ``now()`` and wait with
``sleep_until()``. Under :class:`VirtualClock` waiting advances time instantly, so the same
loop code runs faster than real time, single-threaded and deterministically.
"""

from __future__ import annotations

import time
from typing import Protocol


class Clock(Protocol):
    """A monotonic source of time in seconds."""

    def now(self) -> float:
        """Current time (s) since the clock's epoch."""
        ...

    def sleep_until(self, t: float) -> None:
        """Return once ``now() >= t`` (at once if that is already so)."""
        ...


class VirtualClock:
    """Simulated time that only moves when told to (tests, scenarios, replay).

    Parameters
    ----------
    start : float
        Initial time (s).
    """

    def __init__(self, start: float = 0.0):
        if not start == start or start in (float("inf"), float("-inf")):
            raise ValueError(f"Expected `start` to be a finite time in s, got {start!r}")
        self._t = float(start)

    def now(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        """Move time forward by ``dt`` ≥ 0 seconds; returns the new time."""
        if not (dt >= 0.0) or dt == float("inf"):
            raise ValueError(f"Expected `dt` to be a finite duration >= 0 s, got {dt!r}")
        self._t += dt
        return self._t

    def sleep_until(self, t: float) -> None:
        if t > self._t:
            self._t = float(t)


class WallClock:
    """The monotonic wall clock (``time.perf_counter``), zeroed at construction.

    Parameters
    ----------
    spin_s : float
        Waits sleep until this long (s) before the due time, then spin on the clock: an
        OS sleep wakes up tens to hundreds of µs late, a spin within a few µs. The spin
        costs one core only for ``spin_s`` before each due time. 0 sleeps all the way.
    """

    def __init__(self, spin_s: float = 3e-4):
        if not (0.0 <= spin_s < 1.0):
            raise ValueError(f"Expected `spin_s` to be a duration in [0, 1) s, got {spin_s!r}")
        self.spin_s = float(spin_s)
        self._t0 = time.perf_counter()

    def now(self) -> float:
        return time.perf_counter() - self._t0

    @property
    def origin(self) -> float:
        """The ``time.perf_counter()`` value at this clock's zero (the same monotonic clock
        in every process of the machine)."""
        return self._t0

    def sleep_until(self, t: float, spin_s: float | None = None) -> None:
        """Sleep until ``t``; the last ``spin_s`` seconds (default the clock's setting) are
        spent spinning for precision."""
        spin = self.spin_s if spin_s is None else spin_s
        deadline = t + self._t0
        clock = time.perf_counter
        while True:
            remaining = deadline - clock()
            if remaining <= 0.0:
                return
            if remaining > spin:
                time.sleep(remaining - spin)
