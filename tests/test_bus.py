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

    present = property(lambda self: self._m.present, lambda self, v: setattr(self._m, "present", v))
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


# -- the direct IR read ------------------------------------------------------------------
class CountingModule(InterfaceModule):
    """A module whose deselect() is observable (it keeps the direct IR read)."""

    def __init__(self, *args):
        super().__init__(*args)
        self.deselects = 0

    def deselect(self):
        self.deselects += 1
        super().deselect()


class OwnTransact(InterfaceModule):
    """A module with its own one-call transaction: no direct IR read."""

    def transact(self, address, command, second, t):
        return super().transact(address, command, second, t)


class RaisingPhysics(FakePhysics):
    """Raises once, on the first IR read of ``sensor`` at or after ``after`` s."""

    def __init__(self, sensor, after, **kw):
        super().__init__(**kw)
        self.sensor, self.after, self.raised = sensor, after, False

    def ir_detect(self, sensor_id, t):
        if sensor_id == self.sensor and t >= self.after and not self.raised:
            self.raised = True
            raise RuntimeError("sensor physics failed")
        return super().ir_detect(sensor_id, t)


SWITCH_BOARD = ModuleConfig("sw", 31, infrared=(60,), switches=(61, 62))
WITH_SWITCHES = BusConfig((*BusConfig.testbed().modules, SWITCH_BOARD))


class TransactOnly(Unbatched):
    """A module offering its one-call ``transact`` but not the direct IR read."""

    transact = property(lambda self: self._m.transact)


def twin_rigs(
    claimed=WITH_SWITCHES,
    wired=WITH_SWITCHES,
    module_cls=CountingModule,
    reference=Unbatched,
    **physics,
):
    """The same hardware twice: modules on the bus as they are (IR reads go the direct way)
    and wrapped in ``reference`` (default: seen only through the BusDevice protocol, every
    read strobe by strobe)."""
    physics_cls = RaisingPhysics if "sensor" in physics else FakePhysics
    rigs = []
    for wrap in (None, reference):
        phys = physics_cls(**physics)
        modules = [module_cls(m, phys, SonarSpec()) for m in wired.modules]
        bus = SensorBus()
        for m in modules:
            bus.attach(m if wrap is None else wrap(m), drives_irq=bool(m.config.ultrasonic))
            if 61 in m.config.switches:
                m.set_switch(61, True)
        rigs.append((BusDriver(bus, claimed), phys, modules))
    return rigs


def rig_state(driver, physics, modules):
    """Everything a direct read could leave differently from the strobe-level protocol."""
    bus, selected = driver.bus, driver.bus._selected
    return (
        [(m._slot, m._value, m._out, m._done, getattr(m, "deselects", 0)) for m in modules],
        None if selected is None else selected.name,
        bus._data,
        bus.read_status(),
        bus.levels(0.0),
        list(physics.ir_calls),
        list(physics.echo_calls),
        dict(driver.latest),
        (driver._us_k, driver._ir_k, driver._bus_free),
        list(driver._pending),
    )


def test_the_direct_ir_read_is_taken_only_where_the_module_reads_directly():
    direct, _ = twin_rigs()
    table = direct[0].bus.direct_ir
    ir_addresses = {ch.address for ch in WITH_SWITCHES.channels if ch.kind is SensorKind.IR}
    assert {a for a, e in enumerate(table) if e is not None} == ir_addresses
    assert all(table[ch.address][1] == ch for ch in WITH_SWITCHES.channels if ch.kind == "ir")
    for cls in (GarbledModule, OwnTransact):  # a subclass that changes the protocol
        rig, _ = twin_rigs(module_cls=cls)
        assert all(e is None for e in rig[0].bus.direct_ir)


def test_poll_reads_ir_directly_only_on_healthy_untraced_wires_and_present_modules():
    # Record the transactions that go through bus.exchange (the faithful path): sonars and
    # switches always, IR reads only where the direct read does not apply.
    (driver, physics, modules), _ = twin_rigs()
    bus, exchanged = driver.bus, []
    exchange = bus.exchange
    bus.exchange = lambda a, c, s, t: (exchanged.append(a), exchange(a, c, s, t))[1]
    ir = {ch.address for ch in WITH_SWITCHES.channels if ch.kind is SensorKind.IR}
    steps = [
        (0.01, lambda: None, set()),
        (0.02, lambda: bus.remove("bay3"), set(modules[1].config.addresses) & ir),
        (0.03, lambda: (bus.reinsert("bay3"), bus.stick("S2", 0)), ir),
        (0.04, lambda: (bus.release("S2"), setattr(bus, "trace", [])), ir),
        (0.05, lambda: setattr(bus, "trace", None), set()),
    ]
    for now, inject, via_exchange in steps:
        inject()
        exchanged.clear()
        n_ir = len(physics.ir_calls)
        items = driver.poll(now)
        assert len(physics.ir_calls) > n_ir and readings(items)
        assert set(exchanged) & ir == via_exchange, now
        assert set(exchanged) - ir  # the sonars and switches


def test_direct_ir_reads_equal_the_strobe_level_protocol_through_faults():
    # Both rigs go through the same fault injections; after every poll the items, the bus
    # and module state, the physics calls (order and times) and the driver agree.
    direct, strobed = twin_rigs(detect={1, 5, 13, 60})
    steps = [
        (0.0105, lambda bus: None),
        (0.0302, lambda bus: bus.remove("bay3")),
        (0.0411, lambda bus: bus.reinsert("bay3")),
        (0.0523, lambda bus: bus.stick("S1", 1)),
        (0.0601, lambda bus: bus.release("S1")),
        (0.0702, lambda bus: bus.stick("STB0", 0)),
        (0.0803, lambda bus: (bus.release("STB0"), bus.stick("D2", 1))),
        (0.0901, lambda bus: (bus.release("D2"), setattr(bus, "trace", []))),
        (0.1004, lambda bus: setattr(bus, "trace", None)),
        (0.1002, lambda bus: bus.remove("sw")),  # no time passes: nothing is due
        (0.1205, lambda bus: bus.reinsert("sw")),
    ]
    for k, (now, inject) in enumerate(steps):
        got = []
        for driver, physics, modules in (direct, strobed):
            inject(driver.bus)
            traced = driver.bus.trace
            items = driver.poll(now) if now > driver._bus_free else []
            got.append((items, rig_state(driver, physics, modules), traced))
        assert got[0] == got[1], k
        assert got[0][0] or k == 9
    kinds = {type(x) for x in direct[0].poll(0.13)} | {
        x.cause for x in rig_state(*direct)[7].values() if isinstance(x, SensorFault)
    }
    assert Reading in kinds


def test_direct_ir_reads_equal_the_one_call_transaction_when_the_physics_raises():
    # A sample that raises leaves the module as transact() does (as it was: the strobe by
    # strobe protocol would have selected the slot first), the bus selected, the counters
    # before the failed read; the next poll goes on from there.
    direct, strobed = twin_rigs(sensor=6, after=0.004, detect={6}, reference=TransactOnly)
    assert strobed[0].bus.direct_ir == (None,) * 256
    for now in (0.003, 0.0071, 0.012):
        got = []
        for driver, physics, modules in (direct, strobed):
            try:
                outcome = driver.poll(now)
            except RuntimeError as exc:
                outcome = str(exc)
            got.append((outcome, rig_state(driver, physics, modules)))
        assert got[0] == got[1], now
        assert (got[0][0] == "sensor physics failed") == (now == 0.0071)
        if now == 0.0071:  # the module still holds its last completed read (sensor 5)
            bay3 = direct[2][1]
            assert (bay3._slot.sensor_id, bay3._done) == (5, True)
    assert readings(direct[0].poll(0.02), 6)[-1].detected is True
    # IR-only wires, the physics raising on the very first transaction: D0-D7 already hold
    # the second command byte, as after exchange()
    ir_only = BusConfig((ModuleConfig("m", 0, infrared=(0, 1)),))
    direct, reference = twin_rigs(ir_only, ir_only, sensor=0, after=0.0, reference=TransactOnly)
    got = []
    for driver, physics, modules in (direct, reference):
        with pytest.raises(RuntimeError, match="sensor physics failed"):
            driver.poll(0.0)
        got.append(rig_state(driver, physics, modules))
    assert got[0] == got[1]
    assert got[0][2] == CMD_READ_INVERTED and got[0][0][0][:4] == (None, None, None, False)


def test_a_switch_channel_on_a_wired_ir_slot_reads_the_same_either_way():
    # IR-only wires: the very first transaction is a direct read (and leaves D0-D7 as the
    # strobe-level protocol does); the driver's labels, the module's sensor ids.
    claimed = BusConfig((ModuleConfig("m", 0, switches=(70, 71)),))
    wired = BusConfig((ModuleConfig("m", 0, infrared=(0, 1)),))
    direct, strobed = twin_rigs(claimed, wired, detect={1})
    assert direct[0].bus.direct_ir[:3] == (*((direct[2][0], ch) for ch in wired.channels), None)
    for now in (0.0, 0.02):
        got = [(d.poll(now), rig_state(d, p, m)) for d, p, m in (direct, strobed)]
        assert got[0] == got[1], now
    items = readings(got[0][0])
    assert {r.kind for r in items} == {SensorKind.SWITCH}
    assert [r.detected for r in items if r.sensor_id == 71][:3] == [True] * 3
    assert [p for p, _ in direct[1].ir_calls[:2]] == [0, 1]  # the physics' own sensor ids


def test_readings_equal_their_constructor_value():
    r = readings(BusDriver.testbed(FakePhysics(detect={0})).poll(0.001))[0]
    same = Reading(0, SensorKind.IR, r.t, r.t_start, ReadingStatus.OK, None, True)
    assert type(r) is Reading and r == same and hash(r) == hash(same) and repr(r) == repr(same)
    assert dataclasses.astuple(r) == dataclasses.astuple(same)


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
