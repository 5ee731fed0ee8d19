"""The safety latch: armed, held, e-stopped, faulted; and the e-stop's own lane.

States (:class:`SafetyState`):

* ``armed``: the planners move the arm (trajectories, jogs, avoidance);
* ``estopped``: the e-stop latched; the legs hold their measured lengths;
* ``faulted``: a fault latched (sensor, actuator, solver, loop); the arm holds;
* ``held``: re-armed (or faults reset) but not yet told to move: the arm still holds.

Transitions: e-stop → estopped (from anywhere); a fault → faulted unless e-stopped (the
fault is kept and shown either way); ``rearm`` (no fault latched) → held; ``reset_faults``
→ held (or still estopped); an explicit motion command accepted while held → armed.
Every motion command asks :meth:`SafetyLatch.refuse_motion` first, so nothing given
while e-stopped or faulted is ever acked ok, and nothing queued before the latch runs
after it: entering any holding state bumps :attr:`SafetyLatch.generation` (planning in
flight is dropped) and the task planner pauses.

The e-stop lane (:class:`EStopLane`) is two counters in memory that the requesting side
writes and the loop side reads: a request never waits behind a lock, a queue or another
command, and the servo and fast ticks read it before anything else.
"""

from __future__ import annotations

import enum
import threading
import time
from collections.abc import Callable

import numpy as np

from console.runtime.snapshot import Fault


class SafetyState(enum.Enum):
    ARMED = "armed"
    HELD = "held"
    ESTOPPED = "estopped"
    FAULTED = "faulted"


class EStopLane:
    """E-stop requests from any thread (or process) to the loop thread.

    ``buffer`` holds two int64 counters, requested and applied (a ``multiprocessing``
    ``RawArray('q', 2)`` to share them with a child process; default private memory).
    Requesters increment ``requested``; the loop thread, once the hold is applied, copies
    it to ``applied``. Aligned 8-byte stores are atomic on the platforms this runs on, and
    only one thread of one process ever writes each counter.
    """

    def __init__(self, buffer=None) -> None:
        self._c = np.zeros(2, dtype=np.int64) if buffer is None else np.frombuffer(buffer, np.int64)
        if self._c.shape != (2,):
            raise ValueError(f"Expected a buffer of 2 int64 counters, got {self._c.shape}")
        self._lock = threading.Lock()  # requesters of this process, one at a time
        self.requested_at: float | None = None  # perf_counter of the newest request

    @property
    def requested(self) -> int:
        return int(self._c[0])

    @property
    def applied(self) -> int:
        return int(self._c[1])

    def request(self) -> int:
        """Ask for an e-stop; returns the request's number (see :meth:`wait_applied`)."""
        with self._lock:
            self.requested_at = time.perf_counter()
            self._c[0] += 1
            return int(self._c[0])

    def pending(self) -> int:
        """The newest request not yet applied, or 0 (loop thread)."""
        r = int(self._c[0])
        return r if r != int(self._c[1]) else 0

    def mark_applied(self, seq: int) -> None:
        """The hold for requests up to ``seq`` is applied (loop thread)."""
        self._c[1] = seq

    def wait_applied(self, seq: int, timeout_s: float, poll_s: float = 2e-4) -> bool:
        """Wait (at most ``timeout_s``) until request ``seq`` is applied."""
        deadline = time.monotonic() + timeout_s
        while int(self._c[1]) < seq:
            if time.monotonic() >= deadline:
                return False
            time.sleep(poll_s)
        return True


class SafetyLatch:
    """The controller's safety state (loop thread only, but :meth:`request_estop`).

    Parameters
    ----------
    lane : EStopLane
        Where e-stop requests arrive.
    on_hold : callable
        Called (loop thread) when the arm starts holding: freeze the legs, pause.
    on_release : callable
        Called (loop thread) when a hold ends: re-plan from where the arm is.
    now : callable
        The controller time (s), for fault time stamps.
    """

    def __init__(
        self,
        lane: EStopLane,
        on_hold: Callable[[], None],
        on_release: Callable[[], None],
        now: Callable[[], float],
    ):
        self.lane = lane
        self._on_hold = on_hold
        self._on_release = on_release
        self._now = now
        self.estop = False
        self.faults: dict[tuple[str, str], Fault] = {}
        self._held = False  # any state but armed (e-stopped, faulted, or re-armed and waiting)
        self.generation = 0  # bumped whenever a hold starts or ends
        self.estops_applied = lane.applied  # the lane's requests applied so far
        self.on_estop: Callable[[], None] | None = None  # after a request is applied

    @property
    def state(self) -> SafetyState:
        if self.estop:
            return SafetyState.ESTOPPED
        if self.faults:
            return SafetyState.FAULTED
        return SafetyState.HELD if self._held else SafetyState.ARMED

    @property
    def holding(self) -> bool:
        """The arm is held (any state but armed)."""
        return self._held

    def poll_lane(self) -> bool:
        """Apply a pending e-stop request (first thing in every servo and fast tick)."""
        seq = self.lane.pending()
        if not seq:
            return False
        self.trip_estop()
        self.lane.mark_applied(seq)
        self.estops_applied = seq
        if self.on_estop is not None:
            self.on_estop()
        return True

    def trip_estop(self) -> None:
        self.estop = True
        self._hold()

    def latch(self, name: str, source: str, message: str, bays: tuple[int, ...] = ()) -> None:
        """Latch a fault (once per name and source) and hold the arm."""
        key = (name, source)
        if key not in self.faults:
            self.faults[key] = Fault(name, source, message, self._now(), bays)
            self._hold()

    def refuse_motion(self) -> str:
        """Why a motion command must be refused now ('' when it may run)."""
        if self.estop:
            return "the e-stop is latched: re-arm first (rearm), then command motion again"
        if self.faults:
            names = ", ".join(sorted({f.name for f in self.faults.values()}))
            return f"faults are latched ({names}): reset them (reset_faults), then re-arm"
        return ""

    def release(self) -> bool:
        """An explicit motion command was accepted: a re-armed arm may move again.
        True if this ended a hold."""
        if self._held and not self.estop and not self.faults:
            self._held = False
            self.generation += 1
            self._on_release()
            return True
        return False

    def rearm(self) -> str:
        """Clear the e-stop; the arm stays held until a motion command. '' or why not."""
        if self.faults:
            return "faults are latched: reset them first (reset_faults)"
        self.estop = False
        return ""

    def reset_faults(self) -> None:
        """Clear every fault; the arm stays held (still e-stopped if it was)."""
        self.faults.clear()

    def _hold(self) -> None:
        """Start holding (once: a second reason while held changes nothing)."""
        if not self._held:
            self._held = True
            self.generation += 1
            self._on_hold()
