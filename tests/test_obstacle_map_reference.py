"""The obstacle map against a plain reference of its model, on seeded random readings.

The reference (:class:`PlainMap`) is the module docstring's model written one reading and
one point at a time with Python floats, the same sums in the same order, so the map (which
culls, caches and vectorises) must agree with it exactly: the same points in the same
order, the same times, confidences, weights, uncertainties and sources, and the same station
hits, from :meth:`ObstacleMap.station_hits` and from a :class:`StationWatch` asked every
cycle. The scenes move the sensors a little each cycle (so remembered clearances and
candidates are reused) and now and then jump them (so they are not), over small maps
(every pair tested at once, one-by-one paths) and larger ones (slabs, arrays of candidates).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.obstacle_map import ObstacleMap, ObstacleMapConfig, StationWatch
from planner.sensors import SensorArray, SensorSpec


class PlainMap:
    """The map's model, one reading and one point at a time (the module docstring)."""

    def __init__(self, sensors: SensorArray, cfg: ObstacleMapConfig):
        self.sensors, self.cfg = sensors, cfg
        self.points: list[dict] = []  # oldest first
        self.last: dict[tuple[int, int], int] = {}  # (row, arc index) -> id of its last point
        self.next_id = 0
        n = cfg.arc_points
        self.frac = np.linspace(-1.0, 1.0, n) if n > 1 else np.zeros(1)

    def update(self, t, rows, pos, ax, rng, det):
        cfg, s = self.cfg, self.sensors
        self.points = [p for p in self.points
                       if t - p["seen"] < cfg.decay_s and p["conf"] >= cfg.drop_below]  # fmt: skip
        # free sectors
        count = dict.fromkeys((p["id"] for p in self.points), 0)
        for k, row in enumerate(rows):
            px, py = float(pos[k][0]), float(pos[k][1])
            a_x, a_y = float(ax[k][0]), float(ax[k][1])
            if s.us[row]:
                r, eps = float(rng[k]), float(s.accuracy[row])
                if math.isinf(r):
                    free = float(s.max_range[row])
                elif r <= float(s.min_range[row]):
                    free = 0.0
                else:
                    free = r * (1.0 - cfg.range_margin * eps)
            else:
                free = 0.0 if det[k] else float(s.max_range[row])
            if free <= 0.0:
                continue
            cos_a = float(s.cos_a[row])
            for p in self.points:
                dx, dy = p["x"] - px, p["y"] - py
                rho2 = dx * dx + dy * dy
                if rho2 < free * free and dx * a_x + dy * a_y >= cos_a * math.sqrt(rho2) - 1e-12:
                    count[p["id"]] += 1
        for p in self.points:
            if count[p["id"]]:
                p["conf"] *= cfg.clear_factor ** count[p["id"]]
        self.points = [p for p in self.points if p["conf"] >= cfg.drop_below]
        # new evidence: the IR detections, then the echo arcs
        new = []
        for k, row in enumerate(rows):
            if not s.us[row] and det[k]:
                depth = cfg.ir_depth * float(s.max_range[row])
                half = s.specs[row].half_angle
                sigma = float(s.max_range[row] * np.hypot(max(cfg.ir_depth, 1.0 - cfg.ir_depth),
                                                          np.tan(half)))  # fmt: skip
                q = (float(pos[k][0]) + depth * float(ax[k][0]),
                     float(pos[k][1]) + depth * float(ax[k][1]))  # fmt: skip
                new.append((row, 0, q, sigma, cfg.merge_radius))
        for k, row in enumerate(rows):
            if s.us[row] and math.isfinite(rng[k]):
                dist = max(float(rng[k]), float(s.min_range[row]))
                eps, half = float(s.accuracy[row]), s.specs[row].half_angle
                n = cfg.arc_points
                gap = 0.5 * (2.0 * half / (n - 1) if n > 1 else 2.0 * half)
                sigma = dist * float(np.hypot(eps, gap))
                merge = max(cfg.merge_radius, cfg.range_margin * eps * dist)
                a_x, a_y = float(ax[k][0]), float(ax[k][1])
                for j in range(n):
                    phi = half * self.frac[j]
                    c, sn = float(np.cos(phi)), float(np.sin(phi))
                    e_x, e_y = c * a_x + sn * -a_y, c * a_y + sn * a_x
                    q = (float(pos[k][0]) + dist * e_x, float(pos[k][1]) + dist * e_y)
                    new.append((row, j, q, sigma, merge))
        by_id = {p["id"]: p for p in self.points}
        for row, j, (x, y), sigma, merge in new:
            old = by_id.get(self.last.get((row, j)))
            if old is not None and np.hypot(old["x"] - x, old["y"] - y) <= merge:
                old["seen"], old["conf"] = t, 1.0
                continue
            self.last[(row, j)] = self.next_id
            self.points.append({"id": self.next_id, "x": x, "y": y, "seen": t, "conf": 1.0,
                                "sigma": sigma, "src": row})  # fmt: skip
            self.next_id += 1
        if len(self.points) > cfg.max_points:  # lowest weight first, then the older
            order = sorted(
                range(len(self.points)),
                key=lambda i: (self.weight(self.points[i], t), self.points[i]["seen"]),
            )
            drop = set(order[: len(self.points) - cfg.max_points])
            self.points = [p for i, p in enumerate(self.points) if i not in drop]

    def weight(self, p, t):
        return p["conf"] * max(0.0, 1.0 - (t - p["seen"]) / self.cfg.decay_s)

    def hits(self, pos, ax, reach, half):
        out = []
        for (px, py), (a_x, a_y), ell, h in zip(pos.tolist(), ax.tolist(), reach, half,
                                                strict=True):  # fmt: skip
            hit = False
            for p in self.points:
                dx, dy = p["x"] - px, p["y"] - py
                along = dx * a_x + dy * a_y
                across = dy * a_x - dx * a_y
                hit = hit or (0.0 <= along <= ell and abs(across) <= h)
            out.append(hit)
        return np.array(out, dtype=bool)


def arm_layout(n_ir: int, n_us: int, length: float) -> SensorArray:
    """IR on both sides and sonars along an arm of this length (m)."""
    specs = [SensorSpec.infrared(i, length * (i // 2 + 0.5) / (n_ir // 2 + 1), 1 - 2 * (i % 2))
             for i in range(n_ir)]  # fmt: skip
    specs += [SensorSpec.ultrasonic(n_ir + i, length * (i + 0.5) / n_us, 1 - 2 * (i % 2))
              for i in range(n_us)]  # fmt: skip
    return SensorArray(tuple(specs))


def scene(rng: np.random.Generator, sensors: SensorArray, cycles: int, length: float):
    """Readings for ``cycles`` fast cycles: the sensors on both sides of a slowly bending arm
    along y, drifting a few mm per cycle, now and then jumping; IR detections and echoes
    that persist for a while (so points are refreshed, cleared and aged)."""
    k = len(sensors)
    side = np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
    s = np.asarray(sensors.s)
    base = np.stack([0.15 * side, s], axis=1)
    angle = np.where(side > 0, 0.0, math.pi) + rng.normal(0.0, 0.05, k)
    detect = rng.random(k) < 0.15
    echo = rng.uniform(0.1, 1.5, k)
    t = 0.0
    for _ in range(cycles):
        t += float(rng.choice([0.002, 0.002, 0.05, 0.4]))
        if rng.random() < 0.1:  # a jump: caches must not be trusted
            base = base + rng.normal(0.0, 0.05, base.shape)
        base = base + rng.normal(0.0, 0.002, base.shape)
        angle = angle + rng.normal(0.0, 0.01, k)
        flip = rng.random(k) < 0.05
        detect = np.where(flip, ~detect, detect)
        echo = np.clip(echo + rng.normal(0.0, 0.01, k), 0.0, 3.0)
        rows = np.flatnonzero(rng.random(k) < 0.7)
        axes = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        ranges = np.where(rng.random(k) < 0.2, np.inf, echo)  # some no-echo, some blind
        ranges = np.where(sensors.us, ranges, np.nan)
        yield t, rows, base[rows], axes[rows], ranges[rows], detect[rows], base, axes


def assert_same(m: ObstacleMap, ref: PlainMap, t: float) -> None:
    pts = ref.points
    assert len(m) == len(pts)
    np.testing.assert_array_equal(
        m.points(), np.array([(p["x"], p["y"]) for p in pts]).reshape(-1, 2)
    )
    np.testing.assert_array_equal(m.ages(), np.array([t - p["seen"] for p in pts]))
    np.testing.assert_array_equal(m.confidences(), np.array([p["conf"] for p in pts]))
    np.testing.assert_array_equal(m.weights(), np.array([ref.weight(p, t) for p in pts]))
    np.testing.assert_array_equal(m.uncertainties(), np.array([p["sigma"] for p in pts]))
    np.testing.assert_array_equal(m.sources(), np.array([p["src"] for p in pts], dtype=int))


@pytest.mark.parametrize(
    ("seed", "n_ir", "n_us", "max_points", "cycles"),
    [(1, 20, 11, 200, 120), (2, 20, 11, 40, 120), (3, 120, 6, 300, 50), (4, 160, 0, 1000, 40)],
)
def test_the_map_and_a_station_watch_agree_exactly_with_the_plain_model(
    seed, n_ir, n_us, max_points, cycles
):
    length = 4.88
    sensors = arm_layout(n_ir, n_us, length)
    cfg = ObstacleMapConfig(max_points=max_points)
    m, ref = ObstacleMap(sensors, cfg), PlainMap(sensors, cfg)
    ir = np.flatnonzero(~sensors.us)
    reach = sensors.max_range[ir]
    half = np.full(ir.size, 0.5 * length / (n_ir // 2 + 1))
    watch = StationWatch(m, reach, half)
    rng = np.random.default_rng(seed)
    hit_cycles = 0
    for t, rows, pos, ax, ranges, det, all_pos, all_ax in scene(rng, sensors, cycles, length):
        m.update(t, rows, pos, ax, ranges, det)
        ref.update(t, rows, pos, ax, ranges, det)
        assert_same(m, ref, t)
        expected = ref.hits(all_pos[ir], all_ax[ir], reach, half)
        np.testing.assert_array_equal(
            m.station_hits(all_pos[ir], all_ax[ir], reach, half), expected
        )
        np.testing.assert_array_equal(watch.hits(all_pos[ir], all_ax[ir]), expected)
        hit_cycles += bool(expected.any())
    assert len(m) > 0 and hit_cycles > 0  # the scenes did put points in the stations' strips


def test_a_station_watch_follows_points_added_and_dropped_between_its_queries():
    sensors = SensorArray((SensorSpec.infrared(0, 0.0, 1), SensorSpec.infrared(1, 1.0, 1)))
    m = ObstacleMap(sensors, ObstacleMapConfig(decay_s=1.0, clear_factor=0.0))
    stations = np.array([[0.0, 0.0], [0.0, 1.0]])
    axes = np.array([[1.0, 0.0], [1.0, 0.0]])
    watch = StationWatch(m, [0.1, 0.1], [0.05, 0.05])
    none = np.zeros(0, dtype=bool)
    assert watch.hits(stations, axes).tolist() == [False, False]
    # sensor 1, looking at station 0's strip from the side, detects: a point 5 cm in front
    m.update(0.0, [1], [[0.05, -0.0508]], [[0.0, 1.0]], [math.nan], np.array([True]))
    assert watch.hits(stations, axes).tolist() == [True, False]
    # it sees the place free again: the point goes, the station is released
    m.update(0.1, [1], [[0.05, -0.0508]], [[0.0, 1.0]], [math.nan], np.array([False]))
    assert len(m) == 0 and watch.hits(stations, axes).tolist() == [False, False]
    # a point in front of station 1 ages out while the station stands still
    m.update(0.2, [1], [[0.0, 1.0]], [[1.0, 0.0]], [math.nan], np.array([True]))
    assert watch.hits(stations, axes).tolist() == [False, True]
    m.update(1.2, [], np.zeros((0, 2)), np.zeros((0, 2)), [], none)
    assert watch.hits(stations, axes).tolist() == [False, False]


def test_a_station_watch_refuses_bad_input():
    m = ObstacleMap(SensorArray((SensorSpec.infrared(0, 0.0, 1),)))
    with pytest.raises(ValueError, match="`obstacle_map` to be an ObstacleMap"):
        StationWatch("map", [0.1], [0.1])
    with pytest.raises(ValueError, match=r"`half_length` to have shape \(1,\)"):
        StationWatch(m, [0.1], [0.1, 0.2])
    with pytest.raises(ValueError, match=">= 0 m"):
        StationWatch(m, [-0.1], [0.1])
    watch = StationWatch(m, [0.1], [0.1])
    with pytest.raises(ValueError, match=r"`positions` to have shape \(1, 2\)"):
        watch.hits([[0.0, 0.0], [1.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match="unit vectors"):
        watch.hits([[0.0, 0.0]], [[2.0, 0.0]])


def sliding_arm(rng: np.random.Generator, sensors: SensorArray, cycles: int):
    """Readings of an arm along y sliding back and forth by 0.5-2 mm per cycle over a few
    cm and slowly bending (every axis turning a little), with a random few IR sensors
    detecting for stretches of cycles (their points are left behind where the arm slid on,
    and the neighbours' cones sweep over them) and the sonars echoing off a wall."""
    k = len(sensors)
    side = np.where(np.arange(k) % 2 == 0, 1.0, -1.0)
    s = np.asarray(sensors.s)
    base = np.stack([0.15 * side, s], axis=1)
    detect = rng.random(k) < 0.1
    t, offset, step, bend = 0.0, 0.0, 1e-3, 0.0
    for _ in range(cycles):
        t += 0.002
        offset += step
        if abs(offset) > 0.03 or rng.random() < 0.02:  # turn back
            step = -np.sign(offset) * rng.uniform(0.5e-3, 2e-3)
        bend += rng.normal(0.0, 2e-4)
        angle = np.where(side > 0, 0.0, math.pi) + bend * s
        axes = np.stack([np.cos(angle), np.sin(angle)], axis=1)
        pos = base + np.array([0.0, offset]) + 0.001 * bend * s[:, None]
        flip = rng.random(k) < 0.02
        detect = np.where(flip, ~detect, detect)
        rows = np.flatnonzero(rng.random(k) < 0.9)
        ranges = np.where(sensors.us, 0.6 + 0.01 * rng.standard_normal(k), np.nan)
        yield t, rows, pos[rows], axes[rows], ranges[rows], detect[rows], pos, axes


@pytest.mark.parametrize(
    ("seed", "n_ir", "n_us", "max_points"), [(5, 300, 0, 1000), (6, 120, 11, 300)]
)
def test_the_map_agrees_exactly_with_the_plain_model_on_a_sliding_arm(seed, n_ir, n_us, max_points):
    length = 4.88
    sensors = arm_layout(n_ir, n_us, length)
    cfg = ObstacleMapConfig(max_points=max_points, decay_s=0.5)
    m, ref = ObstacleMap(sensors, cfg), PlainMap(sensors, cfg)
    ir = np.flatnonzero(~sensors.us)
    reach = sensors.max_range[ir]
    half = np.full(ir.size, 0.5 * length / (n_ir // 2 + 1))
    watch = StationWatch(m, reach, half)
    rng = np.random.default_rng(seed)
    cleared = 0
    for t, rows, pos, ax, ranges, det, all_pos, all_ax in sliding_arm(rng, sensors, 250):
        m.update(t, rows, pos, ax, ranges, det)
        before = sum(p["conf"] < 1.0 for p in ref.points)
        ref.update(t, rows, pos, ax, ranges, det)
        cleared += sum(p["conf"] < 1.0 for p in ref.points) > before
        assert_same(m, ref, t)
        expected = ref.hits(all_pos[ir], all_ax[ir], reach, half)
        np.testing.assert_array_equal(watch.hits(all_pos[ir], all_ax[ir]), expected)
    assert len(m) > 0.2 * max_points and cleared > 10  # points were left and swept over
