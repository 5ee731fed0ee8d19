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
from pathlib import Path

from console.protocol import Ack, Command, LoadScenario
from console.runtime.clock import Clock, VirtualClock, WallClock
from console.runtime.controller import Controller, ControllerConfig
from console.runtime.realtime import RealtimeSettings
from console.runtime.scenario import SCENARIO_DIR, ScenarioError, load_scenario, scenario_names
from console.runtime.scenario_build import controller_config
from console.runtime.scheduler import Scheduler
from console.runtime.servo_process import ServoProcess
from console.runtime.slow_worker import SlowWorker
from console.runtime.snapshot import Snapshot

APPLY_WAIT_S = 0.5  # longest submit() waits for the loop to apply an accepted command (s)
APPLY_POLL_S = 2e-4  # how often it looks (s)


class LiveService:
    """Implements :class:`console.runtime.service.ControlService`.

    Parameters
    ----------
    config : ControllerConfig, optional
        Controller configuration; default the testbed in an empty world.
    clock : Clock, optional
        Default a :class:`WallClock` (loops in a thread after :meth:`start`).
    scenario_dir : Path
        Where ``load_scenario`` looks for ``NAME.toml``.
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
    """

    def __init__(
        self,
        config: ControllerConfig | None = None,
        clock: Clock | None = None,
        *,
        scenario_dir: Path = SCENARIO_DIR,
        realtime: RealtimeSettings | None = None,
        servo_process: bool = False,
        slow_thread: bool = True,
    ):
        self.realtime = realtime
        self.servo_process = bool(servo_process)
        self.slow_thread = bool(slow_thread)
        self._servo: ServoProcess | None = None
        self._servo_axes = None  # the axes a stopped servo process handed back
        if clock is None:
            clock = WallClock() if realtime is None else WallClock(spin_s=realtime.spin_s)
        self.clock = clock
        self.scenario_dir = Path(scenario_dir)
        self.idle_jobs: list[tuple[Callable[[], None], float]] = []  # (job, period s)
        self.realtime_status = ""
        self.crashed = ""  # why the loop thread ended, if a tick raised
        self.apply_wait_s = APPLY_WAIT_S
        self._lock = threading.Lock()
        self._submit_lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._install(ControllerConfig.testbed() if config is None else config)

    def _install(self, config: ControllerConfig) -> None:
        controller = Controller(config, t0=self.clock.now())
        self._stop_servo()
        scheduler = Scheduler(
            controller, self.clock, servo_hz=config.servo_hz, fast_hz=config.fast_hz,
            slow_period=config.sonar_interval_s,
        )  # fmt: skip
        self.controller, self.scheduler = controller, scheduler
        if self.servo_process and isinstance(self.clock, WallClock):
            self._start_servo(controller.testbed.axes)
        elif scheduler.wall:
            controller.between_stages = scheduler.run_servo_if_due

    # -- ControlService -----------------------------------------------------------------
    def snapshot(self) -> Snapshot:
        return self.controller.snapshot()

    def submit(self, command: Command) -> Ack:
        """Check and queue ``command``; while the loops run, return once it is applied.

        An accepted command's ack comes after the fast cycle that applied it, so a snapshot
        read after the ack shows it (waiting at most ``apply_wait_s``: a loop that has
        stopped never blocks a caller). Refused commands and virtual clocks never wait.
        """
        ack, seq = self.queue(command)
        if seq is not None and self.running:
            self.wait_applied(seq)
        return ack

    def wait_applied(self, seq: int) -> bool:
        """Wait (at most ``apply_wait_s``) until the loop has applied command ``seq`` of
        the current controller; True if it has."""
        controller = self.controller
        deadline = time.monotonic() + self.apply_wait_s
        while controller.applied < seq and time.monotonic() < deadline:
            time.sleep(APPLY_POLL_S)
        return controller.applied >= seq

    def fresh_snapshot(self, timeout_s: float = 0.0) -> Snapshot:
        """As :meth:`snapshot`: in one process a snapshot read after an ack shows it."""
        return self.controller.snapshot()

    def queue(self, command: Command) -> tuple[Ack, int | None]:
        """Check and queue ``command`` without waiting: its Ack, and for an accepted
        command its sequence number (a snapshot with ``applied >= seq`` shows it; None for
        a refused command or a scenario load)."""
        if self.crashed:
            message = f"the control loops have stopped ({self.crashed}); restart the console"
            return Ack(id=command.id, command=command.type, ok=False, message=message,
                       t=self.clock.now()), None  # fmt: skip
        if isinstance(command, LoadScenario):
            return self._load(command), None
        controller = self.controller
        with self._submit_lock:
            ack = controller.submit(command, now=self.clock.now())
            seq = controller.queued
        return ack, (seq if ack.ok else None)

    @property
    def running(self) -> bool:
        """True while the wall-clock loop thread runs."""
        thread = self._thread
        return thread is not None and thread.is_alive()

    def scenario_names(self) -> list[str]:
        return scenario_names(self.scenario_dir)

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
                controller = self.controller
                if self.slow_thread and controller.slow_worker is None:
                    controller.slow_worker = SlowWorker(controller._plan_slow)
                self._thread = threading.Thread(target=self._run, name="control-loops", daemon=True)
                self._thread.start()

    def stop(self) -> None:
        with self._lock:
            thread, self._thread = self._thread, None
        self.scheduler.stop()
        if thread is not None:
            thread.join(timeout=5.0)
        self._stop_servo()
        worker, self.controller.slow_worker = self.controller.slow_worker, None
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
        controller.testbed.axes = self._servo.axes
        controller.servo_remote = True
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
            while scheduler is self.scheduler and not scheduler._stop:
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

    def _load(self, command: LoadScenario) -> Ack:
        t = self.clock.now()
        path = self.scenario_dir / f"{command.name}.toml"
        if not path.is_file():
            known = self.scenario_names()
            message = f"no scenario {command.name!r}; known: {known}"
            return Ack(id=command.id, command=command.type, ok=False, t=t, message=message)
        try:
            config = controller_config(load_scenario(path))
        except ScenarioError as exc:
            return Ack(id=command.id, command=command.type, ok=False, t=t, message=str(exc))
        running = self._thread is not None
        self.stop()
        self._install(config)
        if running:
            self.start()
        return Ack(id=command.id, command=command.type, ok=True, t=t,
                   message=f"scenario {command.name!r} loaded")  # fmt: skip
