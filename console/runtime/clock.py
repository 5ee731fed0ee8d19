"""Clocks read by every loop: a deterministic virtual clock and the monotonic wall clock.

Loops never call ``time`` themselves: they ask a :class:`Clock` for ``now()`` and wait with
``sleep_until()``. Under :class:`VirtualClock` waiting advances time instantly, so the same
loop code runs faster than real time, single-threaded and deterministically.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol


class Clock(Protocol):
    """A monotonic source of time in seconds."""

    def now(self) -> float:
        """Current time (s) since the clock's epoch."""
        ...

    def sleep_until(self, t: float, spin_s: float | None = None) -> None:
        """Return once ``now() >= t`` (at once if that is already so); a wall clock may
        spin the last ``spin_s`` seconds (None: its own setting)."""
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

    def sleep_until(self, t: float, spin_s: float | None = None) -> None:
        if t > self._t:
            self._t = float(t)


@dataclass(frozen=True)
class AdaptiveSpin:
    """How a :class:`WallClock` sizes its spin from how late its own sleeps wake up.

    A wait sleeps until ``spin`` before the due time, then spins on the clock. Each sleep's
    *wake-up lateness* (when it returned − when it was asked to) is kept; the spin is

        spin = min(max(q + margin_s, min_s), max_s)

    where ``q`` is the ``quantile`` of the last ``window`` samples (the smallest sample
    that at least that fraction of them do not exceed), recomputed every ``update_every``
    samples at the start of a wait that sleeps (its cost comes out of the sleep). Until the
    first update the spin is ``max_s``. A thread woken promptly (``SCHED_FIFO`` on a quiet
    machine: tens of µs) spins little; under load the spin grows to ``max_s``, the cost of
    a fixed spin of that length.

    Attributes
    ----------
    quantile : float
        Fraction in (0, 1] of the kept wake-ups the spin covers (with the margin). The
        default 0.99: on a quiet machine the p90 (≈ 63 µs) left the fast loop's p99
        lateness at 2.0x a fixed 0.3 ms spin's (197 vs 97 µs); the p99 (≈ 110 µs) keeps
        it at 1.02x for ~4 % of a core more (``benchmarks/bench_idle.py``).
    margin_s : float
        Added to that quantile (s), >= 0.
    min_s, max_s : float
        Bounds of the spin (s), 0 <= min_s <= max_s < 1.
    window : int
        Wake-up lateness samples kept (the newest), >= 1.
    update_every : int
        Samples between two updates of the spin, >= 1.
    """

    quantile: float = 0.99
    margin_s: float = 2e-5
    min_s: float = 0.0
    max_s: float = 3e-4
    window: int = 500
    update_every: int = 50

    def __post_init__(self):
        if not 0.0 < self.quantile <= 1.0:
            raise ValueError(f"Expected `quantile` in (0, 1], got {self.quantile!r}")
        if not 0.0 <= self.margin_s < 1.0:
            raise ValueError(f"Expected `margin_s` in [0, 1) s, got {self.margin_s!r}")
        if not 0.0 <= self.max_s < 1.0:
            raise ValueError(f"Expected `max_s` in [0, 1) s, got {self.max_s!r}")
        if not 0.0 <= self.min_s <= self.max_s:
            raise ValueError(
                f"Expected `min_s` in [0, max_s = {self.max_s!r}] s, got {self.min_s!r}"
            )
        for name in ("window", "update_every"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise ValueError(f"Expected `{name}` to be an integer >= 1, got {value!r}")

    def describe(self) -> str:
        """One line for a log: the rule in µs."""
        return (
            f"adaptive spin: p{self.quantile * 100:g} of wake-up lateness + "
            f"{self.margin_s * 1e6:g} µs, within {self.min_s * 1e6:g}-{self.max_s * 1e6:g} µs"
        )


class WakeLatency:
    """The newest wake-up lateness samples of one clock and the spin they call for.

    Parameters
    ----------
    rule : AdaptiveSpin
        Window, quantile, margin and bounds.
    """

    def __init__(self, rule: AdaptiveSpin):
        self.rule = rule
        self.spin_s = rule.max_s  # until the first update
        self._kept: list[float] = []
        self._next = 0  # where the next sample goes once the window is full
        self._since_update = 0
        self.samples = 0  # samples seen in all

    @property
    def pending(self) -> bool:
        """True when ``update_every`` samples have come in since the last update."""
        return self._since_update >= self.rule.update_every

    def add(self, late_s: float) -> None:
        """Keep one wake-up lateness (s; negative if a sleep returned early)."""
        kept = self._kept
        if len(kept) < self.rule.window:
            kept.append(late_s)
        else:
            kept[self._next] = late_s
            self._next = (self._next + 1) % self.rule.window
        self._since_update += 1
        self.samples += 1

    def quantile(self, q: float | None = None) -> float:
        """The ``q`` quantile (default the rule's) of the kept samples (s): the smallest
        sample that at least a fraction ``q`` of them do not exceed; 0 with no samples."""
        q = self.rule.quantile if q is None else q
        if not 0.0 < q <= 1.0:
            raise ValueError(f"Expected `q` in (0, 1], got {q!r}")
        kept = sorted(self._kept)
        if not kept:
            return 0.0
        return kept[max(math.ceil(q * len(kept)) - 1, 0)]

    def update(self) -> float:
        """Recompute the spin from the kept samples; returns it (s)."""
        rule = self.rule
        self._since_update = 0
        self.spin_s = min(max(self.quantile() + rule.margin_s, rule.min_s), rule.max_s)
        return self.spin_s


def check_spin(spin_s: float | AdaptiveSpin) -> float | AdaptiveSpin:
    """``spin_s`` if it is an :class:`AdaptiveSpin`, as a float if it is a duration in
    [0, 1) s; otherwise a ValueError saying what is expected."""
    if isinstance(spin_s, AdaptiveSpin):
        return spin_s
    if isinstance(spin_s, int | float) and not isinstance(spin_s, bool) and 0.0 <= spin_s < 1.0:
        return float(spin_s)
    raise ValueError(
        f"Expected `spin_s` to be a duration in [0, 1) s or an AdaptiveSpin, got {spin_s!r}"
    )


#: The spin of the waits before due times unless told otherwise.
DEFAULT_SPIN = AdaptiveSpin()


class WallClock:
    """The monotonic wall clock (``time.perf_counter``), zeroed at construction.

    A wait sleeps until shortly before the due time, then spins on the clock: an OS sleep
    wakes up tens to hundreds of µs late, a spin within a few µs, but a spin costs a core
    for as long as it lasts. (CPython's ``time.sleep`` already sleeps to an absolute
    deadline, ``clock_nanosleep(TIMER_ABSTIME)`` on Linux.)

    Parameters
    ----------
    spin_s : float or AdaptiveSpin
        A float: every wait spins the last ``spin_s`` seconds, in [0, 1) (0 sleeps all the
        way). An :class:`AdaptiveSpin` (the default, :data:`DEFAULT_SPIN`): the spin
        follows how late this clock's sleeps wake up, within the rule's bounds.
    time_fn : callable
        The monotonic time source (s); ``time.perf_counter`` (tests inject a fake).
    sleep_fn : callable
        Sleeps a duration (s); ``time.sleep`` (tests inject a fake).

    Attributes
    ----------
    spin_s : float
        The spin in force (s): fixed, or the adaptive rule's latest.
    adaptive : bool
        True for an :class:`AdaptiveSpin`.
    wake_latency : WakeLatency
        The newest wake-up lateness samples of the sleeps (kept for a fixed spin too, in
        a window of :data:`DEFAULT_SPIN`'s size, for the statistics).
    waits, spun_s : int, float
        Waits that had to wait, and the time they spent spinning in all (s).
    """

    def __init__(
        self,
        spin_s: float | AdaptiveSpin = DEFAULT_SPIN,
        *,
        time_fn: Callable[[], float] = time.perf_counter,
        sleep_fn: Callable[[float], None] = time.sleep,
    ):
        spin_s = check_spin(spin_s)
        self.adaptive = isinstance(spin_s, AdaptiveSpin)
        self.wake_latency = WakeLatency(spin_s if self.adaptive else DEFAULT_SPIN)
        self.spin_s = self.wake_latency.spin_s if self.adaptive else spin_s
        self._time = time_fn
        self._sleep = sleep_fn
        self.waits = 0
        self.spun_s = 0.0
        self._t0 = time_fn()

    @property
    def spin(self) -> float | AdaptiveSpin:
        """What was asked for: the fixed spin (s) or the adaptive rule."""
        return self.wake_latency.rule if self.adaptive else self.spin_s

    def now(self) -> float:
        return self._time() - self._t0

    @property
    def origin(self) -> float:
        """The ``time.perf_counter()`` value at this clock's zero (the same monotonic clock
        in every process of the machine)."""
        return self._t0

    def sleep_until(self, t: float, spin_s: float | None = None) -> None:
        """Sleep until ``t``, then spin the last ``spin_s`` seconds (default the clock's
        spin in force) for precision. With an adaptive spin, each sleep's wake-up lateness
        is kept and the spin updated (see :class:`AdaptiveSpin`)."""
        clock = self._time
        deadline = t + self._t0
        now = clock()
        remaining = deadline - now
        if remaining <= 0.0:
            return
        self.waits += 1
        wake = self.wake_latency
        if self.adaptive and wake.pending and remaining > self.spin_s:
            self.spin_s = wake.update()
            now = clock()
            remaining = deadline - now
        spin = self.spin_s if spin_s is None else spin_s
        while remaining > spin:
            asked = deadline - spin
            self._sleep(remaining - spin)
            now = clock()
            wake.add(now - asked)
            remaining = deadline - now
        if remaining > 0.0:
            t = now
            while t < deadline:
                t = clock()
            self.spun_s += t - now
