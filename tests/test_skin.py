"""The dense sensor skin: its layout, its buses, the block reads of the IR and the skin in
the controller, scenario and settings (the layout is a parameter; bad layouts refused).

References: the stations are the closed form s_j = (j + 0.5) L / n; the block reads are
compared with the transaction-at-a-time path of the same driver (an independent code path
that the bus tests check against the strobe-by-strobe protocol).
"""

import math

import numpy as np
import pytest

from console.headless.scenario import ScenarioError, parse_scenario
from console.headless.scenario_build import controller_config
from console.runtime.clock import VirtualClock
from console.runtime.commands import MoveObstacle
from console.runtime.controller_config import ControllerConfig
from console.runtime.live import LiveService
from console.serve import start_config
from console.settings import ConsoleSettings
from console.testbed.bus import N_ADDRESSES
from console.testbed.driver import PollSchedule, Reading, SensorBuses, SensorFault
from console.testbed.modules import MAX_BUSES, BusConfig, SensorKind, bus_layout
from planner.sensors import (
    SensorArray,
    SensorSpec,
    check_overlap,
    named_layout,
    skin_layout,
    testbed_layout,
)
from planner.world import Circle, World

L = 4.88


# -- the layout ---------------------------------------------------------------------------


def test_the_skin_has_300_ir_evenly_on_both_sides_and_the_paper_sonars():
    specs = skin_layout(L, 10)
    ir = [s for s in specs if s.kind == "ir"]
    us = [s for s in specs if s.kind == "us"]
    assert len(ir) == 300 and len(us) == 11
    for side in (1, -1):
        s = np.array([x.s for x in ir if x.side == side])
        np.testing.assert_allclose(s, (np.arange(150) + 0.5) * L / 150, rtol=0, atol=1e-12)
    assert len({x.id for x in specs}) == len(specs)
    # the sonars are the testbed's, same stations and sides
    tb = [x for x in testbed_layout(L, 10) if x.kind == "us"]
    assert [(u.s, u.side) for u in us] == [(u.s, u.side) for u in tb]
    assert not [s for s in skin_layout(L, 10, sonars=False) if s.kind == "us"]


def test_named_layouts():
    assert named_layout("testbed", L) == testbed_layout(L)
    assert len(named_layout("skin", L, per_side=160)) == 331
    with pytest.raises(ValueError, match="layout in"):
        named_layout("scales", L)


def test_overlapping_sensors_are_refused_but_an_ir_and_a_sonar_may_share_a_station():
    check_overlap(testbed_layout(L, 10, extra_ir=True))  # pairs and fanned front IR are fine
    with pytest.raises(ValueError, match=r"ir sensors 0 .* and 1 .* on side 1 overlapping"):
        check_overlap([SensorSpec.infrared(0, 1.0, 1), SensorSpec.infrared(1, 1.002, 1)])
    check_overlap([SensorSpec.infrared(0, 1.0, 1), SensorSpec.infrared(1, 1.0, -1)])
    with pytest.raises(ValueError, match="overlapping"):
        skin_layout(L, 10, right=[0.5, 0.5], left=[0.5])


# -- the buses ----------------------------------------------------------------------------


def test_the_paper_layout_keeps_its_one_bus_of_six_boards():
    for extra in (False, True):
        (config,) = bus_layout(SensorArray.testbed(L, 10, extra))
        assert config == BusConfig.testbed(extra_ir=extra)


def test_the_skin_is_spread_over_two_buses_of_at_most_256_addresses():
    arr = SensorArray.skin(L, 10)
    configs = bus_layout(arr)
    assert len(configs) == 2
    counts = [len(c.channels) for c in configs]
    assert sum(counts) == len(arr) == 311 and max(counts) <= N_ADDRESSES
    assert abs(counts[0] - counts[1]) <= 1  # even
    fitted = [ch.sensor_id for c in configs for ch in c.channels]
    assert sorted(fitted) == sorted(int(i) for i in arr.ids)  # each sensor once
    assert set(configs[0].sensor_ids(SensorKind.US)) == {int(i) for i in arr.ids[arr.us]}
    assert not configs[1].sensor_ids(SensorKind.US)  # every sonar on bus 0
    assert all(len(m.infrared) <= 8 for c in configs for m in c.modules)


@pytest.mark.parametrize(
    ("per_side", "buses", "match"),
    [
        (150, 1, r"311 sensors do not fit on 1 sensor bus of 256 addresses.*at least 2"),
        (1100, None, r"2211 sensors need 9 sensor buses .* more than the 8"),
        (10, 0, r"number of sensor buses in 1\.\.8"),
    ],
)
def test_a_layout_beyond_the_buses_addresses_is_refused(per_side, buses, match):
    with pytest.raises(ValueError, match=match):
        bus_layout(SensorArray.skin(10.0, 10, per_side=per_side), buses)  # a 10 m arm


class TimedPhysics:
    """IR answers that depend on the sensor and the read's time (so the schedule counts);
    with ``many`` it also answers a whole run of reads at once (the block path)."""

    def __init__(self, many: bool):
        if many:
            self.ir_detect_many = self._many

    @staticmethod
    def _value(sid, t):
        return (sid + np.floor(t * 7919.0)) % 3 == 0

    def ir_detect(self, sensor_id, t):
        return bool(self._value(sensor_id, t))

    def _many(self, ids, times):
        return self._value(np.asarray(ids), np.asarray(times))

    def echo_distance(self, sensor_id, t):
        return 0.5 + 0.01 * (sensor_id % 7)


def bus_state(buses: SensorBuses):
    out = []
    for bus in buses.buses:
        selected = bus._selected.name if bus._selected is not None else None
        mods = [(m._slot, m._value, m._out) for m in bus.modules]
        out.append((selected, bus._data, mods))
    return out


@pytest.mark.parametrize("layout", ["skin", "testbed"])  # testbed: the paper's one bus
@pytest.mark.parametrize("ir_period_s", [2e-3, 4e-4])  # 4e-4: reads < 2 transactions apart
def test_block_reads_equal_the_reads_one_transaction_at_a_time(ir_period_s, layout):
    configs = bus_layout(SensorArray(named_layout(layout, L)))
    if layout == "testbed" and ir_period_s < 1e-3:  # 20 IR 3 µs apart (< 2 transactions)
        ir_period_s = 6e-5
    schedule = PollSchedule(ir_period_s=ir_period_s)
    block = SensorBuses.build(configs, TimedPhysics(many=True), schedule)
    single = SensorBuses.build(configs, TimedPhysics(many=False), schedule)
    assert block.drivers[0]._block_physics is not None
    assert single.drivers[0]._block_physics is None
    rng = np.random.default_rng(3)
    t = 0.0
    for _ in range(120):
        t += float(rng.choice([0.002, 0.0005, 0.0031, 1e-5]))
        a, b = block.poll(t), single.poll(t)
        assert a == b
        assert bus_state(block) == bus_state(single)
    assert dict(block.latest) == dict(single.latest)
    assert any(r.kind is SensorKind.US for r in block.latest.values())


def _runs_one_at_a_time(ir_k, t0, ir_dt, busy, first_start, t_us, now):
    """The reads of a block run scheduled as the one-at-a-time loop does (Python floats):
    due t0 + k·ir_dt, start max(due, bus free), until one is due at or after ``t_us`` or
    starts after ``now``."""
    ks, starts, k, start = [], [], ir_k, first_start
    while True:
        ks.append(k)
        starts.append(start)
        free, k = start + busy, k + 1
        due = t0 + k * ir_dt
        start = due if due > free else free
        if due >= t_us or start > now:
            return ks, starts


@pytest.mark.parametrize(
    ("t0", "ir_dt", "busy"),
    [(0.0, 1e-4, 2e-6), (1e3, 2e-5, 2e-6), (-3.7, 1e-4 / 3, 2e-6),
     (1e4, 2e-6 * (1 + 1e-13), 2e-6)],  # last: spacing within rounding of a transaction
)  # fmt: skip
def test_a_block_run_schedules_the_reads_one_transaction_at_a_time_would(t0, ir_dt, busy):
    from console.testbed.driver import _block_run

    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(300):
        ir_k = int(rng.integers(0, 50_000))
        due0 = t0 + ir_k * ir_dt
        first = due0 + float(rng.choice([0.0, 0.0, busy, 0.3 * busy, 1.7 * ir_dt]))
        now = first + float(rng.uniform(0.0, 40 * ir_dt)) * float(rng.choice([0.0, 1.0]))
        t_us = due0 + float(rng.choice([math.inf, rng.uniform(0.5, 30) * ir_dt, ir_dt]))
        if not due0 < t_us:
            continue
        got = _block_run(ir_k, t0, ir_dt, busy, -math.inf, first, t_us, now)
        if got is None:  # a delay carried over: the caller goes one read at a time
            assert first + busy > t0 + (ir_k + 1) * ir_dt or ir_dt - busy < 1e-9
            continue
        ks, starts = _runs_one_at_a_time(ir_k, t0, ir_dt, busy, first, t_us, now)
        assert got[0].tolist() == ks
        assert got[1].tolist() == starts  # bit for bit
        checked += 1
    assert checked > 100


def test_the_block_path_gives_way_to_a_faulty_bus_and_faults_name_their_bus():
    configs = bus_layout(SensorArray.skin(L, 10))
    buses = SensorBuses.build(configs, TimedPhysics(many=True))
    buses.poll(0.004)
    name = configs[1].modules[3].name
    buses.buses[1].remove(name)
    items = buses.poll(0.008)
    faults = [f for f in items if isinstance(f, SensorFault)]
    lost = set(configs[1].modules[3].infrared)
    assert faults and {f.sensor_id for f in faults} == lost
    assert all(f.bus == 1 and "on bus 1" in str(f) and name in str(f) for f in faults)
    # the other buses' sensors were read as usual
    assert {r.sensor_id for r in items if isinstance(r, Reading)} >= set(
        configs[0].sensor_ids(SensorKind.IR)
    )
    buses.buses[1].reinsert(name)
    assert not [f for f in buses.poll(0.012) if isinstance(f, SensorFault)]


def test_max_buses_is_what_bus_layout_accepts():
    assert len(bus_layout(SensorArray.skin(10.0, 10, per_side=1000))) == MAX_BUSES


# -- in the controller, the scenario and the settings -----------------------------------------


def test_a_skin_controller_sees_an_obstacle_with_the_sensors_near_it():
    # A circle 5 cm off the right side at s = 3.9 m: on bus 1's stretch of the arm.
    world = World.static(Circle("c", (0.15 + 0.05 + 0.05, 3.9), 0.05))
    config = ControllerConfig.testbed(world, layout="skin", fsm_enabled=False, psm_enabled=False)
    svc = LiveService(config, VirtualClock())
    snap = svc.advance(0.05)
    assert len(snap.sensors) == 311 and not snap.faults
    seen = {x.id for x in snap.sensors if x.kind == "ir" and x.detected}
    assert seen
    specs = {sp.id: sp for sp in config.sensors.specs}
    assert all(specs[i].side == 1 and abs(specs[i].s - 3.9) < 0.1 for i in seen)
    on_bus1 = set(svc.controller.testbed.driver.drivers[1].binary_order)
    assert seen <= on_bus1
    # every sensor reports a reading (no silence), on both buses
    assert all(x.t is not None for x in snap.sensors if x.kind == "ir")


SKIN_SCENARIO = """
[scenario]
name = "skin"
[sensors]
layout = "skin"
"""


def test_the_scenario_chooses_the_layout():
    config = controller_config(parse_scenario(SKIN_SCENARIO))
    assert len(config.sensors) == 311 and config.sensor_buses is None
    two = controller_config(parse_scenario(SKIN_SCENARIO + "buses = 3\n"))
    assert two.sensor_buses == 3
    text = SKIN_SCENARIO + "[sensors.skin]\nright = [1.0, 2.0]\nleft = [1.5]\nsonars = false\n"
    custom = controller_config(parse_scenario(text))
    assert [(s.s, s.side) for s in custom.sensors.specs] == [(1.0, 1), (2.0, 1), (1.5, -1)]
    default = controller_config(parse_scenario('[scenario]\nname = "d"\n'))
    assert len(default.sensors) == 31


@pytest.mark.parametrize(
    ("extra", "key", "why"),
    [
        # malformed
        ('layout = "scales"\n', "sensors.layout", "Input should be 'testbed' or 'skin'"),
        ('layout = "skin"\n[sensors.skin]\nright = [1.0, -0.5]\nleft = [1.0]\n',
         "sensors.skin.right.1", "greater than or equal to 0"),
        ('layout = "skin"\n[sensors.skin]\nright = [1.0, 5.2]\nleft = [1.0]\n',
         "sensors.skin.right", "beyond the end of the arm"),
        ('layout = "skin"\n[sensors.skin]\nright = [1.0]\n', "sensors.skin.left",
         "both sides"),
        ('[sensors.skin]\nper_side = 10\n', "sensors.skin", 'only the "skin" layout'),
        ('layout = "skin"\n[sensors.skin]\nper_side = "many"\n', "sensors.skin.per_side",
         "valid integer"),
        # overlapping
        ('layout = "skin"\n[sensors.skin]\nright = [1.0]\nleft = [2.0, 2.001]\n',
         "sensors.skin.left", "overlapping"),
        # beyond the buses' addresses
        ('layout = "skin"\nbuses = 1\n', "sensors.buses", "do not fit on 1 sensor bus"),
        ('layout = "skin"\n[sensors.skin]\nper_side = 1000\n', "sensors.skin.per_side",
         "overlapping"),  # 4.9 mm apart
        ('layout = "skin"\n[sensors.skin]\nper_side = 1024\n[mechanism]\nbay_height = 1.0\n',
         "sensors.skin.per_side", "more than the 8"),  # a 10 m arm
    ],
)  # fmt: skip
def test_a_bad_sensor_layout_is_refused_with_the_key_and_the_reason(extra, key, why):
    text = '[scenario]\nname = "bad"\n[sensors]\n' + extra
    with pytest.raises(ScenarioError) as err:
        parse_scenario(text, "bad.toml")
    msg = str(err.value)
    assert f"key `{key}`" in msg and why in msg, msg
    assert msg.startswith("bad.toml:")  # with the line


def test_the_setting_chooses_the_layout_the_server_starts_with():
    assert len(start_config(ConsoleSettings()).sensors) == 31
    skin = start_config(ConsoleSettings(sensor_layout="skin"))
    assert len(skin.sensors) == 311
    on_scenario = start_config(ConsoleSettings(scenario="section5", sensor_layout="skin"))
    assert len(on_scenario.sensors) == 311 and on_scenario.seed == 5
    with pytest.raises(ValueError, match="sensor_layout"):
        ConsoleSettings(sensor_layout="scales")


def test_psm_half_width_is_at_least_a_bay_for_a_dense_skin():
    from console.runtime.shape_commander import psm_half_width
    from planner.response import default_half_width

    tb = SensorArray.testbed(L, 10)
    ir = ~tb.us
    assert psm_half_width(tb.s[ir], tb.side[ir], L / 10) == default_half_width(
        tb.s[ir], 1.1, sides=tb.side[ir]
    )
    skin = SensorArray.skin(L, 10)
    ir = ~skin.us
    assert psm_half_width(skin.s[ir], skin.side[ir], L / 10) == pytest.approx(1.1 * L / 10)
    assert math.isclose(default_half_width(skin.s[ir], 1.1, sides=skin.side[ir]), 1.1 * L / 150)


@pytest.mark.parametrize("layout", ["testbed", "skin"])
def test_the_intake_keeps_what_the_buses_read(layout):
    # A circle beside bay 3 (some IR see it), later moved off: after every fast cycle the
    # intake's newest readings are the bus drivers' own, and the detections it hands the
    # PSM are those readings' values, IR in layout order.
    world = World.static(Circle("near", (0.3, 1.708), 0.1))
    config = ControllerConfig.testbed(world, layout=layout, fsm_enabled=False)
    svc = LiveService(config, VirtualClock())
    ctl = svc.controller
    sense, seen = ctl.sensing.sense, []
    ctl.sensing.sense = lambda *a: seen.append(sense(*a)) or seen[-1]
    ir_ids = [int(i) for i in config.sensors.ids[~config.sensors.us]]
    changed, before = 0, None
    for k in range(40):
        if k == 20:
            assert svc.submit(MoveObstacle("near", (2.0, 0.0))).ok
        svc.advance(0.01)
        want = dict(ctl.testbed.driver.latest)
        assert dict(ctl.sensing.latest) == want
        detected = [bool(want[i].detected) if i in want else False for i in ir_ids]
        np.testing.assert_array_equal(seen[-1], detected)
        changed += before is not None and not np.array_equal(seen[-1], before)
        before = seen[-1]
    assert changed and not any(seen[-1])
