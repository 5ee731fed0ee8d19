"""The dual-rate controller: servo, sensor + PSM (fast) and FSM + task (slow) cycles.

As on the paper's testbed (Fig. 1, §4.1) three activities run at three rates:

* ``servo_tick`` (default 1 kHz): the actuator position servo;
* ``fast_tick`` (default 500 Hz, the paper's second CPU): the commands handled, the
  realised arm from the measured legs, the sensor buses polled, the truss tested for
  contact with the obstacles (a ``contact`` fault), faults checked, the obstacle map fed
  (``obstacle_memory``), then the shape commander (PSM (3.4.1)-(3.4.6), fitting,
  escalation, leg commands) and one frame;
* ``slow_tick`` (every sonar interval, default 16 ms; the paper's workstation): the task
  planner moves the end-pose target and the slow planner (IK, FSM (3.3.2)-(3.3.8),
  stroke redistribution) updates the reference backbone.

The controller composes parts that each have one job: the command book and its handlers,
the safety latch with the e-stop lane, the task planner, the slow planner, the shape
commander and the publisher. It knows no clocks or threads: a scheduler calls the ticks.

Safety: both ticks read the e-stop lane before anything else. An e-stop or a latched
fault holds the arm at its measured legs; an exception inside a tick becomes the latched
fault ``internal_error`` naming it, and the loops go on holding the arm (reset-faults and
re-arm recover). No non-finite number is ever sent to an actuator.
"""

from __future__ import annotations

import numpy as np

from console.runtime import commands as c
from console.runtime.command_book import CommandBook
from console.runtime.contact import ContactMonitor
from console.runtime.controller_config import ControllerConfig, poll_schedule
from console.runtime.handlers import CommandHandlers
from console.runtime.inbox import Inbox, PendingCommand
from console.runtime.obstacle_memory import ObstacleMemory
from console.runtime.plan_memo import PlanMemo
from console.runtime.publisher import Frame, FrameComposer, Publisher, clearances, truss_samples
from console.runtime.reachability import Reachability
from console.runtime.safety import EStopLane, SafetyLatch
from console.runtime.sensing import SensorIntake
from console.runtime.servo_process import ServoStopped
from console.runtime.shape_commander import ShapeCommander, fit_usage_limit, fsm_leg_step
from console.runtime.slow_planner import SlowJob, SlowPlanner, SlowResult, SlowTuning
from console.runtime.task_planner import TaskPlanner, TaskTuning
from console.testbed.emulated import Testbed
from planner.fsm import FSMState
from planner.kinematics import ModalKinematics
from planner.mechanism import chain_forward
from planner.modes import ModeSet

__all__ = ["Controller", "ControllerConfig", "clearances", "truss_samples"]


class Controller:
    """The controller of one emulated testbed. Ticks are called by a scheduler.

    Thread-safety: :meth:`prepare`, :meth:`enqueue`, :meth:`cancel`, :meth:`snapshot` and
    the e-stop lane's ``request`` may be called from any thread; the ticks and
    :meth:`apply_now` from the loop thread only (or while no loop runs).
    """

    def __init__(self, config: ControllerConfig, t0: float = 0.0, *, lane: EStopLane | None = None):
        self.config, self.spec, self.sensors = config, config.spec, config.sensors
        spec, sensors = config.spec, config.sensors
        self.length = spec.length
        self.testbed = Testbed.build(spec, sensors, buses=config.sensor_buses, seed=config.seed,
                                     t0=t0, schedule=poll_schedule(config))  # fmt: skip
        self._ir_idx = np.flatnonzero(~sensors.us)
        self._us_side_idx = np.flatnonzero(sensors.us & ~sensors.front)
        self._ir_ids = sensors.ids[self._ir_idx]
        # FSM: obstacle points at the side sonars, then at every IR sensor (escalations).
        self.modes = ModeSet.fourier(config.fsm_modes, config.fsm_stretch_modes)
        fsm_s = np.concatenate([sensors.s[self._us_side_idx], sensors.s[self._ir_idx]])
        sides = np.concatenate([sensors.side[self._us_side_idx], sensors.side[self._ir_idx]])
        self.kin = ModalKinematics(self.modes, self.length, config.grid, fsm_s)
        check_kin = ModalKinematics(self.modes, self.length, config.grid)
        self.reach = Reachability(check_kin, spec)
        leg_step = fsm_leg_step(config, self.testbed.axes.spec.v_max)
        self.planner = SlowPlanner(self.kin, check_kin, spec, sides, SlowTuning(
            config.stroke_start, config.stroke_gain, config.stroke_max_step,
            config.ik_iterations, config.reference_tolerance,
            fit_usage_limit(config), leg_step=leg_step))  # fmt: skip
        # an arm at rest plans the same jobs again (``planner.plan`` looked up at each miss)
        self.plans = PlanMemo(lambda job, between: self.planner.plan(job, between))
        self.fsm_state = FSMState.at_rest(self.modes.zeros())
        self._reference_a = self.fsm_state.a  # the factors the reference was built from
        self.book = CommandBook(config.world, config.fsm, config.fsm_enabled, config.psm_enabled)
        self.task = TaskPlanner(self.book, check_kin, self.length, TaskTuning(
            config.task_speed, config.task_rate, config.via_tolerance, config.jog_timeout_s,
            config.jog_stop_s, config.jog_reach))  # fmt: skip
        self._between = _nothing
        self.shape = ShapeCommander(config, self.testbed, self.kin.backbone(self.fsm_state.a),
                                    self._ir_idx, self._servo_due)  # fmt: skip
        self.lane = EStopLane() if lane is None else lane
        self.latch = SafetyLatch(self.lane, self._on_hold, self._on_release, lambda: self.t)
        self.memory = ObstacleMemory(sensors, config.obstacle_map, config.obstacle_map_decay_s,
                                     t0)  # fmt: skip
        self.handlers = CommandHandlers(self.book, self.latch, self.task, self.shape,
                                        self._on_reset, self.memory)  # fmt: skip
        self.publisher = Publisher()
        self.inbox = Inbox()
        self.applied = 0  # commands handled so far (accepted or refused)
        self.t = self._last_fast = self._t_start = t0
        self.cycle = self.slow_cycles = self.fsm_active_cycles = 0
        self.sensing = SensorIntake(config, self.testbed, t0, self.latch.latch)
        self.contact = ContactMonitor(
            spec, self.latch.latch, lambda name, source: (name, source) in self.latch.faults
        )
        self._placed_cache = None
        self._overruns_in_a_row = 0
        self._fsm_active = np.zeros(fsm_s.size, dtype=bool)
        self._fsm_ids = np.concatenate([sensors.ids[self._us_side_idx], self._ir_ids])
        self._psm_ids: tuple[bytes, tuple[int, ...]] = (b"", ())  # (flags' bytes, their ids)
        self._fsm_ids_of: tuple = (None, ())  # (the _fsm_active array, its ids)
        self.composer = FrameComposer()
        self.timing: tuple = ()
        self.servo_remote = False  # the servo runs in a process of its own
        self.slow_worker = None  # plans the slow loop on its own thread (wall clock)
        self._publish()

    # -- wiring (before the loops start) -------------------------------------------------
    def set_stage_hook(self, between) -> None:
        """Wall clock: ``between()`` runs a servo cycle that fell due between two stages."""
        self._between = _nothing if between is None else between

    def attach_slow_worker(self, worker_factory) -> None:
        """Plan the slow loop with ``worker_factory(plan)`` (a SlowWorker) from now on."""
        if self.slow_worker is None:
            self.slow_worker = worker_factory(self.planner.plan)

    def detach_slow_worker(self):
        worker, self.slow_worker = self.slow_worker, None
        return worker

    def use_remote_servo(self, axes) -> None:
        """The servo runs elsewhere; ``axes`` is its proxy (commands and read-backs)."""
        self.testbed.axes = axes
        self.servo_remote = True

    # -- commands -------------------------------------------------------------------------
    def prepare(self, command: c.Command) -> tuple[str, c.Command]:
        """The pure part of a command's check (any thread): via points' reachability, whose
        shapes are kept in the command. Returns ('', command) or (why it is refused, ...)."""
        return self.reach.prepare(command)

    def enqueue(self, command: c.Command, t: float) -> PendingCommand:
        """Queue a prepared command for the next fast tick (any thread)."""
        return self.inbox.put(command, t)

    def cancel(self, pending: PendingCommand) -> bool:
        """Withdraw a queued command the loop has not taken yet; True if withdrawn."""
        return self.inbox.cancel(pending)

    def apply_now(self, command: c.Command, t: float) -> c.Reply:
        """Handle a prepared command at once (the loop thread, or while no loop runs)."""
        if isinstance(command, c.EStop):
            self.lane.request()
            self.latch.poll_lane()
        pending = PendingCommand(command, t)
        self._handle(pending)
        pending.done.set()
        return pending.reply

    def _handle(self, pending: PendingCommand) -> None:
        command = pending.command
        try:
            why = self.handlers.handle(command, pending.t)
        except Exception as exc:  # a handler bug: refuse, latch, keep the loops running
            why = f"internal error ({type(exc).__name__}: {exc})"
            self.latch.latch("internal_error", f"command {command.kind}", why)
        self.applied += 1
        pending.reply = (c.Reply.refused(command, why, self.t) if why
                         else c.Reply.accepted(command, self.t, seq=self.applied))  # fmt: skip

    # -- safety -------------------------------------------------------------------------
    @property
    def holding(self) -> bool:
        return self.latch.holding

    def halt(self, name: str, message: str) -> None:
        """Latch fault ``name`` from outside the loops (which have stopped) and publish a
        frame that shows it; the arm is commanded to hold its measured legs."""
        self.latch.latch(name, "runtime", message)
        self._publish()

    def _on_hold(self) -> None:
        self.shape.hold()
        self.task.hold()

    def _on_release(self) -> None:
        self.task.replan_from(self._chain().frames[-1])
        self.shape.release()

    def _on_reset(self) -> None:
        self.testbed.axes.clear_faults()
        self._overruns_in_a_row = 0

    def _internal_fault(self, where: str, exc: Exception) -> None:
        why = f"{type(exc).__name__}: {exc}"
        try:
            self.latch.latch("internal_error", where, f"the {where} raised {why}; arm held")
        except Exception:  # holding failed too: the next tick tries again
            pass

    # -- ticks (loop thread) ------------------------------------------------------------
    def servo_tick(self, t: float) -> None:
        """Advance the actuators' position servo to ``t`` (s); with the servo in its own
        process (``servo_remote``) only check that it runs and latch its faults."""
        try:
            self.latch.poll_lane()
            self.testbed.axes.update(t)
            for fault in self.testbed.axes.faults:
                self.latch.latch(f"actuator_{fault.cause.value}", f"axis {fault.axis}",
                                 str(fault), (fault.axis // 3,))  # fmt: skip
        except ServoStopped as exc:
            self.latch.latch("servo_stopped", "servo process", f"{exc}; restart the console")
        except Exception as exc:
            self._internal_fault("servo loop", exc)

    def fast_tick(self, t: float) -> None:
        """Sensors + PSM + fitting + leg commands, then publish a frame; the commands
        handled in this cycle are answered once the frame showing them is out."""
        try:
            self._fast(t)
        except Exception as exc:
            self._internal_fault("fast loop", exc)
            try:
                self._publish()
            except Exception:
                pass
        finally:
            self.inbox.answer_taken()

    def _fast(self, t: float) -> None:
        dt = max(t - self._last_fast, 0.0)
        self._last_fast = self.t = t
        self.cycle += 1
        self.latch.poll_lane()
        if self.servo_remote:
            self.servo_tick(t)
        for pending in self.inbox.take():
            self._handle(pending)
        if self.slow_worker is not None:
            result = self.slow_worker.take()
            if result is not None:
                self._apply_slow(result)
        chain = self._chain()
        placed = self._placed_world(t)
        self._servo_due()
        detected = self.sensing.sense(t, self.cycle, chain, placed, self._servo_due)
        if self.config.contact_enabled:  # the truth: the arm of the true legs meets an obstacle
            self.contact.check(chain, self.testbed.axes.true_lengths, placed)
        physics = self.testbed.physics
        detected = self.memory.step(t, self.sensing.polled, physics.positions, physics.axes,
                                    detected)  # fmt: skip
        why = self.shape.step(detected, dt, t, psm_enabled=self.book.psm_enabled,
                              holding=self.latch.holding)  # fmt: skip
        if why:
            self.latch.latch("solver_nan", "fitting", why)
        self._servo_due()
        self._publish(chain, placed)

    def slow_tick(self, t: float) -> None:
        """Task planner + slow planner: move the target, update the reference backbone.

        The planning runs in place, or with a :attr:`slow_worker` on its thread: then its
        result is applied by the first fast tick after it is done, and a slow tick that
        finds it still busy is skipped.
        """
        self.t = t
        try:
            self._slow(t)
        except Exception as exc:
            self._internal_fault("slow loop", exc)
        self.slow_cycles += 1
        self.fsm_active_cycles += bool(np.count_nonzero(self._fsm_active))

    def _slow(self, t: float) -> None:
        if self.latch.holding:
            return
        worker = self.slow_worker
        if worker is not None and worker.busy:
            worker.skipped += 1
            return
        end = self.publisher.frame.chain.frames[-1]  # realised (measured legs)
        homed = self.task.step(t, self.config.sonar_interval_s, self.shape.rate_limited, end,
                               self.fsm_state)  # fmt: skip
        if homed is not None:
            self.fsm_state = homed
        job = self._slow_job(t)
        if worker is None or self.planner.is_light(job):  # an arm at rest: in place
            self._apply_slow(self.plans.plan(job, self._servo_due))
        else:
            worker.submit(job)

    def _slow_job(self, t: float) -> SlowJob:
        """What the FSM plans from, gathered in the loop thread (values no tick mutates)."""
        book = self.book
        n_us = self.sensing.us_side_idx.size
        if book.fsm_enabled:
            distances = self.sensing.sonar_distances(t, self._fsm_ids.size)
            distances[n_us:][self.shape.escalator.escalated(t)] = self.config.ir_fsm_distance
        else:
            distances = np.full(self._fsm_ids.size, np.inf)
        return SlowJob(
            generation=self.latch.generation, target=self.task.target, state=self.fsm_state,
            distances=distances, fsm_config=book.fsm_config, fsm_enabled=book.fsm_enabled,
            fit=self.shape.fit, psm_deforming=self.shape.deforming,
            reference_a=self._reference_a, via_solution=self.task.via_solution(),
            obstacle_points=self.memory.points(),
        )  # fmt: skip

    def _apply_slow(self, result: SlowResult) -> None:
        """Take the slow loop's result (loop thread); one planned before a hold was
        entered or left is dropped."""
        if result.generation != self.latch.generation or self.latch.holding:
            return
        self.fsm_state = result.positioned
        if result.fault is not None:
            self.latch.latch(*result.fault)
            return
        self.fsm_state = result.state
        self._fsm_active = result.active
        if result.reference is not None:
            self._reference_a = result.state.a
            self.shape.set_reference(result.reference)

    def note_timing(self, timing: tuple, overran: bool) -> None:
        """Scheduler feedback: loop statistics, and whether the last fast cycle overran."""
        self.timing = timing
        if self.t - self._t_start < self.config.overrun_grace_s:
            return  # start-up: caches warm, the first cycles are slow by nature
        self._overruns_in_a_row = self._overruns_in_a_row + 1 if overran else 0
        if self._overruns_in_a_row >= self.config.overrun_limit:
            why = f"{self._overruns_in_a_row} consecutive fast-loop overruns"
            self.latch.latch("loop_overrun", "fast loop", why)

    # -- pieces -------------------------------------------------------------------------
    def _servo_due(self) -> None:
        """Between two stages of a tick: run a servo cycle that fell due (wall clock)."""
        self._between()

    def _placed_world(self, t: float):
        """The world at ``t``, placed again only when an obstacle has moved (obstacles rest
        before and after their motion), so the geometry is built only when it changes."""
        world = self.book.world
        cached = self._placed_cache
        phase = world.rest_phase(t)  # equal phases: the same offsets, nothing to compare
        if cached is not None and cached[0] is world:
            if cached[2] is None or (phase is not None and phase == cached[3]):
                return cached[1]
            if np.array_equal(world.offsets(t), cached[2]):
                self._placed_cache = (*cached[:3], phase)
                return cached[1]
        placed = world.at(t)
        static = all(o.motion.is_static for o in world.obstacles)
        self._placed_cache = (world, placed, None if static else placed.offsets, phase)
        return placed

    def _chain(self):
        measured = self.testbed.axes.measured_lengths().reshape(self.spec.n_bays, 3)
        return chain_forward(measured, self.spec)

    # -- publishing ---------------------------------------------------------------------
    @property
    def frame(self) -> Frame:
        """The newest frame (read-only values)."""
        return self.publisher.frame

    def subscribe(self, observer):
        """Call ``observer(frame)`` after every fast cycle; returns the unsubscriber."""
        return self.publisher.subscribe(observer)

    def snapshot(self):
        """The snapshot of the newest fast cycle (thread-safe)."""
        return self.publisher.snapshot()

    def psm_active_ids(self) -> tuple[int, ...]:
        """Ids of the IR sensors whose pushes deform the shape now."""
        active = self.shape.psm_active
        key = active.tobytes()  # a new array each cycle, mostly with the same flags
        if key != self._psm_ids[0]:
            self._psm_ids = (key, tuple(int(i) for i in self._ir_ids[active]))
        return self._psm_ids[1]

    def fsm_active_ids(self) -> tuple[int, ...]:
        """Ids of the sensors that are active FSM obstacle points."""
        active = self._fsm_active  # replaced, never written, by the slow loop's results
        if active is not self._fsm_ids_of[0]:
            self._fsm_ids_of = (active, tuple(int(i) for i in self._fsm_ids[active]))
        return self._fsm_ids_of[1]

    def mode(self) -> str:
        latch = self.latch
        return "estop" if latch.estop else "fault" if latch.faults else self.task.mode

    def _publish(self, chain=None, placed=None) -> None:
        chain = self._chain() if chain is None else chain
        placed = self.book.world.at(self.t) if placed is None else placed
        self.publisher.publish(self.composer.compose(self, chain, placed))


def _nothing() -> None:
    return None
