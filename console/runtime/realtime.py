"""Operating-system settings for the thread that runs the wall-clock control loops.

On a loaded two-core machine a normal thread that sleeps until its next 1 kHz cycle is
woken milliseconds late (the other processes' time slices); a ``SCHED_FIFO`` thread is
woken within tens of µs, and spinning the last few tens of µs removes most of the rest
(the spin adapts to the wake-ups measured: :class:`console.runtime.clock.AdaptiveSpin`). The
cyclic garbage collector's pauses (up to milliseconds) are moved into the gaps between
cycles. Every setting is tried and reported; one the OS refuses is skipped.
"""

from __future__ import annotations

import ctypes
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
    timer_slack_ns : int or None
        Linux timer slack (ns, >= 1) of the loop thread: how late the kernel may wake its
        sleeps to group timers, 50 µs by default for a normal thread, none for a
        ``SCHED_FIFO`` one. Without ``SCHED_FIFO`` (e.g. a container without
        ``CAP_SYS_NICE``) 1 ns brings a 0.7 ms sleep's median wake-up lateness from ~98 to
        ~37 µs here (``benchmarks/bench_wakeup.py``); it needs no privilege. None keeps the
        kernel's.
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
    timer_slack_ns: int | None = 1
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
        slack = self.timer_slack_ns
        if slack is not None and (isinstance(slack, bool) or not isinstance(slack, int)
                                  or not 1 <= slack <= 10**9):  # fmt: skip
            raise ValueError(
                f"Expected `timer_slack_ns` to be an integer in 1..1e9 ns or None, got {slack!r}"
            )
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
        if not fifo and self.timer_slack_ns is not None:  # a SCHED_FIFO thread has none
            try:
                set_timer_slack(self.timer_slack_ns)
                got.append(f"timer slack {self.timer_slack_ns} ns")
            except OSError as exc:
                got.append(f"timer slack refused ({exc})")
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


_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30  # <linux/prctl.h>


def _prctl(option: int, value: int) -> int:
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        prctl = libc.prctl
    except (AttributeError, OSError) as exc:  # not Linux
        raise OSError(f"prctl is not available here: {exc}") from None
    prctl.restype = ctypes.c_int
    got = prctl(option, ctypes.c_ulong(value), ctypes.c_ulong(0), ctypes.c_ulong(0),
                ctypes.c_ulong(0))  # fmt: skip
    if got == -1:
        err = ctypes.get_errno()
        raise OSError(err, os.strerror(err))
    return got


def set_timer_slack(ns: int) -> None:
    """Set the calling thread's Linux timer slack (ns); OSError where refused or not Linux."""
    _prctl(_PR_SET_TIMERSLACK, ns)


def timer_slack() -> int:
    """The calling thread's Linux timer slack (ns); OSError where not available."""
    return _prctl(_PR_GET_TIMERSLACK, 0)
