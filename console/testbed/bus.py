"""The 34-wire sensor bus at the signal level: its pin list, wire states and fault hooks (§4.1).

The paper gives the bus's composition: "an eight bit outgoing data path, a four bit status
line, a two bit strobe and one interrupt request line", 34 wires in all, connected to the
PSM processor's parallel port; the interface modules hang on it in a daisy chain. That is
15 signal wires; the paper does not say what the other 19 are. :data:`PINOUT` assumes a
pin assignment for a 34-way ribbon (IDC) cable:

====  ======  =====================  ======================================
pin   name    direction              use
====  ======  =====================  ======================================
1     +5V     supply                 module logic
2     GND     return                 logic ground
3-10  D0-D7   CPU → modules          8-bit data path: address, then command
11    GND     return                 ground between data and status groups
12-15 S0-S3   modules → CPU          4-bit status lines (pulled up: idle 1111)
16    GND     return                 guard
17    STB0    CPU → modules          address strobe: modules latch D as address
18    GND     return                 guard
19    STB1    CPU → modules          command strobe: selected slot latches D
20    GND     return                 guard
21    IRQ     modules → CPU          interrupt request (open collector, wired-OR),
                                     wired to the CPU's hardware counter
22    GND     return                 guard
23-24 +5V     supply                 module logic
25-26 +12V    supply                 ultrasonic ranging modules, IR emitters
27-30 GND     return                 power returns
31    +5V     supply                 module logic
32-34 NC      spare                  unused, reserved
====  ======  =====================  ======================================

15 signals (8 data + 4 status + 2 strobe + 1 IRQ) and 19 other lines: 4 x +5 V, 2 x +12 V,
10 x GND and 3 spares. The assignment is assumed: only the counts come from the paper.

Signal semantics (the protocol the CPU-side driver speaks, :mod:`console.testbed.driver`):

- The CPU drives D0-D7 and pulses STB0: every module compares the byte with its own
  address range; exactly one (or none) becomes selected. Pulsing STB1 hands the byte on D
  to the selected module as a command (the paper's "eight bits of information to the
  sensor peripherals").
- The selected module answers on S0-S3; undriven lines read 1 (pull-ups).
- Ranging modules pull IRQ when their echo returns; ranging results never travel on the
  data or status lines.

Address decoding is the union of the modules' comparators. The bus checks at
:meth:`SensorBus.attach` that no address is decoded by two modules and then looks the
selected module up in a 256-entry table, which is equivalent to every module comparing
the byte (the comparators are mutually exclusive) and costs O(1) per strobe.

Fault hooks: :meth:`SensorBus.stick` holds a signal wire at 0 or 1 (a shorted line or a
dead driver); :meth:`SensorBus.remove` takes a module off the chain. All times are passed
in explicitly (s); the bus has no clock of its own.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum
from typing import NamedTuple, Protocol

N_ADDRESSES = 256
"""Addresses reachable through the 8-bit data path (§4.1: "up to 256 sensors")."""

STATUS_IDLE = 0b1111
"""What the status lines read when no module drives them (pull-ups)."""

# The command bytes of the modules' status protocol (documented, and re-exported, by
# console.testbed.modules); defined here because SensorBus.read_ir_direct stands for a
# whole IR read and leaves its last byte on D0-D7.
CMD_READ = 0x00
CMD_READ_INVERTED = 0x01
CMD_TRIGGER = 0x02

DATA_LINES = tuple(f"D{i}" for i in range(8))
STATUS_LINES = tuple(f"S{i}" for i in range(4))
STROBE_LINES = ("STB0", "STB1")
IRQ_LINE = "IRQ"
SIGNAL_LINES = (*DATA_LINES, *STATUS_LINES, *STROBE_LINES, IRQ_LINE)
"""The 15 signal wires, in bit order within each group."""


class PinRole(StrEnum):
    """What a bus wire carries."""

    SIGNAL = "signal"
    POWER = "power"
    GROUND = "ground"
    SPARE = "spare"


@dataclass(frozen=True)
class Pin:
    """One wire of the 34-way sensor bus cable.

    Attributes
    ----------
    number : int
        Pin number on the cable, 1-34.
    name : str
        ``D0``-``D7``, ``S0``-``S3``, ``STB0``, ``STB1``, ``IRQ``, ``+5V``, ``+12V``,
        ``GND`` or ``NC``.
    role : PinRole
        Signal, power, ground or spare.
    direction : str
        ``"cpu->modules"``, ``"modules->cpu"`` or ``""`` for non-signal wires.
    """

    number: int
    name: str
    role: PinRole
    direction: str = ""


def _pinout() -> tuple[Pin, ...]:
    out, into = "cpu->modules", "modules->cpu"
    pins: list[Pin] = [Pin(1, "+5V", PinRole.POWER), Pin(2, "GND", PinRole.GROUND)]
    pins += [Pin(3 + i, f"D{i}", PinRole.SIGNAL, out) for i in range(8)]
    pins.append(Pin(11, "GND", PinRole.GROUND))
    pins += [Pin(12 + i, f"S{i}", PinRole.SIGNAL, into) for i in range(4)]
    pins += [
        Pin(16, "GND", PinRole.GROUND),
        Pin(17, "STB0", PinRole.SIGNAL, out),
        Pin(18, "GND", PinRole.GROUND),
        Pin(19, "STB1", PinRole.SIGNAL, out),
        Pin(20, "GND", PinRole.GROUND),
        Pin(21, "IRQ", PinRole.SIGNAL, into),
        Pin(22, "GND", PinRole.GROUND),
        Pin(23, "+5V", PinRole.POWER),
        Pin(24, "+5V", PinRole.POWER),
        Pin(25, "+12V", PinRole.POWER),
        Pin(26, "+12V", PinRole.POWER),
    ]
    pins += [Pin(n, "GND", PinRole.GROUND) for n in range(27, 31)]
    pins.append(Pin(31, "+5V", PinRole.POWER))
    pins += [Pin(n, "NC", PinRole.SPARE) for n in range(32, 35)]
    return tuple(pins)


PINOUT: tuple[Pin, ...] = _pinout()
"""The 34 wires of the sensor bus cable, by pin number (assignment assumed; see module doc)."""

assert len(PINOUT) == 34 and [p.number for p in PINOUT] == list(range(1, 35))
assert tuple(p.name for p in PINOUT if p.role is PinRole.SIGNAL) == SIGNAL_LINES


class BusDevice(Protocol):
    """What a device on the daisy chain offers the bus (an interface module).

    A device may also offer ``transact(address, command, second, t) -> (int, int)``:
    :meth:`select`, then :meth:`command` ``command`` and ``second`` each followed by a
    :meth:`status_output` sample (``None`` read as :data:`STATUS_IDLE`), in one call with
    the same outcome; :meth:`SensorBus.exchange` then uses it on healthy wires. A device
    with ``transact`` may further offer ``direct_ir_slot(address)`` (a slot token, or None)
    and ``read_ir_direct(slot, t) -> int``: an IR read (``CMD_READ``,
    ``CMD_READ_INVERTED``) of that slot, equal to ``transact`` on its direct path,
    returning the first nibble (0 or 1); :meth:`SensorBus.read_ir_direct` then uses it (see
    :class:`console.testbed.modules.InterfaceModule`).
    """

    name: str
    present: bool

    def decodes(self, address: int) -> bool:
        """Whether this device's comparator matches ``address`` (0-255)."""
        ...

    def select(self, address: int, t: float) -> None:
        """The address strobe matched this device at time ``t`` (s)."""
        ...

    def deselect(self) -> None:
        """Another address was strobed: release the status lines."""
        ...

    def command(self, data: int, t: float) -> None:
        """Command strobe with byte ``data`` at time ``t`` (s) while selected."""
        ...

    def status_output(self) -> int | None:
        """The nibble this device drives on S0-S3, or None when its outputs are off."""
        ...

    def irq_asserted(self, t: float) -> bool:
        """Whether this device pulls IRQ at time ``t`` (s)."""
        ...

    def irq_rise_after(self, t0: float, t1: float) -> float | None:
        """Earliest time in [t0, t1) at which this device starts pulling IRQ, if any."""
        ...

    def irq_release_time(self, t: float) -> float:
        """Earliest time >= ``t`` at which this device no longer pulls IRQ."""
        ...


class BusEvent(NamedTuple):
    """A strobe edge recorded by :attr:`SensorBus.trace` (when tracing is on).

    ``wire`` is ``"STB0"`` or ``"STB1"``; ``data`` the byte the modules saw on D0-D7;
    ``module`` the name of the selected module after the edge (None: nobody answered).
    """

    t: float
    wire: str
    data: int
    module: str | None


class SensorBus:
    """Wire states of one sensor bus and the daisy chain of modules hanging on it.

    Parameters
    ----------
    trace : bool
        Record every strobe edge in :attr:`trace` (for tests and the console); off by
        default because it grows without bound.
    """

    def __init__(self, *, trace: bool = False):
        self._chain: list[BusDevice] = []
        self._table: list[BusDevice | None] = [None] * N_ADDRESSES
        self._transact: list = [None] * N_ADDRESSES  # the decoder's ``transact``, if any
        self._direct_ir: list = [None] * N_ADDRESSES  # (device, IR slot) or None; see direct_ir
        self._irq_sources: list[BusDevice] = []
        self._data = 0
        self._selected: BusDevice | None = None
        self._stuck_mask: dict[str, int] = {}
        self._stuck_value: dict[str, int] = {}
        self._stuck_strobes: set[str] = set()
        self._irq_stuck: int | None = None
        self._faulty = False  # any data / status line or strobe held by stick()
        self.trace: list[BusEvent] | None = [] if trace else None

    # -- configuration ---------------------------------------------------------------
    @property
    def modules(self) -> tuple[BusDevice, ...]:
        """The attached devices in daisy-chain order."""
        return tuple(self._chain)

    def attach(self, device: BusDevice, *, drives_irq: bool = False) -> None:
        """Append ``device`` to the daisy chain.

        Raises
        ------
        ValueError
            If any address the device decodes is already decoded by another device.
        """
        mine = [a for a in range(N_ADDRESSES) if device.decodes(a)]
        clash = [a for a in mine if self._table[a] is not None]
        if clash:
            other = self._table[clash[0]]
            raise ValueError(
                f"Module {device.name!r} decodes addresses already decoded by module "
                f"{other.name!r} (first clash 0x{clash[0]:02x}, {len(clash)} in all): "
                "exactly one module may answer each address"
            )
        transact = getattr(device, "transact", None)
        direct = getattr(device, "direct_ir_slot", None) if transact is not None else None
        if direct is not None and not hasattr(device, "read_ir_direct"):
            direct = None
        for a in mine:
            self._table[a] = device
            self._transact[a] = transact
            slot = None if direct is None else direct(a)
            self._direct_ir[a] = None if slot is None else (device, slot)
        self._chain.append(device)
        if drives_irq:
            self._irq_sources.append(device)

    @property
    def direct_ir(self) -> tuple:
        """Per address (0-255): ``(device, slot)`` where :meth:`read_ir_direct` applies, the
        decoding device and the slot its ``direct_ir_slot`` returned; None elsewhere."""
        return tuple(self._direct_ir)

    def read_ir_direct(self, address: int, t: float) -> int | None:
        """An IR read of ``address`` at time ``t`` (s) in one call, where it can be: the
        first status nibble (0 or 1; the second is its complement ``value ^ 0xF``), or None
        when the direct path does not apply (nothing happened: use :meth:`exchange`).

        It applies while the decoding device offers a direct read there (:attr:`direct_ir`),
        is present, no wire is held by :meth:`stick` and :attr:`trace` is off. It is then
        :meth:`exchange` ``(address, CMD_READ, CMD_READ_INVERTED, t)``: the previously
        selected other device is deselected, the device selected, D0-D7 left holding
        ``CMD_READ_INVERTED``, the device's ``read_ir_direct`` called once (it samples the
        physics once and leaves the device as its ``transact`` does). If that raises, the
        bus is left selected on the device, as :meth:`exchange` leaves it.
        """
        direct = self._direct_ir[address]
        if direct is None or self._faulty or self.trace is not None:
            return None
        device, slot = direct
        if not device.present:
            return None
        selected = self._selected
        if selected is not device:  # STB0: the address is latched (as in exchange)
            if selected is not None:
                selected.deselect()
            self._selected = device
        self._data = CMD_READ_INVERTED
        return device.read_ir_direct(slot, t)

    def settle_ir_read(self, address: int, value: int) -> None:
        """Leave the wires and modules as an IR read of ``address`` answering ``value``
        (0 or 1) by :meth:`read_ir_direct` leaves them, without asking the physics: the
        driver's block path read a run of IR slots at once and this is its last read.

        Only where :meth:`read_ir_direct` applies (``direct_ir[address]`` not None, the
        device present, no wire held, no trace); the driver checks that.
        """
        device, slot = self._direct_ir[address]
        selected = self._selected
        if selected is not device:
            if selected is not None:
                selected.deselect()
            self._selected = device
        self._data = CMD_READ_INVERTED
        device.latch_ir(slot, value)

    def decoder_of(self, address: int) -> BusDevice | None:
        """The device whose comparator matches ``address`` (ignores presence)."""
        if not 0 <= address < N_ADDRESSES:
            raise ValueError(f"Expected `address` in 0..255, got {address!r}")
        return self._table[address]

    # -- fault hooks -----------------------------------------------------------------
    def remove(self, name: str) -> None:
        """Unplug the module called ``name`` from the chain (it stops answering)."""
        self._device(name).present = False
        if self._selected is not None and self._selected.name == name:
            self._selected = None

    def reinsert(self, name: str) -> None:
        """Plug the module called ``name`` back in (it is not selected until strobed)."""
        self._device(name).present = True

    def stick(self, wire: str, level: int) -> None:
        """Hold signal ``wire`` (one of :data:`SIGNAL_LINES`) at ``level`` 0 or 1.

        A stuck data line corrupts the address every module sees; a stuck strobe produces no
        edges; a stuck status line overrides whatever the selected module drives; a stuck IRQ
        line hides every echo edge.
        """
        if wire not in SIGNAL_LINES:
            raise ValueError(f"Expected `wire` to be one of {SIGNAL_LINES}, got {wire!r}")
        if level not in (0, 1):
            raise ValueError(f"Expected `level` to be 0 or 1, got {level!r}")
        if wire in STROBE_LINES:
            self._stuck_strobes.add(wire)
        elif wire == IRQ_LINE:
            self._irq_stuck = level
        else:
            group = "D" if wire in DATA_LINES else "S"
            bit = 1 << int(wire[1:])
            self._stuck_mask[group] = self._stuck_mask.get(group, 0) | bit
            value = self._stuck_value.get(group, 0) & ~bit
            self._stuck_value[group] = value | (bit if level else 0)
        self._refresh_faulty()

    def release(self, wire: str) -> None:
        """Free a wire held by :meth:`stick`."""
        if wire not in SIGNAL_LINES:
            raise ValueError(f"Expected `wire` to be one of {SIGNAL_LINES}, got {wire!r}")
        if wire in STROBE_LINES:
            self._stuck_strobes.discard(wire)
        elif wire == IRQ_LINE:
            self._irq_stuck = None
        else:
            group = "D" if wire in DATA_LINES else "S"
            bit = 1 << int(wire[1:])
            self._stuck_mask[group] = self._stuck_mask.get(group, 0) & ~bit
            self._stuck_value[group] = self._stuck_value.get(group, 0) & ~bit
        self._refresh_faulty()

    def _refresh_faulty(self) -> None:
        self._faulty = bool(self._stuck_strobes) or any(self._stuck_mask.values())

    # -- CPU side: drive, strobe, sample ---------------------------------------------
    def write_data(self, byte: int) -> None:
        """Drive D0-D7 with ``byte`` (0-255)."""
        assert 0 <= byte < N_ADDRESSES
        self._data = byte

    def _data_seen(self) -> int:
        mask = self._stuck_mask.get("D", 0)
        return (self._data & ~mask) | self._stuck_value.get("D", 0) if mask else self._data

    def strobe(self, line: int, t: float) -> None:
        """Pulse STB0 (``line`` 0, address) or STB1 (``line`` 1, command) at time ``t`` (s)."""
        if self._faulty:
            if STROBE_LINES[line] in self._stuck_strobes:
                return  # a stuck strobe makes no edge: nobody latches anything
            data = self._data_seen()
        else:
            data = self._data
        selected = self._selected
        if line == 0:
            device = self._decode(data)
            if selected is not None and selected is not device:
                selected.deselect()
            self._selected = selected = device
            if device is not None:
                device.select(data, t)
        elif selected is not None:
            selected.command(data, t)
        if self.trace is not None:
            name = selected.name if selected is not None else None
            self.trace.append(BusEvent(t, STROBE_LINES[line], data, name))

    def _decode(self, address: int) -> BusDevice | None:
        """The present device whose comparator matches ``address`` (the decode table)."""
        device = self._table[address]
        return device if device is not None and device.present else None

    def exchange(self, address: int, command: int, second: int, t: float) -> tuple[int, int]:
        """One CPU transaction at time ``t`` (s): drive ``address`` and strobe STB0, drive
        ``command`` and strobe STB1, sample S0-S3, drive ``second`` and strobe STB1, sample.

        Returns the two status nibbles. Exactly :meth:`write_data`, :meth:`strobe` and
        :meth:`read_status` in that order; with no wire held and no trace the wire events
        are applied here directly, without a call per event.
        """
        if self._faulty or self.trace is not None:
            self.write_data(address)
            self.strobe(0, t)
            self.write_data(command)
            self.strobe(1, t)
            first = self.read_status()
            self.write_data(second)
            self.strobe(1, t)
            return first, self.read_status()
        assert 0 <= address < N_ADDRESSES and 0 <= command < N_ADDRESSES
        assert 0 <= second < N_ADDRESSES
        device = self._table[address]  # STB0: the address is latched (as _decode)
        if device is not None and not device.present:
            device = None
        selected = self._selected
        if selected is not None and selected is not device:
            selected.deselect()
        self._selected = device
        self._data = second
        if device is None:
            return STATUS_IDLE, STATUS_IDLE
        transact = self._transact[address]
        if transact is not None:
            return transact(address, command, second, t)
        device.select(address, t)
        device.command(command, t)  # STB1: the command
        nibble = device.status_output()
        first = STATUS_IDLE if nibble is None else nibble
        device.command(second, t)  # STB1: the second command
        nibble = device.status_output()
        return first, STATUS_IDLE if nibble is None else nibble

    def read_status(self) -> int:
        """Sample S0-S3 (bit i = line Si): the selected module's nibble, 1 where undriven."""
        device = self._selected
        nibble = None if device is None or not device.present else device.status_output()
        value = STATUS_IDLE if nibble is None else nibble
        if not self._faulty:
            return value
        mask = self._stuck_mask.get("S", 0)
        return (value & ~mask) | self._stuck_value.get("S", 0) if mask else value

    def irq_level(self, t: float) -> int:
        """Level of the IRQ line at time ``t`` (s): 1 when any present module pulls it."""
        if self._irq_stuck is not None:
            return self._irq_stuck
        return int(any(d.present and d.irq_asserted(t) for d in self._irq_sources))

    def irq_release_time(self, t: float) -> float:
        """Earliest time >= ``t`` (s) with IRQ low; ``inf`` if it is stuck high."""
        if self._irq_stuck is not None:
            return float("inf") if self._irq_stuck else t
        best = None  # the latest release; the first of equal ones (as max()); t if none
        for d in self._irq_sources:
            if d.present:
                e = d.irq_release_time(t)
                if best is None or e > best:
                    best = e
        return t if best is None else best

    def irq_rise_after(self, t0: float, t1: float) -> float | None:
        """Earliest rising edge of IRQ in [t0, t1) (s), or None (no edge, or line stuck)."""
        if self._irq_stuck is not None:
            return None
        best = None
        for d in self._irq_sources:
            if d.present:
                edge = d.irq_rise_after(t0, t1)
                if edge is not None and (best is None or edge < best):
                    best = edge
        return best

    def levels(self, t: float) -> dict[str, int]:
        """Snapshot of the 15 signal wires at time ``t`` (s), strobes idle (0)."""
        data, status = self._data_seen(), self.read_status()
        out = {f"D{i}": (data >> i) & 1 for i in range(8)}
        out.update({f"S{i}": (status >> i) & 1 for i in range(4)})
        out.update({"STB0": 0, "STB1": 0, IRQ_LINE: self.irq_level(t)})
        return out

    def _device(self, name: str) -> BusDevice:
        for d in self._chain:
            if d.name == name:
                return d
        names = [d.name for d in self._chain]
        raise ValueError(f"Expected `name` to be a module on the bus {names}, got {name!r}")
