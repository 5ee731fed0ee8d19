"""Sensor bus, interface modules, sonar ranging and the polling driver (§4.1-§4.2)."""

from __future__ import annotations

import dataclasses
import itertools

import pytest
from hypothesis import given
from hypothesis import strategies as st

from console.runtime.clock import VirtualClock
from console.testbed.bus import PINOUT, SIGNAL_LINES, PinRole, SensorBus
from console.testbed.driver import (
    BusDriver,
    FaultCause,
    PollSchedule,
    Reading,
    ReadingStatus,
    SensorFault,
)
from console.testbed.modules import (
    CMD_READ,
    CMD_READ_INVERTED,
    CMD_TRIGGER,
    BusConfig,
    InterfaceModule,
    ModuleConfig,
    SensorKind,
    build_bus,
)
from console.testbed.sonar import SonarSpec

IR_IDS = tuple(range(20))
US_IDS = tuple(range(20, 31))


class FakePhysics:
    """Fixed answers per sensor; records every call (sensor id, time)."""

    def __init__(self, distances=None, default=1.0, detect=frozenset()):
        self.distances = dict(distances or {})
        self.default = default
        self.detect = set(detect)
        self.echo_calls: list[tuple[int, float]] = []
        self.ir_calls: list[tuple[int, float]] = []

    def echo_distance(self, sensor_id, t):
        self.echo_calls.append((sensor_id, t))
        return self.distances.get(sensor_id, self.default)

    def ir_detect(self, sensor_id, t):
        self.ir_calls.append((sensor_id, t))
        return sensor_id in self.detect


def run(driver, until, step=1e-3):
    """Poll ``driver`` on a virtual clock every ``step`` s up to ``until``; all items."""
    clock, out = VirtualClock(), []
    while clock.now() < until - 1e-12:
        clock.advance(step)
        got = driver.poll(clock.now())
        assert all(item.t <= clock.now() for item in got)
        out += got
    return out


def readings(items, sensor_id=None):
    return [
        r
        for r in items
        if isinstance(r, Reading) and (sensor_id is None or r.sensor_id == sensor_id)
    ]


def faults(items):
    return [f for f in items if isinstance(f, SensorFault)]


# -- wiring -----------------------------------------------------------------------------
def test_pinout_is_34_wires_with_the_papers_signal_groups():
    assert len(PINOUT) == 34
    assert sorted(p.number for p in PINOUT) == list(range(1, 35))
    signals = [p.name for p in PINOUT if p.role is PinRole.SIGNAL]
    assert len([s for s in signals if s.startswith("D")]) == 8
    assert len([s for s in signals if s in {"S0", "S1", "S2", "S3"}]) == 4
    assert len([s for s in signals if s.startswith("STB")]) == 2
    assert signals.count("IRQ") == 1
    assert len(signals) == 15 and tuple(signals) == SIGNAL_LINES
    other = [p.name for p in PINOUT if p.role is not PinRole.SIGNAL]
    assert len(other) == 19
    assert (other.count("+5V"), other.count("+12V"), other.count("GND"), other.count("NC")) == (
        4,
        2,
        10,
        3,
    )


def test_testbed_layout_matches_the_paper_counts():
    config = BusConfig.testbed()
    assert config.sensor_ids(SensorKind.IR) == IR_IDS
    assert config.sensor_ids(SensorKind.US) == US_IDS
    boards = config.modules
    assert len(boards) == 6
    assert all(len(m.infrared) == 4 and len(m.ultrasonic) == 2 for m in boards[:5])
    assert boards[5].ultrasonic == (30,) and boards[5].infrared == ()
    extra = BusConfig.testbed(extra_ir=True)
    assert extra.sensor_ids(SensorKind.IR) == IR_IDS + tuple(range(31, 55))
    assert all(len(m.infrared) == 8 for m in extra.modules[:5])


# -- address decoding -------------------------------------------------------------------
@pytest.mark.parametrize("extra_ir", [False, True])
def test_exactly_one_module_decodes_each_used_address_and_none_the_rest(extra_ir):
    config = BusConfig.testbed(extra_ir=extra_ir)
    bus = build_bus(config, FakePhysics())
    n_sensors = 31 + (24 if extra_ir else 0)
    used = {ch.address for ch in config.channels}
    assert used == set(range(n_sensors))  # packed from 0 in chain order
    for address in range(256):
        answering = [m for m in bus.modules if m.decodes(address)]
        assert len(answering) == (1 if address in used else 0), address
        if address in used:
            assert bus.decoder_of(address) is answering[0]
    for ch in config.channels:
        assert bus.decoder_of(ch.address).name == ch.module


def test_strobing_an_unused_address_leaves_the_status_lines_idle():
    bus = build_bus(BusConfig.testbed(), FakePhysics(detect=IR_IDS))
    bus.write_data(0x80)
    bus.strobe(0, 0.0)
    bus.write_data(0x00)
    bus.strobe(1, 0.0)
    assert bus.read_status() == 0b1111
    assert bus.levels(0.0)["S0"] == 1 and bus.levels(0.0)["D7"] == 0


# -- sonar schedule ---------------------------------------------------------------------
def test_each_sonar_fires_every_176_ms_with_16_ms_spacing():
    physics = FakePhysics()
    driver = BusDriver.testbed(physics, trace=True)
    run(driver, 1.0)
    config = driver.config
    trace = driver.bus.trace
    triggers = []  # (time, sensor id) from the wires: STB1 with the trigger command
    for prev, ev in itertools.pairwise(trace):
        if ev.wire == "STB1" and ev.data == CMD_TRIGGER:
            assert prev.wire == "STB0"
            triggers.append((ev.t, config.channel_at(prev.data).sensor_id))
    times = [t for t, _ in triggers]
    n = len(times)
    assert n == 63  # triggers at 0, 16, ..., 992 ms
    assert times == pytest.approx([0.016 * k for k in range(n)], abs=1e-12)
    ids = [sid for _, sid in triggers]
    assert ids[:11] == list(US_IDS)
    for sid in US_IDS:
        mine = [t for t, s in triggers if s == sid]
        assert all(b - a == pytest.approx(0.176, abs=1e-12) for a, b in itertools.pairwise(mine))
    assert [c[0] for c in physics.echo_calls] == ids  # physics asked once per trigger
    assert driver.sonar_sweep_s == pytest.approx(0.176)


def test_sonar_readings_are_stamped_at_the_echo():
    d = 1.5
    driver = BusDriver.testbed(FakePhysics(default=d))
    us = [r for r in readings(run(driver, 0.2)) if r.kind is SensorKind.US]
    assert len(us) == 12
    for r in us:
        assert r.t - r.t_start == pytest.approx(2 * d / 343.0, abs=1e-6)


# -- IR schedule ------------------------------------------------------------------------
@pytest.mark.parametrize("period", [1e-3, 2.5e-4])
def test_ir_readings_arrive_at_their_configured_rate(period):
    physics = FakePhysics(detect={3, 17})
    driver = BusDriver.testbed(physics, schedule=PollSchedule(ir_period_s=period))
    items = run(driver, 0.2)
    transaction = driver.schedule.transaction_s
    for sid in IR_IDS:
        mine = readings(items, sid)
        assert len(mine) == pytest.approx(0.2 / period, abs=1)
        gaps = [b.t - a.t for a, b in itertools.pairwise(mine)]
        assert max(gaps) <= period + transaction + 1e-12
        assert min(gaps) >= period - transaction - 1e-12
        assert all(r.detected is (sid in {3, 17}) for r in mine)
    # the sweep reads the sensors one at a time, in id order, evenly spaced
    first = [t for sid, t in physics.ir_calls[:20]]
    assert [sid for sid, _ in physics.ir_calls[:20]] == list(IR_IDS)
    assert first[5] - first[4] == pytest.approx(period / 20, abs=transaction + 1e-12)


def test_ir_polling_goes_on_while_a_sonar_is_in_flight():
    physics = FakePhysics(default=2.0)  # 11.7 ms time of flight
    driver = BusDriver.testbed(physics)
    items = run(driver, 0.05)
    sonar = readings(items, 20)[0]
    during = [t for _, t in physics.ir_calls if sonar.t_start < t < sonar.t]
    assert len(during) >= 10 * 20  # ~11 IR sweeps of 20 during the flight


def test_polling_in_chunks_or_at_once_gives_the_same_items():
    a = BusDriver.testbed(FakePhysics(detect={1}))
    b = BusDriver.testbed(FakePhysics(detect={1}))
    chunked = run(a, 0.1, step=1e-3)
    at_once = b.poll(0.1)
    assert chunked == at_once
    assert [x.t for x in at_once] == sorted(x.t for x in at_once)


# -- counter and ranging ----------------------------------------------------------------
def test_counter_converts_ticks_to_distance():
    spec = SonarSpec()
    for ticks in (1, 1000, 34_987, 65_535):
        tof = ticks / 4.096e6
        assert spec.distance_from_ticks(ticks) == pytest.approx(343.0 * tof / 2, rel=1e-15)
    assert spec.overflow_s == pytest.approx(0.016, rel=1e-15)
    assert spec.resolution_m == pytest.approx(343.0 / 2 / 4.096e6)


@given(st.floats(0.1, 2.5))
def test_ranged_distance_is_the_echo_distance_to_one_counter_tick(d):
    driver = BusDriver.testbed(FakePhysics(default=d))
    r = readings(driver.poll(0.016), 20)[0]
    assert r.status is ReadingStatus.OK
    tick_m = 343.0 / (2 * 4.096e6)  # d = c t / 2 for one tick of 1/f
    assert d - tick_m - 1e-12 <= r.distance <= d + 1e-12


def test_speed_of_sound_is_configurable():
    cold = SonarSpec.at_temperature(0.0)
    assert cold.speed_of_sound == pytest.approx(331.3)
    assert SonarSpec.at_temperature(20.0).speed_of_sound == pytest.approx(343.2, abs=0.1)
    # an echo after t = 2 d / 343 s is read by a driver assuming 331.3 m/s as d · 331.3 / 343
    physics = FakePhysics(default=2.0)
    bus = build_bus(BusConfig.testbed(), physics, SonarSpec())
    driver = BusDriver(bus, BusConfig.testbed(), sonar=cold)
    r = readings(driver.poll(0.016), 20)[0]
    assert r.distance == pytest.approx(2.0 * 331.3 / 343.0, abs=1e-4)


@pytest.mark.parametrize("d", [2.8, 10.0, None])
def test_counter_overflow_is_no_echo(d):
    driver = BusDriver.testbed(FakePhysics(default=d))
    r = readings(driver.poll(0.0161), 20)[0]
    assert r.status is ReadingStatus.NO_ECHO and r.distance is None
    assert r.t == pytest.approx(65536 / 4.096e6)  # stamped at the overflow


def test_longest_echo_before_overflow_is_still_a_distance():
    d = 2.74  # 15.98 ms < 16 ms
    r = readings(BusDriver.testbed(FakePhysics(default=d)).poll(0.016), 20)[0]
    assert r.status is ReadingStatus.OK and r.distance == pytest.approx(d, abs=1e-4)


def test_blanking_masks_early_echoes():
    spec = SonarSpec(blanking_s=1e-3)  # 17 cm
    driver = BusDriver.testbed(FakePhysics(distances={20: 0.1, 21: 0.3}), sonar=spec)
    got = readings(driver.poll(0.05))
    assert readings(got, 20)[0].status is ReadingStatus.NO_ECHO
    assert readings(got, 21)[0].distance == pytest.approx(0.3, abs=1e-4)


# -- faults -----------------------------------------------------------------------------
def test_removed_module_faults_its_sensors_and_never_gives_a_distance():
    driver = BusDriver.testbed(FakePhysics(detect={5}))
    driver.poll(0.2)
    driver.bus.remove("bay3")  # carries IR 4-7 and US 22, 23
    items = driver.poll(0.4)
    bad = {f.sensor_id for f in faults(items)}
    assert bad == {4, 5, 6, 7, 22, 23}
    assert all(f.cause is FaultCause.NO_RESPONSE for f in faults(items))
    assert all("bay3" in str(f) for f in faults(items))
    assert not any(r.sensor_id in bad for r in readings(items))
    assert len(readings(items, 8)) > 0 and len(readings(items, 24)) > 0
    assert isinstance(driver.latest[22], SensorFault)
    driver.bus.reinsert("bay3")
    again = driver.poll(0.6)
    assert readings(again, 5)[-1].detected is True
    assert readings(again, 22)[-1].distance == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("line", ["S0", "S1", "S2", "S3"])
@pytest.mark.parametrize("level", [0, 1])
def test_stuck_status_bit_faults_every_sensor_naming_the_line(line, level):
    driver = BusDriver.testbed(FakePhysics())  # nothing detected: S0 low in normal reads
    driver.bus.stick(line, level)
    items = driver.poll(0.2)
    assert readings(items) == []
    bad = faults(items)
    assert {f.sensor_id for f in bad} == set(IR_IDS + US_IDS)
    assert all(f.cause is FaultCause.STUCK_STATUS_BIT for f in bad)
    assert all(f"{line} stuck at {level}" in f.detail for f in bad)
    driver.bus.release(line)
    after = [x for x in driver.poll(0.4) if x.t > 0.2 + 1e-4]
    assert after and all(isinstance(x, Reading) for x in after)


def test_irq_stuck_high_is_a_timeout_fault_for_the_sonars_only():
    driver = BusDriver.testbed(FakePhysics())
    driver.bus.stick("IRQ", 1)
    items = driver.poll(0.2)
    us = [x for x in items if x.sensor_id in US_IDS]
    assert us and all(isinstance(x, SensorFault) and x.cause is FaultCause.TIMEOUT for x in us)
    assert all(isinstance(x, Reading) for x in items if x.sensor_id in IR_IDS)


def test_irq_stuck_low_reads_as_no_echo():
    driver = BusDriver.testbed(FakePhysics())
    driver.bus.stick("IRQ", 0)
    us = [x for x in driver.poll(0.2) if x.sensor_id in US_IDS]
    assert us and all(x.status is ReadingStatus.NO_ECHO for x in us)


def test_stuck_address_strobe_never_returns_another_sensors_value():
    driver = BusDriver.testbed(FakePhysics(detect={0}))
    driver.poll(0.01)
    driver.bus.stick("STB0", 0)
    items = [x for x in driver.poll(0.02) if x.t > 0.01 + 1e-4]
    assert readings(items) == []
    assert {f.cause for f in faults(items)} == {FaultCause.NO_RESPONSE}


class GarbledModule(InterfaceModule):
    """Answers every read with a well-formed (complemented) but meaningless code."""

    def command(self, data, t):
        super().command(data, t)
        if self._out is not None:
            self._out = 0b0110 if data != 0x01 else 0b1001


def test_invalid_code_is_a_bad_status_fault():
    config = BusConfig((ModuleConfig("m", 0, infrared=(0,), ultrasonic=(20,)),))
    bus = SensorBus()
    bus.attach(GarbledModule(config.modules[0], FakePhysics(), SonarSpec()), drives_irq=True)
    items = BusDriver(bus, config).poll(0.01)
    assert items and all(isinstance(x, SensorFault) for x in items)
    assert {x.cause for x in items} == {FaultCause.BAD_STATUS}
    assert {x.sensor_id for x in items} == {0, 20}


def test_command_for_the_wrong_kind_of_slot_gets_no_answer():
    wired = BusConfig((ModuleConfig("m", 0, ultrasonic=(20,)),))
    claimed = BusConfig((ModuleConfig("m", 0, infrared=(0,)),))
    items = BusDriver(build_bus(wired, FakePhysics()), claimed).poll(0.001)
    assert items and {f.cause for f in faults(items)} == {FaultCause.NO_RESPONSE}
    assert readings(items) == []


def test_switches_are_read_with_the_binary_sweep():
    config = BusConfig((ModuleConfig("m", 0, infrared=(0,), switches=(60, 61)),))
    bus = build_bus(config, FakePhysics())
    module: InterfaceModule = bus.modules[0]
    module.set_switch(61, True)
    items = BusDriver(bus, config).poll(0.001)
    assert readings(items, 61)[0].detected is True
    assert readings(items, 60)[0].detected is False
    assert readings(items, 61)[0].kind is SensorKind.SWITCH


class Unbatched:
    """An interface module seen only through the BusDevice protocol (no ``transact``)."""

    def __init__(self, module):
        self._m = module
        self.name = module.name

    present = property(lambda self: self._m.present)
    decodes = property(lambda self: self._m.decodes)
    select = property(lambda self: self._m.select)
    deselect = property(lambda self: self._m.deselect)
    command = property(lambda self: self._m.command)
    status_output = property(lambda self: self._m.status_output)
    irq_asserted = property(lambda self: self._m.irq_asserted)
    irq_rise_after = property(lambda self: self._m.irq_rise_after)
    irq_release_time = property(lambda self: self._m.irq_release_time)


def test_one_call_transaction_matches_the_strobe_by_strobe_protocol():
    # Every (slot, command, second command): the batched exchange answers, leaves the
    # module and the status lines, and asks the physics, exactly as strobing one by one.
    config = BusConfig(
        (ModuleConfig("m", 0, ultrasonic=(20,), infrared=(0, 1), switches=(60,), span=6),)
    )
    commands = (CMD_READ, CMD_READ_INVERTED, CMD_TRIGGER, 0x07)
    for address, command, second in itertools.product(range(6), commands, commands):
        runs = []
        for wrap in (False, True):
            physics = FakePhysics(detect={1})
            module = InterfaceModule(config.modules[0], physics, SonarSpec())
            module.set_switch(60, True)
            bus = SensorBus()
            bus.attach(Unbatched(module) if wrap else module, drives_irq=True)
            answer = bus.exchange(address, command, second, 0.5)
            state = (module._slot, module._value, module._out, module._done)
            after = (bus.read_status(), module.irq_release_time(0.5))
            runs.append((answer, state, after, physics.ir_calls, physics.echo_calls))
        assert runs[0] == runs[1], (address, command, second)


def test_readings_are_immutable():
    r = readings(BusDriver.testbed(FakePhysics()).poll(0.001))[0]
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.detected = True


# -- bad configuration ------------------------------------------------------------------
def test_duplicate_address_ranges_are_refused():
    a = ModuleConfig("a", 0, infrared=(0, 1, 2, 3))
    b = ModuleConfig("b", 3, infrared=(4, 5))
    with pytest.raises(ValueError, match=r"Duplicate bus addresses.*'b'.*'a' at 0x03"):
        BusConfig((a, b))
    bus = SensorBus()
    bus.attach(InterfaceModule(a, FakePhysics(), SonarSpec()))
    with pytest.raises(ValueError, match="exactly one module may answer"):
        bus.attach(InterfaceModule(b, FakePhysics(), SonarSpec()))


def test_more_than_256_sensors_are_refused():
    mods = [
        ModuleConfig(f"m{k}", 8 * k, infrared=tuple(range(8 * k, 8 * k + 8))) for k in range(32)
    ]
    BusConfig(tuple(mods))  # exactly 256: fine
    mods.append(ModuleConfig("m32", 0, infrared=(256,)))
    with pytest.raises(ValueError, match=r"at most 256 sensors.*got 257"):
        BusConfig(tuple(mods))
    with pytest.raises(ValueError, match="past the last bus address"):
        ModuleConfig("x", 250, infrared=tuple(range(8)))


def test_unknown_sensor_is_refused():
    config = BusConfig.testbed()
    with pytest.raises(ValueError, match="Sensor 77 is not on this bus; fitted ids: 0-30"):
        config.channel(77)
    bus = build_bus(config, FakePhysics())
    with pytest.raises(ValueError, match="Sensor 99 is not on this bus"):
        BusDriver(bus, config, PollSchedule(sonar_order=(20, 99)))
    with pytest.raises(ValueError, match=r"only \['us'\] sensors, got sensor 3 \(ir\)"):
        BusDriver(bus, config, PollSchedule(sonar_order=(20, 3)))


@pytest.mark.parametrize(
    ("module", "message"),
    [
        (dict(ultrasonic=(20, 21, 22)), "at most 2 ultrasonic"),
        (dict(infrared=tuple(range(9))), "at most 8 infrared"),
        (dict(switches=tuple(range(9))), "at most 8 switches"),
        (dict(infrared=(1,), span=0), "span"),
        (dict(infrared=(-1,)), "sensor ids"),
    ],
)
def test_module_capacity_is_enforced(module, message):
    with pytest.raises(ValueError, match=message):
        ModuleConfig("m", 0, **module)


def test_repeated_sensor_id_is_refused():
    with pytest.raises(ValueError, match="Sensor id 3 is fitted twice"):
        BusConfig((ModuleConfig("a", 0, infrared=(3,)), ModuleConfig("b", 1, infrared=(3,))))


def test_timing_that_cannot_work_is_refused():
    with pytest.raises(ValueError, match=r"calibrated range 2\.5 m"):
        SonarSpec(counter_hz=8e6)  # overflows after 8.2 ms < 14.6 ms
    bus = build_bus(BusConfig.testbed(), FakePhysics())
    with pytest.raises(ValueError, match="next sonar"):
        BusDriver(bus, BusConfig.testbed(), sonar=SonarSpec(counter_hz=3e6))
    with pytest.raises(ValueError, match="less than one bus transaction"):
        BusDriver(bus, BusConfig.testbed(), PollSchedule(ir_period_s=1e-5))
