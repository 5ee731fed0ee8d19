"""Everything that parametrises a controller (SI units): mechanism, sensors, world, rates,
planner gains, safety limits."""

from __future__ import annotations

from dataclasses import dataclass, replace

from planner.fsm import FSMConfig
from planner.mechanism import VGTSpec
from planner.obstacle_map import OBSTACLE_MAP_BOUNDS
from planner.psm import IRPushModel
from planner.sensors import SensorArray, named_layout
from planner.world import World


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
        FSM gains (push gain, safety distance, damping, spring). The default measures steps
        by the backbone's motion (``metric="backbone"``) and holds an obstacle point's
        intrusion with a release of 0.1 per cycle: together they remove the limit cycles
        of the paper's modal form on this 4.88 m arm (``planner.fsm``, "Limit cycles").
        Its ``max_offset_step`` is then in m of RMS backbone motion per cycle: 0.02 m, above
        what the default push asks (≤ g d_s = 0.015 m of point motion per cycle).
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
    leg_accel_fraction : float
        Leg commands change their speed by at most this fraction of the actuators'
        acceleration limit (the step between two cycles' commands, of the leg that moves
        most), and slow down in time to stop at their goal: the axes can follow such
        commands alike, so the realised arm stays on the planned (end-holding) shapes
        instead of lagging more in some legs than in others.
    fsm_leg_share : float
        Share of the legs' travel in one slow cycle (``leg_rate_fraction`` x v_max x
        ``sonar_interval_s``) the FSM's null-space motion may ask of the reference per
        cycle (inf: no limit). Below 1 the legs keep up with the avoidance, and the rest of
        their travel is left for the task's own motion, which would otherwise wait for them
        for as long as the avoidance asks (``SlowPlanner.within_leg_step``).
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
    sensor_buses : int or None
        Sensor buses carrying ``sensors`` (each addresses 256; default the fewest that
        hold them all: one for the paper's layout, two for the 311 of the ``skin``).
    contact_enabled : bool
        Test the realised truss against every obstacle each fast cycle and latch a
        ``contact`` fault on an overlap (``console.runtime.contact``).
    obstacle_map : bool
        Keep the short-term obstacle map (``planner.obstacle_map``) and act on it: its
        points in an IR station's strip push that station's PSM, and they are the slow
        job's ``obstacle_points``. False: no map, no effect (the runs of a controller
        without one, bit for bit).
    obstacle_map_decay_s : float
        The map's decay time τ (s): a point no reading sees again is forgotten this long
        after it was last seen (``planner.obstacle_map.OBSTACLE_MAP_BOUNDS``).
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
    fsm: FSMConfig = FSMConfig(
        push_gain=0.05,
        # 0.10 m, about the IR's 4-in reach: a stopped obstacle further out does not keep
        # a push on that, with the end held, bulges the rest of the arm toward obstacles
        # no sensor sees any more (benchmarks/bench_avoidance.py; 0.30 m before).
        safe_distance=0.10,
        spring=0.02,
        metric="backbone",
        hold_release=0.1,
        max_offset_step=0.02,
    )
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
    leg_accel_fraction: float = 0.5
    fsm_leg_share: float = 0.5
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
    sensor_buses: int | None = None
    contact_enabled: bool = True
    obstacle_map: bool = True
    obstacle_map_decay_s: float = 2.0

    def __post_init__(self):
        if not isinstance(self.obstacle_map, bool):
            raise ValueError(f"Expected `obstacle_map` to be a bool, got {self.obstacle_map!r}")
        OBSTACLE_MAP_BOUNDS["decay_s"].check("obstacle_map_decay_s", self.obstacle_map_decay_s)
        for name in ("fsm_leg_share", "leg_accel_fraction"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not v > 0.0:
                raise ValueError(f"Expected `{name}` to be a number > 0 (inf: no limit), got {v!r}")

    @classmethod
    def testbed(
        cls,
        world: World | None = None,
        *,
        layout: str = "testbed",
        extra_ir: bool = False,
        **kwargs,
    ) -> ControllerConfig:
        """The paper's testbed (assumed VGT dimensions) in a world, with a named sensor
        layout (``planner.sensors.named_layout``): ``"testbed"`` (20 IR + 11 US, + 24 IR
        with ``extra_ir``) or ``"skin"`` (300 IR + the 11 sonars)."""
        world = World() if world is None else world
        spec = kwargs.pop("spec", VGTSpec.paper())
        specs = named_layout(layout, spec.length, spec.n_bays, extra_ir=extra_ir)
        return cls(spec=spec, sensors=SensorArray(specs), world=world, **kwargs)

    def with_layout(self, layout: str) -> ControllerConfig:
        """This configuration with a named sensor layout (default models, fewest buses)."""
        specs = named_layout(layout, self.spec.length, self.spec.n_bays)
        return replace(self, sensors=SensorArray(specs), sensor_buses=None)


def poll_schedule(config: ControllerConfig):
    """The bus driver's polling schedule for ``config``."""
    from console.testbed.driver import PollSchedule

    return PollSchedule(sonar_interval_s=config.sonar_interval_s, ir_period_s=config.ir_period_s)
