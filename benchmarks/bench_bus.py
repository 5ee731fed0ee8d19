"""Sensor-bus emulation and actuator servo cost: driver vs physics-only and naive baselines.

Run: ``python benchmarks/bench_bus.py`` (single-threaded BLAS, set below).

Measured (medians of repeated runs; fake physics with constant answers, so the figures are
the bus emulation's own cost):

- IR sweep: ``BusDriver.poll`` over one IR period (every binary sensor read once through
  the wires: address strobe, read, inverted read, checks, a ``Reading``), for 20 IR (the
  testbed's, on five modules) and 64 / 128 / 256 IR on one bus, and 300 IR on two buses
  (one bus addresses at most 256 sensors); and the block path (``poll_block`` with a
  physics answering a run of reads at once, as the controller polls). Baselines: (i)
  physics only: the same ``ir_detect`` calls and ``Reading`` construction without the
  bus, isolating the bus overhead; (ii) naive decoding: the same driver on a bus whose
  address strobe asks every module's comparator in turn instead of the decode table.
- Sonar ranging cycle: one trigger transaction, counter start, echo edge, latch, distance
  (``poll`` over one 16 ms slot of a sonar-only bus), against physics only.
- Actuator servo update for all 30 axes (``LeadScrewAxes.update`` by 1 ms: one sub-step),
  against the same update written as a per-axis Python loop.

Ratios are baseline time / measured time (> 1: the measured code is faster) or, for the
physics-only baseline, measured / baseline (the bus's cost factor over bare physics).
"""

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

from console.testbed.actuators import LeadScrewAxes
from console.testbed.bus import SensorBus
from console.testbed.driver import BusDriver, PollSchedule, Reading, ReadingStatus
from console.testbed.modules import BusConfig, InterfaceModule, ModuleConfig, SensorKind
from console.testbed.sonar import SonarSpec

IR_PERIOD = 1e-3  # s: every IR once per fast-loop tick (1 kHz)
SONAR_SLOT = 0.016  # s


class FakePhysics:
    """Constant answers: the cheapest physics, so timings are the bus's own."""

    def echo_distance(self, sensor_id, t):
        return 1.2

    def ir_detect(self, sensor_id, t):
        return sensor_id % 3 == 0


class FakeBlockPhysics(FakePhysics):
    """The same answers, also for a run of reads at once (the driver's block path)."""

    def ir_detect_many(self, sensor_ids, times):
        return sensor_ids % 3 == 0


class BroadcastBus(SensorBus):
    """Naive decoding: every module's comparator is asked on each address strobe."""

    def _decode(self, address):
        hit = None
        for device in self._chain:
            if device.present and device.decodes(address):
                hit = device
        return hit


def ir_config(n_ir, first_id=0):
    """``n_ir`` IR on modules of 8 (the board maximum), packed from address 0."""
    mods = []
    for k in range(math.ceil(n_ir / 8)):
        ids = tuple(range(first_id + 8 * k, first_id + min(8 * k + 8, n_ir)))
        mods.append(ModuleConfig(f"m{k}", 8 * k, infrared=ids))
    return BusConfig(tuple(mods))


def testbed_ir_config():
    """The testbed's 20 IR on its five bay boards (no sonars): 4 per board."""
    mods = [
        ModuleConfig(f"bay{2 * k + 1}", 4 * k, infrared=tuple(range(4 * k, 4 * k + 4)))
        for k in range(5)
    ]
    return BusConfig(tuple(mods))


def make_driver(config, bus_cls=SensorBus, schedule=None, physics=None):
    physics, sonar = physics or FakePhysics(), SonarSpec()
    bus = bus_cls()
    for m in config.modules:
        bus.attach(InterfaceModule(m, physics, sonar), drives_irq=bool(m.ultrasonic))
    return BusDriver(bus, config, schedule or PollSchedule(ir_period_s=IR_PERIOD), sonar)


def stepper(drivers, dt, block=False):
    """A callable that advances ``drivers`` by ``dt`` per call and polls them (``block``:
    ``poll_block``, the IR reads of the block path as arrays, as the controller polls)."""
    state = {"t": 0.0}

    def step():
        state["t"] += dt
        for d in drivers:
            d.poll_block(state["t"]) if block else d.poll(state["t"])

    return step


def physics_only(ids, dt, kind):
    """The same physics calls and Reading objects, with no bus in between."""
    physics, state = FakePhysics(), {"t": 0.0}

    def step():
        t = state["t"] = state["t"] + dt
        out = []
        for sid in ids:
            if kind is SensorKind.IR:
                hit = physics.ir_detect(sid, t)
                out.append(Reading(sid, kind, t, t, ReadingStatus.OK, None, hit))
            else:
                d = physics.echo_distance(sid, t)
                out.append(Reading(sid, kind, t + 2 * d / 343.0, t, ReadingStatus.OK, d))
        return out

    return step


def bench_ir():
    rows = []
    cases = [("20 (testbed)", [testbed_ir_config()])]
    cases += [(str(n), [ir_config(n)]) for n in (64, 128, 256)]
    cases.append(("300 (2 buses)", [ir_config(150), ir_config(150, first_id=150)]))
    for label, configs in cases:
        n = sum(len(c.channels) for c in configs)
        fast = median_time(stepper([make_driver(c) for c in configs], IR_PERIOD))
        naive = median_time(stepper([make_driver(c, BroadcastBus) for c in configs], IR_PERIOD))
        bare = median_time(physics_only(range(n), IR_PERIOD, SensorKind.IR))
        blocks = [make_driver(c, physics=FakeBlockPhysics()) for c in configs]
        assert all(d.reads_blocks for d in blocks)
        block = median_time(stepper(blocks, IR_PERIOD, block=True))
        rows.append(
            [
                label,
                format_time(fast),
                format_time(fast / n),
                format_time(bare),
                format_ratio(fast / bare),
                format_time(naive),
                format_ratio(naive / fast),
                format_time(block),
                format_ratio(fast / block),
            ]
        )
    print_table(
        [
            "IR sensors",
            "sweep",
            "per sensor",
            "physics only",
            "bus / physics",
            "naive decode",
            "naive / table",
            "block path",
            "one at a time / block",
        ],
        rows,
        title="IR sweep: every binary sensor read once (BusDriver.poll over 1 ms)",
    )


def bench_sonar():
    config = BusConfig((ModuleConfig("us", 0, ultrasonic=(20, 21)),))
    driver = make_driver(config, schedule=PollSchedule(sonar_interval_s=SONAR_SLOT))
    fast = median_time(stepper([driver], SONAR_SLOT))
    bare = median_time(physics_only([20], SONAR_SLOT, SensorKind.US))
    full = make_driver(BusConfig.testbed())  # 31 sensors: 16 IR sweeps + 1 sonar per 16 ms
    mixed = median_time(stepper([full], SONAR_SLOT))
    print_table(
        ["case", "median", "physics only", "bus / physics"],
        [
            [
                "one sonar ranging cycle",
                format_time(fast),
                format_time(bare),
                format_ratio(fast / bare),
            ],
            ["testbed, one 16 ms slot (1 sonar + 16 x 20 IR)", format_time(mixed), "", ""],
        ],
        title="Sonar ranging: trigger, counter, IRQ edge, distance",
    )


def servo_loop_baseline(spec, n):
    """The same servo sub-step as LeadScrewAxes, one axis at a time in Python."""
    rng = np.random.default_rng(0)
    x = [0.5] * n
    v, vc, r, vr = [0.0] * n, [0.0] * n, [0.5] * n, [0.0] * n
    target = [0.55] * n
    over = [0.0] * n
    lo, hi, lsb = float(spec.lower[0]), float(spec.upper[0]), float(spec.lsb[0])  # uniform
    full = (1 << spec.adc_bits) - 1
    alpha = -math.expm1(-1e-3 / spec.tau_s)

    def step(h=1e-3):
        noise = rng.standard_normal(n)
        dv = spec.a_max * h
        for i in range(n):
            e = target[i] - r[i]
            vd = math.copysign(min(spec.v_max, math.sqrt(2 * spec.a_max * abs(e))), e)
            vr[i] += min(max(vd - vr[i], -dv), dv)
            r[i] = min(max(r[i] + vr[i] * h, lo), hi)
            q = min(max(round((x[i] - lo) / lsb + spec.adc_noise_lsb * noise[i]), 0), full)
            xm = lo + q * lsb
            ef = r[i] - xm
            ef = 0.0 if abs(ef) <= spec.deadband_lsb * lsb else ef
            vcd = min(max(vr[i] + spec.kp * ef, -spec.v_max), spec.v_max)
            vc[i] += min(max(vcd - vc[i], -dv), dv)
            v[i] += (vc[i] - v[i]) * alpha
            x[i] = min(max(x[i] + v[i] * h, lo), hi)
            over[i] = over[i] + h if abs(r[i] - xm) > spec.stall_error_m else 0.0

    return step


def bench_actuators():
    axes = LeadScrewAxes()
    axes.command(axes.targets + 0.05)
    state = {"t": 0.0}

    def step():
        state["t"] += 1e-3
        axes.update(state["t"])

    fast = median_time(step)
    loop = median_time(servo_loop_baseline(axes.spec, axes.spec.n_axes))
    print_table(
        ["axes", "vectorised update", "per-axis loop", "loop / vectorised", "max rate"],
        [
            [
                axes.spec.n_axes,
                format_time(fast),
                format_time(loop),
                format_ratio(loop / fast),
                f"{1 / fast / 1e3:.0f} kHz",
            ]
        ],
        title="Actuator servo: one 1 ms sub-step of all axes",
    )


if __name__ == "__main__":
    bench_ir()
    bench_sonar()
    bench_actuators()
