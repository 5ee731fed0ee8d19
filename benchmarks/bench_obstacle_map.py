"""Obstacle map per fast cycle: the map update with a dense skin, and §5's fast cycle with the
map on vs off.

Run: ``python benchmarks/bench_obstacle_map.py [--baseline PATH] [--s5-seconds T]``.
Targets (issue #14): a map update ≤ 200 µs median with 300 sensors reading and 1,000 map
points; with the paper's layout, §5's fast cycle with the map on at most 1.2x the cycle
with it off (the code before the map), medians in the same run.

1. The update. A straight 4.88 m arm along y with a skin of k IR sensors (k/2 per side,
   evenly spaced, on the surface 0.15 m out, 7.5° half-angle, 0.1016 m threshold). The map
   is filled to its bound by earlier cycles in which every sensor detected from 0.10, 0.14,
   0.18 m, ... farther out (so the points lie 0.15 m or more in front of the sensors, out of
   their reach). Each timed cycle has all k sensors reading: a few detect (their points
   refresh), the rest are silent (their free cones are tested against the map). "static":
   the arm stands still, so every call does the same work; "sliding": it slides 1 mm per
   cycle along its length, back and forth over 4 cm, so the sensors' remembered clearances
   and candidates run out and are measured again now and then (a timed run is one
   back-and-forth, 80 calls, so its mean includes those). Timed: ``update`` (checked) and
   ``_update`` (what the fast loop calls), against the same model written as a loop over
   the sensors (numpy over the points for each sensor) and, with ``--baseline PATH``, the
   map of another checkout (its ``planner/obstacle_map.py``, e.g. the code before this
   one). Each on its own map fed the same cycles; all give the same map (checked after
   timing).
2. §5's fast cycle. The §5 scenario (paper layout) runs on the virtual clock in two
   controllers at once, the map on and off (and, with ``--baseline``, on with the
   baseline's map), advanced in turns of 0.1 s in a random order; every fast tick from
   2 s to T (default 16 s: both obstacles come, the first reaches the arm) is timed with
   the thread CPU clock. Besides the median fast cycle, the map's share: the obstacle memory
   step (update and station strips) and the frame's snapshot table (its parts; the table is
   built when a snapshot reads the frame).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import argparse
import importlib.util
import math
import random
import statistics
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

import planner.obstacle_map as current
from planner.obstacle_map import ObstacleMap
from planner.sensors import SensorArray, SensorSpec

L = 4.88
SURFACE = 0.15
ROOT = Path(__file__).resolve().parent.parent
UPDATE_TARGET = 200e-6
CYCLE_TARGET = 1.2


def load_map_module(checkout: str):
    """The ``planner/obstacle_map.py`` of another checkout, as a module of its own."""
    path = Path(checkout) / "planner" / "obstacle_map.py"
    spec = importlib.util.spec_from_file_location("baseline_obstacle_map", path)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module
    spec.loader.exec_module(module)
    return module


def skin(k: int) -> tuple[SensorArray, np.ndarray, np.ndarray]:
    """k IR sensors (k/2 per side) on a straight arm along y: the array, positions, axes."""
    per_side = k // 2
    s = np.linspace(0.0, L, per_side + 2)[1:-1]
    specs, pos, ax = [], [], []
    for side in (1, -1):
        for si in s:
            specs.append(SensorSpec.infrared(len(specs), float(si), side))
            pos.append((side * SURFACE, si))
            ax.append((float(side), 0.0))
    return SensorArray(tuple(specs)), np.array(pos), np.array(ax)


def filled_map(module, sensors, pos, ax, n_points: int):
    m = module.ObstacleMap(sensors, module.ObstacleMapConfig(max_points=n_points, decay_s=60.0))
    rows = np.arange(len(sensors))
    det = np.ones(rows.size, dtype=bool)
    j = 0
    while len(m) < n_points:  # every sensor detects, 0.10 m farther out, then 0.14 m, ...
        shift = 0.10 + 0.04 * j
        m.update(float(j), rows, pos + shift * ax, ax, np.full(rows.size, np.nan), det)
        j += 1
    return m


class LoopMap:
    """The map's update written as a loop over the sensors (the plain baseline)."""

    def __init__(self, m: ObstacleMap):
        self.sensors, self.cfg = m.sensors, m.config
        self.xy, self.seen, self.conf = m._xy.copy(), m._seen.copy(), m._conf.copy()
        self.sigma, self.src, self.id = m._sigma.copy(), m._src.copy(), m._id.copy()
        self.slot = {(int(k), int(j)): int(m._id[i])
                     for (k, j), i in np.ndenumerate(m._slot) if i >= 0}  # fmt: skip
        self.next_id = m._next_id

    def update(self, t, rows, pos, ax, det):
        cfg, sensors = self.cfg, self.sensors
        alive = (t - self.seen < cfg.decay_s) & (self.conf >= cfg.drop_below)
        self._keep(alive)
        for k, row in enumerate(rows):  # free cones of the silent sensors
            if det[k]:
                continue
            f = sensors.max_range[row]
            d = self.xy - pos[k]
            rho = np.hypot(d[:, 0], d[:, 1])
            along = d @ ax[k]
            inside = (rho < f) & (along >= sensors.cos_a[row] * rho - 1e-12)
            self.conf[inside] *= cfg.clear_factor
        self._keep(self.conf >= cfg.drop_below)
        for k, row in enumerate(rows):  # detections: refresh the sensor's point or add one
            if not det[k]:
                continue
            q = pos[k] + cfg.ir_depth * sensors.max_range[row] * ax[k]
            last = self.slot.get((int(row), 0))
            where = np.flatnonzero(self.id == last) if last is not None else []
            if len(where) and math.dist(self.xy[where[0]], q) <= cfg.merge_radius:
                i = where[0]
                self.seen[i], self.conf[i] = t, 1.0
            else:
                self.slot[(int(row), 0)] = self.next_id
                self.xy = np.vstack([self.xy, q])
                self.seen = np.append(self.seen, t)
                self.conf = np.append(self.conf, 1.0)
                self.sigma = np.append(self.sigma, 0.0)
                self.src = np.append(self.src, row)
                self.id = np.append(self.id, self.next_id)
                self.next_id += 1
        if self.id.size > cfg.max_points:
            w = self.conf * np.maximum(0.0, 1.0 - (t - self.seen) / cfg.decay_s)
            keep = np.zeros(self.id.size, dtype=bool)
            keep[np.lexsort((self.seen, w))[-cfg.max_points :]] = True
            self._keep(keep)

    def _keep(self, mask):
        self.xy, self.seen, self.conf = self.xy[mask], self.seen[mask], self.conf[mask]
        self.sigma, self.src, self.id = self.sigma[mask], self.src[mask], self.id[mask]


class Cycles:
    """The readings of successive fast cycles at one time: every sensor, a few detecting;
    the arm still or sliding along y by 1 mm per cycle over 4 cm, back and forth."""

    def __init__(self, pos, ax, n_detect: int, sliding: bool, t0: float):
        k = pos.shape[0]
        self.pos, self.ax, self.sliding, self.t = pos, ax, sliding, t0
        self.rows = np.arange(k)
        self.det = np.zeros(k, dtype=bool)
        self.det[np.linspace(0, k - 1, n_detect).astype(int)] = True
        self.ranges = np.full(k, np.nan)
        self.n = 0

    def next(self):
        self.n += 1  # the same time: no point ages, every call does the same kind of work
        pos = self.pos
        if self.sliding:
            phase = self.n % 80  # 40 mm out, 40 mm back
            pos = pos + np.array([0.0, 1e-3 * (phase if phase <= 40 else 80 - phase)])
        return self.t, self.rows, pos, self.ax, self.ranges, self.det


PERIOD = 80
"""Calls per timed run: one back-and-forth of the sliding arm (40 mm out, 40 mm back)."""


def update_case(k: int, n_points: int, n_detect: int, sliding: bool, base) -> dict:
    """Medians (s) of one cycle's update: checked, unchecked, the loop, the baseline's.

    Each is timed on a map of its own, filled alike and fed the same cycles, ``PERIOD``
    calls per run: with the arm sliding, the map goes on changing (the points the detecting
    sensors leave pile up where no cone clears them, and nothing ages), so every variant is
    timed over the same sequence of maps, whatever its speed. They agree at the end.
    """
    sensors, pos, ax = skin(k)

    def fresh(module):
        m = filled_map(module, sensors, pos, ax, n_points)
        return m, Cycles(pos, ax, n_detect, sliding, m.t + 1.0)

    maps = {"update": fresh(current), "_update": fresh(current)}
    loop_map, loop_cyc = fresh(current)
    loop = LoopMap(loop_map)
    if base is not None:
        maps["baseline"] = fresh(base)
    calls = {
        "update": lambda m, c: m.update(*c.next()),
        "_update": lambda m, c: m._update(*c.next()),
        "baseline": lambda m, c: m.update(*c.next()),
    }
    out = {}
    for name, (m, cyc) in maps.items():
        out[name] = median_time(lambda m=m, cyc=cyc, f=calls[name]: f(m, cyc), number=PERIOD)

    def loop_update():
        t, rows, p, a, _, det = loop_cyc.next()
        loop.update(t, rows, p, a, det)

    out["loop"] = median_time(loop_update, repeat=3, number=PERIOD)
    m = maps["update"][0]
    for other, _ in maps.values():  # the same cycles: the same map
        assert np.array_equal(m.points(), other.points())
        assert np.array_equal(m.weights(), other.weights())
    assert len(m) == n_points
    n_loop = loop_cyc.n  # the loop ran fewer cycles: compare it at its own count
    check, check_cyc = fresh(current)
    for _ in range(n_loop):
        check._update(*check_cyc.next())
    assert np.array_equal(check.points(), loop.xy)
    return out


def bench_update(base) -> float:
    rows_out, target = [], math.nan
    cases = ((300, 1000, 15, False), (300, 1000, 15, True), (300, 200, 15, False),
             (32, 1000, 2, False))  # fmt: skip
    for k, n_points, n_detect, sliding in cases:
        r = update_case(k, n_points, n_detect, sliding, base)
        row = [k, n_points, n_detect, "sliding" if sliding else "static",
               format_time(r["update"]), format_time(r["_update"]), format_time(r["loop"]),
               format_ratio(r["loop"] / r["update"])]  # fmt: skip
        if base is not None:
            row += [format_time(r["baseline"]), format_ratio(r["baseline"] / r["update"])]
        rows_out.append(row)
        if (k, n_points) == (300, 1000):
            target = r["_update"] if math.isnan(target) else max(target, r["_update"])
    headers = ["sensors", "map points", "detecting", "arm", "update (median)",
               "_update (fast loop)", "per-sensor loop", "loop / update"]  # fmt: skip
    if base is not None:
        headers += ["baseline update", "baseline / update"]
    print_table(
        headers, rows_out, title="Obstacle map update, one fast cycle (every sensor reading)"
    )
    verdict = "meets" if target <= UPDATE_TARGET else "MISSES"
    print(
        f"  300 sensors, 1000 points (static and sliding, the fast loop's call): "
        f"{format_time(target)} -> {verdict} the {format_time(UPDATE_TARGET)} target"
    )
    return target


# -- §5's fast cycle, the map on vs off ------------------------------------------------------


def _section5(map_on: bool, base=None):
    """A live service running §5 on the virtual clock, its fast ticks and map parts timed."""
    from console.headless.scenario import parse_scenario
    from console.headless.scenario_build import controller_config
    from console.runtime.clock import VirtualClock
    from console.runtime.live import LiveService

    path = ROOT / "console" / "scenarios" / "section5.toml"
    config = controller_config(parse_scenario(path.read_text(), str(path)))
    svc = LiveService(replace(config, obstacle_map=map_on), VirtualClock())
    ctl = svc.controller
    mem = ctl.memory
    if base is not None:  # the baseline's map, called as the memory called it
        cfg = base.ObstacleMapConfig(decay_s=config.obstacle_map_decay_s)
        old = base.ObstacleMap(config.sensors, cfg, mem.map.t)
        mem.map = old

        def old_step(t, polled, positions, axes, detected):
            rows, ranges, det = polled
            old._update(t, rows, positions[rows], axes[rows], ranges, det)
            if len(old) == 0:
                return detected
            ir = mem._ir_rows
            mem.station_hits = old._station_hits(positions[ir], axes[ir], mem._reach, mem._half)
            return detected | mem.station_hits

        mem.step = old_step
        if not hasattr(old, "table_parts"):  # a map from before the frames' lazy table

            def table_parts():  # what that map's table was made of, copied
                return (old._t, old.config.decay_s, old._xy, old._seen.copy(), old._conf.copy())

            old.table_parts = table_parts
    rec = {"fast": [], "memory": [], "table": []}
    timing = {"on": False}

    def timed(obj, attr, key):
        fn = getattr(obj, attr)

        def run(*a, **k):
            t0 = time.thread_time()
            try:
                return fn(*a, **k)
            finally:
                if timing["on"]:
                    rec[key].append(time.thread_time() - t0)

        setattr(obj, attr, run)

    timed(ctl, "_fast", "fast")  # the scheduler holds fast_tick, which calls _fast
    timed(mem, "step", "memory")
    timed(mem.map, "table_parts", "table")  # the frame's map table (built when read)
    return svc, rec, timing


def bench_section5(t_end: float, base) -> float:
    runs = {"map off": _section5(False), "map on": _section5(True)}
    if base is not None:
        runs["map on, baseline map"] = _section5(True, base)
    order, t = list(runs.items()), 0.0
    rnd = random.Random(5)
    while t < t_end - 1e-9:
        t = min(t + 0.1, t_end)
        rnd.shuffle(order)
        for _, (svc, _, timing) in order:
            timing["on"] = t > 2.0
            svc.scheduler.run_until(t)
    med = {name: {k: statistics.median(v) if v else 0.0 for k, v in rec.items()}
           for name, (_, rec, _) in runs.items()}  # fmt: skip
    off = med["map off"]["fast"]
    rows = [
        [name, len(runs[name][1]["fast"]), format_time(r["fast"]),
         format_ratio(r["fast"] / off), format_time(r["memory"]), format_time(r["table"])]
        for name, r in med.items()
    ]  # fmt: skip
    print_table(["§5 controller", "fast cycles", "fast cycle (median)", "/ map off",
                 "obstacle memory step", "snapshot table"], rows,
                title=f"§5 fast cycle (paper layout), thread CPU, ticks in 2-{t_end:g} s",
                )  # fmt: skip
    ratio = med["map on"]["fast"] / off
    verdict = "meets" if ratio <= CYCLE_TARGET else "MISSES"
    print(
        f"  map on / map off: {format_ratio(ratio)} -> {verdict} the "
        f"{format_ratio(CYCLE_TARGET)} target"
    )
    if base is not None:
        base_ratio = med["map on, baseline map"]["fast"] / off
        print(f"  baseline map on / map off: {format_ratio(base_ratio)}")
    return ratio


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", help="another checkout whose map to time as well")
    parser.add_argument("--s5-seconds", type=float, default=16.0,
                        help="simulated seconds of §5 (default 16)")  # fmt: skip
    args = parser.parse_args()
    base = load_map_module(args.baseline) if args.baseline else None
    bench_update(base)
    bench_section5(args.s5_seconds, base)


if __name__ == "__main__":
    main()
