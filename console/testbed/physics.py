"""The seam between the emulated bus and the sensor physics (beam cones, noise, the world).

The bus and its interface modules ask this interface what a sensor would see at the moment
it is triggered or polled; they never look at the world themselves. The planner's sensor
models provide it in the running system; tests pass small fakes.
"""

from __future__ import annotations

from typing import Protocol


class SensorPhysics(Protocol):
    """What a sensor measures at a given time.

    Sensor ids follow the testbed layout: IR 0-19, ultrasonic 20-30, optional extra IR
    31-54 (see :meth:`console.testbed.modules.BusConfig.testbed`).
    """

    def echo_distance(self, sensor_id: int, t: float) -> float | None:
        """True distance (m, >= 0) to the first echo of the ultrasonic sensor triggered at
        time ``t`` (s), or None when nothing echoes."""
        ...

    def ir_detect(self, sensor_id: int, t: float) -> bool:
        """Whether the infrared sensor polled at time ``t`` (s) sees an obstacle."""
        ...
