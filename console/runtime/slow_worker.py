"""The slow loop's planning (modal IK and FSM) on a thread of its own (wall clock).

The paper's testbed ran the FSM and the PSM on different processors (§4.1). Here the
three loops share one thread on the wall clock, so a slow tick (IK, the FSM step, the
null-space redistribution: milliseconds) used to make the next fast cycles late by as
much. With a :class:`SlowWorker` the slow tick only gathers the FSM's inputs (the loop
thread) and hands them over; the planning runs here, at normal priority, while the
real-time loop thread keeps its cycles (it takes the interpreter lock back within the
process's switch interval, see :class:`console.runtime.realtime.RealtimeSettings`); the
next fast cycle after it is done applies the result. One job at a time: a slow tick that
finds the worker busy is skipped.

The virtual clock never uses it: there the slow tick plans in place, deterministically.
"""

from __future__ import annotations

import os
import threading
from collections.abc import Callable


class SlowWorker:
    """Runs ``plan(job)`` for one job at a time on a daemon thread.

    Parameters
    ----------
    plan : callable
        ``plan(job) -> result``; it must read nothing the loop thread changes.
    name : str
        The thread's name.
    """

    def __init__(self, plan: Callable[[object], object], name: str = "slow-planning"):
        self._plan = plan
        self._cv = threading.Condition()
        self._job = None
        self._result = None
        self._error: BaseException | None = None
        self._busy = False
        self._stop = False
        self.skipped = 0  # slow ticks that found the worker busy (counted by the controller)
        self._thread = threading.Thread(target=self._run, name=name, daemon=True)
        self._thread.start()

    @property
    def busy(self) -> bool:
        """A job is being planned, or its result has not been taken yet."""
        return self._busy

    def submit(self, job) -> bool:
        """Hand ``job`` over; False (refused) while busy or stopped."""
        with self._cv:
            if self._busy or self._stop:
                return False
            self._busy, self._job = True, job
            self._cv.notify()
        return True

    def take(self):
        """The finished job's result, once, or None. Re-raises what ``plan`` raised."""
        if not self._busy or (self._result is None and self._error is None):
            return None
        with self._cv:
            result, error = self._result, self._error
            if result is None and error is None:
                return None
            self._result = self._error = None
            self._busy = False
        if error is not None:
            raise error
        return result

    def stop(self) -> None:
        """End the thread (after the job in hand, if any)."""
        with self._cv:
            self._stop = True
            self._cv.notify()
        self._thread.join(timeout=5.0)

    def _run(self) -> None:
        try:  # plan at normal priority: the real-time loop thread preempts it
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        except (AttributeError, OSError):
            pass
        while True:
            with self._cv:
                while self._job is None and not self._stop:
                    self._cv.wait()
                if self._stop:
                    return
                job, self._job = self._job, None
            try:
                result = self._plan(job)
            except BaseException as exc:  # handed to the loop thread, which reports it
                with self._cv:
                    self._error = exc
                continue
            with self._cv:
                self._result = result
