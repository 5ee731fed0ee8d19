"""The dual-rate controller: servo, sensor + PSM (fast) and FSM + task (slow) cycles.

As on the paper's testbed (Fig. 1, §4.1) three activities run at three rates:

* ``servo_tick`` (default 1 kHz): the actuator position servo;
* ``fast_tick`` (default 500 Hz, the paper's second CPU): commands in, the realised arm
  from the measured legs, the sensor bus polled, faults checked, the IR push updated, the
  PSM deformation of the reference backbone (3.4.1)-(3.4.6), fitting to the 30 legs,
  escalation flags, rate-limited leg commands out, and one :class:`Snapshot`;
* ``slow_tick`` (every sonar interval, default 16 ms; the paper's workstation): the task
  planner moves the end-pose target along the via points or the jog velocity, and the
  FSM (3.3.2)-(3.3.8) updates the reference backbone from the ultrasonic ranges and the
  escalated IR points.

FSM → PSM: the reference backbone. PSM → FSM: the escalation flags (sensors whose local
deformation would need legs beyond their strokes become FSM obstacle points, so the FSM
redistributes the shape over the whole arm). The controller does not know about clocks
or threads: :mod:`console.runtime.scheduler` calls the ticks with the time.

Safety: an e-stop or any latched fault puts the arm on hold: the leg commands freeze at
the measured lengths and nothing moves until the operator re-arms / resets. No
non-finite number is ever sent to an actuator (the axes refuse them too).
"""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import dataclass, field, replace

import numpy as np

from console.protocol import (
    Ack,
    AddCircle,
    AddPolygon,
    AddViaPoints,
    AddWall,
    ClearViaPoints,
    Command,
    EStop,
    Execute,
    Home,
    Jog,
    LoadScenario,
    MoveObstacle,
    MoveViaPoint,
    Pause,
    PlannerSettings,
    Rearm,
    RemoveObstacle,
    RemoveViaPoint,
    ResetFaults,
    Resume,
)
from console.runtime.snapshot import (
    Escalation,
    Fault,
    LoopTiming,
    ObstacleState,
    SensorState,
    Snapshot,
)
from console.testbed.driver import Reading, SensorFault
from console.testbed.emulated import Testbed
from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.fsm import FSMConfig, FSMState, fsm_step
from planner.ik import solve_ik
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec, chain_forward, stroke_usage
from planner.modes import ModeSet
from planner.pose import Pose, wrap_angle
from planner.psm import IRPushModel, PSMPlanner, PSMState, update_ir_push
from planner.redistribution import null_space_descent, signed_demand, stroke_cost_gradient
from planner.response import ResponseFunction, default_half_width
from planner.sensors import SensorArray
from planner.world import (
    Circle,
    ConvexPolygon,
    MovingObstacle,
    PlacedWorld,
    Static,
    Wall,
    World,
)


@dataclass(frozen=True)
class ControllerConfig:
    """Everything that parametrises a controller (SI units).

    Attributes
    ----------
    spec : VGTSpec
        The mechanism.
    sensors : SensorArray
        The sensor layout (ids as on the bus).
    world : World
        The emulated world at start.
    servo_hz, fast_hz : float
        Servo and sensor + PSM loop rates (Hz).
    sonar_interval_s : float
        Time between two sonar firings (s); the FSM + task loop runs at this period.
    ir_period_s : float
        Time to poll every binary sensor once (s).
    fsm_modes : int
        Number of θ modes of the FSM's Fourier set (``ModeSet.fourier``).
    fsm_stretch_modes : int
        Number of stretch modes of that set. With at least one (the uniform extension
        ``1``) the end Jacobian has full rank on the straight arm at full reach, so the
        FSM can avoid from there while holding the end; with none it avoids in the null
        space of the rows it has and loses reach at second order (see ``planner.fsm``).
    grid : int
        FSM backbone grid segments and PSM segments n_d.
    fsm : FSMConfig
        FSM gains (push gain, safety distance, damping, spring).
    fsm_enabled, psm_enabled : bool
        Planner switches.
    lsrf : str
        ``"triangle"`` or ``"cosine"`` (raised cosine).
    ir_push : IRPushModel
        Growth / relaxation of the PSM push of a detecting IR sensor.
    ir_hold_s : float
        After an IR detection clears, its push is held this long before it relaxes (s).
    ir_fsm_distance : float
        Distance (m) reported to the FSM for an escalated (binary) IR sensor that detects.
    escalation_usage : float
        A detection whose bays would need a stroke usage above this escalates to the FSM.
    psm_scale_steps : int
        Bisection halvings used to scale a PSM push down to what the strokes allow.
    escalation_hold_s : float
        An escalated sensor stays an FSM obstacle point this long after its last detection.
    stroke_start : float
        Stroke usage (0 mid, 1 a limit) above which the FSM redistributes the shape: the
        cost Σ max(0, u − stroke_start)² of the commanded shape (reference plus the PSM's
        share) is descended in the null space of the end pose and the active obstacle
        points (``planner.redistribution``).
    stroke_gain : float
        k_h of that descent (rad per unit cost per slow cycle); 0 turns it off.
    stroke_max_step : float
        Cap on the descent's change of the participation factors per slow cycle (rad).
    leg_rate_fraction : float
        Leg commands move at most this fraction of the actuator speed limit per cycle, all
        legs scaled together so the arm moves along the planned shapes.
    ik_iterations : int
        Iteration cap of the modal IK that places the rest shape on the target each cycle.
    reference_tolerance : float
        The reference backbone is rebuilt (and the PSM, fitting and leg commands follow it)
        only when the FSM's participation factors have moved more than this (rad) from
        those it was built from: an arm at rest, where the FSM only chases round-off,
        recomputes nothing.
    task_speed : float
        Speed (m/s) of the end-pose target between via points.
    task_rate : float
        Angular speed (rad/s) of the end-pose target.
    via_tolerance : float
        Realised end position within this of a via point counts as reached (m).
    jog_timeout_s, jog_stop_s : float
        A jog stream older than ``jog_timeout_s`` ramps to zero velocity by ``jog_stop_s``.
    jog_reach : float
        Jogging slides along the circle of this fraction of the arm's length (workspace edge).
    sensor_silence_periods : float
        A sensor without a reading for this many of its periods latches a fault.
    overrun_limit : int
        This many consecutive fast-loop overruns latch a fault.
    overrun_grace_s : float
        Overruns in the first this-many seconds after start are counted but never latch.
    seed : int
        Seed of every random generator (sensor noise, ADC noise).
    """

    spec: VGTSpec
    sensors: SensorArray
    world: World = World()
    servo_hz: float = 1000.0
    fast_hz: float = 500.0
    sonar_interval_s: float = 0.016
    ir_period_s: float = 0.002
    fsm_modes: int = 9
    fsm_stretch_modes: int = 1
    grid: int = 100
    fsm: FSMConfig = FSMConfig(push_gain=0.05, safe_distance=0.30, spring=0.02)
    fsm_enabled: bool = True
    psm_enabled: bool = True
    lsrf: str = "triangle"
    ir_push: IRPushModel = IRPushModel(growth_rate=0.005, cap=0.10, relax_rate=0.0025)
    ir_hold_s: float = 1.0
    ir_fsm_distance: float = 0.05
    escalation_usage: float = 0.9
    escalation_hold_s: float = 2.0
    stroke_start: float = 0.5
    stroke_gain: float = 0.01
    stroke_max_step: float = 0.001
    psm_scale_steps: int = 6
    leg_rate_fraction: float = 0.25
    ik_iterations: int = 20
    reference_tolerance: float = 1e-12
    task_speed: float = 0.05
    task_rate: float = 0.1
    via_tolerance: float = 0.002
    jog_timeout_s: float = 0.1
    jog_reach: float = 0.98
    jog_stop_s: float = 0.3
    sensor_silence_periods: float = 3.0
    overrun_limit: int = 20
    overrun_grace_s: float = 1.0
    seed: int = 0
    extra_ir: bool = False

    @classmethod
    def testbed(cls, world: World | None = None, **kwargs) -> ControllerConfig:
        """The paper's testbed (assumed VGT dimensions, 20 IR + 11 US) in a world."""
        world = World() if world is None else world
        spec = kwargs.pop("spec", VGTSpec.paper())
        extra = kwargs.get("extra_ir", False)
        sensors = SensorArray.testbed(spec.length, spec.n_bays, extra)
        return cls(spec=spec, sensors=sensors, world=world, **kwargs)


@dataclass
class _Jog:
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))
    t: float = -math.inf


@dataclass(frozen=True)
class _SlowJob:
    """The inputs of one slow-loop planning (see :meth:`Controller._plan_slow`)."""

    generation: int
    target: Pose
    state: FSMState
    distances: np.ndarray  # (n_fsm_points,) m: sonar ranges, escalated IR points, inf
    fsm_config: FSMConfig
    fsm_enabled: bool
    fit: object  # the commanded shape's last FitResult
    psm_deforming: bool
    reference_a: np.ndarray  # the factors the current reference was built from


@dataclass(frozen=True)
class _SlowResult:
    """What one slow-loop planning gives: the rest shape placed on the target, then the
    FSM's state and active points and the new reference (None: unchanged), or a fault."""

    generation: int
    positioned: FSMState
    state: FSMState | None = None
    active: np.ndarray | None = None
    reference: Backbone | None = None
    fault: tuple[str, str, str] | None = None


def _nothing() -> None:
    return None


class Controller:
    """The controller of one emulated testbed. Ticks are called by a scheduler.

    Thread-safety: :meth:`submit` and :meth:`snapshot` may be called from any thread; the
    ticks from one thread only. Commands are applied at the start of the next fast tick;
    :attr:`queued` counts the commands accepted so far and each snapshot's ``applied`` the
    commands applied before it, so a caller can wait until a snapshot shows its command.
    """

    def __init__(self, config: ControllerConfig, t0: float = 0.0):
        self.config = config
        self.spec = config.spec
        spec = config.spec
        self.length = spec.length
        self._lock = threading.Lock()
        self._inbox: deque[tuple[Command, float]] = deque()
        self.queued = 0  # commands accepted by submit() so far
        self._applied = 0  # commands applied by fast ticks so far
        self.world = config.world
        self.testbed = Testbed.build(
            spec, config.sensors, extra_ir=config.extra_ir, seed=config.seed, t0=t0,
            schedule=_schedule(config),
        )  # fmt: skip
        sensors = config.sensors
        self.sensors = sensors
        self._ir_idx = np.flatnonzero(~sensors.us)
        self._us_side_idx = np.flatnonzero(sensors.us & ~sensors.front)
        self._sensor_row = {int(i): k for k, i in enumerate(sensors.ids)}
        self._ir_ids = sensors.ids[self._ir_idx]
        self._ir_id_list = [int(i) for i in self._ir_ids]
        self._silence_every = max(1, round(config.fast_hz * config.sonar_interval_s))
        self._us_ids = sensors.ids[sensors.us]
        # FSM: obstacle points at the side sonars, then at every IR sensor (escalations).
        self.modes = ModeSet.fourier(config.fsm_modes, config.fsm_stretch_modes)
        fsm_s = np.concatenate([sensors.s[self._us_side_idx], sensors.s[self._ir_idx]])
        self._fsm_sides = np.concatenate(
            [sensors.side[self._us_side_idx], sensors.side[self._ir_idx]]
        )
        self.kin = ModalKinematics(self.modes, self.length, config.grid, fsm_s)
        self._check_kin = ModalKinematics(self.modes, self.length, config.grid)
        self.fsm_state = FSMState.at_rest(self.modes.zeros())
        self.fsm_config = config.fsm
        self.fsm_enabled = config.fsm_enabled
        self.psm_enabled = config.psm_enabled
        self.lsrf = config.lsrf
        ir_s = sensors.s[self._ir_idx]
        self._half_width = default_half_width(ir_s, sides=sensors.side[self._ir_idx])
        self.psm_state = PSMState.zeros(self._ir_idx.size)
        self._ir_last_detect = np.full(self._ir_idx.size, -math.inf)
        self.ir_push = config.ir_push
        self._reference_a = self.fsm_state.a  # the factors the reference was built from
        self._set_reference(self.kin.backbone(self.fsm_state.a))
        # Task
        self.target = Pose(0.0, self.length, 0.0)
        self.via: list[Pose] = []
        self.via_index = 0
        self.task_mode = "idle"  # idle | executing | paused | jogging | homing
        self._jog = _Jog()
        # Safety
        self.estop = False
        self.faults: dict[tuple[str, str], Fault] = {}
        self._escalated_until = np.full(self._ir_idx.size, -math.inf)
        self.escalations: deque[Escalation] = deque(maxlen=16)
        self._overruns_in_a_row = 0
        # Loop state
        self.t = t0
        self.cycle = 0
        self._last_fast = t0
        self._t_start = t0
        self._last_sonar_slot = -1
        self._placed_cache = None
        self._latest: dict[int, Reading] = {}
        self._last_seen = {int(i): t0 for i in sensors.ids}
        self._legs_cmd = np.tile(spec.nominal_legs, spec.n_bays)
        self._legs_goal = self._legs_cmd.copy()
        self._hold: np.ndarray | None = None
        self._fit = fit_backbone(self.reference, spec)
        self._fit_source = self.reference
        self._curve_cmd: Backbone | None = self.reference
        self._rate_limited = False
        self._psm_saturated = False
        self._deformed = None  # the last PSM result: (planner, pushes' bytes, result)
        # Usage the fitted legs may reach before clamping (the stroke margin) would bend the
        # realised arm off the planned curve, scaled by the escalation threshold.
        margin = spec.stroke_margin / float(np.min(spec.half_stroke))
        self._usage_limit = config.escalation_usage * (1.0 - margin)
        self._modified = self.reference
        self._psm_active = np.zeros(self._ir_idx.size, dtype=bool)
        self._fsm_active = np.zeros(fsm_s.size, dtype=bool)
        self.timing: tuple[LoopTiming, ...] = ()
        self.on_cycle = None  # optional callable run after every fast cycle (recorder)
        # Wall clock: called between the stages of a tick to run a servo cycle that fell
        # due meanwhile (Scheduler.run_servo_if_due); None on a virtual clock.
        self.between_stages = None
        # Wall clock with the servo in its own process (console.runtime.servo_process):
        # no servo_tick is scheduled here, and each fast cycle picks up the servo's faults.
        self.servo_remote = False
        # Wall clock: a SlowWorker that plans the slow loop on its own thread (None: the
        # slow tick plans in place); results planned before a hold began or ended are
        # dropped (the generation counts the holds).
        self.slow_worker = None
        self._slow_generation = 0
        self._near_bays: np.ndarray | None = None
        self._fsm_id_array = self._fsm_ids()
        self._snapshot: tuple[_Frame, Snapshot] | None = None
        self._publish()

    # -- commands (any thread) ----------------------------------------------------------
    def submit(self, command: Command, now: float | None = None) -> Ack:
        """Check a command against the controller's state; queue it if acceptable."""
        t = self.t if now is None else now
        ok, message = self._check(command)
        if ok:
            with self._lock:
                self._inbox.append((command, t))
                self.queued += 1
        return Ack(id=command.id, command=command.type, ok=ok, message=message, t=t)

    def _check(self, cmd: Command) -> tuple[bool, str]:
        if isinstance(cmd, AddViaPoints | MoveViaPoint):
            points = cmd.points if isinstance(cmd, AddViaPoints) else [cmd.point]
            for i, p in enumerate(points):
                why = self.reachability(Pose(p.x, p.y, p.theta))
                if why:
                    return False, f"via point {i} ({p.x:g}, {p.y:g}, {p.theta:g}) {why}"
        if isinstance(cmd, RemoveViaPoint | MoveViaPoint) and cmd.index >= len(self.via):
            return False, f"no via point {cmd.index}: {len(self.via)} queued"
        if isinstance(cmd, MoveObstacle | RemoveObstacle) and cmd.obstacle_id not in self.world.ids:
            return False, f"no obstacle {cmd.obstacle_id!r}; known: {list(self.world.ids)}"
        if isinstance(cmd, AddCircle | AddPolygon | AddWall):
            if cmd.obstacle_id is not None and cmd.obstacle_id in self.world.ids:
                return False, f"obstacle {cmd.obstacle_id!r} exists already"
            try:
                _shape_of(cmd, cmd.obstacle_id or "new")
            except ValueError as exc:
                return False, str(exc)
        if isinstance(cmd, Rearm) and self.faults:
            return False, "faults are latched: reset them first (reset_faults)"
        if isinstance(cmd, LoadScenario):
            return False, "scenarios are loaded by the service, not the controller"
        return True, ""

    def reachability(self, pose: Pose) -> str:
        """Why ``pose`` cannot be an end-effector target ('' if it can).

        The modal IK must reach it from the straight backbone and the fitted legs must stay
        inside their strokes. Never raises: a shape that cannot be fitted is a reason too.
        """
        result = solve_ik(self._check_kin, pose, tolerance=1e-6)
        if not result.converged:
            return f"is not reachable by the arm ({result.message})"
        try:
            fit = fit_backbone(self._check_kin.backbone(result.a), self.spec)
        except ValueError as exc:  # e.g. a local length l(s) ≤ 0 (2.2): no backbone at all
            return f"is not reachable by the arm (its shape cannot be fitted: {exc})"
        if fit.demand.max() > 1.0:
            return "is not reachable within the legs' strokes (it needs legs beyond them)"
        return ""

    def _apply(self, cmd: Command, t: float) -> None:
        if isinstance(cmd, AddViaPoints):
            if cmd.replace:
                self.via, self.via_index = [], 0
            self.via.extend(Pose(p.x, p.y, p.theta) for p in cmd.points)
        elif isinstance(cmd, ClearViaPoints):
            self.via, self.via_index = [], 0
            if self.task_mode in ("executing", "paused"):
                self.task_mode = "idle"
        elif isinstance(cmd, RemoveViaPoint):
            if cmd.index < len(self.via):
                del self.via[cmd.index]
                if cmd.index < self.via_index:
                    self.via_index -= 1
        elif isinstance(cmd, MoveViaPoint):
            if cmd.index < len(self.via):
                self.via[cmd.index] = Pose(cmd.point.x, cmd.point.y, cmd.point.theta)
        elif isinstance(cmd, Execute):
            if self.via_index >= len(self.via):
                self.via_index = 0
            if self.via:
                self.task_mode = "executing"
        elif isinstance(cmd, Pause):
            if self.task_mode == "executing":
                self.task_mode = "paused"
        elif isinstance(cmd, Resume):
            if self.task_mode == "paused":
                self.task_mode = "executing"
        elif isinstance(cmd, Home):
            self.task_mode = "homing"
        elif isinstance(cmd, Jog):
            self._jog = _Jog(np.array([cmd.vx, cmd.vy, cmd.omega]), t)
            self.task_mode = "jogging"
        elif isinstance(cmd, EStop):
            if not self.estop:
                self.estop = True
                self._enter_hold()
        elif isinstance(cmd, Rearm):
            if not self.faults:
                self.estop = False
                self._leave_hold()
        elif isinstance(cmd, ResetFaults):
            self.faults.clear()
            self.testbed.axes.clear_faults()
            self._overruns_in_a_row = 0
            if not self.estop:
                self._leave_hold()
        elif isinstance(cmd, PlannerSettings):
            self._settings(cmd)
        elif isinstance(cmd, AddCircle | AddPolygon | AddWall):
            oid = cmd.obstacle_id or _fresh_id(self.world.ids)
            self.world = self.world.with_obstacle(MovingObstacle(_shape_of(cmd, oid), Static()))
        elif isinstance(cmd, MoveObstacle):
            if cmd.obstacle_id in self.world.ids:
                self.world = move_obstacle_to(self.world, cmd.obstacle_id, (cmd.x, cmd.y))
        elif isinstance(cmd, RemoveObstacle):
            if cmd.obstacle_id in self.world.ids:
                self.world = self.world.without(cmd.obstacle_id)

    def _settings(self, cmd: PlannerSettings) -> None:
        if cmd.fsm is not None:
            self.fsm_enabled = cmd.fsm
        if cmd.psm is not None:
            self.psm_enabled = cmd.psm
        if cmd.lsrf is not None and cmd.lsrf != self.lsrf:
            self.lsrf = cmd.lsrf
            self._set_reference(self.reference)
        if cmd.fsm_push_gain is not None:
            self.fsm_config = replace(self.fsm_config, push_gain=cmd.fsm_push_gain)
        if cmd.safety_distance is not None:
            self.fsm_config = replace(self.fsm_config, safe_distance=cmd.safety_distance)
        if cmd.psm_push_rate is not None:
            self.ir_push = replace(self.ir_push, growth_rate=max(cmd.psm_push_rate, 1e-6))

    # -- safety -------------------------------------------------------------------------
    @property
    def holding(self) -> bool:
        """The arm is held (e-stop or a latched fault)."""
        return self.estop or bool(self.faults)

    def latch(self, name: str, source: str, message: str, bays: tuple[int, ...] = ()) -> None:
        """Latch a fault (once per name and source) and hold the arm."""
        key = (name, source)
        if key not in self.faults:
            self.faults[key] = Fault(name, source, message, self.t, bays)
            self._enter_hold()

    def halt(self, name: str, message: str) -> None:
        """Latch fault ``name`` from outside the loops (which have stopped) and publish a
        snapshot that shows it; the arm is commanded to hold its measured legs."""
        self.latch(name, "runtime", message)
        self._publish()

    def _enter_hold(self) -> None:
        if self._hold is None:
            self._slow_generation += 1
            measured = self.testbed.axes.measured_lengths()
            self._hold = np.where(np.isfinite(measured), measured, self._legs_cmd)
            self._legs_cmd = self._hold.copy()
            self.testbed.axes.command(self._hold)
            self._jog = _Jog()
            if self.task_mode == "executing":
                self.task_mode = "paused"
            elif self.task_mode in ("jogging", "homing"):
                self.task_mode = "idle"

    def _leave_hold(self) -> None:
        if self._hold is not None:
            self._slow_generation += 1
            self._hold = None
            # Re-plan from where the arm is: the target becomes the realised end pose.
            frames = self._chain().frames
            self.target = Pose(*(float(v) for v in frames[-1]))
            self._curve_cmd = None

    # -- ticks (loop thread) ------------------------------------------------------------
    def servo_tick(self, t: float) -> None:
        """Advance the actuators' position servo to time ``t`` (s); with the servo in its
        own process (``servo_remote``) only check that it runs and latch its faults."""
        self.testbed.axes.update(t)
        for fault in self.testbed.axes.faults:
            self.latch(
                f"actuator_{fault.cause.value}", f"axis {fault.axis}", str(fault),
                (fault.axis // 3,),
            )  # fmt: skip

    def fast_tick(self, t: float) -> None:
        """Sensors + PSM + fitting + leg commands, then publish a snapshot."""
        dt = max(t - self._last_fast, 0.0)
        self._last_fast = self.t = t
        self.cycle += 1
        if self.servo_remote:
            self.servo_tick(t)
        with self._lock:
            inbox, self._inbox = list(self._inbox), deque()
        for cmd, t_cmd in inbox:
            self._apply(cmd, t_cmd)
        self._applied += len(inbox)
        if self.slow_worker is not None:
            result = self.slow_worker.take()
            if result is not None:
                self._apply_slow(result)
        chain = self._chain()
        placed = self._placed_world(t)
        self._servo_due()
        sonar_slot = int(t / self.config.sonar_interval_s)
        self.testbed.physics.update(
            chain.backbone(), placed, ultrasonic=sonar_slot != self._last_sonar_slot
        )
        self._last_sonar_slot = sonar_slot
        self._servo_due()
        for item in self.testbed.driver.poll(t):
            if isinstance(item, SensorFault):
                self.latch(f"sensor_{item.cause.value}", f"sensor {item.sensor_id}", str(item))
            else:
                self._latest[item.sensor_id] = item
                self._last_seen[item.sensor_id] = item.t
        self._servo_due()
        if self.cycle % self._silence_every == 0:
            self._check_silence(t)
        latest = self._latest
        detected = np.array([bool(r.detected) if (r := latest.get(i)) else False
                             for i in self._ir_id_list])  # fmt: skip
        if self.psm_enabled and not self.holding:
            self.psm_state = self._ir_push_step(detected, dt, t)
        elif not self.psm_enabled:
            self.psm_state = PSMState.zeros(self._ir_idx.size)
        amps = self.psm_state.amplitudes
        self._psm_active = amps > 0.0
        if self._psm_active.any():
            self._modified, self._fit, scale = self._deform_within_strokes(amps)
            self._fit_source = self._modified
            if scale < 1.0:  # PSM did what it could; the rest is the FSM's (escalation)
                self.psm_state = PSMState(amps * scale)
        else:
            self._modified = self.reference
        if self._modified is not self._fit_source:  # refit only when the goal shape changed
            self._fit = fit_backbone(self._modified, self.spec)
            self._fit_source = self._modified
        fit = self._fit
        self._servo_due()
        self._escalate(fit, detected, t)
        if not self.holding:
            self._command_shape(self._modified, fit, dt)
        self._servo_due()
        self._publish(chain, placed)
        if self.on_cycle is not None:
            self.on_cycle()

    def slow_tick(self, t: float) -> None:
        """Task planner + FSM: move the end-pose target, update the reference backbone.

        The planning itself (:meth:`_plan_slow`) runs in place, or with a
        :attr:`slow_worker` on its thread: then its result is applied by the first fast
        tick after it is done, and a slow tick that finds it still busy is skipped.
        """
        self.t = t
        if self.holding:
            return
        worker = self.slow_worker
        if worker is not None and worker.busy:
            worker.skipped += 1
            return
        self._task(t, self.config.sonar_interval_s)
        job = self._slow_job(t)
        if worker is None:
            self._apply_slow(self._plan_slow(job, self._servo_due))
        else:
            worker.submit(job)

    def _slow_job(self, t: float) -> _SlowJob:
        """What the FSM plans from, gathered in the loop thread (values no tick mutates)."""
        distances = np.full(self._fsm_sides.size, np.inf)
        n_us = self._us_side_idx.size
        if self.fsm_enabled:
            period = self.testbed.driver.sonar_sweep_s
            for j, row in enumerate(self._us_side_idx):
                r = self._latest.get(int(self.sensors.ids[row]))
                if r is not None and r.distance is not None and t - r.t <= 2.0 * period:
                    distances[j] = r.distance
            escalated = self._escalated_until >= t
            distances[n_us:][escalated] = self.config.ir_fsm_distance
        return _SlowJob(
            generation=self._slow_generation, target=self.target,
            state=self.fsm_state, distances=distances, fsm_config=self.fsm_config,
            fsm_enabled=self.fsm_enabled, fit=self._fit,
            psm_deforming=bool(self._psm_active.any()) and self._modified is not self.reference,
            reference_a=self._reference_a,
        )  # fmt: skip

    def _plan_slow(self, job: _SlowJob, between=_nothing) -> _SlowResult:
        """The slow loop's planning: the rest shape on the target (IK), the FSM step and
        the stroke redistribution, and the new reference backbone if it moved.

        Reads only ``job`` and what never changes after construction (kinematics, spec,
        configuration), so it may run on another thread; ``between`` (in place only) runs a
        servo cycle that fell due between two stages.
        """
        positioned = self._position_rest_shape(job.state, job.target)
        between()
        try:
            step = fsm_step(
                self.kin, positioned, job.target, job.distances, self._fsm_sides,
                job.fsm_config,
            )  # fmt: skip
        except ValueError as exc:
            fault = ("solver_error", "fsm", f"FSM step refused its input: {exc}")
            return _SlowResult(job.generation, positioned, fault=fault)
        if not np.all(np.isfinite(step.state.a)):
            fault = ("solver_nan", "fsm", "FSM produced a non-finite shape; arm held")
            return _SlowResult(job.generation, positioned, fault=fault)
        between()
        state = self._redistribute(step, job, between) if job.fsm_enabled else step.state
        between()
        reference = None
        moved = float(np.max(np.abs(state.a - job.reference_a)))
        if moved > self.config.reference_tolerance:
            reference = self.kin.backbone(state.a)
            between()
        return _SlowResult(job.generation, positioned, state, step.active, reference)

    def _apply_slow(self, result: _SlowResult) -> None:
        """Take the slow loop's result (loop thread); one planned before a hold was
        entered or left is dropped."""
        if result.generation != self._slow_generation or self.holding:
            return
        self.fsm_state = result.positioned
        if result.fault is not None:
            self.latch(*result.fault)
            return
        self.fsm_state = result.state
        self._fsm_active = result.active
        if result.reference is not None:
            self._reference_a = result.state.a
            self._set_reference(result.reference)

    # -- pieces -------------------------------------------------------------------------
    def _servo_due(self) -> None:
        """Between two stages of a tick: run a servo cycle that fell due (wall clock)."""
        if self.between_stages is not None:
            self.between_stages()

    def _redistribute(self, step, job: _SlowJob, between) -> FSMState:
        """Descend the stroke cost of the commanded shape in the FSM's null space.

        The PSM's share of each leg's usage (the modified shape's fit against the
        reference's) is held fixed while the reference shape is redistributed.
        """
        cfg = self.config
        if cfg.stroke_gain == 0.0 or float(job.fit.demand.max()) <= cfg.stroke_start:
            return step.state  # the commanded shape's last fit has no leg above the start
        extra = fit = None
        if job.psm_deforming:
            # the fit at the FSM's shape, for the PSM's share and the cost alike
            fit = fit_backbone(self.kin.backbone(step.previous_a), self.spec)
            extra = signed_demand(job.fit) - signed_demand(fit)
        between()
        h, grad = stroke_cost_gradient(
            self.kin, step.previous_a, self.spec, cfg.stroke_start, extra=extra,
            fit=fit,
        )  # fmt: skip
        if h == 0.0:
            return step.state
        state = null_space_descent(step, grad, cfg.stroke_gain, max_step=cfg.stroke_max_step)
        return state if np.all(np.isfinite(state.a)) else step.state

    def _position_rest_shape(self, state: FSMState, target: Pose) -> FSMState:
        """Place the FSM's rest shape on the end-pose target with the modal IK (2.8).

        As in the paper's FSM example, the end-point is placed first (IK, (3.3.1)) and the
        FSM then modifies the curve for the obstacles (3.3.7)-(3.3.8). The IK's step and
        shape-change limits keep large target moves well-behaved (the FSM's own one-step
        positioning is meant for the small corrections in between).
        """
        rest = state.rest_pose
        if rest is not None and all(  # as np.allclose(rest, target, atol=1e-9), on 3 floats
            abs(float(r) - v) <= 1e-9 + 1e-5 * abs(v)
            for r, v in zip(rest, (target.x, target.y, target.theta), strict=True)
        ):
            return state
        result = solve_ik(
            self._check_kin, target, state.a_rest, tolerance=1e-9,
            max_iterations=self.config.ik_iterations,
        )  # fmt: skip
        rest_pose = result.end_pose if result.converged else None
        return FSMState(result.a, state.offset, result.a + state.offset, rest_pose)

    def _placed_world(self, t: float):
        """The world at ``t``. A world whose obstacles are all static is placed once; one
        with moving obstacles is placed again only when an obstacle has moved (obstacles
        rest before and after their motion), so the geometry is built only when it changes.
        """
        world = self.world
        cached = self._placed_cache
        if cached is not None and cached[0] is world:
            if cached[2] is None or np.array_equal(world.offsets(t), cached[2]):
                return cached[1]
        placed = world.at(t)
        static = all(o.motion.is_static for o in world.obstacles)
        self._placed_cache = (world, placed, None if static else placed.offsets)
        return placed

    def _chain(self):
        measured = self.testbed.axes.measured_lengths().reshape(self.spec.n_bays, 3)
        return chain_forward(measured, self.spec)

    def _set_reference(self, reference: Backbone) -> None:
        self.reference = reference
        self._psm_for = None  # the PSM planner of this reference is built when first needed

    def _psm_planner(self) -> PSMPlanner:
        """The PSM planner (3.4.1)-(3.4.6) on the current reference backbone. The FSM changes
        the reference most slow cycles while the PSM is idle most of the time, so it is
        built on first use after each change."""
        cached = self._psm_for
        if cached is not None and cached[0] is self.reference:
            return cached[1]
        ir = self._ir_idx
        response = (
            ResponseFunction.triangle(self._half_width)
            if self.lsrf == "triangle"
            else ResponseFunction.raised_cosine(self._half_width)
        )
        psm = PSMPlanner(
            self.reference, self.sensors.s[ir], self.sensors.side[ir], response,
            n=self.config.grid,
        )  # fmt: skip
        self._psm_for = (self.reference, psm)
        return psm

    def _deform_within_strokes(self, amps: np.ndarray):
        """PSM deformation (3.4.5)-(3.4.6) scaled down, if need be, to stay inside the strokes.

        Clamping a fitted shape's legs would move the end effector (the clamped arm is no
        longer the end-holding curve). Instead the pushes are scaled by the largest factor
        in [0, 1] (bisection, ``psm_scale_steps`` halvings) whose fit needs no leg beyond
        ``escalation_usage`` of its stroke; the deformation is smaller but still holds the
        end pose exactly, and :meth:`_escalate` asks the FSM for the rest.
        Returns (backbone, fit, scale). The result is a function of the reference (its
        planner) and the pushes alone, and pushes often hold still (``ir_hold_s``): the
        last result is kept and given again, the same objects, while both are unchanged.
        """
        planner = self._psm_planner()
        key = amps.tobytes()
        last = self._deformed
        if last is not None and last[0] is planner and last[1] == key:
            if last[2][2] < 1.0:  # scaled down: the bisection saturated (see below)
                self._psm_saturated = True
            return last[2]
        result = self._deform_scaled(planner, amps)
        self._deformed = (planner, key, result)
        return result

    def _deform_scaled(self, planner: PSMPlanner, amps: np.ndarray):
        """:meth:`_deform_within_strokes` computed anew (the bisection over the scale)."""
        limit = self._usage_limit
        self._servo_due()
        curve = planner.deform(amps).backbone
        fit = fit_backbone(curve, self.spec)
        if fit.demand.max() <= limit:
            return curve, fit, 1.0
        lo, hi = 0.0, 1.0
        best = (self.reference, fit_backbone(self.reference, self.spec), 0.0)
        for _ in range(self.config.psm_scale_steps):
            mid = 0.5 * (lo + hi)
            c = planner.deform(amps * mid).backbone
            f = fit_backbone(c, self.spec)
            self._servo_due()
            if f.demand.max() <= limit:
                lo, best = mid, (c, f, mid)
            else:
                hi = mid
        self._psm_saturated = True
        return best

    def _ir_push_step(self, detected: np.ndarray, dt: float, t: float) -> PSMState:
        """Grow the push of detecting IR sensors, hold it for ``ir_hold_s`` after a detection
        clears, then relax it. Without the hold, a binary sensor at the edge of its range
        chatters: the push clears the detection, relaxes, detects again, and the arm keeps
        moving (and the end effector with it, through the servo's following error).
        """
        if not detected.any() and not self.psm_state.amplitudes.any():
            return self.psm_state  # nothing pushes and nothing detects: stays zero
        self._ir_last_detect[detected] = t
        held = ~detected & (t - self._ir_last_detect < self.config.ir_hold_s)
        return update_ir_push(self.psm_state, detected, dt, self.ir_push, held)

    def _command_shape(self, goal: Backbone, fit, dt: float) -> None:
        """Move the commanded shape toward ``goal`` and send its fitted legs.

        The legs may move at most ``leg_rate_fraction`` of the actuator speed per cycle.
        When the goal is farther than that, the commanded *curve* moves part of the way:
        points and angles are blended between the last commanded curve and the goal. Both
        hold the end pose, and so does every blend, so the arm stays on end-holding shapes
        while it moves (a straight line in leg space would not).

        A deformed goal (not the reference) is sent every cycle, even when it is the same
        shape as before (a held push, see :meth:`_deform_within_strokes`): the servo
        estimates its feed-forward velocity from consecutive commands.
        """
        if goal is self._curve_cmd and goal is self.reference and not self._rate_limited:
            return  # already there: the axes hold their last target
        goal_legs = fit.legs.reshape(-1)
        if not np.all(np.isfinite(goal_legs)):
            self.latch("solver_nan", "fitting", "fitting produced non-finite legs; arm held")
            return
        limit = self.config.leg_rate_fraction * self.testbed.axes.spec.v_max * dt
        largest = float(np.abs(goal_legs - self._legs_cmd).max())
        self._rate_limited = largest > limit
        if largest <= limit or self._curve_cmd is None:
            self._curve_cmd, legs = goal, goal_legs
        else:
            alpha = limit / largest
            prev = self._curve_cmd
            pts = prev.points + alpha * (goal.points - prev.points)
            th = prev.theta + alpha * (goal.theta - prev.theta)
            st = prev.stretch + alpha * (goal.stretch - prev.stretch)
            self._curve_cmd = Backbone(goal.s, pts, th, st)
            legs = fit_backbone(self._curve_cmd, self.spec).legs.reshape(-1)
            # The blend is nonlinear in the legs: never exceed the rate limit.
            step = legs - self._legs_cmd
            over = float(np.abs(step).max())
            if over > limit:
                legs = self._legs_cmd + step * (limit / over)
        self._legs_cmd = legs
        self.testbed.axes.command(legs)

    def _escalate(self, fit, detected: np.ndarray, t: float) -> None:
        """Flag PSM deformations that would need legs beyond their strokes (or singular)."""
        if not self._psm_active.any():
            return
        near = self._near_bays
        if near is None:  # bays within each IR sensor's response half-width, (k, bays)
            bay_mid = (np.arange(self.spec.n_bays) + 0.5) * self.spec.bay_height
            ir_s = self.sensors.s[self._ir_idx]
            near = self._near_bays = np.abs(bay_mid[None, :] - ir_s[:, None]) < self._half_width
        usage = fit.demand.max(axis=1)
        strained = (usage >= self._usage_limit * 0.95) | fit.singular
        if self._psm_saturated:
            strained |= usage >= usage.max() * 0.999  # the bays that stopped the push
            self._psm_saturated = False
        need = self._psm_active & detected & (near & strained[None, :]).any(axis=1)
        if need.any():
            newly = need & (self._escalated_until < t)
            self._escalated_until[need] = t + self.config.escalation_hold_s
            if newly.any():
                bays = tuple(int(b) for b in np.flatnonzero((near[newly] & strained).any(0)))
                self.escalations.append(
                    Escalation(
                        tuple(int(i) for i in self._ir_ids[newly]), bays,
                        "PSM deformation needs legs near or beyond their strokes", t,
                    )
                )  # fmt: skip

    def _check_silence(self, t: float) -> None:
        limit = self.config.sensor_silence_periods
        sweep = self.testbed.driver.sonar_sweep_s
        ir = self.config.ir_period_s
        for sid, seen in self._last_seen.items():
            period = sweep if self.sensors.us[self._sensor_row[sid]] else ir
            if t - seen > limit * period + 2 * ir:
                self.latch(
                    "sensor_silent", f"sensor {sid}",
                    f"sensor {sid} gave no reading for {t - seen:.3f} s "
                    f"(> {limit:g} periods of {period * 1e3:g} ms)",
                )  # fmt: skip

    def _task(self, t: float, dt: float) -> None:
        """Move the end-pose target (via points, jog with watchdog, homing)."""
        cfg = self.config
        if self.task_mode == "executing" and self.via_index < len(self.via):
            goal = self.via[self.via_index]
            d = self.target.error_to(goal)
            # The target waits while the legs are still catching up with the last shape, so
            # the path is paced by what the actuators can do.
            step = (
                np.zeros(3)
                if self._rate_limited
                else _limit(d, cfg.task_speed * dt, cfg.task_rate * dt)
            )
            self.target = Pose.from_array(self.target.as_array() + step)
            end = self._frame.chain.frames[-1]  # realised (measured legs)
            if np.allclose(step, d) and math.hypot(goal.x - end[0], goal.y - end[1]) < (
                cfg.via_tolerance
            ):
                self.via_index += 1
                if self.via_index >= len(self.via):
                    self.task_mode = "idle"
        elif self.task_mode == "jogging":
            age = t - self._jog.t
            ramp = 1.0 - (age - cfg.jog_timeout_s) / (cfg.jog_stop_s - cfg.jog_timeout_s)
            scale = min(1.0, max(0.0, ramp))
            v = self._jog.velocity * scale
            if scale == 0.0:
                self.task_mode = "idle"
            else:
                self.target = Pose.from_array(self._jog_step(v, dt))
        elif self.task_mode == "homing":
            a_rest = self.fsm_state.a_rest
            norm = float(np.linalg.norm(a_rest))
            rate = cfg.task_rate * dt
            a_new = a_rest * max(0.0, 1.0 - rate / norm) if norm > rate else np.zeros_like(a_rest)
            self.fsm_state = FSMState.from_parts(a_new, self.fsm_state.offset)
            self.target = Pose.from_array(self._check_kin.end_pose(a_new))
            if norm <= rate:
                self.task_mode = "idle"

    def _jog_step(self, v: np.ndarray, dt: float) -> np.ndarray:
        """The next jog target (3,): at the edge of the workspace (``jog_reach`` of the arm's
        length from the base) the outward part of the velocity is dropped, so a sideways jog
        of the straight arm slides along the edge instead of stopping or leaving it."""
        p = self.target.as_array()
        r = math.hypot(p[0], p[1])
        edge = self.config.jog_reach * self.length
        v = v.copy()
        if r > 0.0 and r >= edge:
            radial = (v[0] * p[0] + v[1] * p[1]) / r
            if radial > 0.0:
                v[0] -= radial * p[0] / r
                v[1] -= radial * p[1] / r
        q = p + v * dt
        rq = math.hypot(q[0], q[1])
        if rq > max(r, edge):  # the tangential step's second-order outward drift
            q[:2] *= max(r, edge) / rq
        return q

    # -- snapshot -----------------------------------------------------------------------
    def note_timing(self, timing: tuple[LoopTiming, ...], overran: bool) -> None:
        """Scheduler feedback: loop statistics, and whether the last fast cycle overran."""
        self.timing = timing
        if self.t - self._t_start < self.config.overrun_grace_s:
            return  # start-up: caches warm, the first cycles are slow by nature
        self._overruns_in_a_row = self._overruns_in_a_row + 1 if overran else 0
        if self._overruns_in_a_row >= self.config.overrun_limit:
            self.latch(
                "loop_overrun", "fast loop",
                f"{self._overruns_in_a_row} consecutive fast-loop overruns",
            )  # fmt: skip

    @property
    def applied(self) -> int:
        """Commands applied by the newest published fast cycle (see :attr:`queued`)."""
        return self._frame.applied

    def snapshot(self) -> Snapshot:
        """The snapshot of the newest fast cycle (thread-safe).

        Each fast cycle publishes an immutable :class:`_Frame` of references; the full
        :class:`Snapshot` (sensor states, truss, clearances) is derived from it on first
        request and cached, so the loop never pays for snapshots nobody reads.
        """
        frame = self._frame
        cached = self._snapshot
        if cached is not None and cached[0] is frame:
            return cached[1]
        snap = _build_snapshot(frame)
        self._snapshot = (frame, snap)
        return snap

    def _publish(self, chain=None, placed=None) -> None:
        chain = self._chain() if chain is None else chain
        placed = self.world.at(self.t) if placed is None else placed
        physics = self.testbed.physics
        self._frame = _Frame(
            t=self.t,
            cycle=self.cycle,
            applied=self._applied,
            mode=self._mode(),
            estop=self.estop,
            faults=tuple(self.faults.values()),
            chain=chain,
            true_legs=self.testbed.axes.true_lengths.copy(),
            target=self.target.as_array(),
            reference=self.reference.points,
            modified=self._modified.points,
            legs_cmd=self._legs_cmd.reshape(self.spec.n_bays, 3),
            latest=dict(self._latest),
            sensors=self.sensors,
            positions=physics.positions,
            axes=physics.axes,
            psm_amplitudes=self.psm_state.amplitudes,
            psm_active=tuple(int(i) for i in self._ir_ids[self._psm_active]),
            fsm_active=tuple(int(i) for i in self._fsm_id_array[self._fsm_active]),
            escalations=tuple(self.escalations),
            via=tuple(self.via),
            via_index=self.via_index,
            world=self.world,
            placed=placed,
            timing=self.timing,
            settings={
                "fsm": self.fsm_enabled,
                "psm": self.psm_enabled,
                "lsrf": self.lsrf,
                "fsm_push_gain": self.fsm_config.push_gain,
                "safety_distance": self.fsm_config.safe_distance,
                "psm_push_rate": self.ir_push.growth_rate,
            },
        )

    def _fsm_ids(self) -> np.ndarray:
        return np.concatenate([self.sensors.ids[self._us_side_idx], self._ir_ids])

    def _mode(self) -> str:
        if self.estop:
            return "estop"
        if self.faults:
            return "fault"
        return self.task_mode


# -- snapshots --------------------------------------------------------------------------
@dataclass(frozen=True)
class _Frame:
    """What one fast cycle publishes: references to values no one mutates afterwards."""

    t: float
    cycle: int
    applied: int
    mode: str
    estop: bool
    faults: tuple
    chain: object
    true_legs: np.ndarray
    target: np.ndarray
    reference: np.ndarray
    modified: np.ndarray
    legs_cmd: np.ndarray
    latest: dict
    sensors: SensorArray
    positions: np.ndarray
    axes: np.ndarray
    psm_amplitudes: np.ndarray
    psm_active: tuple
    fsm_active: tuple
    escalations: tuple
    via: tuple
    via_index: int
    world: World
    placed: object
    timing: tuple
    settings: dict


def _build_snapshot(f: _Frame) -> Snapshot:
    chain = f.chain
    spec = chain.spec
    end = chain.frames[-1]
    err = f.target - end
    err[2] = wrap_angle(err[2])
    faulted = {fault.source: fault.name for fault in f.faults}
    sensors = []
    for k, sp in enumerate(f.sensors.specs):
        r = f.latest.get(sp.id)
        sensors.append(
            SensorState(
                sp.id, sp.name, sp.kind, sp.s, 0 if sp.side == "front" else int(sp.side),
                (float(f.positions[k, 0]), float(f.positions[k, 1])),
                (float(f.axes[k, 0]), float(f.axes[k, 1])),
                sp.half_angle, sp.max_range,
                None if r is None else r.distance,
                None if r is None else r.detected,
                None if r is None else r.t,
                None if r is None else f.t - r.t,
                faulted.get(f"sensor {sp.id}"),
            )
        )  # fmt: skip
    truss = chain.segments()
    obstacles = []
    min_clear = math.inf
    for shape, c in zip(f.placed.obstacles, clearances(f.placed, truss), strict=True):
        min_clear = min(min_clear, c)
        obstacles.append(_obstacle_state(shape, f.world, c))
    return Snapshot(
        t=f.t,
        cycle=f.cycle,
        applied=f.applied,
        mode=f.mode,
        estop=f.estop,
        faults=f.faults,
        end_pose=_ro(end),
        end_target=_ro(f.target),
        end_error=_ro(err),
        reference=_ro(f.reference),
        modified=_ro(f.modified),
        frames=_ro(chain.frames),
        truss=_ro(truss),
        legs_commanded=_ro(f.legs_cmd),
        legs_measured=_ro(chain.legs),
        stroke_usage=_ro(stroke_usage(chain.legs, spec)),
        sensors=tuple(sensors),
        psm_amplitudes=_ro(f.psm_amplitudes),
        psm_active=f.psm_active,
        fsm_active=f.fsm_active,
        escalations=f.escalations,
        via_points=_ro(np.array([v.as_array() for v in f.via]).reshape(-1, 3)),
        via_index=f.via_index,
        obstacles=tuple(obstacles),
        min_clearance=min_clear,
        timing=f.timing,
        settings=dict(f.settings),
    )


# -- helpers ----------------------------------------------------------------------------
def _schedule(config: ControllerConfig):
    from console.testbed.driver import PollSchedule

    return PollSchedule(sonar_interval_s=config.sonar_interval_s, ir_period_s=config.ir_period_s)


def _ro(a) -> np.ndarray:
    arr = np.array(a, dtype=float)
    arr.setflags(write=False)
    return arr


def _limit(d: np.ndarray, max_dist: float, max_angle: float) -> np.ndarray:
    """Scale a pose step (3,) so that |Δxy| ≤ max_dist and |Δθ| ≤ max_angle."""
    scale = 1.0
    dist = math.hypot(d[0], d[1])
    if dist > max_dist:
        scale = min(scale, max_dist / dist)
    if abs(d[2]) > max_angle:
        scale = min(scale, max_angle / abs(d[2]))
    return d * scale


def truss_samples(truss: np.ndarray, per_segment: int = 4) -> np.ndarray:
    """Points along every truss segment (m), shape (n_seg·(per_segment+1), 2)."""
    w = np.linspace(0.0, 1.0, per_segment + 1)[None, :, None]
    pts = truss[:, None, 0, :] * (1.0 - w) + truss[:, None, 1, :] * w
    return pts.reshape(-1, 2)


def clearances(placed: PlacedWorld, truss: np.ndarray) -> list[float]:
    """Each obstacle's clearance (m, world order) to the truss (n_seg, 2, 2): the least
    signed distance over :func:`truss_samples` (negative: inside a solid obstacle)."""
    return placed.obstacle_distances(truss_samples(truss)).min(axis=0).tolist()


def _shape_of(cmd, oid: str):
    if isinstance(cmd, AddCircle):
        return Circle(oid, (cmd.x, cmd.y), cmd.radius)
    if isinstance(cmd, AddPolygon):
        return ConvexPolygon(oid, [(p.x, p.y) for p in cmd.vertices])
    return Wall(oid, (cmd.a.x, cmd.a.y), (cmd.b.x, cmd.b.y))


def reference_point(shape) -> np.ndarray:
    """The point an operator drags: circle centre, polygon vertex mean, wall midpoint (2,)."""
    if isinstance(shape, Circle):
        return np.asarray(shape.center, dtype=float)
    if isinstance(shape, ConvexPolygon):
        return np.asarray(shape.vertices, dtype=float).mean(axis=0)
    return 0.5 * (np.asarray(shape.a, dtype=float) + np.asarray(shape.b, dtype=float))


def move_obstacle_to(world: World, obstacle_id: str, xy) -> World:
    """The world with ``obstacle_id`` held (static) with its reference point at ``xy`` (m)."""
    home = world.obstacles[world.index(obstacle_id)].shape
    return world.with_moved(obstacle_id, np.asarray(xy, dtype=float) - reference_point(home))


def _fresh_id(ids) -> str:
    k = 1
    while f"obstacle-{k}" in ids:
        k += 1
    return f"obstacle-{k}"


def _obstacle_state(placed_shape, world: World, clearance: float) -> ObstacleState:
    moving = not world.obstacles[world.index(placed_shape.id)].motion.is_static
    if isinstance(placed_shape, Circle):
        return ObstacleState(
            placed_shape.id, "circle", _ro([placed_shape.center]), placed_shape.radius, moving,
            clearance,
        )  # fmt: skip
    if isinstance(placed_shape, ConvexPolygon):
        return ObstacleState(
            placed_shape.id, "polygon", _ro(placed_shape.vertices), 0.0, moving, clearance
        )
    return ObstacleState(
        placed_shape.id, "wall", _ro([placed_shape.a, placed_shape.b]), placed_shape.thickness,
        moving, clearance,
    )  # fmt: skip
