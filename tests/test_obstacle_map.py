"""The obstacle map (planner.obstacle_map): cone geometry, free space, decay, the bound.

Reference values are closed forms: the arc of radius r within ±10° of the axis (§4.2's 20°
cone), the IR point at half the 4 in threshold, c = γ^m after m free readings,
w = 1 − age/τ, and the station rectangle.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner.obstacle_map import ObstacleMap, ObstacleMapConfig
from planner.sensors import IR_THRESHOLD, SensorArray, SensorSpec

US, IR = 0, 1
DEG = math.pi / 180.0


def layout() -> SensorArray:
    """Row 0: a sonar (10° half-angle, 0.1-2.5 m, 2 %); row 1: an IR (7.5°, 0.1016 m)."""
    return SensorArray((SensorSpec.ultrasonic(0, 0.0, 1), SensorSpec.infrared(1, 0.0, 1)))


def unit(deg: float) -> np.ndarray:
    return np.array([math.cos(deg * DEG), math.sin(deg * DEG)])


P = np.array([0.3, 1.2])
A = unit(30.0)


def echo(m: ObstacleMap, t: float, r: float, p=P, a=A) -> None:
    m.update(t, [US], [p], [a], [r], np.array([False]))


def ir(m: ObstacleMap, t: float, detected: bool, p=P, a=A) -> None:
    m.update(t, [IR], [p], [a], [math.nan], np.array([detected]))


def angle_off_axis(q: np.ndarray, p=P, a=A) -> np.ndarray:
    """Signed angle (rad) of q − p from the axis a, by atan2 (independent of the map)."""
    d = q - p
    return np.arctan2(a[0] * d[:, 1] - a[1] * d[:, 0], d @ a)


# -- what a reading puts in the map --------------------------------------------------------


def test_an_echo_puts_points_on_the_arc_of_its_range_within_the_cone():
    m = ObstacleMap(layout())
    echo(m, 0.0, 0.8)
    q = m.points()
    assert q.shape == (5, 2)
    np.testing.assert_allclose(np.hypot(*(q - P).T), 0.8, rtol=0, atol=1e-12)
    phi = angle_off_axis(q)
    assert np.all(np.abs(phi) <= 10.0 * DEG + 1e-12)
    np.testing.assert_allclose(np.sort(phi), np.linspace(-10, 10, 5) * DEG, atol=1e-12)
    assert np.all(m.sources() == US)
    np.testing.assert_allclose(m.weights(), 1.0)
    # σ = r √(ε² + (Δφ/2)²): 2 % range noise, half of the 5° spacing
    np.testing.assert_allclose(m.uncertainties(), 0.8 * math.hypot(0.02, 2.5 * DEG))


def test_an_ir_detection_is_one_point_on_the_axis_at_half_the_threshold():
    m = ObstacleMap(layout())
    ir(m, 0.0, True)
    np.testing.assert_allclose(m.points(), [P + 0.5 * IR_THRESHOLD * A], atol=1e-15)
    expected_sigma = IR_THRESHOLD * math.hypot(0.5, math.tan(7.5 * DEG))
    np.testing.assert_allclose(m.uncertainties(), [expected_sigma])


def test_a_blind_zone_echo_puts_the_arc_at_the_near_limit_and_frees_nothing():
    m = ObstacleMap(layout())
    ir(m, 0.0, True, p=P + 0.05 * A)  # a point 0.1 m in front of the sonar
    echo(m, 0.1, 0.10)  # the blind zone reports min_range = 0.10 m
    q = m.points()
    assert q.shape == (6, 2)
    np.testing.assert_allclose(m.confidences(), 1.0)  # the IR point was not cleared
    np.testing.assert_allclose(np.hypot(*(q[m.sources() == US] - P).T), 0.10, atol=1e-12)


def test_a_silent_sensor_and_an_empty_layout_step_add_nothing():
    m = ObstacleMap(layout())
    ir(m, 0.0, False)
    echo(m, 0.1, math.inf)
    m.update(0.2, [], np.zeros((0, 2)), np.zeros((0, 2)), [], np.zeros(0, dtype=bool))
    assert len(m) == 0 and m.points().shape == (0, 2) and m.table().shape == (0, 3)


# -- free space ----------------------------------------------------------------------------


def test_no_echo_clears_the_arc_by_half_per_reading_until_below_the_drop_level():
    m = ObstacleMap(layout())  # γ = 0.5, c_min = 0.05
    echo(m, 0.0, 0.8)
    for k in range(1, 5):
        echo(m, 0.01 * k, math.inf)
        np.testing.assert_allclose(m.confidences(), 0.5**k)  # γ^m
    echo(m, 0.05, math.inf)  # 0.5^5 = 0.031 < 0.05
    assert len(m) == 0


def test_a_farther_echo_clears_the_nearer_arc_and_a_nearer_echo_keeps_it():
    m = ObstacleMap(layout(), ObstacleMapConfig(clear_factor=0.0))
    echo(m, 0.0, 0.8)
    echo(m, 0.1, 1.2)  # free closer than 1.2 (1 − 3·0.02) = 1.128 m > 0.8 m
    np.testing.assert_allclose(np.hypot(*(m.points() - P).T), 1.2, atol=1e-12)
    echo(m, 0.2, 0.6)  # free closer than 0.564 m only: the arc at 1.2 m stays
    ranges = np.sort(np.hypot(*(m.points() - P).T))
    np.testing.assert_allclose(ranges, [0.6] * 5 + [1.2] * 5, atol=1e-12)


def test_an_echo_within_its_noise_refreshes_the_arc_instead_of_adding_one():
    m = ObstacleMap(layout(), ObstacleMapConfig(decay_s=1.0))
    echo(m, 0.0, 0.8)
    echo(m, 0.5, 0.8 * 1.02)  # one sigma farther: merged (ρ_m = 3 ε r = 0.049 m)
    assert len(m) == 5
    np.testing.assert_allclose(np.hypot(*(m.points() - P).T), 0.8, atol=1e-12)  # kept
    np.testing.assert_allclose(m.ages(), 0.0)  # refreshed
    np.testing.assert_allclose(m.weights(), 1.0)


def test_a_silent_ir_clears_its_own_detection_but_not_a_point_beside_its_cone():
    m = ObstacleMap(layout(), ObstacleMapConfig(clear_factor=0.0))
    ir(m, 0.0, True)
    beside = P + np.array([-A[1], A[0]]) * 0.05  # 5 cm to the side: outside the 7.5° cone
    ir(m, 0.0, True, p=beside)
    assert len(m) == 2
    ir(m, 0.1, False)  # the sensor at P, silent
    np.testing.assert_allclose(m.points(), [beside + 0.5 * IR_THRESHOLD * A], atol=1e-15)


def test_a_positive_reading_wins_over_a_free_one_in_the_same_update():
    m = ObstacleMap(layout(), ObstacleMapConfig(clear_factor=0.0))
    # the IR sees something 5 cm in front; the sonar, co-located, hears no echo
    m.update(0.0, [US, IR], [P, P], [A, A], [math.inf, math.nan], np.array([False, True]))
    assert len(m) == 1


# -- age -----------------------------------------------------------------------------------


def test_weight_decays_linearly_and_the_point_goes_at_the_decay_time():
    m = ObstacleMap(layout(), ObstacleMapConfig(decay_s=2.0))
    ir(m, 1.0, True)
    far = P + 10.0 * A  # an empty step elsewhere advances the time only
    for t, w in ((1.5, 0.75), (2.0, 0.5), (2.9, 0.05)):
        m.update(t, [], np.zeros((0, 2)), np.zeros((0, 2)), [], np.zeros(0, dtype=bool))
        np.testing.assert_allclose(m.weights(), [w], atol=1e-12)
        np.testing.assert_allclose(m.ages(), [t - 1.0])
    ir(m, 2.999, False, p=far)
    assert len(m) == 1
    ir(m, 3.0, False, p=far)  # age 2 s = τ
    assert len(m) == 0


def test_confident_points_filters_by_weight():
    m = ObstacleMap(layout(), ObstacleMapConfig(decay_s=1.0))
    ir(m, 0.0, True)
    ir(m, 0.5, True, p=P + 0.2 * A)  # a second point, 0.5 s younger
    assert m.confident_points(0.0).shape == (2, 2)
    np.testing.assert_allclose(m.confident_points(0.9), [P + (0.2 + 0.0508) * A])
    with pytest.raises(ValueError, match="`min_weight`"):
        m.confident_points(1.5)


# -- the size bound --------------------------------------------------------------------------


def _ir_row(k: int) -> SensorArray:
    return SensorArray(tuple(SensorSpec.infrared(i, 0.0, 1) for i in range(k)))


def test_the_bound_drops_the_oldest_first():
    m = ObstacleMap(_ir_row(1), ObstacleMapConfig(max_points=3, decay_s=10.0))
    for k in range(5):  # five detections 0.1 m apart: five points (no merge)
        m.update(float(k), [0], [[0.0, 0.1 * k]], [[1.0, 0.0]], [math.nan], np.array([True]))
        assert len(m) == min(k + 1, 3)
    np.testing.assert_allclose(m.points()[:, 1], [0.2, 0.3, 0.4])


def test_the_bound_drops_the_least_confident_first_among_equal_ages():
    sensors = _ir_row(3)
    m = ObstacleMap(sensors, ObstacleMapConfig(max_points=2, clear_factor=0.5))
    pos = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])
    ax = np.array([[1.0, 0.0]] * 3)
    m.update(0.0, [0, 1], pos[:2], ax[:2], [math.nan] * 2, np.array([True, True]))
    # sensor 2 looks back at sensor 1's point from across: one free reading halves it,
    # and sensor 0 sees a new point in the same update
    back = pos[1] + np.array([0.1016, 0.0])
    m.update(0.0, [2, 0], [back, pos[0] + [0.0, 0.2]], [[-1.0, 0.0], [1.0, 0.0]],
             [math.nan] * 2, np.array([False, True]))  # fmt: skip
    assert len(m) == 2
    np.testing.assert_allclose(m.confidences(), [1.0, 1.0])
    np.testing.assert_allclose(m.points()[:, 1], [0.0, 0.2])


# -- the station query ----------------------------------------------------------------------


def test_station_hits_is_the_rectangle_in_front_of_each_station():
    m = ObstacleMap(_ir_row(1), ObstacleMapConfig(max_points=10, merge_radius=0.0, decay_s=9.0))
    axis = np.array([[1.0, 0.0]])
    for y in (0.0, 1.0, 2.0, 3.0):  # four points along y = … at x = 0.05
        m.update(y, [0], [[0.05 - 0.0508, y]], axis, [math.nan], np.array([True]))
    stations = np.array([[0.0, 0.15], [0.0, 1.25], [0.07, 2.0], [-0.2, 3.0], [0.0, 5.0]])
    axes = np.tile(axis, (5, 1))
    hits = m.station_hits(stations, axes, np.full(5, 0.1), np.full(5, 0.2))
    # |Δy| 0.15 ≤ 0.2: hit; 0.25 > 0.2: no; behind (along −0.02): no; 0.25 > reach: no
    assert hits.tolist() == [True, False, False, False, False]
    back = m.station_hits(stations[3:4], -axes[:1], [0.3], [0.1])  # looking the other way
    assert back.tolist() == [False]
    assert m.station_hits(stations[3:4], axes[:1], [0.3], [0.1]).tolist() == [True]


# -- bad input -------------------------------------------------------------------------------


TWICE = {"rows": [0, 0], "positions": [P, P], "axes": [A, A], "ranges": [1.0, 1.0],
         "detected": np.array([False, False])}  # fmt: skip


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"rows": [[0]]}, "`rows`"),
        ({"rows": [0.5]}, "`rows`"),
        ({"rows": [2]}, r"`rows` in \[0, 2\)"),
        (TWICE, "at most once"),
        ({"positions": [[0.0, math.nan]]}, "`positions` to be finite"),
        ({"positions": [0.0, 1.0]}, r"`positions` to have shape \(1, 2\)"),
        ({"axes": [[2.0, 0.0]]}, "unit vectors"),
        ({"axes": [[math.inf, 0.0]]}, "`axes` to be finite"),
        ({"ranges": [math.nan]}, "ultrasonic rows to be >= 0 m or inf"),
        ({"ranges": [-0.1]}, "ultrasonic rows to be >= 0 m or inf"),
        ({"ranges": [1.0, 2.0]}, r"`ranges` to have shape \(1,\)"),
        ({"ranges": ["far"]}, "`ranges` to be numeric"),
        ({"detected": [1]}, "`detected` to be a bool array"),
        ({"t": math.nan}, "`t` to be finite"),
        ({"t": -1.0}, "`t` >= the last update's time"),
    ],
)
def test_bad_update_input_is_refused_with_what_was_expected(kwargs, match):
    m = ObstacleMap(layout())
    args = {"t": 0.0, "rows": [US], "positions": [P], "axes": [A], "ranges": [1.0],
            "detected": np.array([False])}  # fmt: skip
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        m.update(**args)
    assert len(m) == 0


@pytest.mark.parametrize(
    ("field", "value"),
    [("decay_s", 0.0), ("decay_s", math.inf), ("clear_factor", 1.0), ("clear_factor", -0.1),
     ("drop_below", 0.0), ("range_margin", math.nan), ("ir_depth", 1.5), ("merge_radius", -1.0),
     ("max_points", 0), ("arc_points", 2.5)],
)  # fmt: skip
def test_bad_config_is_refused_naming_the_field(field, value):
    with pytest.raises(ValueError, match=f"`{field}`"):
        ObstacleMapConfig(**{field: value})


def test_bad_constructor_and_station_input():
    with pytest.raises(ValueError, match="`sensors` to be a SensorArray"):
        ObstacleMap([SensorSpec.infrared(0, 0.0, 1)])
    with pytest.raises(ValueError, match="`config` to be an ObstacleMapConfig"):
        ObstacleMap(layout(), {"decay_s": 1.0})
    m = ObstacleMap(layout())
    with pytest.raises(ValueError, match=r"`reach` to have shape \(1,\)"):
        m.station_hits([P], [A], [0.1, 0.1], [0.1])
    with pytest.raises(ValueError, match=">= 0 m"):
        m.station_hits([P], [A], [-0.1], [0.1])
    with pytest.raises(ValueError, match="unit vectors"):
        m.station_hits([P], [2 * A], [0.1], [0.1])


# -- properties --------------------------------------------------------------------------------

_FIVE = SensorArray(
    tuple(SensorSpec.ultrasonic(i, 0.0, 1) for i in range(2))
    + tuple(SensorSpec.infrared(i, 0.0, 1) for i in range(2, 5))
)

reading = st.tuples(
    st.floats(-1.0, 1.0), st.floats(-1.0, 1.0),  # position
    st.floats(-math.pi, math.pi),  # axis angle
    st.one_of(st.just(math.inf), st.floats(0.0, 3.0)),  # US range
    st.booleans(),  # IR detected
)  # fmt: skip
cycle = st.lists(reading, min_size=5, max_size=5).flatmap(
    lambda rs: st.tuples(st.just(rs), st.sets(st.integers(0, 4), max_size=5))
)


def _in_cone(q, p, a, half_angle, radius, tol=1e-9) -> bool:
    d = q - p
    rho = math.hypot(*d)
    return rho <= radius + tol and (rho < tol or d @ a >= rho * math.cos(half_angle) - tol)


@given(st.lists(cycle, min_size=1, max_size=12), st.integers(1, 12))
def test_points_stay_in_the_cones_that_made_them_and_the_bound_holds(cycles, max_points):
    m = ObstacleMap(_FIVE, ObstacleMapConfig(max_points=max_points, merge_radius=0.05))
    cones: dict[int, list] = {k: [] for k in range(5)}  # every cone each sensor read with
    for step, (rs, chosen) in enumerate(cycles):
        rows = sorted(chosen)
        pos = np.array([[rs[k][0], rs[k][1]] for k in rows]).reshape(-1, 2)
        ax = np.array([[math.cos(rs[k][2]), math.sin(rs[k][2])] for k in rows]).reshape(-1, 2)
        rng = np.array([rs[k][3] if k < 2 else math.nan for k in rows])
        det = np.array([rs[k][4] for k in rows], dtype=bool)
        m.update(0.1 * step, rows, pos, ax, rng, det)
        for j, k in enumerate(rows):
            spec = _FIVE.specs[k]
            reach = spec.max_range if k >= 2 else max(rng[j], spec.min_range)
            cones[k].append((pos[j], ax[j], spec.half_angle, reach))
        assert len(m) <= max_points
        w = m.weights()
        assert np.all((w >= 0.0) & (w <= 1.0))
        for q, src in zip(m.points(), m.sources(), strict=True):
            assert any(_in_cone(q, *cone) for cone in cones[int(src)]), (q, src)
