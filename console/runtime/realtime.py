"""Operating-system settings for the thread that runs the wall-clock control loops.

On a loaded two-core machine a normal thread that sleeps until its next 1 kHz cycle is
woken milliseconds late (the other processes' time slices); a ``SCHED_FIFO`` thread is
woken within tens of µs, and spinning the last few tens of µs removes most of the rest
(the spin adapts to the wake-ups measured: :class:`console.runtime.clock.AdaptiveSpin`). The
cyclic garbage collector's pauses (up to milliseconds) are moved into the gaps between
cycles. Every setting is tried and reported; one the OS refuses is skipped.
"""

from __future__ import annotations

import gc
import os
import sys
import threading
from dataclasses import dataclass

from console.runtime.clock import DEFAULT_SPIN, AdaptiveSpin, check_spin

#: The spin (s) the loops used before the adaptive spin: a fixed 0.3 ms before every due
#: time, about a quarter of a core at 1 kHz. ``RealtimeSettings(spin_s=FIXED_SPIN_S)``
#: selects it (the baseline of ``benchmarks/bench_idle.py``).
FIXED_SPIN_S = 3e-4


@dataclass(frozen=True)
class RealtimeSettings:
    """How the control-loop thread asks the OS for timely wake-ups.

    Attributes
    ----------
    priority : int or None
        ``SCHED_FIFO`` priority (1-99) of the loop thread; None keeps the normal policy.
        The kernel's real-time throttling (95 % of each second by default) still leaves
        the rest of the machine some time if the loops ever spin away.
    nice : int or None
        Niceness tried for the loop thread when ``SCHED_FIFO`` is refused (or unset).
    cpu : int or None
        Pin the loop thread to this CPU; None lets the OS choose.
    spin_s : float or AdaptiveSpin
        How long waits spin before a due time (see ``WallClock``): a fixed duration (s) in
        [0, 1), e.g. :data:`FIXED_SPIN_S`, or (default) an :class:`AdaptiveSpin` that
        spins about as long as the thread's sleeps are seen to wake late, at most 0.3 ms.
    servo_spin_s : float or None
        The spin (s) of a wait for a servo cycle no fast cycle shares (every other servo
        cycle); default 0: those sleep all the way (the servo tolerates the wake-up
        lateness), which halves an idle console's spinning. None: as ``spin_s``.
    switch_interval_s : float or None
        ``sys.setswitchinterval`` of the process: how long the loop thread may wait for
        the interpreter lock held by another thread (command handling) before it is
        forced to switch (Python's default is 5 ms).
    collect_garbage_when_idle : bool
        Freeze the objects built at start, disable the automatic cyclic collector and
        collect in the gaps between cycles instead (generation 0 every
        ``gc_young_every_s``, 1 every ``gc_middle_every_s``, all every ``gc_full_every_s``).
    gc_young_every_s, gc_middle_every_s, gc_full_every_s : float
        Periods (s) of those collections.
    """

    priority: int | None = 10
    nice: int | None = -10
    cpu: int | None = None
    spin_s: float | AdaptiveSpin = DEFAULT_SPIN
    servo_spin_s: float | None = 0.0
    switch_interval_s: float | None = 1e-4
    collect_garbage_when_idle: bool = True
    gc_young_every_s: float = 0.05
    gc_middle_every_s: float = 1.0
    gc_full_every_s: float = 60.0

    def __post_init__(self):
        if self.priority is not None and not 1 <= self.priority <= 99:
            raise ValueError(f"Expected `priority` in 1..99 or None, got {self.priority!r}")
        check_spin(self.spin_s)
        if self.servo_spin_s is not None:
            check_spin(self.servo_spin_s)

    def apply_to_current_thread(self) -> str:
        """Apply the settings to the calling thread (and the process's switch interval);
        returns what was obtained, for a log line."""
        got = []
        if self.switch_interval_s is not None:
            sys.setswitchinterval(self.switch_interval_s)
            got.append(f"switch interval {self.switch_interval_s * 1e6:g} µs")
        if self.cpu is not None:
            try:
                os.sched_setaffinity(0, {self.cpu})
                got.append(f"pinned to CPU {self.cpu}")
            except (AttributeError, OSError, ValueError) as exc:
                got.append(f"CPU pinning refused ({exc})")
        fifo = False
        if self.priority is not None:
            try:
                os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(self.priority))
                fifo = True
                got.append(f"SCHED_FIFO priority {self.priority}")
            except (AttributeError, OSError) as exc:
                got.append(f"SCHED_FIFO refused ({exc})")
        if not fifo and self.nice is not None:
            try:
                os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
                got.append(f"nice {self.nice}")
            except (AttributeError, OSError) as exc:
                got.append(f"nice {self.nice} refused ({exc})")
        spin = self.spin_s
        got.append(spin.describe() if isinstance(spin, AdaptiveSpin) else f"spin {spin * 1e6:g} µs")
        return ", ".join(got)

    def idle_collections(self) -> list[tuple[object, float]]:
        """Freeze what exists, disable the automatic collector; the (job, period s) list
        of collections for the scheduler's idle time. Empty when not configured."""
        if not self.collect_garbage_when_idle:
            return []
        gc.collect()
        gc.freeze()
        gc.disable()
        return [
            (lambda: gc.collect(0), self.gc_young_every_s),
            (lambda: gc.collect(1), self.gc_middle_every_s),
            (lambda: gc.collect(2), self.gc_full_every_s),
        ]
