"""The control service: a controller and its scheduler on a clock, behind a thread-safe API.

On the wall clock the three loops run in one dedicated thread (the paper's real-time
computer), apart from the server's event loop, and the slow loop's planning on a thread of
its own (:mod:`console.runtime.slow_worker`); the server only reads snapshots and
submits commands. On a virtual clock nothing runs by itself: :meth:`LiveService.advance`
steps the loops, deterministically, for tests and headless runs.
"""

from __future__ import annotations

import gc
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import replace

from console.runtime import commands as c
from console.runtime.clock import Clock, VirtualClock, WallClock
from console.runtime.controller import Controller, ControllerConfig
from console.runtime.realtime import RealtimeSettings
from console.runtime.safety import EStopLane
from console.runtime.scheduler import Scheduler
from console.runtime.servo_process import ServoProcess
from console.runtime.slow_worker import SlowWorker
from console.runtime.snapshot import Snapshot

APPLY_WAIT_S = 0.5  # longest submit() waits for the loop to handle a command (s)
STALL_S = 1.0  # a running loop whose fast-cycle count has not moved for this long is stalled (s)
#: Faults that only a restart clears (health answers 503 while one is latched).
RESTART_FAULTS = frozenset({"loop_crashed", "servo_stopped"})


class _NoScenarios:
    def names(self) -> list[str]:
        return []

    def config(self, name: str):
        raise ValueError(f"no scenario {name!r}: this service loads none")


NO_SCENARIOS = _NoScenarios()


class LiveService:
    """Implements :class:`console.runtime.service.ControlService`.

    Parameters
    ----------
    config : ControllerConfig, optional
        Controller configuration; default the testbed in an empty world.
    clock : Clock, optional
        Default a :class:`WallClock` (loops in a thread after :meth:`start`).
    scenarios : ScenarioSource, optional
        What ``load_scenario`` may load: ``names()`` and ``config(name)`` (a
        ``ControllerConfig``, or ValueError saying why not), e.g.
        :class:`console.headless.library.ScenarioLibrary`; default none.
    realtime : RealtimeSettings, optional
        OS settings for the wall-clock loop thread (real-time priority, garbage collection
        in idle time); default none (a normal thread, start-up objects frozen).
    servo_process : bool
        Wall clock: run the actuator servo in a process of its own
        (:mod:`console.runtime.servo_process`, the paper's servo processor) instead of
        between the stages of the fast and slow ticks. Ignored on a virtual clock.
    slow_thread : bool
        Wall clock: plan the slow loop (IK, FSM) on a thread of its own
        (:mod:`console.runtime.slow_worker`), so that a slow tick never holds up the fast
        loop. Ignored on a virtual clock.
    estop_buffer : buffer, optional
        Memory of the e-stop lane's two counters (shared with a parent process that
        requests e-stops directly, see :class:`~console.runtime.process.ProcessService`).
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        clock: Clock | None = None,
        *,
        scenarios=None,
        realtime: RealtimeSettings | None = None,
        servo_process: bool = False,
        slow_thread: bool = True,
        estop_buffer=None,
    ):
        self.lane = EStopLane(estop_buffer)
        self.estop_hook = None  # called (loop thread) once an e-stop request is applied
        self.realtime = realtime
        self.servo_process = bool(servo_process)
        self.slow_thread = bool(slow_thread)
        self._servo: ServoProcess | None = None
        self._servo_axes = None  # the axes a stopped servo process handed back
        if clock is None:
            clock = WallClock() if realtime is None else WallClock(spin_s=realtime.spin_s)
        self.clock = clock
        self.scenarios = NO_SCENARIOS if scenarios is None else scenarios
        self.idle_jobs: list[tuple[Callable[[], None], float]] = []  # (job, period s)
        self.realtime_status = ""
        self.crashed = ""  # why the loop thread ended, if a tick raised
        self.apply_wait_s = APPLY_WAIT_S
        self._lock = threading.RLock()
        self._thread: threading.Thread | None = None
        self._seen = (-1, 0.0)  # (fast cycle, monotonic time it was first seen): stalls
        self._install(ControllerConfig.testbed() if config is None else config)

    def _install(self, config: ControllerConfig) -> None:
        controller = Controller(config, t0=self.clock.now(), lane=self.lane)
        controller.latch.on_estop = self._estop_applied
        self._stop_servo()
        servo_spin = 0.0 if self.realtime is None else self.realtime.servo_spin_s
        scheduler = Scheduler(
            controller, self.clock, servo_hz=config.servo_hz, fast_hz=config.fast_hz,
            slow_period=config.sonar_interval_s, servo_spin_s=servo_spin,
        )  # fmt: skip
        self.controller, self.scheduler = controller, scheduler
        if self.servo_process and isinstance(self.clock, WallClock):
            self._start_servo(controller.testbed.axes)
        elif scheduler.wall:
            controller.set_stage_hook(scheduler.run_servo_if_due)

    # -- ControlService -----------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        return self.controller.snapshot()

    def submit(self, command: c.Command) -> c.Reply:
        """Check and apply ``command``; the reply says accepted or why not.

        The pure part of the check (via points' reachability) runs here; the rest, and the
        apply, run in the loop thread (at the next fast cycle), so the reply comes once the
        command took effect and a snapshot read after it shows it (waiting at most
        ``apply_wait_s``: a command the loops do not take by then is withdrawn and refused).
        While no loop runs (virtual clock, or not started) it is handled at once. An e-stop
        takes its own lane: it never waits behind another command.
        """
        t = self.clock.now()
        if self.crashed:
            why = f"the control loops have stopped ({self.crashed}); restart the console"
            return c.Reply.refused(command, why, t)
        if isinstance(command, c.EStop):
            return self._estop(command, t)
        if isinstance(command, c.LoadScenario):
            return self._load(command)
        controller = self.controller
        why, command = controller.prepare(command)
        if why:
            return c.Reply.refused(command, why, t)
        if not self.running:
            with self._lock:
                if not self.running:
                    return controller.apply_now(command, t)
        pending = controller.enqueue(command, t)
        if pending.done.wait(self.apply_wait_s) or (
            not controller.cancel(pending) and pending.done.wait(self.apply_wait_s)
        ):
            return pending.reply
        why = (f"not handled within {self.apply_wait_s:g} s: the control loops are not "
               "cycling; nothing was changed")  # fmt: skip
        return c.Reply.refused(command, why, t)

    def _estop_applied(self) -> None:
        hook = self.estop_hook
        if hook is not None:
            hook()

    def _estop(self, command: c.EStop, t: float) -> c.Reply:
        seq = self.lane.request()
        if not self.running:
            with self._lock:
                if not self.running:
                    self.controller.latch.poll_lane()
        if self.lane.wait_applied(seq, self.apply_wait_s):
            return c.Reply.accepted(command, t, "e-stop latched: the arm holds; re-arm to move")
        why = (f"e-stop requested but not confirmed by the control loops within "
               f"{self.apply_wait_s:g} s; it latches as soon as they run")  # fmt: skip
        return c.Reply.refused(command, why, t)

    def fresh_snapshot(self, timeout_s: float = 0.0) -> Snapshot:
        """As :meth:`snapshot`: in one process a snapshot read after a reply shows it."""
        return self.controller.snapshot()

    def health(self) -> dict:
        """Whether the control loops are alive and cycling: ``status`` ok or unhealthy,
        the ``reasons`` when unhealthy, and what the newest frame says."""
        frame = self.controller.frame
        reasons = []
        if self.crashed:
            reasons.append(f"the control loops stopped: {self.crashed}; restart the console")
        elif isinstance(self.clock, WallClock) and self._thread is not None:
            if not self.running:
                reasons.append("the control loop thread is not running")
            else:
                now = time.monotonic()
                cycle, since = self._seen
                if frame.cycle != cycle:
                    self._seen = (frame.cycle, now)
                elif now - since > STALL_S:
                    reasons.append(
                        f"the control loops are stalled: fast cycle {cycle} has not advanced "
                        f"for {now - since:.1f} s"
                    )
        reasons += [
            f.message for f in frame.faults if f.name in RESTART_FAULTS and not self.crashed
        ]
        return _health(reasons, frame.cycle, frame.t, frame.safety, frame.faults)

    @property
    def running(self) -> bool:
        """True while the wall-clock loop thread runs."""
        thread = self._thread
        return thread is not None and thread.is_alive()

    def scenario_names(self) -> list[str]:
        return self.scenarios.names()

    def start(self) -> None:
        if isinstance(self.clock, VirtualClock):
            return
        with self._lock:
            if self._thread is None or not self._thread.is_alive():
                if self.controller.servo_remote and self._servo is None:
                    if self._servo_axes is None:
                        raise RuntimeError(
                            "the servo process did not hand its axes back "
                            "when it stopped; load a scenario to restart"
                        )
                    self._start_servo(self._servo_axes)
                if self.slow_thread:
                    self.controller.attach_slow_worker(SlowWorker)
                self._thread = threading.Thread(target=self._run, name="control-loops", daemon=True)
                self._thread.start()

    def stop(self) -> None:
        with self._lock:
            thread, self._thread = self._thread, None
        self.scheduler.stop()
        if thread is not None:
            thread.join(timeout=5.0)
        self._stop_servo()
        worker = self.controller.detach_slow_worker()
        if worker is not None:
            worker.stop()

    def _stop_servo(self) -> None:
        servo, self._servo = self._servo, None
        if servo is not None:
            self._servo_axes = servo.stop()

    def _start_servo(self, axes) -> None:
        controller = self.controller
        self._servo = ServoProcess(axes, 1.0 / controller.config.servo_hz, self.clock.origin,
                                   self.realtime)  # fmt: skip
        controller.use_remote_servo(self._servo.axes)
        self.scheduler.servo_timing = self._servo.timing

    # -- helpers ------------------------------------------------------------------------
    def advance(self, duration: float) -> Snapshot:
        """Virtual clock only: run the loops for ``duration`` seconds; the newest snapshot."""
        if not isinstance(self.clock, VirtualClock):
            raise RuntimeError("advance() needs a VirtualClock; the wall clock runs by itself")
        self.scheduler.run_until(self.clock.now() + duration)
        return self.snapshot()

    def _run(self) -> None:
        scheduler = self.scheduler
        if self.realtime is not None:
            status = self.realtime.apply_to_current_thread()
            servo = self._servo
            if servo is not None:
                status += f"; servo process: {servo.status() or 'normal thread'}"
            self.realtime_status = status
            for job, every in self.realtime.idle_collections():
                scheduler.add_idle(job, every)
        else:
            # Objects built so far (modules, caches, the controller) never need collecting:
            # freezing them keeps the cyclic collector's pauses out of the real-time loops.
            gc.collect()
            gc.freeze()
        for job, every in self.idle_jobs:
            scheduler.add_idle(job, every)
        scheduler.rebase(self.clock.now())
        try:
            while scheduler is self.scheduler and not scheduler.stopped:
                scheduler.run_until()
        except Exception as exc:  # a bug in a tick: say so, hold, refuse what follows
            why = f"{type(exc).__name__}: {exc}"
            traceback.print_exc()
            try:
                self.controller.halt(
                    "loop_crashed",
                    f"the control loops stopped after an internal error ({why}); "
                    "the arm holds where it is; restart the console",
                )
            finally:  # set once the snapshot shows the fault
                self.crashed = why

    def _load(self, command: c.LoadScenario) -> c.Reply:
        t = self.clock.now()
        safety = self.controller.frame.safety
        if safety in ("estopped", "faulted"):
            why = ("the e-stop is latched: re-arm before loading a scenario" if safety == "estopped"
                   else "faults are latched: reset them before loading a scenario")  # fmt: skip
            return c.Reply.refused(command, why, t)
        try:
            config = self.scenarios.config(command.name)
        except ValueError as exc:
            return c.Reply.refused(command, str(exc), t)
        # The scenario's times count from its load: its obstacles come in as it says.
        config = replace(config, world=config.world.delayed(self.clock.now()))
        with self._lock:
            running = self._thread is not None
            self.stop()
            self._install(config)
            if running:
                self.start()
        return c.Reply.accepted(command, t, f"scenario {command.name!r} loaded")


def _health(reasons: list[str], cycle: int, t: float, safety: str, faults) -> dict:
    return {
        "status": "unhealthy" if reasons else "ok",
        "reasons": reasons,
        "cycle": cycle,
        "t": t,
        "safety": safety,
        "faults": [f"{f.name} ({f.source})" for f in faults],
    }
