"""The shape commander (fast loop): PSM deformation, fitting, escalation, leg commands.

Each fast cycle it grows or relaxes the PSM push of the detecting IR sensors, deforms the
FSM's reference backbone locally (3.4.1)-(3.4.6) within what the strokes allow, fits the
30 legs to it, flags escalations to the FSM and moves the leg commands toward the fitted
legs at a bounded rate. On a hold it freezes the legs at their measured lengths.
"""

from __future__ import annotations

import math

import numpy as np

from console.runtime.escalation import Escalator
from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.psm import IRPushModel, PSMPlanner, PSMState, update_ir_push
from planner.response import ResponseFunction, adjacent_spacing, default_half_width

_count, _sum = np.count_nonzero, np.add.reduce  # cheaper than .any() on these small arrays


def _nothing() -> None:
    return None


#: w / spacing of the PSM response (``planner.response.default_half_width``'s factor).
HALF_WIDTH_FACTOR = 1.1


def psm_half_width(ir_s: np.ndarray, ir_sides: np.ndarray, bay_height: float) -> float:
    """The PSM response half-width (m) for IR sensors at ``ir_s`` (k,) m on ``ir_sides`` (k,).

    The paper's default, a little more than the spacing of adjacent sensors on one side
    (``default_half_width``), but never less than that of one bay: the arm bends bay by
    bay, so a dense skin (a sensor every few cm) tells where an obstacle is, not how
    sharp a bump the mechanism can make. The paper's layout (one IR per side per bay)
    keeps its value exactly.
    """
    spacing = adjacent_spacing(ir_s, ir_sides)
    if spacing >= bay_height * (1.0 - 1e-9):
        return default_half_width(ir_s, HALF_WIDTH_FACTOR, sides=ir_sides)
    return HALF_WIDTH_FACTOR * bay_height


def fit_usage_limit(config) -> float:
    """Stroke usage a commanded shape's fitted legs may reach (``ControllerConfig``):
    ``escalation_usage`` of the range left by the stroke margin. Beyond it the legs would
    be clamped, which bends the realised arm off the planned (end-holding) curve."""
    spec = config.spec
    margin = spec.stroke_margin / float(np.min(spec.half_stroke))
    return config.escalation_usage * (1.0 - margin)


def fsm_leg_step(config, v_max: float) -> float:
    """The largest leg change (m) the FSM may ask of the reference in one slow cycle:
    ``ControllerConfig.fsm_leg_share`` of what the legs travel in it at ``v_max`` (m/s, the
    actuators' speed limit) x ``leg_rate_fraction``."""
    return config.fsm_leg_share * config.leg_rate_fraction * v_max * config.sonar_interval_s


class ShapeCommander:
    """What the fast loop commands for one arm.

    Parameters
    ----------
    config : ControllerConfig
        Mechanism, sensors and the PSM / leg-rate parameters.
    testbed : Testbed
        Its ``axes`` receive the leg commands (read each time: they may be replaced by a
        servo process's proxy).
    reference : Backbone
        The first reference backbone.
    ir_idx : ndarray, shape (k,)
        Rows of the IR sensors in ``config.sensors``.
    between : callable
        Runs a servo cycle that fell due between two stages (wall clock).
    """

    def __init__(self, config, testbed, reference: Backbone, ir_idx: np.ndarray,
                 between=_nothing):  # fmt: skip
        self.config, self.spec, self.testbed = config, config.spec, testbed
        self.between = between
        spec, sensors = config.spec, config.sensors
        self.ir_s, self.ir_sides = sensors.s[ir_idx], sensors.side[ir_idx]
        self.half_width = psm_half_width(self.ir_s, self.ir_sides, spec.bay_height)
        self.lsrf = config.lsrf
        self.ir_push: IRPushModel = config.ir_push
        self.psm_state = PSMState.zeros(ir_idx.size)
        self.ir_last_detect = np.full(ir_idx.size, -np.inf)
        # Usage the fitted legs may reach before clamping (the stroke margin) would bend the
        # realised arm off the planned curve, scaled by the escalation threshold.
        self.usage_limit = fit_usage_limit(config)
        self.escalator = Escalator(self.ir_s, sensors.ids[ir_idx], self.half_width,
                                   spec.bay_height, spec.n_bays, self.usage_limit,
                                   config.escalation_hold_s)  # fmt: skip
        self.set_reference(reference)
        self.fit = fit_backbone(reference, spec)
        self._fit_source = reference
        self.modified = reference
        self._curve_cmd: Backbone | None = reference
        self.legs_cmd = np.tile(spec.nominal_legs, spec.n_bays)
        self.rate_limited = False
        self._pace = 0.0  # the last cycle's step (largest leg change, m)
        self._cycles_per_slow = max(1.0, round(config.sonar_interval_s / config.ir_period_s))
        self._saturated = False
        self._deformed = None  # the last PSM result: (planner, pushes' bytes, result)
        self.reuse_deformations = True  # False recomputes a held push every cycle (tests)
        self.psm_active = np.zeros(ir_idx.size, dtype=bool)

    # -- reference and settings ----------------------------------------------------------
    def set_reference(self, reference: Backbone) -> None:
        self.reference = reference
        self._psm_for = None  # the PSM planner of this reference is built when first needed

    def set_lsrf(self, lsrf: str) -> None:
        if lsrf != self.lsrf:
            self.lsrf = lsrf
            self.set_reference(self.reference)

    @property
    def deforming(self) -> bool:
        """The PSM deforms the commanded shape away from the reference."""
        return bool(_count(self.psm_active)) and self.modified is not self.reference

    # -- fast tick ----------------------------------------------------------------------
    def step(self, detected: np.ndarray, dt: float, t: float, *, psm_enabled: bool,
             holding: bool) -> str:  # fmt: skip
        """One fast cycle after sensing; ``detected`` (k,) IR flags. Returns '' or the
        message of a fault to latch (non-finite legs)."""
        if psm_enabled and not holding:
            self.psm_state = self._ir_push_step(detected, dt, t)
        elif not psm_enabled:
            self.psm_state = PSMState.zeros(detected.size)
        amps = self.psm_state.amplitudes
        self.psm_active = amps > 0.0
        pushing = bool(_count(self.psm_active))
        if pushing:
            self.modified, self.fit, scale = self.deform_within_strokes(amps)
            self._fit_source = self.modified
            if scale < 1.0:  # PSM did what it could; the rest is the FSM's (escalation)
                self.psm_state = PSMState(amps * scale)
        else:
            self.modified = self.reference
        if self.modified is not self._fit_source:  # refit only when the goal shape changed
            self.fit = fit_backbone(self.modified, self.spec)
            self._fit_source = self.modified
        fit = self.fit
        self.between()
        if pushing:
            self.escalator.update(fit, self.psm_active, detected, self._saturated, t)
            self._saturated = False
        if not holding:
            return self._command_shape(self.modified, fit, dt)
        return ""

    def hold(self) -> None:
        """Freeze the leg commands at the measured lengths (where finite)."""
        axes = self.testbed.axes
        measured = axes.measured_lengths()
        self.legs_cmd = np.where(np.isfinite(measured), measured, self.legs_cmd)
        axes.command(self.legs_cmd.copy())

    def release(self) -> None:
        """After a hold: the next command moves from the measured legs, not the old curve."""
        self._curve_cmd = None

    # -- pieces -------------------------------------------------------------------------
    def _psm_planner(self) -> PSMPlanner:
        """The PSM planner (3.4.1)-(3.4.6) on the current reference backbone. The FSM changes
        the reference most slow cycles while the PSM is idle most of the time, so it is
        built on first use after each change."""
        cached = self._psm_for
        if cached is not None and cached[0] is self.reference:
            return cached[1]
        response = (
            ResponseFunction.triangle(self.half_width)
            if self.lsrf == "triangle"
            else ResponseFunction.raised_cosine(self.half_width)
        )
        psm = PSMPlanner(self.reference, self.ir_s, self.ir_sides, response, n=self.config.grid)
        self._psm_for = (self.reference, psm)
        return psm

    def deform_within_strokes(self, amps: np.ndarray):
        """PSM deformation (3.4.5)-(3.4.6) scaled down, if need be, to stay inside the strokes.

        Clamping a fitted shape's legs would move the end effector (the clamped arm is no
        longer the end-holding curve). Instead the pushes are scaled by the largest factor
        in [0, 1] (bisection, ``psm_scale_steps`` halvings) whose fit needs no leg beyond
        ``escalation_usage`` of its stroke; the deformation is smaller but still holds the
        end pose exactly, and the escalator asks the FSM for the rest.
        Returns (backbone, fit, scale). The result is a function of the reference (its
        planner) and the pushes alone, and pushes often hold still (``ir_hold_s``): the
        last result is kept and given again, the same objects, while both are unchanged.
        """
        planner = self._psm_planner()
        key = amps.tobytes()
        last = self._deformed if self.reuse_deformations else None
        if last is not None and last[0] is planner and last[1] == key:
            if last[2][2] < 1.0:  # scaled down: the bisection saturated (see below)
                self._saturated = True
            return last[2]
        result = self.deform_scaled(planner, amps)
        self._deformed = (planner, key, result)
        return result

    def deform_scaled(self, planner: PSMPlanner, amps: np.ndarray):
        """:meth:`deform_within_strokes` computed anew (the bisection over the scale)."""
        limit = self.usage_limit
        self.between()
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
            self.between()
            if f.demand.max() <= limit:
                lo, best = mid, (c, f, mid)
            else:
                hi = mid
        self._saturated = True
        return best

    def _ir_push_step(self, detected: np.ndarray, dt: float, t: float) -> PSMState:
        """Grow the push of detecting IR sensors, hold it for ``ir_hold_s`` after a detection
        clears, then relax it. Without the hold, a binary sensor at the edge of its range
        chatters: the push clears the detection, relaxes, detects again, and the arm keeps
        moving (and the end effector with it, through the servo's following error).
        """
        if not _count(detected) and not _count(self.psm_state.amplitudes):
            return self.psm_state  # nothing pushes and nothing detects: stays zero
        self.ir_last_detect[detected] = t
        held = ~detected & (t - self.ir_last_detect < self.config.ir_hold_s)
        return update_ir_push(self.psm_state, detected, dt, self.ir_push, held)

    def _command_shape(self, goal: Backbone, fit, dt: float) -> str:
        """Move the commanded shape toward ``goal`` and send its fitted legs.

        The legs may move at most ``leg_rate_fraction`` of the actuator speed per cycle,
        and the step changes by at most ``leg_accel_fraction`` of the actuator acceleration
        (dt² per cycle), braking in time to stop at the goal.
        When the goal is farther than that, the commanded *curve* moves part of the way:
        points and angles are blended between the last commanded curve and the goal. Both
        hold the end pose, and so does every blend, so the arm stays on end-holding shapes
        while it moves (a straight line in leg space would not).

        A deformed goal (not the reference) is sent every cycle, even when it is the same
        shape as before (a held push): the servo estimates its feed-forward velocity from
        consecutive commands. Returns '' or why the arm must be held.
        """
        if goal is self._curve_cmd and goal is self.reference and not self.rate_limited:
            self._pace = 0.0
            return ""  # already there: the axes hold their last target
        goal_legs = fit.legs.reshape(-1)
        # a finite sum: every leg finite (the elementwise test only when it is not)
        if not math.isfinite(_sum(goal_legs)) and not np.isfinite(goal_legs).all():
            return "fitting produced non-finite legs; arm held"
        axes = self.testbed.axes
        limit = self.config.leg_rate_fraction * axes.spec.v_max * dt
        largest = float(np.abs(goal_legs - self.legs_cmd).max())
        # the task target waits (TaskPlanner) while the legs cannot reach the goal within
        # one slow cycle at their speed limit
        self.rate_limited = largest > limit * self._cycles_per_slow
        # the cycle's step (largest leg change, m): at most ``limit``; with an acceleration
        # bound a, it grows by at most a dt² a cycle and stays where the legs can still stop
        # within ``largest`` (v ≤ sqrt(2 a d)), so the commands start and stop smoothly
        accel = self.config.leg_accel_fraction * axes.spec.a_max
        pace = min(limit, self._pace + accel * dt * dt, math.sqrt(2.0 * accel * largest) * dt)
        if largest <= pace or self._curve_cmd is None:
            self._curve_cmd, legs = goal, goal_legs
            self._pace = largest
        else:
            limit = pace
            self._pace = pace
            alpha = limit / largest
            prev = self._curve_cmd
            pts = prev.points + alpha * (goal.points - prev.points)
            th = prev.theta + alpha * (goal.theta - prev.theta)
            st = prev.stretch + alpha * (goal.stretch - prev.stretch)
            self._curve_cmd = Backbone(goal.s, pts, th, st)
            legs = fit_backbone(self._curve_cmd, self.spec).legs.reshape(-1)
            # The blend is nonlinear in the legs: never exceed the rate limit.
            step = legs - self.legs_cmd
            over = float(np.abs(step).max())
            if over > limit:
                legs = self.legs_cmd + step * (limit / over)
            else:
                self._pace = over  # the blend moved the legs less than the pace
        self.legs_cmd = legs
        axes.command(legs)
        return ""
