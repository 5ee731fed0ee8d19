"""The FSM's motion paced by what the legs can follow (ControllerConfig.fsm_leg_share,
leg_accel_fraction; SlowPlanner.within_leg_step; ShapeCommander._command_shape).

The case that shows why: an obstacle inside a side sonar's safety distance from the start,
and a via point the other way. The FSM's avoidance asked ~84 mm of leg change within
0.3 s while the legs travel 6.25 mm/s, so the commanded shape lagged its goal for the
whole run and the task target, paced by the legs, never moved: the arm stayed straight.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from console.headless.runner import run_scenario
from console.runtime.clock import VirtualClock
from console.runtime.commands import AddViaPoints, Execute
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.runtime.slow_planner import SlowPlanner
from planner.fitting import fit_backbone
from planner.pose import Pose
from planner.world import Circle, World

# the via point bends the arm's end 0.25 m to the right (the sweep scenes' bent rest shape)
VIA = (0.25, 4.871450836972896, 0.10254886316418932)
# 0.23 m from the straight arm's surface near its tip, on the left: inside a 0.3 m
# safety distance of the side sonar there (the scenario's; the testbed's is 0.10 m), far
# from anything the arm will touch
OBSTACLE = ((-0.499, 4.59), 0.127)

SCENARIO = f"""
[scenario]
name = "via-past-a-sensed-obstacle"
duration = 10.0
seed = 35

[planner]
safety_distance = 0.30

[[via_points]]
x = {VIA[0]!r}
y = {VIA[1]!r}
theta = {VIA[2]!r}

[[obstacles]]
kind = "circle"
id = "beside"
center = [{OBSTACLE[0][0]!r}, {OBSTACLE[0][1]!r}]
radius = {OBSTACLE[1]!r}
"""


def test_the_arm_reaches_its_via_point_while_a_sonar_reads_an_obstacle_inside_its_safety_distance():
    s = run_scenario(SCENARIO, source="via-past-a-sensed-obstacle")
    end = s.final_end_pose
    # 0.25 m at the task's 0.05 m/s takes 5 s; the run has 10
    assert math.hypot(end[0] - VIA[0], end[1] - VIA[1]) < 2e-3, end
    assert abs(end[2] - VIA[2]) < 2e-3
    assert s.fsm_active_fraction > 0.5  # the sonar did read it inside the safety distance
    assert s.faults == [] and s.min_clearance["beside"] > 0.2


def _service(world: World) -> LiveService:
    return LiveService(ControllerConfig.testbed(world), VirtualClock())


def test_one_slow_cycle_asks_no_more_leg_change_than_the_fsms_share():
    # an obstacle 0.1 m from the arm at a side sonar, well inside a 0.3 m safety distance
    # (the testbed's is 0.10 m): the FSM pushes hard
    world = World.static(Circle("c", (0.33, 1.71), 0.1))
    fsm = replace(ControllerConfig.testbed().fsm, safe_distance=0.30)
    svc = LiveService(ControllerConfig.testbed(world, fsm=fsm), VirtualClock())
    svc.advance(0.2)
    ctl = svc.controller
    planner, spec = ctl.planner, ctl.spec
    budget = planner.tuning.leg_step
    cfg = ctl.config
    # half of what the legs travel in a slow cycle at the leg rate limit
    v_max = ctl.testbed.axes.spec.v_max
    assert budget == pytest.approx(0.5 * 0.25 * v_max * cfg.sonar_interval_s)

    def legs(a):
        return fit_backbone(planner.check_kin.backbone(a), spec).legs.reshape(-1)

    job = ctl._slow_job(ctl.t)
    assert np.isfinite(job.distances).any()
    paced = planner.plan(job)
    unlimited = replace(planner.tuning, leg_step=math.inf)
    free = SlowPlanner(planner.kin, planner.check_kin, spec, planner.sides, unlimited).plan(job)
    before = legs(job.state.a)
    unpaced = float(np.abs(legs(free.state.a) - before).max())
    asked = float(np.abs(legs(paced.state.a) - before).max())
    assert unpaced > 3.0 * budget  # the FSM alone asks far more than the legs can do
    # first order in the shape change, plus the (unscaled) positioning's own share
    assert asked <= 1.1 * budget, (asked, budget)


def test_leg_commands_speed_up_and_slow_down_within_the_acceleration_bound():
    svc = _service(World())
    ctl = svc.controller
    steps = []
    legs = [None]

    def watch(f):
        if legs[0] is not None:
            steps.append(float(np.abs(f.legs_cmd.reshape(-1) - legs[0]).max()))
        legs[0] = f.legs_cmd.reshape(-1).copy()

    ctl.subscribe(watch)
    assert svc.submit(AddViaPoints(points=(Pose(0.1, 4.878, 0.04),))).ok
    assert svc.submit(Execute()).ok
    svc.advance(4.0)
    cfg = ctl.config
    dt = 1.0 / cfg.fast_hz
    spec = ctl.testbed.axes.spec
    limit = cfg.leg_rate_fraction * spec.v_max * dt  # m per fast cycle
    accel = cfg.leg_accel_fraction * spec.a_max * dt * dt  # m per fast cycle, per cycle
    s = np.array(steps)
    assert s.max() > 3.0 * accel  # it did move, and sped up over several cycles
    assert s.max() <= limit * (1 + 1e-9)
    # speeding up: never by more than the acceleration bound from one cycle to the next
    assert np.diff(s).max() <= accel * (1 + 1e-6), (np.diff(s).max(), accel)
    # the first cycles start from rest
    moving = np.flatnonzero(s > 0)
    assert s[moving[0]] <= accel * (1 + 1e-6)


@pytest.mark.parametrize("name", ["fsm_leg_share", "leg_accel_fraction"])
@pytest.mark.parametrize("value", [0.0, -0.5, float("nan"), True, "0.5"])
def test_a_pacing_share_that_would_stop_the_arm_or_is_not_a_number_is_refused(name, value):
    # 0 would hold the legs still for ever (an acceleration bound of 0 never starts them)
    with pytest.raises(ValueError, match=f"`{name}`.*> 0"):
        ControllerConfig.testbed(**{name: value})
