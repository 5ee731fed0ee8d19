"""A scenario loaded in a running console plays from the moment it is loaded: its motion
times count from the load (on the code before, the obstacles of section5 appeared at their
final positions at once, because the motion times were absolute)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from console.headless.library import ScenarioLibrary
from console.runtime.clock import VirtualClock
from console.runtime.commands import LoadScenario
from console.runtime.live import LiveService
from planner.world import Circle, Linear, MovingObstacle, Periodic, Static, Waypoints, World

times = st.floats(-100.0, 100.0, allow_nan=False)
delays = st.floats(0.0, 1000.0, allow_nan=False)


@settings(max_examples=60, deadline=None)
@given(t=times, dt=delays)
def test_each_motion_law_delayed_is_the_same_motion_later(t, dt):
    laws = [
        Static((0.3, -0.2)),
        Linear((0.5, 1.0), (-0.05, 0.01), start_time=2.0, stop_time=13.0),
        Linear((0.0, 1.0), (0.1, 0.0), start_time=-1.0),
        Waypoints([0.0, 4.0, 9.0], [[0.0, 0.0], [1.0, 0.5], [0.2, 0.2]]),
        Periodic((0.1, 0.2), (0.3, 0.05), period=7.0, phase=(0.4, 1.3)),
    ]
    for law in laws:
        later = law.delayed(dt)
        np.testing.assert_allclose(later.at(t + dt), law.at(t), rtol=0, atol=1e-9)


def test_a_world_delayed_places_its_obstacles_later():
    world = World((MovingObstacle(Circle("o", (0.5, 2.0), 0.1), Linear((0.0, 0.0), (-0.1, 0.0))),))
    late = world.delayed(30.0)
    np.testing.assert_allclose(late.offsets(35.0), world.offsets(5.0), atol=1e-12)
    with pytest.raises(ValueError, match="dt"):
        world.delayed(float("nan"))


#: Seconds after the load at which both services' obstacles are compared: section5's
#: motions run from 2.0-13.4 s and 6.0-17.4 s (console/scenarios/section5.toml).
AFTER_LAST_STOP_S = 18.0


def obstacles(svc) -> dict:
    return {o.id: np.array(o.points) for o in svc.snapshot().obstacles}


def test_section5_loaded_late_plays_as_if_loaded_at_zero():
    early = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    late = LiveService(clock=VirtualClock(30.0), scenarios=ScenarioLibrary())
    for svc in (early, late):
        assert svc.submit(LoadScenario(name="section5")).ok
        svc.advance(0.002)
    at_load = obstacles(late)
    for oid, points in obstacles(early).items():  # at the load: where the scenario starts
        np.testing.assert_allclose(at_load[oid], points, atol=1e-9)
    # past the last stop of section5's obstacles (17.4 s), so the stop times are checked too
    early.advance(AFTER_LAST_STOP_S)
    late.advance(AFTER_LAST_STOP_S)
    moved = obstacles(late)
    for oid, points in obstacles(early).items():
        np.testing.assert_allclose(moved[oid], points, atol=1e-9)
    assert any(not np.allclose(moved[k], at_load[k]) for k in moved)  # they came in
