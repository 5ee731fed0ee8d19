"""Obstacle map update per fast cycle: the vectorised map vs a plain per-sensor loop.

Run: ``python benchmarks/bench_obstacle_map.py``. Target (issue #14): a map update ≤ 200 µs
median with 300 sensors reading and 1,000 map points.

Scenario: a straight 4.88 m arm along y with a skin of 300 IR sensors (150 per side, evenly
spaced, on the surface 0.15 m out, 7.5° half-angle, 0.1016 m threshold). The map is filled to
its bound of 1,000 points by earlier cycles in which every sensor detected from 0.10, 0.14,
0.18 m, ... farther out (so the points lie 0.15 m or more in front of the sensors, out of
their reach). Each timed cycle has all 300 sensors reading: 15 detect (their points refresh), 285
are silent (their free cones are tested against the map). The map is in a steady state, so
every timed call does the same work.

The baseline is the same model written as a loop over the sensors (numpy over the points
for each sensor): the free-cone test, the clearing and the merge, as a first implementation
would do it. Both give the same map (checked before timing).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import math

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

from planner.obstacle_map import ObstacleMap, ObstacleMapConfig
from planner.sensors import SensorArray, SensorSpec

L = 4.88
SURFACE = 0.15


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


def filled_map(sensors, pos, ax, n_points: int) -> ObstacleMap:
    m = ObstacleMap(sensors, ObstacleMapConfig(max_points=n_points, decay_s=60.0))
    rows = np.arange(len(sensors))
    det = np.ones(rows.size, dtype=bool)
    j = 0
    while len(m) < n_points:  # every sensor detects, 0.10 m farther out, then 0.14 m, ...
        shift = 0.10 + 0.04 * j
        m.update(float(j), rows, pos + shift * ax, ax, np.full(rows.size, np.nan), det)
        j += 1
    return m


class LoopMap:
    """The map's update written as a loop over the sensors (the baseline)."""

    def __init__(self, m: ObstacleMap):
        self.sensors, self.cfg = m.sensors, m.config
        self.xy, self.seen, self.conf = m._xy.copy(), m._seen.copy(), m._conf.copy()
        self.sigma, self.src, self.id = m._sigma.copy(), m._src.copy(), m._id.copy()
        self.slot = {(int(k), int(j)): int(i) for (k, j), i in np.ndenumerate(m._slot) if i >= 0}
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
                self.xy[i], self.seen[i], self.conf[i] = q, t, 1.0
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


def case(k: int, n_points: int, n_detect: int) -> tuple[float, float]:
    """(map update, loop update) medians (s) for k sensors, n_points in the map."""
    sensors, pos, ax = skin(k)
    m = filled_map(sensors, pos, ax, n_points)
    base = LoopMap(m)
    rows = np.arange(k)
    det = np.zeros(k, dtype=bool)
    det[np.linspace(0, k - 1, n_detect).astype(int)] = True
    ranges = np.full(k, np.nan)
    t = m.t + 1.0
    m.update(t, rows, pos, ax, ranges, det)  # reach the steady state
    base.update(t, rows, pos, ax, det)
    assert np.array_equal(np.sort(m.points(), axis=0), np.sort(base.xy, axis=0))
    assert len(m) == n_points
    t_map = median_time(lambda: m.update(t, rows, pos, ax, ranges, det))
    t_loop = median_time(lambda: base.update(t, rows, pos, ax, det), repeat=7)
    assert len(m) == n_points and base.id.size == n_points
    return t_map, t_loop


def main() -> None:
    rows_out = []
    target = math.nan
    for k, n_points, n_detect in ((300, 1000, 15), (300, 200, 15), (32, 1000, 2)):
        t_map, t_loop = case(k, n_points, n_detect)
        rows_out.append([k, n_points, n_detect, format_time(t_map), format_time(t_loop),
                         format_ratio(t_loop / t_map)])  # fmt: skip
        if (k, n_points) == (300, 1000):
            target = t_map
    print_table(
        ["sensors", "map points", "detecting", "map update (median)", "per-sensor loop",
         "speed-up"],
        rows_out,
        title="Obstacle map update, one fast cycle (every sensor reading)",
    )  # fmt: skip
    verdict = "meets" if target <= 200e-6 else "MISSES"
    print(f"  300 sensors, 1000 points: {format_time(target)} -> {verdict} the 200 µs target")


if __name__ == "__main__":
    main()
