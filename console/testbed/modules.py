"""Sensor interface modules: address decoding and sensor control on the bus (§4.1-§4.2).

"This module decodes the sensor bus address and generates signals to control sensors. Up
to two ultrasonic sensor modules and six sets of sensors which produce data with 4 bit (or
less) quantization can be controlled. Currently, only four infrared sensors per board are
present, though up to eight infrared sensors and eight mechanical switches can be directly
connected." (§4.1)

Configuration (:class:`ModuleConfig`, :class:`BusConfig`): each module decodes one
contiguous address range ``[base_address, base_address + span)``; its fitted channels sit
at the start of the range in the order ultrasonic, infrared, switches (one address per
sensor). Capacity per module: 2 ultrasonic, 8 IR, 8 switches. :class:`BusConfig` refuses
overlapping ranges, ranges past address 255, more than 256 sensors and repeated sensor ids.

The testbed layout (:meth:`BusConfig.testbed`) follows the paper's counts: five boards,
one on each bay that carries a sonar pair (the odd bays 1, 3, 5, 7, 9, as in
``planner.sensors.testbed_layout``), each carrying that pair and the four IR of its own
and the preceding bay (four IR per board today); a sixth board at the front carries the
front sonar. Sensor ids: IR 0-19 (2 per bay, bay b: 2b, 2b+1), US 20-30 (board k, on
bay 2k+1: 20+2k, 21+2k; front: 30), optional extra IR 31-54 (bay b: 31+2b, 32+2b, so
board k gains 31+4k..34+4k and reaches the 8-IR limit; front: 51-54 on the front board).

Status-line protocol (what a selected module drives on S0-S3 after a command strobe):

- ``CMD_READ`` (0x00) on an IR or switch slot: sample it; drive the value (0 clear,
  1 detected/closed; 4-bit or less quantization);
- ``CMD_TRIGGER`` (0x02) on an ultrasonic slot: fire the ranging module; drive
  ``ACK_RANGING``;
- ``CMD_READ_INVERTED`` (0x01): drive the bit-wise complement of the same nibble. Every
  line is thus seen at both levels in one transaction, so a stuck status line is caught
  on every read, and an absent module (all lines pulled up, 1111 twice) is told apart.
  After this read the module releases the bus until it is addressed again.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

from console.testbed.bus import (
    CMD_READ,
    CMD_READ_INVERTED,
    CMD_TRIGGER,
    N_ADDRESSES,
    STATUS_IDLE,
    SensorBus,
)
from console.testbed.physics import SensorPhysics
from console.testbed.sonar import SonarRanger, SonarSpec

# CMD_READ, CMD_READ_INVERTED and CMD_TRIGGER (the protocol's command bytes, below) are
# defined in console.testbed.bus and importable from here.
ACK_RANGING = 0b1010
"""Status nibble of an ultrasonic slot that has just fired."""

MAX_ULTRASONIC = 2
MAX_INFRARED = 8
MAX_SWITCHES = 8

N_BAYS = 10
N_IR = 20
N_US = 11
FIRST_US_ID = 20
FRONT_US_ID = 30
FIRST_EXTRA_IR_ID = 31
N_EXTRA_IR = 24


class SensorKind(StrEnum):
    """What sits on a module slot."""

    IR = "ir"
    US = "us"
    SWITCH = "switch"


@dataclass(frozen=True)
class Channel:
    """One fitted sensor: its id, kind, bus address and the module that carries it."""

    sensor_id: int
    kind: SensorKind
    address: int
    module: str


@dataclass(frozen=True)
class ModuleConfig:
    """One sensor interface module: its address range and the sensors fitted to it.

    Attributes
    ----------
    name : str
        Unique name (used in fault messages).
    base_address : int
        First address decoded (0-255).
    ultrasonic, infrared, switches : tuple of int
        Sensor ids fitted, at most 2, 8 and 8.
    span : int or None
        Number of addresses decoded; default the number of fitted sensors. A larger span
        reserves addresses for sensors fitted later (unfitted slots do not answer).
    """

    name: str
    base_address: int
    ultrasonic: tuple[int, ...] = ()
    infrared: tuple[int, ...] = ()
    switches: tuple[int, ...] = ()
    span: int | None = None

    def __post_init__(self):
        for attr in ("ultrasonic", "infrared", "switches"):
            ids = tuple(getattr(self, attr))
            if any(isinstance(i, bool) or not isinstance(i, int) or i < 0 for i in ids):
                raise ValueError(
                    f"Expected `{attr}` of module {self.name!r} to be sensor ids (ints >= 0), "
                    f"got {ids!r}"
                )
            object.__setattr__(self, attr, ids)
        limits = (
            ("ultrasonic", MAX_ULTRASONIC),
            ("infrared", MAX_INFRARED),
            ("switches", MAX_SWITCHES),
        )
        for attr, limit in limits:
            n = len(getattr(self, attr))
            if n > limit:
                raise ValueError(
                    f"Module {self.name!r} carries at most {limit} {attr} sensors, got {n}"
                )
        n_fitted = len(self.ultrasonic) + len(self.infrared) + len(self.switches)
        span = n_fitted if self.span is None else self.span
        if isinstance(span, bool) or not isinstance(span, int) or span < max(n_fitted, 1):
            raise ValueError(
                f"Expected `span` of module {self.name!r} to be an int >= its "
                f"{n_fitted} fitted sensors (and >= 1), got {self.span!r}"
            )
        object.__setattr__(self, "span", span)
        base = self.base_address
        if isinstance(base, bool) or not isinstance(base, int) or base < 0:
            raise ValueError(
                f"Expected `base_address` of module {self.name!r} to be an int in 0..255, "
                f"got {base!r}"
            )
        if base + span > N_ADDRESSES:
            raise ValueError(
                f"Module {self.name!r} decodes 0x{base:02x}..0x{base + span - 1:02x}, past the "
                f"last bus address 0xff (8-bit data path: {N_ADDRESSES} addresses)"
            )

    @property
    def addresses(self) -> range:
        """The decoded address range."""
        return range(self.base_address, self.base_address + self.span)

    @property
    def channels(self) -> tuple[Channel, ...]:
        """Fitted sensors in slot order (ultrasonic, infrared, switches)."""
        kinds = (
            [(i, SensorKind.US) for i in self.ultrasonic]
            + [(i, SensorKind.IR) for i in self.infrared]
            + [(i, SensorKind.SWITCH) for i in self.switches]
        )
        return tuple(
            Channel(sid, kind, self.base_address + k, self.name)
            for k, (sid, kind) in enumerate(kinds)
        )


@dataclass(frozen=True)
class BusConfig:
    """The modules on one sensor bus, in daisy-chain order, validated as a whole.

    Raises
    ------
    ValueError
        On overlapping address ranges, more than 256 sensors, a sensor id used twice or
        two modules with one name.
    """

    modules: tuple[ModuleConfig, ...]
    _by_id: dict[int, Channel] = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        modules = tuple(self.modules)
        object.__setattr__(self, "modules", modules)
        if not modules:
            raise ValueError("Expected `modules` to hold at least one ModuleConfig, got none")
        n_sensors = sum(len(m.channels) for m in modules)
        if n_sensors > N_ADDRESSES:
            raise ValueError(
                f"A sensor bus addresses at most {N_ADDRESSES} sensors (8-bit data path), "
                f"got {n_sensors}: split them over two buses"
            )
        names = [m.name for m in modules]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"Module names must be unique, repeated: {dup}")
        owner: dict[int, str] = {}
        for m in modules:
            taken = [a for a in m.addresses if a in owner]
            if taken:
                raise ValueError(
                    f"Duplicate bus addresses: module {m.name!r} decodes "
                    f"0x{m.base_address:02x}..0x{m.base_address + m.span - 1:02x}, which "
                    f"overlaps module {owner[taken[0]]!r} at 0x{taken[0]:02x} "
                    f"({len(taken)} addresses); exactly one module may answer each address"
                )
            owner.update(dict.fromkeys(m.addresses, m.name))
        by_id: dict[int, Channel] = {}
        for m in modules:
            for ch in m.channels:
                if ch.sensor_id in by_id:
                    first = by_id[ch.sensor_id].module
                    raise ValueError(
                        f"Sensor id {ch.sensor_id} is fitted twice: on module {first!r} "
                        f"and on module {m.name!r}"
                    )
                by_id[ch.sensor_id] = ch
        object.__setattr__(self, "_by_id", by_id)

    @classmethod
    def testbed(cls, *, extra_ir: bool = False) -> BusConfig:
        """The paper's sensors: 20 IR + 11 US on six modules (+ 24 IR with ``extra_ir``).

        Board k = 0..4 (named ``bay{2k+1}``) sits on bay 2k+1 and serves bays 2k and
        2k+1; board 5 (``front``) is at the front (module docstring). Addresses are
        packed from 0 in chain order.
        """
        modules, base = [], 0
        for k in range(N_BAYS // 2):
            ir = tuple(range(4 * k, 4 * k + 4))
            if extra_ir:
                ir += tuple(range(FIRST_EXTRA_IR_ID + 4 * k, FIRST_EXTRA_IR_ID + 4 * k + 4))
            us = (FIRST_US_ID + 2 * k, FIRST_US_ID + 2 * k + 1)
            modules.append(ModuleConfig(f"bay{2 * k + 1}", base, ultrasonic=us, infrared=ir))
            base += len(us) + len(ir)
        front_ir = tuple(range(FIRST_EXTRA_IR_ID + 20, FIRST_EXTRA_IR_ID + 24)) if extra_ir else ()
        modules.append(ModuleConfig("front", base, ultrasonic=(FRONT_US_ID,), infrared=front_ir))
        return cls(tuple(modules))

    @property
    def channels(self) -> tuple[Channel, ...]:
        """Every fitted sensor, in chain and slot order."""
        return tuple(ch for m in self.modules for ch in m.channels)

    def sensor_ids(self, kind: SensorKind | None = None) -> tuple[int, ...]:
        """Fitted sensor ids of ``kind`` (all kinds if None), sorted."""
        return tuple(sorted(i for i, ch in self._by_id.items() if kind is None or ch.kind is kind))

    def channel(self, sensor_id: int) -> Channel:
        """The channel of ``sensor_id``; ValueError naming it if it is not on this bus."""
        try:
            return self._by_id[sensor_id]
        except (KeyError, TypeError):
            raise ValueError(
                f"Sensor {sensor_id!r} is not on this bus; fitted ids: "
                f"{_ranges(sorted(self._by_id))}"
            ) from None

    def channel_at(self, address: int) -> Channel | None:
        """The sensor fitted at bus ``address``, or None."""
        for ch in self._by_id.values():
            if ch.address == address:
                return ch
        return None

    def module_of_address(self, address: int) -> ModuleConfig | None:
        """The module whose range holds ``address``, or None if no module decodes it."""
        for m in self.modules:
            if address in m.addresses:
                return m
        return None


MAX_BUSES = 8
"""Most sensor buses the sensor CPU drives (assumed: one parallel port each; §4.1 gives one)."""


def bus_layout(sensors, n_buses: int | None = None) -> tuple[BusConfig, ...]:
    """The sensor buses that carry a layout: one :class:`BusConfig` per bus.

    The paper's layouts (:func:`planner.sensors.testbed_layout`, with or without the extra
    IR: the same ids and kinds) get the testbed's boards on one bus
    (:meth:`BusConfig.testbed`). Any other layout is packed in its own order: every
    ultrasonic sensor on bus 0, two per board (the sonars fire one at a time and their
    echoes are timed by the sensor CPU's one hardware counter, §4.2), then the IR on
    boards of eight (the board maximum, §4.1), split in contiguous runs over the buses so
    that each bus carries about the same number of sensors and none more than its 256
    addresses. Boards are named ``b{bus}-us{k}`` and ``b{bus}-ir{k}``; each bus's
    addresses are packed from 0.

    Parameters
    ----------
    sensors : SensorArray
        The layout (its ``ids`` and ``kinds``).
    n_buses : int, optional
        Number of buses, 1 … :data:`MAX_BUSES`; default the fewest that address every sensor.

    Raises
    ------
    ValueError
        The sensors do not fit on ``n_buses`` buses of 256 addresses (or on
        :data:`MAX_BUSES`), or ``n_buses`` is out of range; the message says how many are
        needed.
    """
    ids = [int(i) for i in sensors.ids]
    kinds = list(sensors.kinds)
    n = len(ids)
    needed = max(1, -(-n // N_ADDRESSES))
    if n_buses is not None and (
        isinstance(n_buses, bool) or not isinstance(n_buses, int) or not 1 <= n_buses <= MAX_BUSES
    ):
        raise ValueError(f"Expected the number of sensor buses in 1..{MAX_BUSES}, got {n_buses!r}")
    if needed > MAX_BUSES:
        raise ValueError(
            f"{n} sensors need {needed} sensor buses of {N_ADDRESSES} addresses, more than the "
            f"{MAX_BUSES} the sensor CPU drives: at most {MAX_BUSES * N_ADDRESSES} sensors"
        )
    if n_buses is not None and n_buses < needed:
        raise ValueError(
            f"{n} sensors do not fit on {n_buses} sensor bus{'es' if n_buses > 1 else ''} of "
            f"{N_ADDRESSES} addresses (8-bit data path, §4.1): they need at least {needed}"
        )
    buses = needed if n_buses is None else n_buses
    us = [i for i, k in zip(ids, kinds, strict=True) if k == "us"]
    ir = [i for i, k in zip(ids, kinds, strict=True) if k == "ir"]
    for extra in (False, True):
        tb = BusConfig.testbed(extra_ir=extra)
        if (
            buses == 1
            and sorted(us) == list(tb.sensor_ids(SensorKind.US))
            and sorted(ir) == list(tb.sensor_ids(SensorKind.IR))
        ):
            return (tb,)
    if len(us) > N_ADDRESSES:
        raise ValueError(
            f"{len(us)} ultrasonic sensors do not fit on bus 0 ({N_ADDRESSES} addresses), "
            "where every sonar sits (one hardware counter times their echoes)"
        )
    # IR per bus: even totals, bus 0 first holding the sonars.
    share = -(-n // buses)
    counts = [max(0, min(N_ADDRESSES - len(us), share - len(us)))]
    rest = len(ir) - counts[0]
    for b in range(1, buses):
        k = -(-rest // (buses - b))
        counts.append(k)
        rest -= k
    configs, start = [], 0
    for b, k in enumerate(counts):
        modules, base = [], 0
        if b == 0:
            for j in range(0, len(us), MAX_ULTRASONIC):
                pair = tuple(us[j : j + MAX_ULTRASONIC])
                modules.append(ModuleConfig(f"b0-us{j // MAX_ULTRASONIC}", base, ultrasonic=pair))
                base += len(pair)
        run = ir[start : start + k]
        start += k
        for j in range(0, len(run), MAX_INFRARED):
            group = tuple(run[j : j + MAX_INFRARED])
            modules.append(ModuleConfig(f"b{b}-ir{j // MAX_INFRARED}", base, infrared=group))
            base += len(group)
        if not modules:
            raise ValueError(f"Expected sensors on every one of {buses} buses; bus {b} has none")
        configs.append(BusConfig(tuple(modules)))
    assert start == len(ir)
    return tuple(configs)


def _ranges(ids: list[int]) -> str:
    """Compact text for sorted ids: ``0-19, 31, 33-35``."""
    parts, i = [], 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        parts.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ", ".join(parts)


class InterfaceModule:
    """A sensor interface module on the bus (the emulated board): decodes, samples, fires.

    Parameters
    ----------
    config : ModuleConfig
        Address range and fitted sensors.
    physics : SensorPhysics
        Asked what a sensor sees when it is triggered or polled.
    sonar : SonarSpec
        Constants of the ranging modules on this board.
    """

    def __init__(self, config: ModuleConfig, physics: SensorPhysics, sonar: SonarSpec):
        self.config = config
        self.name = config.name
        self.present = True
        self._physics = physics
        self._lo, self._hi = config.base_address, config.base_address + config.span
        slots: list[Channel | None] = [None] * config.span
        for ch in config.channels:
            slots[ch.address - self._lo] = ch
        self._slots = slots
        self.rangers = {i: SonarRanger(sonar) for i in config.ultrasonic}
        self._switch_state = dict.fromkeys(config.switches, False)
        self._slot: Channel | None = None
        self._value: int | None = None
        self._out: int | None = None
        self._done = False
        # transact() applies an IR read directly only when no subclass changes the protocol.
        cls = type(self)
        self._direct = all(
            getattr(cls, m) is getattr(InterfaceModule, m)
            for m in ("select", "command", "status_output")
        )

    # -- hardware hooks -----------------------------------------------------------------
    def set_switch(self, sensor_id: int, closed: bool) -> None:
        """Set the state of a mechanical switch wired to this board."""
        if sensor_id not in self._switch_state:
            raise ValueError(
                f"Expected `sensor_id` to be a switch on module {self.name!r} "
                f"{sorted(self._switch_state)}, got {sensor_id!r}"
            )
        self._switch_state[sensor_id] = bool(closed)

    # -- BusDevice ----------------------------------------------------------------------
    def decodes(self, address: int) -> bool:
        return self._lo <= address < self._hi

    def select(self, address: int, t: float) -> None:
        self._slot = self._slots[address - self._lo]
        self._value = self._out = None
        self._done = False

    def deselect(self) -> None:
        self._slot = None
        self._value = self._out = None

    def command(self, data: int, t: float) -> None:
        ch = self._slot
        if ch is None or self._done:
            self._slot = None  # transaction over: released until addressed again
            self._value = self._out = None
            return
        if data == CMD_READ_INVERTED:
            if self._value is not None:
                self._out = ~self._value & 0xF
                self._done = True
            return
        kind = ch.kind
        if data == CMD_READ and kind is SensorKind.IR:
            self._value = 1 if self._physics.ir_detect(ch.sensor_id, t) else 0
        elif data == CMD_READ and kind is SensorKind.SWITCH:
            self._value = 1 if self._switch_state[ch.sensor_id] else 0
        elif data == CMD_TRIGGER and kind is SensorKind.US:
            self.rangers[ch.sensor_id].trigger(t, self._physics.echo_distance(ch.sensor_id, t))
            self._value = ACK_RANGING
        else:
            self._value = None  # command not meaningful for this slot: outputs stay off
        self._out = self._value

    def status_output(self) -> int | None:
        return self._out

    def transact(self, address: int, command: int, second: int, t: float) -> tuple[int, int]:
        """:meth:`select` ``address``, then :meth:`command` ``command`` and ``second``, each
        followed by a status sample (1111 where undriven): the two nibbles, for
        :meth:`SensorBus.exchange` on healthy wires.

        The same calls, outputs and final state; an IR read (``CMD_READ`` then
        ``CMD_READ_INVERTED``, the bus's most frequent transaction) is applied directly
        unless a subclass overrides :meth:`select`, :meth:`command` or :meth:`status_output`.
        """
        ch = self._slots[address - self._lo]
        if (
            command == CMD_READ
            and second == CMD_READ_INVERTED
            and ch is not None
            and ch.kind is SensorKind.IR
            and self._direct
        ):
            value = self.read_ir_direct(ch, t)
            return value, value ^ 0xF  # == ~value & 0xF: the second nibble
        self.select(address, t)
        self.command(command, t)
        first = self.status_output()
        self.command(second, t)
        out = self.status_output()
        return (STATUS_IDLE if first is None else first), (STATUS_IDLE if out is None else out)

    def direct_ir_slot(self, address: int) -> Channel | None:
        """The IR slot at ``address`` when a read there (``CMD_READ``, ``CMD_READ_INVERTED``)
        takes :meth:`transact`'s direct path, else None (not an IR slot, or a subclass
        overrides :meth:`select`, :meth:`command`, :meth:`status_output` or
        :meth:`transact`).

        :meth:`SensorBus.attach` records these slots; for them the bus's
        :meth:`SensorBus.read_ir_direct` hands the read to :meth:`read_ir_direct`.
        """
        ch = self._slots[address - self._lo] if self._lo <= address < self._hi else None
        if ch is None or ch.kind is not SensorKind.IR or not self._direct:
            return None
        if getattr(self.transact, "__func__", None) is not InterfaceModule.transact:
            return None
        return ch

    def read_ir_direct(self, slot: Channel, t: float) -> int:
        """An IR read of ``slot`` at time ``t`` (s): :meth:`transact` with ``CMD_READ``,
        ``CMD_READ_INVERTED`` on its direct path. Returns the first nibble, 0 or 1 (the
        second is its complement ``value ^ 0xF``).

        ``slot`` must be one that :meth:`direct_ir_slot` returned (not checked: this is
        the bus's fast path). Samples ``ir_detect(slot.sensor_id, t)`` once and leaves the
        module in the state of the strobe-by-strobe exchange (:meth:`select`, two
        :meth:`command` calls): ``slot`` selected, the value latched, the inverted nibble
        driven, the transaction done. If the physics raises, the module is left as it was.
        """
        value = 1 if self._physics.ir_detect(slot.sensor_id, t) else 0
        self.latch_ir(slot, value)
        return value

    def latch_ir(self, slot: Channel, value: int) -> None:
        """The state an IR read of ``slot`` that sampled ``value`` (0 or 1) leaves: the slot
        selected, the value latched, the inverted nibble driven, the transaction done."""
        self._slot = slot
        self._value = value
        self._out = value ^ 0xF  # == ~value & 0xF
        self._done = True

    @property
    def physics(self) -> SensorPhysics:
        """What this board asks when a sensor is triggered or polled."""
        return self._physics

    def irq_asserted(self, t: float) -> bool:
        return any(r.irq_asserted(t) for r in self.rangers.values())

    def irq_rise_after(self, t0: float, t1: float) -> float | None:
        best = None  # the earliest edge; the first of equal ones (as min())
        for r in self.rangers.values():
            e = r.irq_rise_after(t0, t1)
            if e is not None and (best is None or e < best):
                best = e
        return best

    def irq_release_time(self, t: float) -> float:
        best = None  # the latest release; the first of equal ones (as max()); t if none
        for r in self.rangers.values():
            e = r.irq_release_time(t)
            if best is None or e > best:
                best = e
        return t if best is None else best


def build_bus(
    config: BusConfig,
    physics: SensorPhysics,
    sonar: SonarSpec | None = None,
    *,
    trace: bool = False,
) -> SensorBus:
    """A :class:`SensorBus` with one :class:`InterfaceModule` per ``config`` module, chained."""
    sonar = SonarSpec() if sonar is None else sonar
    bus = SensorBus(trace=trace)
    for m in config.modules:
        bus.attach(InterfaceModule(m, physics, sonar), drives_irq=bool(m.ultrasonic))
    return bus
