"""The CPU-side sensor bus driver: polling schedule, transactions, timestamped readings (§4.2).

"The US sensors are activated sequentially (at 16 millisecond intervals) to prevent
interference between sensors ... the minimum sampling period is 176 milliseconds. The IR
sensors are sequentially polled in a similar fashion, but at a significantly higher rate
... the sensor interface module is designed to operate both US and IR sensors
simultaneously in different intervals."

Two schedules run at once on the one bus (:class:`PollSchedule`):

- sonars, one at a time: sonar k of n fires at t0 + (k + j n) · 16 ms (sweep j), so each
  sonar is fired every n · 16 ms (11 sonars: 176 ms);
- binary sensors (IR, then switches), one at a time: sensor k of m is read at
  t0 + (k + j m) · ``ir_period_s`` / m, so each is read once per ``ir_period_s``
  (default 1 ms: the fast loop's 1 kHz).

A bus transaction occupies the wires for ``transaction_s``; transactions never overlap.
When both are due at once the sonar trigger goes first (its timing is what the counter
measures) and the IR read waits until the bus is free. A sonar's ranging happens off the
bus: the echo raises IRQ, which latches the CPU's hardware counter, so IR polling goes on
while a sonar is in flight.

Transactions (see :mod:`console.testbed.modules` for the status protocol):

- IR / switch: address strobe, ``CMD_READ``, sample S0-S3, ``CMD_READ_INVERTED``, sample;
- sonar: wait for IRQ to be idle (at most ``irq_idle_timeout_s``), address strobe,
  ``CMD_TRIGGER`` (the counter starts), sample the acknowledgement and its complement;
  then the first IRQ edge before overflow latches the counter, d = c t / 2.

Outcomes are :class:`Reading` values (time-stamped when the measurement completed: the
echo edge or the overflow for a sonar, the end of the transaction for IR) or
:class:`SensorFault` values naming the sensor and the cause. A missing module, a stuck
status line, a malformed answer or an IRQ line that never goes idle is a fault, never a
distance. Counter overflow is "no echo" (a valid reading).

Emulation: :meth:`BusDriver.poll` runs every transaction scheduled up to ``now`` at its
scheduled time and returns what completed by ``now``; time comes in only as arguments
(from a :class:`console.runtime.clock.Clock` in the loops), so the same code runs on the
virtual and the wall clock. An IR read is the bus's most frequent transaction; ``poll``
asks the bus for it in one call (:meth:`console.testbed.bus.SensorBus.read_ir_direct`,
which applies where the wires are healthy and untraced and the addressed module is present
and reads the slot directly) and builds the :class:`Reading` itself; everything else
(faults, traces, modules that change the protocol) goes through
:meth:`SensorBus.exchange <console.testbed.bus.SensorBus.exchange>`, with the same outcome.
Where every binary sensor of a bus is such an IR slot and the physics answers many reads
at once (``ir_detect_many``; the emulated testbed's, the paper's bus included),
:meth:`BusDriver.poll_block` schedules the reads between two sonar triggers as arrays and
asks the physics once for them: the same transactions at the same times, the same bus
state and readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum
from operator import attrgetter
from types import MappingProxyType
from typing import NamedTuple

import numpy as np

from console.testbed.bus import STATUS_IDLE, SensorBus
from console.testbed.modules import (
    ACK_RANGING,
    CMD_READ,
    CMD_READ_INVERTED,
    CMD_TRIGGER,
    BusConfig,
    Channel,
    SensorKind,
    build_bus,
)
from console.testbed.physics import SensorPhysics
from console.testbed.sonar import HardwareCounter, SonarSpec
from planner._checks import positive

__all__ = [
    "BinaryBlock",
    "BusDriver",
    "FaultCause",
    "PollSchedule",
    "Reading",
    "ReadingStatus",
    "SensorBuses",
    "SensorFault",
    "SensorPhysics",
]


class ReadingStatus(StrEnum):
    """Outcome of a measurement that worked."""

    OK = "ok"
    NO_ECHO = "no_echo"


class FaultCause(StrEnum):
    """Why a sensor gave no measurement."""

    NO_RESPONSE = "no_response"
    """No module drove the status lines (module missing or not answering)."""
    STUCK_STATUS_BIT = "stuck_status_bit"
    """A status line read the same in the normal and the inverted read."""
    BAD_STATUS = "bad_status"
    """A well-formed answer that is not a valid code for the sensor's kind."""
    TIMEOUT = "timeout"
    """IRQ did not go idle before a sonar's trigger within the timeout."""


@dataclass(frozen=True, slots=True)
class Reading:
    """One measurement.

    Attributes
    ----------
    sensor_id : int
        Sensor id (IR 0-19, US 20-30, extra IR 31-54 on the testbed).
    kind : SensorKind
        IR, US or switch.
    t : float
        Time the measurement completed (s): echo edge or overflow (US), end of the
        transaction (IR, switch).
    t_start : float
        Time it started (s): the trigger strobe (US), the read strobe (IR, switch).
    status : ReadingStatus
        ``OK`` or ``NO_ECHO`` (US only).
    distance : float or None
        Range (m) from the latched counter, d = c t / 2 (US with an echo), else None.
    detected : bool or None
        Obstacle present / switch closed (IR, switch), else None.
    """

    sensor_id: int
    kind: SensorKind
    t: float
    t_start: float
    status: ReadingStatus
    distance: float | None = None
    detected: bool | None = None


@dataclass(frozen=True, slots=True)
class SensorFault:
    """A sensor that could not be read: which one, when, why.

    Attributes
    ----------
    sensor_id : int
        The sensor.
    kind : SensorKind
        Its kind.
    t : float
        Time the fault was detected (s).
    cause : FaultCause
        Category.
    address : int
        The bus address used.
    detail : str
        Human-readable explanation (lines involved, codes read).
    bus : int
        Which sensor bus (0 for the first; a layout of more than 256 sensors uses several).
    """

    sensor_id: int
    kind: SensorKind
    t: float
    cause: FaultCause
    address: int
    detail: str
    bus: int = 0

    def __str__(self) -> str:
        return (
            f"sensor {self.sensor_id} ({self.kind.value} on bus {self.bus} at "
            f"0x{self.address:02x}): {self.cause.value}: {self.detail}"
        )


@dataclass(frozen=True)
class PollSchedule:
    """Timing of the two polling schedules (defaults: §4.2's 16 ms, IR at 1 kHz).

    Attributes
    ----------
    sonar_interval_s : float
        Spacing of consecutive sonar triggers (s; §4.2: 16 ms).
    ir_period_s : float
        Period at which each binary sensor is read (s); the spacing of consecutive reads
        is this divided by the number of binary sensors.
    transaction_s : float
        Time one bus transaction holds the wires (s; assumed 2 µs: a few parallel-port
        cycles).
    irq_idle_timeout_s : float
        How long a sonar trigger waits for IRQ to be idle before giving up (s).
    sonar_order : tuple of int or None
        Firing order of the sonars (default: ascending id).
    binary_order : tuple of int or None
        Reading order of IR and switches (default: IR then switches, ascending id).
    """

    sonar_interval_s: float = 0.016
    ir_period_s: float = 1e-3
    transaction_s: float = 2e-6
    irq_idle_timeout_s: float = 1e-4
    sonar_order: tuple[int, ...] | None = None
    binary_order: tuple[int, ...] | None = None

    def __post_init__(self):
        positive("sonar_interval_s", self.sonar_interval_s)
        positive("ir_period_s", self.ir_period_s)
        positive("transaction_s", self.transaction_s)
        positive("irq_idle_timeout_s", self.irq_idle_timeout_s)
        for attr in ("sonar_order", "binary_order"):
            value = getattr(self, attr)
            if value is not None:
                object.__setattr__(self, attr, tuple(value))


def _order(name: str, ids, default, allowed: set[SensorKind], config: BusConfig) -> tuple:
    ids = default if ids is None else ids
    if len(set(ids)) != len(ids):
        raise ValueError(f"Expected `{name}` to list each sensor once, got {ids!r}")
    chans = []
    for sid in ids:
        ch = config.channel(sid)  # unknown id: ValueError naming it
        if ch.kind not in allowed:
            kinds = sorted(k.value for k in allowed)
            raise ValueError(
                f"Expected `{name}` to hold only {kinds} sensors, "
                f"got sensor {sid} ({ch.kind.value})"
            )
        chans.append(ch)
    return tuple(chans)


class BusDriver:
    """Polls the sensors on one :class:`SensorBus` on the paper's schedule.

    Parameters
    ----------
    bus : SensorBus
        The wires, with modules attached (see :func:`console.testbed.modules.build_bus`).
    config : BusConfig
        The same configuration the bus was built from (sensor id → address).
    schedule : PollSchedule
        Timing.
    sonar : SonarSpec
        Counter and acoustic constants (must match the modules').
    start_s : float
        Time (s) of the first sonar trigger and the first IR read.
    bus_index : int
        Which of the sensor CPU's buses this is (named in faults; default 0).

    Raises
    ------
    ValueError
        Unknown sensors or wrong kinds in the orders; a counter that overflows after the
        next sonar trigger; IR reads spaced closer than one bus transaction.
    """

    def __init__(
        self,
        bus: SensorBus,
        config: BusConfig,
        schedule: PollSchedule | None = None,
        sonar: SonarSpec | None = None,
        *,
        start_s: float = 0.0,
        bus_index: int = 0,
    ):
        schedule = PollSchedule() if schedule is None else schedule
        sonar = SonarSpec() if sonar is None else sonar
        if not math.isfinite(start_s):
            raise ValueError(f"Expected `start_s` to be a finite time in s, got {start_s!r}")
        self.bus, self.config, self.schedule, self.sonar = bus, config, schedule, sonar
        self.bus_index = int(bus_index)
        us_default = config.sensor_ids(SensorKind.US)
        bin_default = config.sensor_ids(SensorKind.IR) + config.sensor_ids(SensorKind.SWITCH)
        self._sonars = _order(
            "sonar_order", schedule.sonar_order, us_default, {SensorKind.US}, config
        )
        self._binary = _order(
            "binary_order",
            schedule.binary_order,
            bin_default,
            {SensorKind.IR, SensorKind.SWITCH},
            config,
        )
        if self._sonars and sonar.overflow_s > schedule.sonar_interval_s:
            raise ValueError(
                f"The counter overflows {sonar.overflow_s * 1e3:.3f} ms after a trigger, later "
                f"than the next sonar at {schedule.sonar_interval_s * 1e3:.3f} ms: an echo could "
                "be credited to the wrong sonar; raise `counter_hz` or `sonar_interval_s`"
            )
        self._binary_ids = tuple((ch.sensor_id, ch.kind, ch.address) for ch in self._binary)
        self._ir_spacing = schedule.ir_period_s / max(len(self._binary), 1)
        if self._binary and self._ir_spacing < schedule.transaction_s:
            raise ValueError(
                f"{len(self._binary)} binary sensors every {schedule.ir_period_s * 1e3:g} ms "
                f"leave {self._ir_spacing * 1e6:.3g} µs per read, less than one bus transaction "
                f"({schedule.transaction_s * 1e6:.3g} µs): raise `ir_period_s`"
            )
        self._t0 = float(start_s)
        # The block path (poll_block): the binary channels as arrays, the modules that read
        # them and their shared physics (None: the path never applies to this bus).
        self._binary_id_list = [ch.sensor_id for ch in self._binary]
        self._binary_kinds = [ch.kind for ch in self._binary]
        self._binary_id_array = np.array(self._binary_id_list, dtype=np.int64)
        self._block_devices, self._block_physics = _block_parts(bus, self._binary)
        n_bin = len(self._binary)
        self._bin_t = np.full(n_bin, -math.inf)  # newest block read per binary row: end (s)
        self._bin_start = np.full(n_bin, -math.inf)  # its start (s)
        self._bin_detected = np.zeros(n_bin, dtype=bool)
        self._us_k = 0  # index of the next sonar trigger (all sweeps)
        self._ir_k = 0  # index of the next binary read (all sweeps)
        self._bus_free = -math.inf
        self._counter = HardwareCounter(sonar)
        self._pending: list[Reading | SensorFault] = []
        self._latest: dict[int, Reading | SensorFault] = {}

    @classmethod
    def testbed(
        cls,
        physics: SensorPhysics,
        *,
        extra_ir: bool = False,
        schedule: PollSchedule | None = None,
        sonar: SonarSpec | None = None,
        start_s: float = 0.0,
        trace: bool = False,
    ) -> BusDriver:
        """The paper's 31 (or 55 with ``extra_ir``) sensors on one bus, with a driver."""
        config = BusConfig.testbed(extra_ir=extra_ir)
        sonar = SonarSpec() if sonar is None else sonar
        bus = build_bus(config, physics, sonar, trace=trace)
        return cls(bus, config, schedule, sonar, start_s=start_s)

    # -- schedule ----------------------------------------------------------------------
    @property
    def sonar_sweep_s(self) -> float:
        """Time between two firings of the same sonar (s): n_sonars x interval."""
        return len(self._sonars) * self.schedule.sonar_interval_s

    @property
    def ir_spacing_s(self) -> float:
        """Time between two consecutive binary-sensor reads (s)."""
        return self._ir_spacing

    @property
    def sonar_order(self) -> tuple[int, ...]:
        return tuple(ch.sensor_id for ch in self._sonars)

    @property
    def binary_order(self) -> tuple[int, ...]:
        return tuple(ch.sensor_id for ch in self._binary)

    @property
    def reads_blocks(self) -> bool:
        """Whether this bus's binary reads may take the block path of :meth:`poll_block`
        (fixed by the bus's modules; whether it applies to a poll also depends on the
        wires and the modules' presence then)."""
        return self._block_physics is not None

    @property
    def latest(self) -> MappingProxyType:
        """Newest outcome per sensor id (read-only view; built on each access when reads
        were taken on the block path)."""
        newer = np.flatnonzero(self._bin_t > -math.inf)
        if not newer.size:
            return MappingProxyType(self._latest)
        out = dict(self._latest)
        ids, kind, ok = self._binary_id_list, self._binary_kinds, ReadingStatus.OK
        for r in newer.tolist():
            sid, t = ids[r], float(self._bin_t[r])
            item = out.get(sid)
            if item is None or item.t <= t:
                out[sid] = Reading(sid, kind[r], t, float(self._bin_start[r]), ok, None,
                                   bool(self._bin_detected[r]))  # fmt: skip
        return MappingProxyType(out)

    def poll(self, now: float) -> list[Reading | SensorFault]:
        """Run every transaction due by ``now`` (s); return what completed by then, by time.

        Calls must not go back in time: items already returned are not returned again.
        Binary reads taken on the block path (:meth:`poll_block`) are returned as
        :class:`Reading` values like the others.
        """
        items, block = self.poll_block(now)
        if block is None:
            return items
        ids, kind, ok = self._binary_id_list, self._binary_kinds, ReadingStatus.OK
        new_reading = _new_reading
        reads = [
            new_reading(ids[r], kind[r], t, t0, ok, None, d)
            for r, t, t0, d in zip(block.rows.tolist(), block.t.tolist(),
                                   block.t_start.tolist(), block.detected.tolist(), strict=True)
        ]  # fmt: skip
        if not items:
            return reads
        out = items + reads
        out.sort(key=_time_of)  # stable: equal times keep their order
        return out

    def poll_block(self, now: float) -> tuple[list[Reading | SensorFault], BinaryBlock | None]:
        """:meth:`poll`, with the binary reads that completed by ``now`` as arrays.

        Returns ``(items, block)``: ``items`` the sonar readings, faults and any binary
        reads taken one transaction at a time, by time; ``block`` the binary reads taken on
        the block path (:class:`BinaryBlock`, in transaction order), or None.

        The block path applies to a whole poll when the bus carries at least
        :data:`BLOCK_MIN_SENSORS` binary sensors, every one an IR slot that its module reads
        directly (:meth:`console.testbed.bus.SensorBus.read_ir_direct`),
        every such module is present and shares one physics offering
        ``ir_detect_many(sensor_ids, times) -> bool array``, no wire is held and the bus is
        not traced. It runs the same transactions at the same times as the
        transaction-at-a-time path: the reads between two sonar triggers are scheduled as
        arrays (start = max(due time, bus free), exactly as one at a time), their values
        asked of the physics in one call, and the bus left as the last read leaves it.
        """
        block_ok = self._block_physics is not None and self._block_applies()
        starts: list = []
        rows: list = []
        early = None  # the block taken before falling back to one read at a time
        sonars, binary, binary_ids = self._sonars, self._binary, self._binary_ids
        t0, us_dt, ir_dt = self._t0, self.schedule.sonar_interval_s, self._ir_spacing
        busy = self.schedule.transaction_s
        inf = math.inf
        n_us, n_bin = len(sonars), len(binary)
        fire, read = self._fire, self._read_binary
        read_direct = self.bus.read_ir_direct
        append = self._pending.append
        new_reading = _new_reading
        ok = ReadingStatus.OK
        # The counters and the bus-free time live in locals for the loop and are stored
        # back however it ends (a transaction that raises leaves them as before it).
        us_k, ir_k, bus_free = self._us_k, self._ir_k, self._bus_free
        t_us = t0 + us_k * us_dt if n_us else inf
        t_ir = t0 + ir_k * ir_dt if n_bin else inf
        try:
            while True:
                if t_us <= t_ir:  # both due: the sonar trigger goes first
                    start = t_us if t_us > bus_free else bus_free
                    if start > now:
                        break
                    fire(sonars[us_k % n_us], start)
                    us_k += 1
                    t_us = t0 + us_k * us_dt
                    bus_free = start + busy
                elif block_ok:
                    start = t_ir if t_ir > bus_free else bus_free
                    if start > now:
                        break
                    run = _block_run(ir_k, t0, ir_dt, busy, bus_free, start, t_us, now)
                    if run is None:  # a delay that carries over reads: one at a time
                        block_ok = False
                        if rows:  # the reads so far happen before the ones to come
                            early = self._take_block(rows, starts, busy, now)
                            rows, starts = [], []
                        continue
                    ks, st = run
                    rows.append(ks % n_bin)
                    starts.append(st)
                    ir_k += ks.shape[0]
                    t_ir = t0 + ir_k * ir_dt
                    bus_free = float(st[-1]) + busy
                else:
                    start = t_ir if t_ir > bus_free else bus_free
                    if start > now:
                        break
                    t_end = start + busy  # the transaction's end
                    i = ir_k % n_bin
                    sensor_id, kind, address = binary_ids[i]
                    # The bus's one-call IR read where it applies (bus.read_ir_direct: the
                    # same state as bus.exchange); its answer is always well formed.
                    value = read_direct(address, start)
                    if value is None:
                        read(binary[i], start, t_end)  # the faithful path
                    else:  # the reading _read_binary makes of a well-formed answer
                        append(new_reading(sensor_id, kind, t_end, start, ok, None, value == 1))
                    ir_k += 1
                    t_ir = t0 + ir_k * ir_dt
                    bus_free = t_end
        finally:
            self._us_k, self._ir_k, self._bus_free = us_k, ir_k, bus_free
        block = self._take_block(rows, starts, busy, now) if rows else early
        pending = self._pending
        if not pending:
            return [], block
        pending.sort(key=_time_of)  # stable: equal times keep their order
        k = len(pending)
        while k and pending[k - 1].t > now:
            k -= 1
        done, self._pending = pending[:k], pending[k:]
        latest = self._latest
        for item in done:  # in order, so the newest of a sensor's items wins
            latest[item.sensor_id] = item
        return done, block

    def _block_applies(self) -> bool:
        """The bus-side conditions of the block path hold now (see :meth:`poll_block`)."""
        bus = self.bus
        if bus._faulty or bus.trace is not None:
            return False
        for device in self._block_devices:
            if not device.present:
                return False
        return True

    def _take_block(self, rows: list, starts: list, busy: float, now: float) -> BinaryBlock:
        """Read the scheduled binary transactions in one physics call; leave the bus as the
        last one leaves it; keep reads that end after ``now`` pending as readings."""
        r = rows[0] if len(rows) == 1 else np.concatenate(rows)
        st = starts[0] if len(starts) == 1 else np.concatenate(starts)
        detected = np.asarray(self._block_physics.ir_detect_many(self._binary_id_array[r], st),
                              dtype=bool)  # fmt: skip
        last = int(r[-1])
        self.bus.settle_ir_read(self._binary_ids[last][2], 1 if detected[-1] else 0)
        t_end = st + busy  # each transaction's end
        m = k = t_end.shape[0]
        if float(st[-1]) + busy > now:  # t_end[-1] (the same sum): the last reads end later
            k = int(t_end.searchsorted(now, side="right"))  # they stay pending, as readings
            ids, kind, ok = self._binary_id_list, self._binary_kinds, ReadingStatus.OK
            for j in range(k, m):
                rj = int(r[j])
                r_j = _new_reading(ids[rj], kind[rj], float(t_end[j]), float(st[j]), ok, None,
                                   bool(detected[j]))  # fmt: skip
                self._pending.append(r_j)
            block = BinaryBlock(r[:k], t_end[:k], st[:k], detected[:k])
        else:
            block = BinaryBlock(r, t_end, st, detected)
        if k:  # the newest read of each row: the last len(binary) are distinct rows
            rr, tt, ts, dd = block
            if k > len(self._binary):
                tail = slice(k - len(self._binary), k)
                rr, tt, ts, dd = rr[tail], tt[tail], ts[tail], dd[tail]
            self._bin_t[rr] = tt
            self._bin_start[rr] = ts
            self._bin_detected[rr] = dd
        return block

    # -- transactions --------------------------------------------------------------------
    def _exchange(self, ch: Channel, command: int, t: float) -> tuple[int, int]:
        """Address ``ch``, send ``command`` then the inverted read; the two status nibbles."""
        return self.bus.exchange(ch.address, command, CMD_READ_INVERTED, t)

    def _check(self, ch: Channel, first: int, second: int, t: float, valid) -> SensorFault | None:
        """Fault for a malformed answer, or None when ``first`` is a valid, verified code."""
        if first == STATUS_IDLE and second == STATUS_IDLE:
            return SensorFault(
                ch.sensor_id,
                ch.kind,
                t,
                FaultCause.NO_RESPONSE,
                ch.address,
                f"no interface module answered address 0x{ch.address:02x} "
                f"(module {ch.module!r} missing or not responding)",
                bus=self.bus_index,
            )
        same = ~(first ^ second) & 0xF
        if same:
            lines = ", ".join(
                f"S{i} stuck at {(first >> i) & 1}" for i in range(4) if (same >> i) & 1
            )
            return SensorFault(
                ch.sensor_id,
                ch.kind,
                t,
                FaultCause.STUCK_STATUS_BIT,
                ch.address,
                f"{lines} (read 0b{first:04b}, inverted read 0b{second:04b})",
                bus=self.bus_index,
            )
        if first not in valid:
            return SensorFault(
                ch.sensor_id,
                ch.kind,
                t,
                FaultCause.BAD_STATUS,
                ch.address,
                f"status 0b{first:04b} is not a valid {ch.kind.value} answer",
                bus=self.bus_index,
            )
        return None

    def _read_binary(self, ch: Channel, t: float, done: float) -> None:
        """Read binary sensor ``ch`` at time ``t`` (s); the transaction ends at ``done``."""
        first, second = self.bus.exchange(ch.address, CMD_READ, CMD_READ_INVERTED, t)
        # A well-formed answer (0 or 1, then its complement) passes _check; skip the call.
        if not (second == first ^ 0xF and (first == 0 or first == 1)):
            fault = self._check(ch, first, second, done, (0, 1))
            if fault is not None:
                self._pending.append(fault)
                return
        self._pending.append(
            _new_reading(ch.sensor_id, ch.kind, done, t, ReadingStatus.OK, None, first == 1)
        )

    def _fire(self, ch: Channel, t: float) -> None:
        bus = self.bus
        idle = bus.irq_release_time(t)
        if idle > t + self.schedule.irq_idle_timeout_s:
            self._pending.append(
                SensorFault(
                    ch.sensor_id,
                    ch.kind,
                    t + self.schedule.irq_idle_timeout_s,
                    FaultCause.TIMEOUT,
                    ch.address,
                    f"IRQ line still asserted {self.schedule.irq_idle_timeout_s * 1e6:.3g} µs "
                    "after the trigger was due (stuck line or a ranging module that never "
                    "released it); sonar not fired",
                    bus=self.bus_index,
                )
            )
            return
        t = max(t, idle)
        self._counter.start(t)
        first, second = self._exchange(ch, CMD_TRIGGER, t)
        # A well-formed acknowledgement (then its complement) passes _check; skip the call.
        if not (first == ACK_RANGING and second == ACK_RANGING ^ 0xF):
            done = t + self.schedule.transaction_s
            fault = self._check(ch, first, second, done, (ACK_RANGING,))
            if fault is not None:
                self._pending.append(fault)
                return
        overflow = self._counter.overflow_time
        edge = bus.irq_rise_after(t, overflow)
        ticks = None if edge is None else self._counter.latch(edge)
        if ticks is None:
            status, t_end, distance = ReadingStatus.NO_ECHO, overflow, None
        else:
            status, t_end = ReadingStatus.OK, edge
            distance = self.sonar.distance_from_ticks(ticks)  # d = c t / 2
        self._pending.append(_new_reading(ch.sensor_id, ch.kind, t_end, t, status, distance, None))


class SensorBuses:
    """The sensor CPU's buses, each polled by its own :class:`BusDriver` (§4.1: a bus
    addresses 256 sensors; a larger layout has several, polled side by side).

    Every bus runs the paper's schedule on its own sensors (each binary sensor read once
    per ``ir_period_s``); the sonars all sit on bus 0 (see
    :func:`console.testbed.modules.bus_layout`). Faults name their bus
    (:attr:`SensorFault.bus`).

    Parameters
    ----------
    drivers : sequence of BusDriver
        One per bus, bus i first at index i.
    """

    def __init__(self, drivers):
        self.drivers = tuple(drivers)
        if not self.drivers:
            raise ValueError("Expected at least one bus driver, got none")
        for i, d in enumerate(self.drivers):
            if d.bus_index != i:
                raise ValueError(f"Expected driver {i} to drive bus {i}, got bus {d.bus_index}")

    @classmethod
    def build(cls, configs, physics: SensorPhysics, schedule: PollSchedule | None = None,
              sonar: SonarSpec | None = None, *, start_s: float = 0.0,
              trace: bool = False) -> SensorBuses:  # fmt: skip
        """One bus (:func:`console.testbed.modules.build_bus`) and driver per configuration."""
        sonar = SonarSpec() if sonar is None else sonar
        drivers = [
            BusDriver(
                build_bus(c, physics, sonar, trace=trace),
                c,
                schedule,
                sonar,
                start_s=start_s,
                bus_index=i,
            )
            for i, c in enumerate(configs)
        ]
        return cls(drivers)

    @property
    def bus(self) -> SensorBus:
        """Bus 0 (the only one of the paper's layout)."""
        return self.drivers[0].bus

    @property
    def buses(self) -> tuple[SensorBus, ...]:
        return tuple(d.bus for d in self.drivers)

    @property
    def sonar_sweep_s(self) -> float:
        """Time between two firings of the same sonar (s) (the sonars are on one bus)."""
        return max(d.sonar_sweep_s for d in self.drivers)

    @property
    def latest(self) -> MappingProxyType:
        """Newest outcome per sensor id over every bus (read-only)."""
        if len(self.drivers) == 1:
            return self.drivers[0].latest
        out: dict = {}
        for d in self.drivers:
            out.update(d.latest)
        return MappingProxyType(out)

    def poll(self, now: float) -> list[Reading | SensorFault]:
        """:meth:`BusDriver.poll` of every bus; items by time (bus order on equal times)."""
        if len(self.drivers) == 1:
            return self.drivers[0].poll(now)
        out = [item for d in self.drivers for item in d.poll(now)]
        out.sort(key=_time_of)
        return out

    def poll_block(self, now: float) -> tuple[list, list]:
        """:meth:`BusDriver.poll_block` of every bus: (items by time, [(bus, block), ...])."""
        if len(self.drivers) == 1:  # the paper's layout: bus 0's own lists
            items, block = self.drivers[0].poll_block(now)
            return items, ([] if block is None else [(0, block)])
        items: list = []
        blocks: list = []
        for d in self.drivers:
            more, block = d.poll_block(now)
            items += more
            if block is not None:
                blocks.append((d.bus_index, block))
        if len(self.drivers) > 1 and items:
            items.sort(key=_time_of)
        return items, blocks


class BinaryBlock(NamedTuple):
    """Binary (IR) reads of one poll taken on the block path, in transaction order.

    Attributes
    ----------
    rows : ndarray, shape (m,)
        Index of each read's sensor in the driver's ``binary_order``.
    t : ndarray, shape (m,)
        End of each transaction (s): the reading's time.
    t_start : ndarray, shape (m,)
        Its read strobe (s).
    detected : ndarray, shape (m,)
        The value read (bool).
    """

    rows: np.ndarray
    t: np.ndarray
    t_start: np.ndarray
    detected: np.ndarray


BLOCK_MIN_SENSORS = 1
"""Fewest binary sensors on a bus for the block path (:meth:`BusDriver.poll_block`). The
block path schedules a run of reads with a few array operations whatever its length, so it
costs less than a read at a time from the paper's 20 IR up; 1: every bus whose IR are all
read directly takes it."""


def _block_parts(bus: SensorBus, binary: tuple[Channel, ...]) -> tuple[tuple, object]:
    """The modules reading ``binary`` and their one shared physics, when there are at least
    :data:`BLOCK_MIN_SENSORS` channels, every one a directly read IR slot, and the physics
    offers ``ir_detect_many``; else ((), None)."""
    if len(binary) < BLOCK_MIN_SENSORS:
        return (), None
    direct = bus.direct_ir
    devices, physics = [], None
    for ch in binary:
        slot = direct[ch.address]
        if ch.kind is not SensorKind.IR or slot is None:
            return (), None
        device = slot[0]
        p = getattr(device, "physics", None)
        if not callable(getattr(device, "latch_ir", None)):
            return (), None
        if p is None or (physics is not None and p is not physics):
            return (), None
        physics = p
        if device not in devices:
            devices.append(device)
    if not callable(getattr(physics, "ir_detect_many", None)):
        return (), None
    return tuple(devices), physics


SPACING_ULPS = 8.0
"""Margin, in units in the last place of the largest time of a run, by which the spacing of
the reads must exceed one transaction for :func:`_block_run` to take every read after the
second as starting on time without comparing them (see there)."""


def _block_run(ir_k, t0, ir_dt, busy, bus_free, first_start, t_us, now):
    """The binary reads k = ir_k, ir_k + 1, … that run before the next sonar trigger
    (due time < ``t_us``) and start by ``now``: (ks (m,), starts (m,)), m >= 1, or None
    when a delay would carry over more than the first read.

    The same floating-point operations as one read at a time: due t0 + k·ir_dt, start
    max(due, bus free) with bus free = previous start + busy (the first read's start,
    ``first_start``, is given; ``bus_free`` is unused, kept for the callers). A read
    starts late only when a sonar trigger held the bus; the second read is checked on
    Python floats, and when it would be late too, None: the caller goes one read at a
    time. The third and later reads start on time when due_k >= due_{k-1} + busy for each;
    every due time is within one ulp of the largest time B of the run (two roundings), so
    this holds when ir_dt − busy > 3 ulp(B) and is then not compared (margin
    :data:`SPACING_ULPS`); otherwise it is compared as arrays. The run's length comes from
    the same due times on Python floats (due times grow with k, so the run is the reads
    before the first one due at or after ``t_us`` or starting after ``now``).
    """
    top = now if now < t_us else t_us
    m = int((top - t0) / ir_dt) - ir_k + 1  # about the reads due by `top`: adjusted below
    if m < 1:
        m = 1
    # n: the run's length. Read 0 is in it (checked by the caller); read j >= 2 starts on
    # its due time (checked below), read 1 at max(due, first_start + busy).
    f1 = first_start + busy
    d1 = t0 + (ir_k + 1) * ir_dt
    s1 = d1 if d1 > f1 else f1
    if not (d1 < t_us and s1 <= now):
        n = 1
    else:
        if s1 != d1:  # the second read late too: a delay that carries over
            return None
        n = m if m > 2 else 2
        while n > 2:  # the last read due before `top` (start = due for j >= 2)
            d = t0 + (ir_k + n - 1) * ir_dt
            if d < t_us and d <= now:
                break
            n -= 1
        while True:
            d = t0 + (ir_k + n) * ir_dt
            if not (d < t_us and d <= now):
                break
            n += 1
    ks = np.arange(ir_k, ir_k + n, dtype=np.int64)
    starts = ks * ir_dt
    starts += t0  # t0 + k·ir_dt (addition commutes: the same bits)
    if n > 2:
        big = max(abs(t0), abs(float(starts[-1]))) + ir_dt
        if not ir_dt - busy > SPACING_ULPS * math.ulp(big):
            due = starts[1:]
            if not (due[1:] >= due[:-1] + busy).all():
                return None
    starts[0] = first_start
    return ks, starts


class _ReadingShell:
    """A mutable twin of :class:`Reading`: the same slots in the same order, no ``__init__``.

    The driver builds a reading (one per bus transaction) by storing the fields into a
    shell and then re-labelling it ``Reading`` (``__class__`` assignment, allowed between
    classes of identical slot layout): the same value as ``Reading(...)``, at a fraction
    of the frozen ``__init__``'s cost. A shell never leaves this module.
    """

    __slots__ = Reading.__slots__


def _new_reading(sensor_id, kind, t, t_start, status, distance, detected) -> Reading:
    """``Reading(...)`` for the driver's own, already well-typed values (see
    :class:`_ReadingShell`)."""
    r = _ReadingShell()
    r.sensor_id = sensor_id
    r.kind = kind
    r.t = t
    r.t_start = t_start
    r.status = status
    r.distance = distance
    r.detected = detected
    r.__class__ = Reading
    return r


# The shell's layout must be the Reading's, or the re-labelling raises: check it once.
assert _new_reading(0, SensorKind.IR, 0.0, 0.0, ReadingStatus.OK, None, True) == Reading(
    0, SensorKind.IR, 0.0, 0.0, ReadingStatus.OK, None, True
)

_time_of = attrgetter("t")  # (Reading | SensorFault) -> completion time (s)
