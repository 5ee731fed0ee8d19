"""Sensor intake (fast loop): the emulated physics updated, the buses polled, readings kept,
silent sensors and bus faults reported.

The paper's sensor CPU polls every IR sensor each fast cycle and one sonar every sonar
interval (§4.2); here the newest reading of each sensor is kept with its time, and a
sensor that gives nothing for ``sensor_silence_periods`` of its period is a fault.

The binary (IR) sensors of a bus read on the block path are kept as arrays over the
layout's IR rows, written from the buses' block reads
(:meth:`console.testbed.driver.BusDriver.poll_block`) without a Python step per sensor,
so a skin of hundreds of sensors costs about what the paper's 20 do (the paper's bus
reads its 20 IR on the block path too). Readings that come one at a time (the sonars) are
only filed by sensor id; the detections and the silence times are gathered from that
table once per cycle (the detections) or per silence check (the times), not per reading.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import NamedTuple

import numpy as np

from console.testbed.driver import Reading, ReadingStatus, SensorFault
from console.testbed.modules import SensorKind


class Polled(NamedTuple):
    """The readings one poll delivered, one per sensor (the newest), as arrays (m,).

    ``rows``: layout rows (int); ``ranges``: m, ``inf`` for no echo and for IR;
    ``detected``: IR presence / sonar echo received (bool).
    """

    rows: np.ndarray
    ranges: np.ndarray
    detected: np.ndarray

    @classmethod
    def empty(cls) -> Polled:
        return cls(np.empty(0, dtype=np.intp), np.empty(0), np.empty(0, dtype=bool))

    @classmethod
    def newest(cls, parts: list[Polled]) -> Polled:
        """The parts (each in time order, the later parts newer) with the newest reading
        of each sensor kept."""
        if len(parts) > 1:  # a bus with nothing polled this cycle adds an empty part
            parts = [p for p in parts if p.rows.size] or parts[:1]
        if len(parts) == 1:
            rows = parts[0].rows
            if len(set(rows.tolist())) == rows.shape[0]:  # distinct (a set: cheaper on few)
                return parts[0]
        rows = np.concatenate([p.rows for p in parts])
        ranges = np.concatenate([p.ranges for p in parts])
        det = np.concatenate([p.detected for p in parts])
        _, last = np.unique(rows[::-1], return_index=True)  # first from the end = newest
        keep = rows.size - 1 - last
        return cls(rows[keep], ranges[keep], det[keep])


class SensorIntake:
    """Readings of one arm's sensors.

    Parameters
    ----------
    config : ControllerConfig
        Sensors, rates and the silence limit.
    testbed : Testbed
        Its ``physics`` (emulated beams) and ``driver`` (the buses).
    t0 : float
        Start time (s): every sensor counts as seen then.
    latch : callable
        ``latch(name, source, message)`` for a fault.
    """

    def __init__(self, config, testbed, t0: float, latch: Callable[[str, str, str], None]):
        self.config, self.testbed, self._latch = config, testbed, latch
        sensors = config.sensors
        self.sensors = sensors
        ir_idx = np.flatnonzero(~sensors.us)
        self.us_side_idx = np.flatnonzero(sensors.us & ~sensors.front)
        self._sensor_row = {int(i): k for k, i in enumerate(sensors.ids)}
        self._ir_ids = sensors.ids[ir_idx]
        ir_of = {int(i): j for j, i in enumerate(self._ir_ids)}  # IR id -> IR position
        self._silence_every = max(1, round(config.fast_hz * config.sonar_interval_s))
        # IR on a bus with the block path: their newest reading is kept in the arrays below
        # (layout order; a reading taken one at a time there is written into them too).
        # The others (IR of small buses, sonars) only in `items`.
        block_ids = {int(i) for d in _drivers(testbed.driver) if d.reads_blocks
                     for i in d.binary_order}  # fmt: skip
        self._ir_of = {i: j for i, j in ir_of.items() if i in block_ids}
        item_ir = [(i, j) for i, j in ir_of.items() if i not in block_ids]
        self._item_ir_ids = [i for i, _ in item_ir]  # small-bus IR ids (layout order)
        self._item_ir_pos = np.array([j for _, j in item_ir], dtype=np.intp)
        self._all_items = not self._ir_of  # no bus reads blocks (the paper's layout)
        # Per IR sensor (layout order): newest reading's value, end and start time (s);
        # ir_t and ir_t_start are kept for the block buses' IR only.
        k_ir = ir_idx.size
        self.ir_detected = np.zeros(k_ir, dtype=bool)
        self.ir_t = np.full(k_ir, -np.inf)  # -inf: no reading yet
        self.ir_t_start = np.full(k_ir, -np.inf)
        self._ir_rows = ir_idx  # IR position -> layout row
        #: Newest reading of each sensor read one item at a time (sonars, small buses' IR;
        #: a block bus's IR on the transaction-at-a-time path, also written into the arrays).
        self.items: dict[int, Reading] = {}
        # Newest reading time per layout row (s) of the block buses' IR; the others' is
        # their item's time, gathered when silence is checked.
        self._last_seen = np.full(len(sensors), float(t0))
        self._block_map: dict[int, np.ndarray] = {}  # bus -> binary row -> IR position
        self._last_sonar_slot = -1
        self.polled = Polled.empty()

    def sense(self, t: float, cycle: int, chain, placed, between) -> np.ndarray:
        """Update the beams on the realised arm ``chain`` in world ``placed``, poll the buses,
        check for silence; returns the IR detections (k,) bool (a fresh array). What this
        poll delivered is kept in :attr:`polled` (for the obstacle map)."""
        sonar_slot = int(t / self.config.sonar_interval_s)
        self.testbed.physics.update(chain.backbone(), placed,
                                    ultrasonic=sonar_slot != self._last_sonar_slot)  # fmt: skip
        self._last_sonar_slot = sonar_slot
        between()
        items, blocks = self.testbed.driver.poll_block(t)
        rows, ranges, det = [], [], []  # this poll's readings, for the obstacle map
        if items:
            store, take = self.items, None if self._all_items else self._take
            row_of, inf = self._sensor_row, np.inf
            for item in items:
                if item.__class__ is SensorFault:
                    self._latch(f"sensor_{item.cause.value}", f"sensor {item.sensor_id}",
                                str(item))  # fmt: skip
                    continue
                if take is None:
                    store[item.sensor_id] = item
                else:
                    take(item)
                rows.append(row_of[item.sensor_id])
                ranges.append(inf if item.distance is None else item.distance)
                det.append(item.detected)
        parts = [Polled(np.array(rows, dtype=np.intp), np.array(ranges, dtype=float),
                        np.array(det, dtype=bool))]  # fmt: skip
        for bus, block in blocks:
            parts.append(self._take_block(bus, block))
        self.polled = Polled.newest(parts)
        if self._item_ir_ids:
            get = self.items.get
            self.ir_detected[self._item_ir_pos] = [
                r is not None and bool(r.detected) for r in map(get, self._item_ir_ids)
            ]
        between()
        if cycle % self._silence_every == 0:
            self._check_silence(t)
        return self.ir_detected.copy()

    def _take(self, r: Reading) -> None:
        sid = r.sensor_id
        self.items[sid] = r
        j = self._ir_of.get(sid)
        if j is not None:  # an IR of a block bus read one at a time
            self._last_seen[self._sensor_row[sid]] = r.t
            self.ir_detected[j] = bool(r.detected)
            self.ir_t[j], self.ir_t_start[j] = r.t, r.t_start

    def _take_block(self, bus: int, block) -> Polled:
        """A bus's block reads (in time order): the newest of each sensor wins; returns
        them as layout rows."""
        rows = block.rows
        m = rows.shape[0]
        if not m:
            return Polled.empty()
        driver = self.testbed.driver.drivers[bus]
        pos = self._block_map.get(bus)
        if pos is None:
            pos = np.array([self._ir_of[i] for i in driver.binary_order], dtype=np.intp)
            self._block_map[bus] = pos
        tail = slice(max(0, m - pos.shape[0]), m)  # distinct rows: one read of each at most
        j = pos[rows[tail]]
        self.ir_detected[j] = block.detected[tail]
        self.ir_t[j] = block.t[tail]
        self.ir_t_start[j] = block.t_start[tail]
        layout_rows = self._ir_rows[j]
        self._last_seen[layout_rows] = block.t[tail]
        return Polled(layout_rows, np.full(j.shape[0], np.inf), block.detected[tail])

    @property
    def latest(self) -> LatestReadings:
        """The newest reading of each sensor (a frozen copy, see :class:`LatestReadings`)."""
        return LatestReadings(self)

    def sonar_distances(self, t: float, n_points: int) -> np.ndarray:
        """(n_points,) m: the side sonars' fresh ranges first (inf: none), then inf."""
        distances = np.full(n_points, np.inf)
        period = self.testbed.driver.sonar_sweep_s
        ids = self.sensors.ids
        for j, row in enumerate(self.us_side_idx):
            r = self.items.get(int(ids[row]))
            if r is not None and r.distance is not None and t - r.t <= 2.0 * period:
                distances[j] = r.distance
        return distances

    def _check_silence(self, t: float) -> None:
        limit, ir = self.config.sensor_silence_periods, self.config.ir_period_s
        sweep = self.testbed.driver.sonar_sweep_s
        period = np.where(self.sensors.us, sweep, ir)
        last_seen = self._last_seen.copy()
        rows, block = self._sensor_row, self._ir_of
        for sid, r in self.items.items():  # sensors read one at a time: their newest item
            if sid not in block:
                last_seen[rows[sid]] = r.t
        late = np.flatnonzero(t - last_seen > limit * period + 2 * ir)
        for row in late.tolist():  # in layout order
            sid, seen, p = int(self.sensors.ids[row]), float(last_seen[row]), period[row]
            self._latch("sensor_silent", f"sensor {sid}",
                        f"sensor {sid} gave no reading for {t - seen:.3f} s "
                        f"(> {limit:g} periods of {p * 1e3:g} ms)")  # fmt: skip


class LatestReadings(Mapping):
    """The newest :class:`~console.testbed.driver.Reading` of each sensor at one cycle, read
    by the snapshot and the recorders: ``get(sensor_id)`` (None: no reading yet).

    Made once per fast cycle: it copies the item table and, when some bus reads blocks,
    the IR arrays (three small arrays); a reading of those is built only when asked for.
    """

    __slots__ = ("_detected", "_ir_of", "_items", "_t", "_t_start")

    def __init__(self, intake: SensorIntake):
        self._items = dict(intake.items)
        self._ir_of = intake._ir_of  # fixed for the layout: the block buses' IR
        if self._ir_of:
            self._detected = intake.ir_detected.copy()
            self._t = intake.ir_t.copy()
            self._t_start = intake.ir_t_start.copy()

    def get(self, sensor_id: int, default=None) -> Reading | None:
        j = self._ir_of.get(sensor_id)
        if j is None:
            return self._items.get(sensor_id, default)
        t = float(self._t[j])
        if t == -np.inf:
            return default
        item = self._items.get(sensor_id)
        if item is not None and item.t == t:
            return item
        return Reading(sensor_id, SensorKind.IR, t, float(self._t_start[j]), ReadingStatus.OK,
                       None, bool(self._detected[j]))  # fmt: skip

    def __getitem__(self, sensor_id: int) -> Reading:
        r = self.get(sensor_id)
        if r is None:
            raise KeyError(sensor_id)
        return r

    def __contains__(self, sensor_id) -> bool:
        return self.get(sensor_id) is not None

    def __len__(self) -> int:
        return sum(1 for _ in self)

    def __iter__(self):
        ids = set(self._items)
        if self._ir_of:
            ids.update(i for i, j in self._ir_of.items() if self._t[j] > -np.inf)
        return iter(sorted(ids))


def _drivers(driver) -> tuple:
    """The bus drivers behind a testbed's ``driver`` (one BusDriver, or SensorBuses)."""
    return tuple(getattr(driver, "drivers", (driver,)))
