"""The controller's obstacle memory: the map fed each fast cycle, its points in the slow
job, its effect on the PSM, the snapshot key and the settings that switch it.

The scene: a thin pole (1 cm radius) 5 cm in front of IR sensor 10 (ir-5R, station
s = 5.5 · 0.488 m on the +x side of the straight arm). The arm then retracts 8 cm along
its length (a via point), so IR 10 slides 4 cm past the pole: the pole leaves its 7.5°
cone and sits between stations 10 and 12, which no sensor watches.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.runtime import commands as c
from console.runtime.clock import VirtualClock
from console.runtime.controller import ControllerConfig
from console.runtime.live import LiveService
from console.runtime.obstacle_memory import station_half_lengths
from planner.pose import Pose
from planner.sensors import SensorArray
from planner.world import Circle, MovingObstacle, Static, World

POLE = (0.21, 2.684)  # surface at x = 0.20 m; IR 10 sits at (0.15, 2.684)
IR10 = 10  # also its index among the IR stations (IR ids 0-19 come first)
DECAY = 2.0


def _service(**kwargs) -> tuple[LiveService, list]:
    world = World((MovingObstacle(Circle("pole", POLE, 0.01), Static()),))
    config = ControllerConfig.testbed(world, fsm_enabled=False, task_speed=0.5,
                                      obstacle_map_decay_s=DECAY, **kwargs)  # fmt: skip
    svc = LiveService(config, VirtualClock())
    jobs: list = []
    plan = svc.controller.planner.plan

    def recording(job, *args, **kw):
        jobs.append((svc.controller.t, job.obstacle_points))
        return plan(job, *args, **kw)

    svc.controller.planner.plan = recording
    return svc, jobs


def _has_pole(points) -> bool:
    if points is None or len(points) == 0:
        return False
    return bool(np.any(np.hypot(points[:, 0] - 0.20, points[:, 1] - POLE[1]) < 0.01))


def _slide(svc: LiveService) -> None:
    assert svc.submit(c.AddViaPoints(points=(Pose(0.0, 4.80, 0.0),))).ok
    assert svc.submit(c.Execute()).ok


def test_station_half_lengths_are_half_the_gap_to_the_next_station_on_the_side():
    sensors = SensorArray.testbed()
    ir = np.flatnonzero(~sensors.us)
    np.testing.assert_allclose(station_half_lengths(sensors, ir), 0.5 * 0.488)
    lone = SensorArray(sensors.specs[:1])  # one sensor on its side
    assert station_half_lengths(lone, np.array([0])).tolist() == [0.0]


def test_an_obstacle_seen_then_hidden_between_stations_stays_in_the_jobs_for_its_decay():
    svc, jobs = _service()
    ctl = svc.controller
    snap = svc.advance(0.1)
    assert snap.sensors[IR10].detected and _has_pole(jobs[-1][1])
    _slide(svc)
    silent_at = None
    while silent_at is None:  # until IR 10 has slid past the pole
        snap = svc.advance(0.02)
        if not snap.sensors[IR10].detected:
            silent_at = snap.t
        assert snap.t < 1.5, "IR 10 never lost the pole"
    # the pole's point, last seen just before, is held for the decay time
    i = int(np.argmin(np.hypot(*(ctl.memory.map.points() - (0.20, POLE[1])).T)))
    last_seen = ctl.t - float(ctl.memory.map.ages()[i])
    assert last_seen <= silent_at
    svc.advance(last_seen + DECAY + 0.1 - ctl.t)
    assert not svc.snapshot().sensors[IR10].detected
    for t, points in jobs:
        if silent_at <= t < last_seen + DECAY - 0.02:
            assert _has_pole(points), f"the pole was forgotten at t = {t:.3f} s"
        elif t > last_seen + DECAY + 0.02:
            assert not _has_pole(points), f"the pole was still held at t = {t:.3f} s"
    assert any(t > last_seen + DECAY + 0.02 for t, _ in jobs)
    # the snapshot shows the map as [x, y, weight]
    pub = svc.snapshot().to_public()
    assert all(len(row) == 3 and 0.0 <= row[2] <= 1.0 for row in pub["obstacle_map"])


def test_a_mapped_point_in_a_stations_strip_pushes_its_psm_until_it_is_forgotten():
    svc, _ = _service()
    ctl = svc.controller
    svc.advance(0.1)
    _slide(svc)
    while svc.snapshot().sensors[IR10].detected:
        svc.advance(0.02)
    snap = svc.advance(0.5)  # IR 10 silent: the PSM acts on the mapped pole
    assert not snap.sensors[IR10].detected
    assert ctl.memory.station_hits[IR10] and IR10 in snap.psm_active
    svc.advance(DECAY)  # the pole's point has aged out: the map no longer asks for a push
    assert not _has_pole(ctl.memory.map.points())
    assert not ctl.memory.station_hits[IR10]


def test_with_the_map_off_there_is_no_map_no_key_and_no_obstacle_points():
    svc, jobs = _service(obstacle_map=False)
    snap = svc.advance(0.2)
    assert snap.sensors[IR10].detected
    assert jobs and all(points is None for _, points in jobs)
    pub = snap.to_public()
    assert "obstacle_map" not in pub and pub["settings"]["obstacle_map"] is False
    assert len(svc.controller.memory.map) == 0


def test_planner_settings_switch_the_map_and_set_its_decay_within_its_bounds():
    svc, _ = _service()
    ctl = svc.controller
    svc.advance(0.1)
    assert len(ctl.memory.map) > 0
    assert svc.submit(c.ChangeSettings(obstacle_map_decay_s=5.0)).ok
    snap = svc.advance(0.01)
    assert snap.settings["obstacle_map_decay_s"] == 5.0 and ctl.memory.decay_s == 5.0
    for bad in (0.0, -1.0, math.nan, math.inf):
        reply = svc.submit(c.ChangeSettings(obstacle_map_decay_s=bad))
        assert not reply.ok and "`obstacle_map_decay_s`" in reply.message
    assert ctl.memory.decay_s == 5.0
    assert svc.submit(c.ChangeSettings(obstacle_map=False)).ok
    snap = svc.advance(0.01)
    assert snap.settings["obstacle_map"] is False and "obstacle_map" not in snap.to_public()
    assert svc.submit(c.ChangeSettings(obstacle_map=True)).ok
    assert "obstacle_map" in svc.advance(0.05).to_public()


@pytest.mark.parametrize("value", [0.0, -1.0, math.nan, "2"])
def test_a_bad_decay_in_the_controller_config_is_refused_naming_it(value):
    with pytest.raises(ValueError, match="`obstacle_map_decay_s`"):
        ControllerConfig.testbed(obstacle_map_decay_s=value)


def test_a_silent_station_ignores_the_mapped_points_in_its_own_cone():
    # The station's own silent reading is fresher than the map inside its cone: its
    # detection of a cycle ago (kept by the map over a few free readings) must not go on
    # pushing its PSM; the same point once the station has slid past it (outside its cone,
    # inside its strip) must.
    from console.runtime.obstacle_memory import ObstacleMemory
    from console.runtime.sensing import Polled

    sensors = SensorArray.testbed()
    memory = ObstacleMemory(sensors, enabled=True, decay_s=DECAY)
    n = len(sensors)
    ir = np.flatnonzero(~sensors.us)
    row = ir[IR10]
    # every sensor 1 m apart along y, looking along +x (no cone or strip overlaps another's)
    positions = np.stack([np.zeros(n), np.arange(n, dtype=float)], axis=1)
    axes = np.tile([1.0, 0.0], (n, 1))
    rows = np.array([row])
    seen = np.zeros(ir.size, dtype=bool)
    seen[IR10] = True

    def step(t, detected, pos):
        polled = Polled(rows, np.array([np.inf]), np.array([detected]))
        return memory.step(t, polled, pos, axes, seen if detected else np.zeros_like(seen))

    assert step(0.0, True, positions)[IR10]
    assert len(memory.map) == 1  # the detection's point, on the axis inside the cone
    out = step(0.002, False, positions)  # silent: its cone is free now
    assert len(memory.map) == 1  # the map still holds the point (confidence halved) ...
    assert not out[IR10] and not memory.station_hits[IR10]  # ... but it does not push
    slid = positions.copy()
    slid[row, 1] += 0.05  # the station slid 5 cm along the arm: the point is beside its cone
    memory = ObstacleMemory(sensors, enabled=True, decay_s=DECAY)
    step(0.0, True, positions)
    assert step(0.002, False, slid)[IR10] and memory.station_hits[IR10]
