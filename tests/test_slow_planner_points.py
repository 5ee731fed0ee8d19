"""SlowJob.obstacle_points: the slow planner's whole-arm input (contract with the map)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from planner.world import Circle, World


def _job(obstacle_map: bool = True):
    """A slow job of the testbed with an obstacle in a side sonar's range (FSM active)."""
    world = World.static(Circle("c", (0.33, 1.71), 0.1))
    config = ControllerConfig.testbed(world, obstacle_map=obstacle_map)
    svc = LiveService(config, VirtualClock())
    svc.advance(0.5)
    ctl = svc.controller
    job = ctl._slow_job(ctl.t)
    assert np.isfinite(job.distances).any()
    return ctl.planner, job


def test_none_or_empty_points_plan_exactly_as_without_them():
    planner, job = _job(obstacle_map=False)
    assert job.obstacle_points is None  # the map is off: nothing fills it
    ref = planner.plan(job)
    empty = planner.plan(replace(job, obstacle_points=np.zeros((0, 2))))
    np.testing.assert_array_equal(ref.state.a, empty.state.a)
    np.testing.assert_array_equal(ref.active, empty.active)
    assert ref.fault is None and empty.fault is None


def test_the_map_fills_the_jobs_points():
    _, job = _job()
    pts = job.obstacle_points
    assert pts is not None and pts.ndim == 2 and pts.shape[1] == 2 and len(pts) > 0
    # mapped from the obstacle: every point within a few cm of the circle's surface
    gap = np.hypot(pts[:, 0] - 0.33, pts[:, 1] - 1.71) - 0.1
    assert np.all(np.abs(gap) < 0.05)


def test_points_are_used_and_bad_points_latch_a_named_fault():
    planner, job = _job(obstacle_map=False)
    ref = planner.plan(job)
    arm = planner.kin.backbone(job.state.a).at(np.linspace(2.5, 3.5, 6)).points
    points = arm + np.array([0.2, 0.0])  # 20 cm beside the arm, inside d_s = 0.30 m
    near = planner.plan(replace(job, obstacle_points=points))
    assert near.fault is None
    assert not np.array_equal(near.state.a, ref.state.a)
    assert not planner.is_light(replace(job, obstacle_points=points))
    bad = planner.plan(replace(job, obstacle_points=np.full((2, 3), 0.0)))
    assert bad.fault is not None and bad.fault[0] == "solver_error"
    assert "obstacle_points" in bad.fault[2] and "(M, 2)" in bad.fault[2]
    nan = planner.plan(replace(job, obstacle_points=np.array([[np.nan, 0.0]])))
    assert nan.fault is not None and "finite" in nan.fault[2]


def test_with_the_fsm_off_mapped_points_move_nothing():
    # `fsm = false` means no avoidance by the slow planner at all: the mapped points still
    # ride in the job (and still push the PSM in the fast loop), but the plan is the one
    # without them, bit for bit, and an arm at rest with points near it stays a light job.
    planner, job = _job(obstacle_map=False)
    off = replace(job, fsm_enabled=False, distances=np.full_like(job.distances, np.inf))
    ref = planner.plan(off)
    arm = planner.kin.backbone(job.state.a).at(np.linspace(2.5, 3.5, 6)).points
    points = arm + np.array([0.2, 0.0])  # inside d_s: the FSM on would push (test above)
    with_points = planner.plan(replace(off, obstacle_points=points))
    np.testing.assert_array_equal(with_points.state.a, ref.state.a)
    assert with_points.fault is None
    assert planner.is_light(replace(off, obstacle_points=points)) == planner.is_light(off)
