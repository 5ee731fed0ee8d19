"""Ultrasonic ranging: trigger, 50 kHz burst, echo on IRQ, CPU 16-bit counter → distance (§4.2).

"A 50kHz sonar wave burst is transmitted when the sonar-ranging module is triggered. The
ranging module output is connected to the sensor bus interrupt request line. The echo
return time is computed by the CPU hardware counter." The counter starts when the CPU
strobes the trigger and is latched by the IRQ edge; the time of flight t = ticks / f gives

.. math::

    d = \\frac{c\\, t}{2}

(out and back). If the counter overflows before an edge arrives, there was no echo.

Assumed numbers (the paper gives none), all fields of :class:`SonarSpec`:

- speed of sound c = 343 m/s (dry air at 20 °C; :meth:`SonarSpec.at_temperature` uses
  c = 331.3 sqrt(1 + T/273.15) m/s);
- counter tick rate f = 4.096 MHz, so the 16-bit counter overflows after
  65536 / f = 16.000 ms, exactly one sonar slot (§4.2's 16 ms): an echo can never be
  attributed to the next sonar, the calibrated 2.5 m (14.6 ms at 343 m/s) fits, and one
  tick is c / (2 f) = 0.042 mm of range;
- burst of 16 cycles at 50 kHz (0.32 ms), echo output held on IRQ for 0.1 ms;
- receiver blanking 0 s: minimum-range behaviour belongs to the sensor physics; set
  ``blanking_s`` > 0 to mask echoes that return while the transducer still rings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from planner._checks import count, non_negative, positive


@dataclass(frozen=True)
class SonarSpec:
    """Ranging-module and CPU-counter constants (all assumed; see module docstring).

    Attributes
    ----------
    speed_of_sound : float
        c (m/s).
    counter_hz : float
        Tick rate f of the CPU hardware counter (Hz).
    counter_bits : int
        Counter width (§4.2: sixteen bits).
    burst_hz : float
        Transmit burst frequency (Hz; §4.2: 50 kHz).
    burst_cycles : int
        Cycles per burst.
    echo_pulse_s : float
        How long a ranging module holds IRQ after its echo (s).
    blanking_s : float
        Echoes returning earlier than this after the trigger are masked (s).
    calibrated_range_m : float
        Largest calibrated distance (m; §4.2: 2.5 m); must fit before overflow.
    """

    speed_of_sound: float = 343.0
    counter_hz: float = 4.096e6
    counter_bits: int = 16
    burst_hz: float = 50e3
    burst_cycles: int = 16
    echo_pulse_s: float = 1e-4
    blanking_s: float = 0.0
    calibrated_range_m: float = 2.5

    def __post_init__(self):
        positive("speed_of_sound", self.speed_of_sound)
        positive("counter_hz", self.counter_hz)
        count("counter_bits", self.counter_bits)
        positive("burst_hz", self.burst_hz)
        count("burst_cycles", self.burst_cycles)
        positive("echo_pulse_s", self.echo_pulse_s)
        non_negative("blanking_s", self.blanking_s)
        positive("calibrated_range_m", self.calibrated_range_m)
        tof = 2.0 * self.calibrated_range_m / self.speed_of_sound
        if self.counter_ticks(tof) is None:
            raise ValueError(
                f"Expected the {self.counter_bits}-bit counter at {self.counter_hz:g} Hz "
                f"(overflow after {self.overflow_s * 1e3:.3f} ms) to hold the time of flight "
                f"of the calibrated range {self.calibrated_range_m:g} m "
                f"({tof * 1e3:.3f} ms at c = {self.speed_of_sound:g} m/s): lower `counter_hz`"
            )

    @classmethod
    def at_temperature(cls, temp_c: float, **kwargs) -> SonarSpec:
        """Spec with c = 331.3 sqrt(1 + T/273.15) m/s for dry air at ``temp_c`` (°C)."""
        kelvin = positive("temp_c + 273.15", float(temp_c) + 273.15)
        return cls(speed_of_sound=331.3 * math.sqrt(kelvin / 273.15), **kwargs)

    @property
    def tick_s(self) -> float:
        """Counter tick period (s)."""
        return 1.0 / self.counter_hz

    @property
    def overflow_s(self) -> float:
        """Time after the start at which the counter overflows (s): 2^bits / f."""
        return (1 << self.counter_bits) / self.counter_hz

    @property
    def burst_s(self) -> float:
        """Duration of the transmit burst (s)."""
        return self.burst_cycles / self.burst_hz

    @property
    def resolution_m(self) -> float:
        """Range of one counter tick (m): c / (2 f)."""
        return self.speed_of_sound / (2.0 * self.counter_hz)

    @property
    def max_range_m(self) -> float:
        """Largest distance the counter can express before overflow (m)."""
        return self.distance_from_ticks((1 << self.counter_bits) - 1)

    def counter_ticks(self, elapsed_s: float) -> int | None:
        """Counter value latched ``elapsed_s`` after the start, or None if it overflowed."""
        ticks = math.floor(elapsed_s * self.counter_hz)
        return ticks if 0 <= ticks < (1 << self.counter_bits) else None

    def distance_from_ticks(self, ticks: int) -> float:
        """Distance (m) for a latched count: d = c t / 2 with t = ticks / f."""
        return 0.5 * self.speed_of_sound * (ticks / self.counter_hz)

    def time_of_flight(self, distance_m: float) -> float:
        """Out-and-back travel time (s) to a reflector at ``distance_m``."""
        return 2.0 * distance_m / self.speed_of_sound


class SonarRanger:
    """One ultrasonic ranging module: fired by a trigger, pulls IRQ when its echo returns.

    Parameters
    ----------
    spec : SonarSpec
        Acoustic and timing constants.
    """

    __slots__ = ("_echo", "_spec", "burst_end", "t_trigger")

    def __init__(self, spec: SonarSpec):
        self._spec = spec
        self._echo: float | None = None
        self.t_trigger: float | None = None
        self.burst_end: float | None = None

    def trigger(self, t: float, distance_m: float | None) -> None:
        """Fire at time ``t`` (s) at a reflector ``distance_m`` away (None: no reflector)."""
        spec = self._spec
        self.t_trigger = t
        self.burst_end = t + spec.burst_s
        if distance_m is None:
            self._echo = None
            return
        if not (distance_m >= 0.0 and math.isfinite(distance_m)):
            raise ValueError(f"Expected `distance_m` to be finite and >= 0, got {distance_m!r}")
        tof = spec.time_of_flight(distance_m)
        self._echo = t + tof if tof >= spec.blanking_s else None

    @property
    def echo_time(self) -> float | None:
        """When the echo of the last trigger reaches the receiver (s), or None."""
        return self._echo

    def irq_asserted(self, t: float) -> bool:
        """Whether the module pulls IRQ at time ``t`` (s)."""
        e = self._echo
        return e is not None and e <= t < e + self._spec.echo_pulse_s

    def irq_rise_after(self, t0: float, t1: float) -> float | None:
        """The echo's IRQ edge if it falls in [t0, t1) (s)."""
        e = self._echo
        return e if e is not None and t0 <= e < t1 else None

    def irq_release_time(self, t: float) -> float:
        """Earliest time >= ``t`` (s) at which this module no longer pulls IRQ."""
        return self._echo + self._spec.echo_pulse_s if self.irq_asserted(t) else t


class HardwareCounter:
    """The CPU board's counter: started with the trigger, latched by the IRQ edge.

    Parameters
    ----------
    spec : SonarSpec
        Tick rate and width.
    """

    __slots__ = ("_spec", "_t0")

    def __init__(self, spec: SonarSpec):
        self._spec = spec
        self._t0: float | None = None

    def start(self, t: float) -> None:
        """Clear and start counting at time ``t`` (s)."""
        self._t0 = t

    def latch(self, t: float) -> int | None:
        """Count at the IRQ edge at time ``t`` (s); None if the counter overflowed first."""
        assert self._t0 is not None, "counter latched before it was started"
        return self._spec.counter_ticks(t - self._t0)

    @property
    def overflow_time(self) -> float:
        """Absolute time (s) at which the running count overflows."""
        assert self._t0 is not None, "counter not started"
        return self._t0 + self._spec.overflow_s
