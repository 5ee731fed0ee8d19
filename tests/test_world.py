"""World model: obstacle validation, motion laws, signed distance and beam-cone queries.

Reference values are closed forms (hand-derived below) or brute force over densely
sampled obstacle boundaries with an independent inside test (matplotlib's Path).
"""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from matplotlib.path import Path

from planner.world import (
    Circle,
    ConvexPolygon,
    Linear,
    MovingObstacle,
    Periodic,
    PlacedWorld,
    Static,
    Wall,
    Waypoints,
    World,
    _cone_distance,
)

ALPHA = math.radians(10.0)
UP = (0.0, 1.0)
ORIGIN = (0.0, 0.0)


def ray_dir(angle):
    """Unit direction at ``angle`` clockwise from +y (the paper's θ convention)."""
    return np.array([math.sin(angle), math.cos(angle)])


# -- hand-computed cone cases -------------------------------------------------------------


def test_circle_on_axis():
    w = PlacedWorld.of(Circle("c", (0.0, 1.0), 0.2))
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.obstacle_id == "c"
    assert hit.distance == pytest.approx(0.8, abs=1e-12)
    np.testing.assert_allclose(hit.point, (0.0, 0.8), atol=1e-12)


def test_circle_centred_on_the_cone_edge():
    # Nearest point lies exactly on the boundary ray: kept (at distance D − r).
    c = 1.0 * ray_dir(ALPHA)
    hit = PlacedWorld.of(Circle("c", c, 0.1)).nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.distance == pytest.approx(0.9, abs=1e-12)
    np.testing.assert_allclose(hit.point, 0.9 * ray_dir(ALPHA), atol=1e-12)


@pytest.mark.parametrize("margin", [-0.01, 0.01])
def test_circle_just_inside_and_just_outside_the_cone(margin):
    # Centre at angle β off the axis, distance D: the disc reaches the boundary ray iff
    # D sin(β − α) < r; then the hit is the ray's entry t = D cos(β−α) − sqrt(r² − D² sin²).
    D, r = 1.0, 0.05
    beta = ALPHA + math.asin(r / D) + margin
    w = PlacedWorld.of(Circle("c", D * ray_dir(beta), r))
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    if margin > 0:
        assert hit is None
    else:
        gap = D * math.sin(beta - ALPHA)
        t = D * math.cos(beta - ALPHA) - math.sqrt(r * r - gap * gap)
        assert hit.distance == pytest.approx(t, abs=1e-12)
        np.testing.assert_allclose(hit.point, t * ray_dir(ALPHA), atol=1e-12)


def test_obstacle_behind_the_sensor_is_not_seen():
    w = PlacedWorld.of(
        Circle("c", (0.0, -1.0), 0.3), ConvexPolygon("p", [(-1, -2), (1, -2), (0, -1)])
    )
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5) is None
    # ... but the distance query sees it.
    assert w.distance(ORIGIN) == (pytest.approx(0.7), "c")


def test_beyond_range_then_just_within():
    w = PlacedWorld.of(Circle("c", (0.0, 3.0), 0.2))  # nearest point at 2.8 m
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5) is None
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.79) is None
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.81).distance == pytest.approx(2.8)
    # A long wall whose bounding circle reaches the sensor, but not within range in the cone.
    w = PlacedWorld.of(Wall("w", (-5.0, 2.6), (5.0, 2.6)))
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5) is None
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.65).distance == pytest.approx(2.6)


def test_polygon_vertex_inside_cone_with_nearest_face_outside():
    # Triangle with a vertex on the axis at (0, 1); its nearest point overall is on the
    # face y = 1 − x/2 at (0.4, 0.8) (26.6° off axis, outside the cone). Inside the cone the
    # minimiser is where that face crosses the right boundary ray x = y tan α:
    # x = tan α / (1 + tan α / 2), y = 1 − x / 2 — nearer than the vertex itself.
    tri = ConvexPolygon("tri", [(0.0, 1.0), (1.0, 0.5), (1.0, 1.5)])
    w = PlacedWorld.of(tri)
    ta = math.tan(ALPHA)
    x = ta / (1.0 + 0.5 * ta)
    y = 1.0 - 0.5 * x
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.distance == pytest.approx(math.hypot(x, y), abs=1e-12)
    assert hit.distance < 1.0  # the vertex inside the cone is not the answer
    np.testing.assert_allclose(hit.point, (x, y), atol=1e-12)
    d, oid = w.distance(ORIGIN)
    assert (d, oid) == (pytest.approx(math.hypot(0.4, 0.8)), "tri")
    assert d < hit.distance


def test_polygon_vertex_pointing_at_the_sensor():
    # The vertex is the unconstrained nearest point and lies on the axis.
    w = PlacedWorld.of(ConvexPolygon("p", [(0.0, 1.0), (0.5, 2.0), (-0.5, 2.0)]))
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.distance == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(hit.point, (0.0, 1.0), atol=1e-12)


def test_wall_crossing_the_cone():
    # Wall on y = 1 + x; its nearest point (−0.5, 0.5) is 45° off axis. In the cone the
    # minimiser is on the left ray x = −y tan α: y = 1 / (1 + tan α), d = 1/(cos α + sin α).
    w = PlacedWorld.of(Wall("w", (-1.0, 0.0), (1.0, 2.0)))
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    ta = math.tan(ALPHA)
    assert hit.distance == pytest.approx(1.0 / (math.cos(ALPHA) + math.sin(ALPHA)), abs=1e-12)
    np.testing.assert_allclose(hit.point, (-ta / (1 + ta), 1 / (1 + ta)), atol=1e-12)


def test_wall_perpendicular_to_axis_and_its_end_inside_the_cone():
    w = PlacedWorld.of(Wall("w", (-1.0, 1.0), (1.0, 1.0)))
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5).distance == pytest.approx(1.0)
    # Only the end (0.05, 1) pokes into the cone from the left: the nearest point in the
    # cone is that end point, on no boundary ray.
    w = PlacedWorld.of(Wall("w", (-1.0, 1.0), (0.05, 1.0)))
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.distance == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(hit.point, (0.0, 1.0), atol=1e-12)
    w = PlacedWorld.of(Wall("w", (0.05, 1.0), (1.0, 1.0)))  # starts right of the axis
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert hit.distance == pytest.approx(math.hypot(0.05, 1.0), abs=1e-12)


def test_thick_wall_is_a_solid_rectangle():
    w = PlacedWorld.of(Wall("w", (-1.0, 1.0), (1.0, 1.0), thickness=0.2))
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5).distance == pytest.approx(0.9)
    assert w.distance((0.0, 1.05)) == (pytest.approx(-0.05), "w")
    assert w.nearest_in_cone((0.0, 1.05), UP, ALPHA, 2.5).distance == 0.0


def test_apex_inside_an_obstacle_reads_zero():
    w = PlacedWorld.of(Circle("c", (0.0, 0.0), 0.5), ConvexPolygon("p", [(2, 2), (3, 2), (3, 3)]))
    hit = w.nearest_in_cone((0.1, 0.1), UP, ALPHA, 2.5)
    assert (hit.distance, hit.obstacle_id) == (0.0, "c")
    np.testing.assert_allclose(hit.point, (0.1, 0.1))
    assert w.nearest_in_cone((2.9, 2.2), (-1, 0), ALPHA, 2.5).obstacle_id == "p"


def test_cone_finds_the_nearest_point_in_the_beam_not_the_nearest_point_overall():
    # §3.2: a sensor does not measure the obstacle point nearest to it. Circle "near" is
    # 0.4 m away but 90° off the axis; "far" sits on the axis 1.4 m away.
    w = PlacedWorld.of(Circle("near", (0.5, 0.0), 0.1), Circle("far", (0.0, 1.5), 0.1))
    assert w.distance(ORIGIN) == (pytest.approx(0.4), "near")
    hit = w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5)
    assert (hit.distance, hit.obstacle_id) == (pytest.approx(1.4), "far")
    # Within one obstacle too: a long wall whose nearest point is off the beam.
    w = PlacedWorld.of(Wall("w", (0.3, -1.0), (0.3, 3.0)))
    assert w.distance(ORIGIN)[0] == pytest.approx(0.3)
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5).distance == pytest.approx(
        0.3 / math.sin(ALPHA)
    )


def test_zero_half_angle_is_a_ray():
    w = PlacedWorld.of(Circle("c", (0.05, 1.0), 0.1))
    hit = w.nearest_in_cone(ORIGIN, UP, 0.0, 2.5)
    assert hit.distance == pytest.approx(1.0 - math.sqrt(0.1**2 - 0.05**2), abs=1e-12)


def test_batched_query_matches_single_queries_and_nearest_obstacle_wins():
    w = PlacedWorld.of(
        Circle("c", (0.0, 1.0), 0.2),
        Wall("w", (-2.0, 0.5), (2.0, 0.5)),
        ConvexPolygon("p", [(1.5, -0.5), (2.5, -0.5), (2.5, 0.5), (1.5, 0.5)]),
    )
    apex = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 2.0]])
    axis = np.array([[0.0, 1.0], [1.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    hits = w.cone_query(apex, axis, ALPHA, 2.5)
    assert hits.obstacle_ids == ("w", "p", "p", None)
    np.testing.assert_allclose(hits.distance[:3], [0.5, 1.5, 0.5])
    assert math.isinf(hits.distance[3]) and np.all(np.isnan(hits.point[3]))
    for i in range(4):
        single = w.nearest_in_cone(apex[i], axis[i], ALPHA, 2.5)
        assert (single is None) == (hits[i] is None)
        if single is not None:
            assert single == hits[i]


def test_empty_world():
    w = World().at(0.0)
    assert w.nearest_in_cone(ORIGIN, UP, ALPHA, 2.5) is None
    d, oid = w.distance(ORIGIN)
    assert math.isinf(d) and oid is None


# -- brute force (hypothesis) -------------------------------------------------------------

N_SAMPLES = 4000  # boundary samples per obstacle


def boundary_samples(shape):
    """Dense points on the obstacle's boundary (m), and the sample spacing bound h."""
    if isinstance(shape, Circle):
        a = np.linspace(0.0, 2 * np.pi, N_SAMPLES, endpoint=False)
        pts = shape.center + shape.radius * np.c_[np.cos(a), np.sin(a)]
        return pts, 2 * np.pi * shape.radius / N_SAMPLES
    verts = shape.vertices if isinstance(shape, ConvexPolygon) else shape.outline()
    closed = isinstance(shape, ConvexPolygon) or shape.thickness > 0
    segs = list(zip(verts, np.roll(verts, -1, axis=0), strict=True)) if closed else [verts]
    per = N_SAMPLES // len(segs)
    t = np.linspace(0.0, 1.0, per)[:, None]
    pts = np.concatenate([p + t * (q - p) for p, q in segs])
    h = max(np.hypot(*(q - p)) for p, q in segs) / (per - 1)
    return pts, h


def boundary_distance(shape, p) -> float:
    """Exact distance (m) from p to the obstacle's boundary, by segment geometry."""
    if isinstance(shape, Circle):
        return abs(np.hypot(*(p - shape.center)) - shape.radius)
    verts = shape.vertices if isinstance(shape, ConvexPolygon) else shape.outline()
    closed = isinstance(shape, ConvexPolygon) or shape.thickness > 0
    ends = np.roll(verts, -1, axis=0) if closed else verts[1:]
    best = math.inf
    for q0, q1 in zip(verts, ends, strict=False):
        d = q1 - q0
        t = min(1.0, max(0.0, float((p - q0) @ d / (d @ d))))
        best = min(best, float(np.hypot(*(p - q0 - t * d))))
    return best


def contains(shape, p):
    """Independent inside test (closed set) for solid shapes; walls of zero width: never."""
    if isinstance(shape, Circle):
        return np.hypot(*(p - shape.center)) <= shape.radius
    if isinstance(shape, Wall) and shape.thickness == 0:
        return False
    verts = shape.vertices if isinstance(shape, ConvexPolygon) else shape.outline()
    return bool(
        Path(verts).contains_point(p, radius=1e-12) or Path(verts).contains_point(p, radius=-1e-12)
    )


coord = st.floats(-2.0, 2.0)


@st.composite
def shapes(draw, name):
    kind = draw(st.sampled_from(["circle", "polygon", "wall", "thick"]))
    c = np.array([draw(coord), draw(coord)])
    if kind == "circle":
        return Circle(name, c, draw(st.floats(0.05, 1.0)))
    if kind == "polygon":
        n = draw(st.integers(3, 7))
        ang = np.sort(np.array([draw(st.floats(0.0, 2 * np.pi)) for _ in range(n)]))
        if (
            np.min(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) < 0.05
            or np.max(np.diff(np.r_[ang, ang[0] + 2 * np.pi])) > np.pi - 0.05
        ):
            ang = np.linspace(0, 2 * np.pi, n, endpoint=False) + ang[0]
        r = draw(st.floats(0.1, 1.0))
        return ConvexPolygon(name, c + r * np.c_[np.cos(ang), np.sin(ang)])
    b = c + np.array([draw(st.floats(-2, 2)), draw(st.floats(-2, 2))])
    if np.hypot(*(b - c)) < 0.05:
        b = c + np.array([0.3, 0.1])
    return Wall(name, c, b, draw(st.floats(0.02, 0.3)) if kind == "thick" else 0.0)


@st.composite
def scenes(draw):
    n = draw(st.integers(1, 4))
    obs = [draw(shapes(f"o{i}")) for i in range(n)]
    k = draw(st.integers(1, 4))
    apex = np.array([[draw(coord), draw(coord)] for _ in range(k)])
    ang = np.array([draw(st.floats(-np.pi, np.pi)) for _ in range(k)])
    axis = np.c_[np.sin(ang), np.cos(ang)]
    half = np.array([draw(st.floats(0.02, 1.2)) for _ in range(k)])
    rng = np.array([draw(st.floats(0.3, 5.0)) for _ in range(k)])
    return obs, apex, axis, half, rng


@given(scenes())
def test_cone_query_agrees_with_dense_boundary_sampling(scene):
    obs, apex, axis, half, max_range = scene
    world = PlacedWorld.of(*obs)
    hits = world.cone_query(apex, axis, half, max_range)
    for i in range(len(apex)):
        a, u, alpha, R = apex[i], axis[i], half[i], max_range[i]
        if min(boundary_distance(o, a) for o in obs) < 1e-9:
            continue  # an apex on a boundary: inside or not is a matter of rounding
        inside = [o.id for o in obs if contains(o, a)]
        best, best_h = np.inf, 0.0
        for o in obs:
            pts, h = boundary_samples(o)
            rel = pts - a
            d = np.hypot(rel[:, 0], rel[:, 1])
            cosang = (rel @ u) / np.where(d > 0, d, 1.0)
            ok = ((cosang >= math.cos(alpha)) | (d == 0.0)) & (d <= R)  # the apex is in C
            if ok.any() and d[ok].min() < best:
                best, best_h = d[ok].min(), h
        hit = hits[i]
        if inside:
            assert hit is not None and hit.distance == 0.0 and hit.obstacle_id in inside
            continue
        if hit is None:  # no sampled obstacle point in the cone and in range
            assert not np.isfinite(best)
            continue
        # The reported point is a genuine obstacle point, in the cone, in range.
        p = np.array(hit.point)
        rel = p - a
        assert hit.distance == pytest.approx(np.hypot(*rel), abs=1e-9)
        assert hit.distance <= R + 1e-12
        assert rel @ u >= hit.distance * math.cos(alpha) - 1e-7
        placed = next(o for o in obs if o.id == hit.obstacle_id)
        pts, h = boundary_samples(placed)
        assert np.min(np.hypot(*(pts - p).T)) <= h + 1e-9
        # No sampled point in the cone is nearer; and the samples come close to it, unless
        # the cone is narrower where it meets the obstacle than twice the sample spacing h
        # (near the apex): it may hold no sample there, and the nearest samples in it may lie
        # far beyond (then the checks above, a genuine obstacle point in the cone and in
        # range, are all there is).
        assert best >= hit.distance - 1e-9
        narrow = hit.distance * math.tan(alpha) < 2.0 * h
        assert best <= hit.distance + 2 * best_h + 1e-9 or not np.isfinite(best) or narrow


def cone_distances(world, apex, axis, half, max_range, scalar_max):
    """The fast loop's distance-only query, on the Python-float or the array path.

    Its axes must be unit vectors: they are normalised here exactly as ``cone_query``
    normalises its own, so that both see the same bits.
    """
    axis = axis / np.hypot(axis[:, 0], axis[:, 1])[:, None]
    return _cone_distance(
        world._geometry, apex, axis, np.cos(half), np.sin(half), max_range, 1e-9,
        scalar_max=scalar_max,
    )  # fmt: skip


@given(scenes())
def test_distance_only_query_gives_the_cone_query_distances_on_either_path(scene):
    obs, apex, axis, half, max_range = scene
    world = PlacedWorld.of(*obs)
    want = world.cone_query(apex, axis, half, max_range).distance
    on_floats = cone_distances(world, apex, axis, half, max_range, 10**9)
    on_arrays = cone_distances(world, apex, axis, half, max_range, -1)
    assert on_floats.tobytes() == on_arrays.tobytes()  # the same bits, the sign of 0 too
    np.testing.assert_array_equal(on_floats, want)


QUAD = np.array([[0.0, 0.0], [0.2, 0.0], [0.2, 0.1], [0.0, 0.2]])  # a convex quadrilateral (m)


def test_distance_only_paths_agree_bit_for_bit_on_degenerate_scenes():
    # Coordinates on a 0.1 m grid and axes along the grid: apexes on edge lines, inside
    # polygons, rays through vertices, zero half-angles; both paths must give the same
    # bits (zeros included) and the cone query's values.
    rng = np.random.default_rng(7)
    for trial in range(300):
        obs = []
        for i in range(int(rng.integers(1, 8))):
            c = np.round(rng.uniform(-0.5, 0.5, 2), 1)
            kind = i % 4
            if kind == 0:
                obs.append(Circle(f"c{i}", c, 0.1 * int(rng.integers(1, 4))))
            elif kind == 1:
                obs.append(ConvexPolygon(f"p{i}", c + QUAD))
            else:
                d = np.round(rng.uniform(-0.5, 0.5, 2), 1)
                d = d if d.any() else np.array([0.1, 0.0])
                obs.append(Wall(f"w{i}", c, c + d, thickness=0.1 * (kind == 3)))
        world = PlacedWorld.of(*obs)
        k = int(rng.integers(1, 12))
        apex = np.round(rng.uniform(-0.6, 0.6, (k, 2)), 1)
        ang = 0.5 * np.pi * rng.integers(0, 4, k)
        axis = np.c_[np.sin(ang), np.cos(ang)]
        half = np.where(rng.random(k) < 0.3, 0.0, rng.uniform(0.0, 1.4, k))
        max_range = rng.uniform(0.05, 1.0, k)
        on_floats = cone_distances(world, apex, axis, half, max_range, 10**9)
        on_arrays = cone_distances(world, apex, axis, half, max_range, -1)
        assert on_floats.tobytes() == on_arrays.tobytes(), trial
        want = world.cone_query(apex, axis, half, max_range).distance
        np.testing.assert_array_equal(on_floats, want)


@given(scenes())
def test_signed_distance_agrees_with_dense_boundary_sampling(scene):
    obs, apex, _, _, _ = scene
    world = PlacedWorld.of(*obs)
    d, ids = world.distance(apex)
    for i, a in enumerate(apex):
        vals = []
        for o in obs:
            pts, h = boundary_samples(o)
            dd = np.min(np.hypot(*(pts - a).T))
            vals.append((-dd if contains(o, a) else dd, h))
        j = int(np.argmin([v for v, _ in vals]))
        assert d[i] == pytest.approx(vals[j][0], abs=vals[j][1] + 1e-9)
        if ids[i] != obs[j].id:  # a tie within sampling resolution
            other = next(v for (v, _), o in zip(vals, obs, strict=True) if o.id == ids[i])
            assert other == pytest.approx(vals[j][0], abs=2 * max(h for _, h in vals))


def test_distance_closed_forms():
    w = PlacedWorld.of(
        Circle("c", (0.0, 0.0), 1.0),
        ConvexPolygon("sq", [(3, -1), (5, -1), (5, 1), (3, 1)]),
        Wall("w", (0.0, 5.0), (2.0, 5.0)),
    )
    d, ids = w.distance([[0.0, 0.5], [4.0, 0.0], [2.0, 0.0], [1.0, 6.0], [3.0, 6.0]])
    np.testing.assert_allclose(d, [-0.5, -1.0, 1.0, 1.0, math.sqrt(2.0)])
    assert ids == ("c", "sq", "c", "w", "w")


# -- motion laws --------------------------------------------------------------------------


def test_linear_motion_with_start_and_stop():
    m = Linear(start=(1.0, 2.0), velocity=(0.5, -1.0), start_time=1.0, stop_time=3.0)
    np.testing.assert_allclose(m.at(0.0), (1.0, 2.0))
    np.testing.assert_allclose(m.at(2.0), (1.5, 1.0))
    np.testing.assert_allclose(m.at(3.0), (2.0, 0.0))
    np.testing.assert_allclose(m.at(10.0), (2.0, 0.0))
    np.testing.assert_allclose(Linear((0, 0), (1, 1)).at(100.0), (100.0, 100.0))


def test_waypoints_interpolate_and_hold_at_the_ends():
    m = Waypoints(times=[1.0, 2.0, 4.0], positions=[(0, 0), (1, 0), (1, 2)])
    np.testing.assert_allclose(m.at(0.0), (0, 0))
    np.testing.assert_allclose(m.at(1.5), (0.5, 0))
    np.testing.assert_allclose(m.at(3.0), (1, 1))
    np.testing.assert_allclose(m.at(9.0), (1, 2))
    np.testing.assert_allclose(Waypoints([0.0], [(3, 4)]).at(5.0), (3, 4))


def test_periodic_motion():
    m = Periodic(center=(1.0, 0.0), amplitude=(0.5, 0.5), period=4.0, phase=(math.pi / 2, 0.0))
    for t, want in [(0.0, (1.5, 0.0)), (1.0, (1.0, 0.5)), (2.0, (0.5, 0.0)), (3.0, (1.0, -0.5))]:
        np.testing.assert_allclose(m.at(t), want, atol=1e-12)
    np.testing.assert_allclose(m.at(4.0 + 1.0), m.at(1.0), atol=1e-12)  # periodic
    # on a circle of radius 0.5 around the centre at all times
    for t in np.linspace(0, 4, 17):
        assert np.hypot(*(m.at(t) - (1.0, 0.0))) == pytest.approx(0.5)


def test_rest_phase_says_when_every_obstacle_rests_and_equal_phases_place_alike():
    world = World.of(
        Circle("c", (0.0, 1.0), 0.1),
        (Circle("m", (0.0, 0.0), 0.1), Linear((0.3, 0.0), (-0.05, 0.0), 1.0, 2.0)),
        MovingObstacle(Wall("w", (0, 0), (0, 1)), Waypoints([3.0, 4.0], [(0, 0), (2, 0)])),
    )
    # the line moves during [1, 2] s, the wall during [3, 4] s; the circle never
    assert world.rest_phase(0.0) == world.rest_phase(1.0) == (False, False)
    assert world.rest_phase(1.5) is None and world.rest_phase(3.5) is None
    assert world.rest_phase(2.0) == world.rest_phase(2.99) == (True, False)
    assert world.rest_phase(4.0) == world.rest_phase(1e6) == (True, True)
    for t0, t1 in ((0.0, 1.0), (2.0, 2.99), (4.0, 1e6)):  # the same bits at both times
        assert world.offsets(t0).tobytes() == world.offsets(t1).tobytes()
    np.testing.assert_allclose(world.offsets(2.5)[1], (0.25, 0.0))  # 0.3 − 0.05 · 1 s
    assert World.static(Circle("c", (0.0, 1.0), 0.1)).rest_phase(5.0) == ()
    spin = World.of((Circle("p", (0, 0), 0.1), Periodic((0, 0), (1, 1), 2.0)))
    assert spin.rest_phase(-10.0) is None and spin.rest_phase(10.0) is None


def test_world_at_places_moving_obstacles():
    world = World.of(
        Circle("c", (0.0, 1.0), 0.1),
        (Circle("m", (0.0, 0.0), 0.1), Linear((0.0, 0.0), (1.0, 0.0))),
        MovingObstacle(Wall("w", (0, 0), (0, 1)), Waypoints([0.0, 1.0], [(0, 0), (2, 0)])),
    )
    pw = world.at(0.5)
    assert pw.t == 0.5 and pw.ids == ("c", "m", "w")
    np.testing.assert_allclose(pw.obstacles[1].center, (0.5, 0.0))
    np.testing.assert_allclose(pw.obstacles[2].a, (1.0, 0.0))
    assert pw.distance((0.5, 0.3)) == (pytest.approx(0.2), "m")
    # the home world is untouched
    np.testing.assert_allclose(world.at(0.0).obstacles[1].center, (0.0, 0.0))
    # the moving circle crosses the beam of a sensor at (1, -1) looking up at t = 1
    assert world.at(0.0).nearest_in_cone((1.0, -1.0), UP, ALPHA, 2.5) is None
    hit = world.at(1.0).nearest_in_cone((1.0, -1.0), UP, ALPHA, 2.5)
    assert hit.obstacle_id in ("m", "w")


def test_operator_move_returns_a_new_world():
    world = World.of((Circle("c", (0.0, 0.0), 0.1), Periodic((0, 0), (1, 0), 2.0)))
    moved = world.with_moved("c", (3.0, 4.0))
    for t in (0.0, 0.3, 7.0):
        np.testing.assert_allclose(moved.at(t).obstacles[0].center, (3.0, 4.0))
    np.testing.assert_allclose(world.at(0.5).obstacles[0].center, (1.0, 0.0))
    assert isinstance(moved.obstacles[0].motion, Static)
    assert moved.with_obstacle(Circle("d", (0, 0), 1.0)).ids == ("c", "d")
    assert moved.without("c").ids == ()
    with pytest.raises(ValueError, match="one of"):
        world.with_moved("nope", (0, 0))


# -- bad configuration --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("make", "match"),
    [
        (lambda: Circle("c", (0, 0), -1.0), "c.radius"),
        (lambda: Circle("c", (0, 0), 0.0), "> 0"),
        (lambda: Circle("c", (np.nan, 0), 1.0), "finite"),
        (lambda: Circle("c", (0, 0, 0), 1.0), r"shape \(2,\)"),
        (lambda: Circle("", (0, 0), 1.0), "id"),
        (lambda: ConvexPolygon("p", [(0, 0), (2, 0), (1, 0.5), (2, 2), (0, 2)]), "convex"),
        (
            lambda: ConvexPolygon(
                "star", [(math.cos(a), math.sin(a)) for a in np.arange(5) * 4 * math.pi / 5]
            ),
            "convex and simple",
        ),
        (lambda: ConvexPolygon("p", [(0, 0), (1, 0)]), "at least 3"),
        (lambda: ConvexPolygon("p", [(0, 0), (1, 0), (2, 0)]), "non-zero area"),
        (lambda: ConvexPolygon("p", [(0, 0), (1, 0), (1, 0), (0, 1)]), "repeated"),
        (lambda: ConvexPolygon("p", [(0, 0), (1, np.inf), (0, 1)]), "finite"),
        (lambda: Wall("w", (0, 0), (0, 0)), "distinct"),
        (lambda: Wall("w", (0, 0), (1, 0), thickness=-0.1), "thickness"),
        (lambda: World.static(Circle("a", (0, 0), 1), Circle("a", (1, 0), 1)), "duplicates"),
        (lambda: Linear((0, 0), (1, 0), start_time=2.0, stop_time=1.0), "stop_time"),
        (lambda: Waypoints([0.0, 0.0], [(0, 0), (1, 1)]), "strictly increasing"),
        (lambda: Waypoints([0.0, 1.0], [(0, 0)]), "positions"),
        (lambda: Periodic((0, 0), (1, 1), period=0.0), "period"),
        (lambda: MovingObstacle("circle"), "shape"),
    ],
)
def test_bad_configuration_is_refused(make, match):
    with pytest.raises(ValueError, match=match):
        make()


def test_clockwise_polygon_is_accepted_and_reoriented():
    cw = ConvexPolygon("p", [(0, 0), (0, 1), (1, 1), (1, 0)])
    v = cw.vertices
    assert np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]) > 0
    assert PlacedWorld.of(cw).distance((0.5, 0.5)) == (pytest.approx(-0.5), "p")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"half_angle": math.pi / 2}, "half_angle"),
        ({"half_angle": -0.1}, "half_angle"),
        ({"max_range": 0.0}, "max_range"),
        ({"axis": (0.0, 0.0)}, "non-zero"),
        ({"apex": (np.nan, 0.0)}, "finite"),
    ],
)
def test_bad_cone_arguments(kwargs, match):
    w = PlacedWorld.of(Circle("c", (0, 1), 0.1))
    args = {"apex": ORIGIN, "axis": UP, "half_angle": ALPHA, "max_range": 2.5} | kwargs
    with pytest.raises(ValueError, match=match):
        w.nearest_in_cone(**args)


def test_axis_is_normalised():
    w = PlacedWorld.of(Circle("c", (0, 1), 0.1))
    assert w.nearest_in_cone(ORIGIN, (0.0, 5.0), ALPHA, 2.5).distance == pytest.approx(0.9)


# -- the broad phase's exact shortcuts ----------------------------------------------------


def without_line_test(world):
    """The world's geometry with the wall-line test of the broad phase switched off."""
    return world._geometry._replace(line_obs=np.zeros(0, dtype=np.intp))


def wall_scenes(seed, n_cases):
    """Zero-thickness walls against cones set up at the test's edges: apexes on a wall's
    line or its extension, at the range ± a few ulps from it, rays along the wall."""
    rng = np.random.default_rng(seed)
    for _ in range(n_cases):
        a = rng.uniform(-2.0, 2.0, 2)
        d = rng.uniform(-1.5, 1.5, 2)
        v = np.array([0.3, 0.0])
        walls = [Wall("w", a, a + d), Wall("v", a + v, a + v + (0.0, 1.0))]
        walls.append(Circle("c", rng.uniform(-2.0, 2.0, 2), 0.1))
        t = rng.uniform(-1.0, 2.0, 8)
        t[1:5] = rng.uniform(0.1, 0.9, 4)  # feet on the wall: just in or out of range
        nrm = np.array([-d[1], d[0]]) / np.hypot(*d)
        R = rng.uniform(0.05, 1.0, 8)
        off = R * np.array([0.0, 1.0, -1.0, 1.0 + 1e-15, 1.0 - 1e-15, 2.0, 1e-12, 0.5])
        apex = a + t[:, None] * d + off[:, None] * nrm
        ang = rng.uniform(-np.pi, np.pi, 8)
        axis = np.c_[np.sin(ang), np.cos(ang)]
        axis[0] = d / np.hypot(*d)  # along the wall, from its line
        axis[[1, 3, 4]] = -nrm  # at the wall, from the range ± an ulp or so
        axis[2] = nrm
        axis = axis / np.hypot(axis[:, 0], axis[:, 1])[:, None]
        half = rng.uniform(0.0, 0.5, 8)
        half[0] = 0.0
        yield walls, apex, axis, half, R


def test_wall_line_test_of_the_broad_phase_changes_no_result():
    # The reference is the same query with the test switched off; every path and every
    # output (distances with their zero signs, owners, points) must keep its bits.
    from planner.world import _cone_kernel

    for walls, apex, axis, half, R in wall_scenes(3, 60):
        world = PlacedWorld.of(*walls)
        g, g_ref = world._geometry, without_line_test(world)
        c, s = np.cos(half), np.sin(half)
        for scalar_max in (10**9, -1):
            got = _cone_distance(g, apex, axis, c, s, R, 1e-9, scalar_max=scalar_max)
            ref = _cone_distance(g_ref, apex, axis, c, s, R, 1e-9, scalar_max=scalar_max)
            assert got.tobytes() == ref.tobytes()
        for got, ref in zip(
            _cone_kernel(g, apex, axis, c, s, R, 1e-9),
            _cone_kernel(g_ref, apex, axis, c, s, R, 1e-9),
            strict=True,
        ):
            assert got.tobytes() == ref.tobytes()


def test_wall_line_test_follows_moving_walls():
    # A moving wall's line moves with it: placed at each time, the skip must agree with
    # the reference, and a sensor just within range of the moved wall must see it.
    wall = Wall("w", (1.0, 0.0), (1.0, 2.0))
    world = World.of((wall, Linear((0.0, 0.0), (-0.5, 0.0))))
    apex = np.array([[0.0, 1.0], [0.0, 0.5]])
    axis = np.array([[1.0, 0.0], [-1.0, 0.0]])
    c, s, R = np.full(2, math.cos(ALPHA)), np.full(2, math.sin(ALPHA)), np.full(2, 0.3)
    for t in (0.0, 1.0, 1.5, 2.0, 2.5):
        placed = world.at(t)
        got = _cone_distance(placed._geometry, apex, axis, c, s, R, 1e-9)
        ref = _cone_distance(without_line_test(placed), apex, axis, c, s, R, 1e-9)
        assert got.tobytes() == ref.tobytes()
        gap = 1.0 - 0.5 * t  # the wall's x at time t
        want = gap if 0.0 <= gap <= 0.3 else np.inf
        assert got[0] == pytest.approx(want, abs=1e-12)


def test_bound_rows_hold_centre_coordinates_for_the_frame_projection():
    from planner.world import _bound_rows

    bc = np.array([[1.0, -2.0], [0.5, 3.0], [-0.0, 0.25]])
    want = np.array([[1.0, 0.5, -0.0, 2.0, -3.0, -0.25], [-2.0, 3.0, 0.25, 1.0, 0.5, -0.0]])
    rows = _bound_rows(bc)
    assert rows.tobytes() == want.tobytes() and rows.flags.c_contiguous


@pytest.mark.parametrize(
    "shape",
    [
        Circle("s", (0.3, -0.2), 0.25),
        Wall("s", (-0.5, 0.1), (0.7, 0.4)),
        Wall("s", (-0.5, 0.1), (0.7, 0.4), thickness=0.1),
        ConvexPolygon("s", QUAD),
    ],
)
def test_distance_to_one_obstacle_is_its_distance_in_any_world(shape):
    # One obstacle needs no choice between obstacles; with a far one added, the general
    # path must give the same bits, and every point's id is the obstacle's.
    rng = np.random.default_rng(11)
    pts = np.vstack([rng.uniform(-1.0, 1.0, (40, 2)), QUAD, [[0.1, 0.05], [-0.5, 0.1]]])
    d, ids = PlacedWorld.of(shape).distance(pts)
    far = Circle("far", (1e3, 1e3), 1.0)
    d2, ids2 = PlacedWorld.of(far, shape).distance(pts)
    assert d.tobytes() == d2.tobytes()
    assert ids == ids2 == ("s",) * len(pts)
    one, one_id = PlacedWorld.of(shape).distance(pts[3])
    assert one == d[3] and one_id == "s"
    # Independent reference: nearest boundary point (segments, or the circle), signed.
    for p, got in zip(pts, d, strict=True):
        assert got == pytest.approx(signed_distance(shape, p), abs=1e-12)


def signed_distance(shape, p) -> float:
    """Signed distance by hand: circle |p − c| − r; otherwise the nearest point of the
    outline's segments, negative inside a solid shape (left of every CCW edge)."""
    if isinstance(shape, Circle):
        return math.hypot(*(p - shape.center)) - shape.radius
    if isinstance(shape, Wall):
        verts = shape.outline()
        solid = shape.thickness > 0.0
    else:
        verts, solid = shape.vertices, True
    segs = list(zip(verts, np.roll(verts, -1, axis=0), strict=True)) if solid else [verts]
    best, inside = math.inf, solid
    for a, b in segs:
        d = b - a
        t = min(max(float(np.dot(p - a, d) / np.dot(d, d)), 0.0), 1.0)
        best = min(best, math.hypot(*(a + t * d - p)))
        inside &= d[0] * (p[1] - a[1]) - d[1] * (p[0] - a[0]) >= 0.0
    return -best if inside else best


def test_distance_of_an_empty_world_has_no_owner():
    d, ids = PlacedWorld.of().distance(np.zeros((3, 2)))
    assert np.all(np.isinf(d)) and ids == (None, None, None)


def test_obstacle_distances_give_each_obstacle_its_own_column():
    shapes = (
        Circle("c", (0.3, -0.2), 0.25),
        Wall("w", (-0.5, 0.1), (0.7, 0.4)),
        ConvexPolygon("q", QUAD),
        Wall("t", (-0.9, -0.6), (0.2, -0.8), thickness=0.1),
        Circle("c2", (-0.4, 0.6), 0.1),
    )
    world = PlacedWorld.of(*shapes)
    rng = np.random.default_rng(5)
    pts = np.vstack([rng.uniform(-1.0, 1.0, (30, 2)), QUAD, [[0.1, 0.05]]])
    got = world.obstacle_distances(pts)
    assert got.shape == (len(pts), len(shapes))
    for j, shape in enumerate(shapes):  # world order, each against its hand-made distance
        want = [signed_distance(shape, p) for p in pts]
        np.testing.assert_allclose(got[:, j], want, rtol=0.0, atol=1e-12)
        alone, _ = PlacedWorld.of(shape).distance(pts)
        assert got[:, j].tobytes() == alone.tobytes()  # as if it were alone
    d, _ = world.distance(pts)
    assert got.min(axis=1).tobytes() == d.tobytes()


def test_obstacle_distances_of_an_empty_world_and_bad_points():
    assert PlacedWorld.of().obstacle_distances(np.zeros((3, 2))).shape == (3, 0)
    world = PlacedWorld.of(Circle("c", (0.0, 0.0), 1.0))
    with pytest.raises(ValueError, match="points"):
        world.obstacle_distances([0.0, 1.0])
    with pytest.raises(ValueError, match="points"):
        world.obstacle_distances([[0.0, math.nan]])


def test_broad_phase_thresholds_follow_a_range_array_changed_in_place():
    # Thresholds are kept only for arrays that can never change: a caller's writable
    # ranges (or a read-only view of them) changed in place must be seen at once.
    world = PlacedWorld.of(Circle("c", (0.0, 1.0), 0.1), Wall("w", (0.5, 0.0), (0.5, 2.0)))
    apex, axis = np.array([[0.0, 0.0], [0.0, 1.5]]), np.array([[0.0, 1.0], [1.0, 0.0]])
    c, s = np.full(2, math.cos(ALPHA)), np.full(2, math.sin(ALPHA))
    base = np.array([0.5, 0.3])
    view = base[:]
    view.setflags(write=False)
    for R in (base, view):
        base[:] = (0.5, 0.3)
        assert _cone_distance(world._geometry, apex, axis, c, s, R, 1e-9) == pytest.approx(
            [np.inf, np.inf]
        )
        base[:] = (1.0, 0.6)
        assert _cone_distance(world._geometry, apex, axis, c, s, R, 1e-9) == pytest.approx(
            [0.9, 0.5]
        )
