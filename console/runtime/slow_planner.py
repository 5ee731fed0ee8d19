"""The slow loop's planning: a pure function from a frozen job to a result.

Each slow cycle (the paper's workstation, §4.3) the task planner's end-pose target is
reached by the FSM's rest shape (modal IK (2.8), as in the paper's FSM example the end
point is placed first, (3.3.1)), the FSM step (3.3.2)-(3.3.8) modifies it for the
obstacle points, the stroke cost is descended in the FSM's null space (PSM → FSM
escalation, ``planner.redistribution``), and a new reference backbone is built if the
participation factors moved. :meth:`SlowPlanner.plan` reads only its :class:`SlowJob` and
what never changes after construction, so it may run on another thread
(:mod:`console.runtime.slow_worker`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.fsm import FSMConfig, FSMState, fsm_step
from planner.ik import solve_ik
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec
from planner.pose import Pose
from planner.redistribution import null_space_descent, signed_demand, stroke_cost_gradient


@dataclass(frozen=True)
class SlowJob:
    """The inputs of one slow-loop planning, gathered in the loop thread.

    ``distances`` (n_fsm_points,) m are the sonar ranges and escalated IR points (inf: no
    obstacle); ``fit`` the commanded shape's last fit; ``reference_a`` (N,) the factors
    the current reference was built from; ``via_solution`` (N,) the reachability check's
    shape for the via point the target stands on (None elsewhere); ``obstacle_points``
    (M, 2) m, base frame, the mapped obstacle points every backbone point is kept clear of
    (whole-arm rows and clearance guard of ``planner.clearance``; None or empty: none, and
    the planning is exactly the sensor-point FSM; with ``fsm_enabled`` False they are
    carried but not used).
    """

    generation: int
    target: Pose
    state: FSMState
    distances: np.ndarray
    fsm_config: FSMConfig
    fsm_enabled: bool
    fit: object
    psm_deforming: bool
    reference_a: np.ndarray
    via_solution: np.ndarray | None = None
    obstacle_points: np.ndarray | None = None


@dataclass(frozen=True)
class SlowResult:
    """The rest shape placed on the target, then the FSM's state and active points and the
    new reference (None: unchanged), or a fault (name, source, message)."""

    generation: int
    positioned: FSMState
    state: FSMState | None = None
    active: np.ndarray | None = None
    reference: Backbone | None = None
    fault: tuple[str, str, str] | None = None


def _nothing() -> None:
    return None


@dataclass(frozen=True)
class SlowTuning:
    """The slow planner's fixed parameters (see ``ControllerConfig`` for each).

    ``stroke_limit``: stroke usage (the fit's demand) the FSM's null-space motion may not
    drive the reference above (the shape commander's ``usage_limit``; inf: no limit), see
    :meth:`SlowPlanner.within_strokes`; ``stroke_halvings`` the bisection's halvings.
    ``leg_step``: the largest change of any leg (m) the FSM's null-space motion may ask of
    the reference in one slow cycle (inf: no limit), see :meth:`SlowPlanner.within_leg_step`.
    """

    stroke_start: float
    stroke_gain: float
    stroke_max_step: float
    ik_iterations: int
    reference_tolerance: float
    stroke_limit: float = math.inf
    stroke_halvings: int = 6
    leg_step: float = math.inf


class SlowPlanner:
    """Plans slow cycles for one arm.

    Parameters
    ----------
    kin : ModalKinematics
        FSM kinematics with the obstacle points (side sonars, then IR sensors).
    check_kin : ModalKinematics
        The same modes without query points (IK of the rest shape).
    spec : VGTSpec
        The mechanism.
    sides : ndarray, shape (n_fsm_points,)
        Side (+1 / −1) of each obstacle point's sensor.
    tuning : SlowTuning
    """

    def __init__(self, kin: ModalKinematics, check_kin: ModalKinematics, spec: VGTSpec,
                 sides: np.ndarray, tuning: SlowTuning):  # fmt: skip
        self.kin, self.check_kin, self.spec = kin, check_kin, spec
        self.sides, self.tuning = sides, tuning

    def plan(self, job: SlowJob, between=_nothing) -> SlowResult:
        """One slow cycle's planning; ``between`` (in place only) runs a servo cycle that
        fell due between two stages."""
        positioned = self.position_rest_shape(job.state, job.target, job.via_solution)
        between()
        # FSM off: no avoidance at all, neither from the sensors (their distances are inf)
        # nor from the mapped points (the map still feeds the PSM)
        points = job.obstacle_points if job.fsm_enabled else None
        try:
            step = fsm_step(self.kin, positioned, job.target, job.distances, self.sides,
                            job.fsm_config, obstacle_points=points)  # fmt: skip
        except ValueError as exc:
            fault = ("solver_error", "fsm", f"FSM step refused its input: {exc}")
            return SlowResult(job.generation, positioned, fault=fault)
        if not np.all(np.isfinite(step.state.a)):
            fault = ("solver_nan", "fsm", "FSM produced a non-finite shape; arm held")
            return SlowResult(job.generation, positioned, fault=fault)
        between()
        state = self._redistribute(step, job, between) if job.fsm_enabled else step.state
        between()
        if job.fsm_enabled and math.isfinite(self.tuning.leg_step):
            state = self.within_leg_step(step, state, between)
            between()
        reference = None
        moved = float(np.max(np.abs(state.a - job.reference_a)))
        if moved > self.tuning.reference_tolerance:
            reference = self.kin.backbone(state.a)
            between()
            if job.fsm_enabled and math.isfinite(self.tuning.stroke_limit):
                kept = self.within_strokes(step, state, reference, between)
                if kept is not state:
                    state, reference = kept, None
                    if float(np.max(np.abs(state.a - job.reference_a))) > (
                        self.tuning.reference_tolerance
                    ):
                        reference = self.kin.backbone(state.a)
        return SlowResult(job.generation, positioned, state, step.active, reference)

    def within_strokes(self, step, state: FSMState, reference: Backbone,
                       between=_nothing) -> FSMState:  # fmt: skip
        """The FSM's new shape with its null-space motion scaled to what the strokes allow.

        The FSM knows the modes, not the legs: its avoidance (whole-arm rows in particular)
        can ask for a shape whose fitted legs lie beyond their strokes, and the clamped
        legs then bend the realised arm off the end-holding curve (the end drifts, the arm
        may swing into what it avoids). As the PSM's push (``ShapeCommander``), the
        cycle's motion beyond the positioning is scaled: with base = a(t) + rest step +
        J_e^+ δx (positioning, never scaled) and v = a_new − base, the largest α in [0, 1]
        (bisection, ``stroke_halvings`` halvings) whose fit needs no leg beyond
        max(``stroke_limit``, the base's own demand) is kept; a shape already beyond the
        limit may move back inside but not further out. ``reference`` is the backbone of
        ``state.a``. Returns ``state`` itself when it fits.
        """
        limit = self.tuning.stroke_limit
        if float(fit_backbone(reference, self.spec).demand.max()) <= limit:
            return state
        base = _positioned(step)
        free = state.a - base
        bound = max(limit, self._demand(base))
        between()
        lo, hi = 0.0, 1.0
        for _ in range(self.tuning.stroke_halvings):
            mid = 0.5 * (lo + hi)
            if self._demand(base + mid * free) <= bound:
                lo = mid
            else:
                hi = mid
            between()
        a = base + lo * free
        return state._replace(offset=a - state.a_rest, a=a)

    def within_leg_step(self, step, state: FSMState, between=_nothing) -> FSMState:
        """The FSM's new shape with its null-space motion scaled to what the legs can follow.

        The FSM moves in mode space at its own rate (3.3.4); the legs follow the reference
        at most ``leg_rate_fraction`` of the actuator speed (``ShapeCommander``). A cycle that
        asks for more than the legs can do in one slow cycle leaves the commanded shape
        lagging its goal: the legs then move on leg-space blends, which do not hold the end
        pose, and the task target waits for them (it is paced by the legs) for as long as
        the avoidance keeps asking. So, as :meth:`within_strokes` does for the strokes, the
        cycle's motion beyond the positioning is scaled: with base = a(t) + rest step +
        J_e^+ δx (never scaled) and v = a_new − base, a_new becomes base + α v with
        α = min(1, ``leg_step`` / max_j |l_j(a_new) − l_j(base)|), l the fitted legs (m).
        The legs are close to linear in a over one cycle's motion, so α is first order
        (one fit of each shape); the FSM's own pushing (its next cycle reads the new
        distances) makes up for any rounding of it. Returns ``state`` itself when it fits.
        """
        base = _positioned(step)
        free = state.a - base
        if not free.any():
            return state
        legs = self._legs(state.a)
        between()
        largest = float(np.max(np.abs(legs - self._legs(base))))
        if largest <= self.tuning.leg_step:
            return state
        a = base + (self.tuning.leg_step / largest) * free
        return state._replace(offset=a - state.a_rest, a=a)

    def _fit(self, a: np.ndarray):
        """The fit (FitResult) of shape a (N,) to the mechanism's legs."""
        return fit_backbone(self.check_kin.backbone(a), self.spec)

    def _legs(self, a: np.ndarray) -> np.ndarray:
        """The fitted legs (30,) m of shape a (N,)."""
        return self._fit(a).legs.reshape(-1)

    def _demand(self, a: np.ndarray) -> float:
        """Largest stroke usage the fit of shape a (N,) needs (> 1: beyond a limit)."""
        return float(self._fit(a).demand.max())

    def is_light(self, job: SlowJob) -> bool:
        """The job is an arm at rest: its rest shape already on the target, no obstacle
        point, no PSM deformation and no leg above the stroke cost's start. Its planning is
        one FSM step without obstacle rows (tens of µs), cheap enough for the loop thread:
        a wall-clock service plans it in place instead of waking its planning thread."""
        return (
            _at(job.state.rest_pose, job.target)
            and not np.isfinite(job.distances).any()
            and (
                not job.fsm_enabled
                or job.obstacle_points is None
                or np.size(job.obstacle_points) == 0
            )
            and not job.psm_deforming
            and float(job.fit.demand.max()) <= self.tuning.stroke_start
        )

    def _redistribute(self, step, job: SlowJob, between) -> FSMState:
        """Descend the stroke cost of the commanded shape in the FSM's null space.

        The PSM's share of each leg's usage (the modified shape's fit against the
        reference's) is held fixed while the reference shape is redistributed.
        """
        tu = self.tuning
        if tu.stroke_gain == 0.0 or float(job.fit.demand.max()) <= tu.stroke_start:
            return step.state  # the commanded shape's last fit has no leg above the start
        extra = fit = None
        if job.psm_deforming:
            # the fit at the FSM's shape, for the PSM's share and the cost alike
            fit = fit_backbone(self.kin.backbone(step.previous_a), self.spec)
            extra = signed_demand(job.fit) - signed_demand(fit)
        between()
        h, grad = stroke_cost_gradient(self.kin, step.previous_a, self.spec, tu.stroke_start,
                                       extra=extra, fit=fit)  # fmt: skip
        if h == 0.0:
            return step.state
        state = null_space_descent(step, grad, tu.stroke_gain, max_step=tu.stroke_max_step)
        return state if np.all(np.isfinite(state.a)) else step.state

    def position_rest_shape(self, state: FSMState, target: Pose,
                            via_solution: np.ndarray | None = None) -> FSMState:  # fmt: skip
        """Place the FSM's rest shape on the end-pose target with the modal IK (2.8).

        The IK's step and shape-change limits keep large target moves well-behaved (the
        FSM's own one-step positioning is meant for the small corrections in between).
        The solve starts from the rest shape; at a via point where that does not converge
        it starts again from the shape the via point's reachability check found.
        """
        if _at(state.rest_pose, target):
            return state
        iterations = self.tuning.ik_iterations
        result = solve_ik(self.check_kin, target, state.a_rest, tolerance=1e-9,
                          max_iterations=iterations)  # fmt: skip
        if not result.converged and via_solution is not None:
            result = solve_ik(self.check_kin, target, via_solution, tolerance=1e-9,
                              max_iterations=iterations)  # fmt: skip
        rest_pose = result.end_pose if result.converged else None
        return state._replace(a_rest=result.a, a=result.a + state.offset, rest_pose=rest_pose)


def _positioned(step) -> np.ndarray:
    """a(t) + rest step + J_e^+ δx (N,): the cycle's shape before its null-space motion,
    the part of an FSM step (``FSMStep``) the stroke and leg-rate scalings never scale."""
    return step.previous_a + step.rest_step + step.positioning


def _at(rest, target: Pose) -> bool:
    """The rest pose (3,) (or None) is on ``target``: as np.allclose(rest, target,
    atol=1e-9), on 3 floats."""
    return rest is not None and all(
        abs(float(r) - v) <= 1e-9 + 1e-5 * abs(v)
        for r, v in zip(rest, (target.x, target.y, target.theta), strict=True)
    )
