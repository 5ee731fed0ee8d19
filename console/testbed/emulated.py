"""The embedded emulated testbed: world + sensor physics behind the bus, and the actuators.

:class:`EmulatedPhysics` is the :class:`console.testbed.physics.SensorPhysics` the bus
modules ask: once per fast cycle the controller hands it the realised arm (from the
measured legs) and the placed world, it reads every sensor in one vectorised sweep
(planner.sensors: beam cones, US noise, IR false readings), and the bus's per-sensor
questions in that cycle are answered from that sweep. Sensors sit on the arm's surface:
side sensors half a plate width out from the backbone along their normal, the front
sonar on the last plate's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from console.testbed.actuators import ActuatorSpec, LeadScrewAxes
from console.testbed.driver import PollSchedule, SensorBuses
from console.testbed.modules import bus_layout
from planner.backbone import Backbone
from planner.mechanism import VGTSpec
from planner.sensors import SensorArray
from planner.world import PlacedWorld


class EmulatedPhysics:
    """Answers the bus from the latest sweep of all sensors (see module docstring).

    Parameters
    ----------
    sensors : SensorArray
        The layout (ids must match the bus configuration).
    surface_offset : float
        Distance (m) from the backbone to the arm surface where side sensors sit.
    seed : int
        Seed of the sensor-noise generator.
    """

    def __init__(self, sensors: SensorArray, surface_offset: float, seed: int = 0):
        self.sensors = sensors
        self.surface_offset = float(surface_offset)
        self._rng = np.random.default_rng(seed)
        self._index = {int(i): k for k, i in enumerate(sensors.ids)}
        self._row_of = np.full(int(sensors.ids.max(initial=-1)) + 1, -1, dtype=np.intp)
        self._row_of[sensors.ids] = np.arange(len(sensors))  # sensor id -> row
        self._offset = np.where(sensors.front, 0.0, sensors.side * self.surface_offset)
        self._groups = []
        for kind in ("ir", "us"):
            rows = np.flatnonzero(np.array(sensors.kinds) == kind)
            if rows.size:
                group = SensorArray(tuple(sensors.specs[r] for r in rows))
                offset = self._offset[rows, None]
                if rows[-1] - rows[0] + 1 == rows.size:  # contiguous: a slice is cheaper
                    rows = slice(int(rows[0]), int(rows[-1]) + 1)
                self._groups.append((kind, rows, group, offset))
        k = len(sensors)
        self.positions = np.zeros((k, 2))
        self.axes = np.zeros((k, 2))
        self.distance = np.full(k, np.inf)
        self.detected = np.zeros(k, dtype=bool)

    def update(self, backbone: Backbone, world: PlacedWorld, *, ultrasonic: bool = True) -> None:
        """Read the sensors on the realised ``backbone`` in ``world``.

        Infrared sensors are read on every call; ultrasonic ones only with ``ultrasonic``
        (the controller asks once per sonar slot: a sonar is fired every 16 ms at most).
        Each kind is one vectorised cone query of only its own sensors; the arrays are
        replaced, never written in place, so a caller may keep the previous ones.
        """
        positions, axes = self.positions.copy(), self.axes.copy()
        distance, detected = self.distance.copy(), self.detected.copy()
        for kind, rows, array, offset in self._groups:
            if kind == "us" and not ultrasonic:
                continue
            pos, ax, nrm = array._poses(backbone)
            pos = pos + offset * nrm  # on the surface, along n(θ)
            positions[rows], axes[rows] = pos, ax
            distance[rows], detected[rows] = array._read(world, pos, ax, self._rng)
        self.positions, self.axes = positions, axes
        self.distance, self.detected = distance, detected

    def ir_detect_many(self, sensor_ids: np.ndarray, times: np.ndarray) -> np.ndarray:
        """:meth:`ir_detect` of many reads at once: ``sensor_ids`` (m,) int, ``times`` (m,) s
        (the reads of one cycle see its sweep); returns (m,) bool."""
        return self.detected[self._row_of[sensor_ids]]

    def echo_distance(self, sensor_id: int, t: float) -> float | None:
        d = float(self.distance[self._index[sensor_id]])
        return d if np.isfinite(d) else None

    def ir_detect(self, sensor_id: int, t: float) -> bool:
        return bool(self.detected[self._index[sensor_id]])


@dataclass
class Testbed:
    """The emulated hardware: physics, the sensor buses with their drivers, the 30 actuators.

    ``driver`` polls every bus (:class:`console.testbed.driver.SensorBuses`); the paper's
    layout has one.
    """

    physics: EmulatedPhysics
    driver: SensorBuses
    axes: LeadScrewAxes

    @classmethod
    def build(
        cls,
        spec: VGTSpec,
        sensors: SensorArray,
        *,
        buses: int | None = None,
        schedule: PollSchedule | None = None,
        actuator_spec: ActuatorSpec | None = None,
        seed: int = 0,
        t0: float = 0.0,
    ) -> Testbed:
        """Assemble the testbed for a mechanism and sensor layout.

        The sensors sit on the buses of :func:`console.testbed.modules.bus_layout`
        (``buses``: how many; default the fewest that address them all): the paper's
        layout on its six boards on one bus, a larger one spread over several.
        """
        physics = EmulatedPhysics(sensors, 0.5 * spec.plate_width, seed=seed)
        driver = SensorBuses.build(bus_layout(sensors, buses), physics, schedule, start_s=t0)
        if actuator_spec is None:
            # 16-bit potentiometer ADC (assumed): 3 µm LSB over a 0.2 m stroke, so read-back
            # quantisation does not dominate the tip error of a 4.9 m, ten-bay chain.
            actuator_spec = ActuatorSpec.from_leg_limits(
                spec.leg_min, spec.leg_max, n_axes=3 * spec.n_bays, adc_bits=16
            )
        initial = np.tile(spec.nominal_legs, spec.n_bays)
        axes = LeadScrewAxes(actuator_spec, initial=initial, t0=t0, seed=seed + 1)
        return cls(physics, driver, axes)
