"""Sensor intake (fast loop): the emulated physics updated, the bus polled, readings kept,
silent sensors and bus faults reported.

The paper's sensor CPU polls every IR sensor each fast cycle and one sonar every sonar
interval (§4.2); here the newest reading of each sensor is kept with its time, and a
sensor that gives nothing for ``sensor_silence_periods`` of its period is a fault.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from console.testbed.driver import Reading, SensorFault


class SensorIntake:
    """Readings of one arm's sensors.

    Parameters
    ----------
    config : ControllerConfig
        Sensors, rates and the silence limit.
    testbed : Testbed
        Its ``physics`` (emulated beams) and ``driver`` (the bus).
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
        self._ir_id_list = [int(i) for i in sensors.ids[ir_idx]]
        self._silence_every = max(1, round(config.fast_hz * config.sonar_interval_s))
        self.latest: dict[int, Reading] = {}
        self.polled: list[Reading] = []  # the readings the last poll delivered
        self._last_seen = {int(i): t0 for i in sensors.ids}
        self._last_sonar_slot = -1

    def sense(self, t: float, cycle: int, chain, placed, between) -> np.ndarray:
        """Update the beams on the realised arm ``chain`` in world ``placed``, poll the bus,
        check for silence; returns the IR detections (k,) bool. The readings this poll
        delivered are kept in :attr:`polled` (for the obstacle map)."""
        sonar_slot = int(t / self.config.sonar_interval_s)
        self.testbed.physics.update(chain.backbone(), placed,
                                    ultrasonic=sonar_slot != self._last_sonar_slot)  # fmt: skip
        self._last_sonar_slot = sonar_slot
        between()
        polled = []
        for item in self.testbed.driver.poll(t):
            if isinstance(item, SensorFault):
                self._latch(f"sensor_{item.cause.value}", f"sensor {item.sensor_id}", str(item))
            else:
                self.latest[item.sensor_id] = item
                self._last_seen[item.sensor_id] = item.t
                polled.append(item)
        self.polled = polled
        between()
        if cycle % self._silence_every == 0:
            self._check_silence(t)
        latest = self.latest
        return np.array([bool(r.detected) if (r := latest.get(i)) else False
                         for i in self._ir_id_list])  # fmt: skip

    def sonar_distances(self, t: float, n_points: int) -> np.ndarray:
        """(n_points,) m: the side sonars' fresh ranges first (inf: none), then inf."""
        distances = np.full(n_points, np.inf)
        period = self.testbed.driver.sonar_sweep_s
        ids = self.sensors.ids
        for j, row in enumerate(self.us_side_idx):
            r = self.latest.get(int(ids[row]))
            if r is not None and r.distance is not None and t - r.t <= 2.0 * period:
                distances[j] = r.distance
        return distances

    def _check_silence(self, t: float) -> None:
        limit, ir = self.config.sensor_silence_periods, self.config.ir_period_s
        sweep = self.testbed.driver.sonar_sweep_s
        for sid, seen in self._last_seen.items():
            period = sweep if self.sensors.us[self._sensor_row[sid]] else ir
            if t - seen > limit * period + 2 * ir:
                self._latch("sensor_silent", f"sensor {sid}",
                            f"sensor {sid} gave no reading for {t - seen:.3f} s "
                            f"(> {limit:g} periods of {period * 1e3:g} ms)")  # fmt: skip
