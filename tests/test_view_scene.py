"""Geometry builders of the browser view, and the scene drawn from snapshots (no browser).

Reference values are hand-computed (sector end points, polygon areas, distances to a
square) or come from an independent route (scipy's rotation for the heading quaternion).
The scene is drawn into a recording stand-in for viser's scene API.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from console.headless.library import ScenarioLibrary
from console.runtime.clock import VirtualClock
from console.runtime.commands import LoadScenario
from console.runtime.live import LiveService
from console.runtime.snapshot import Escalation, Fault, ObstacleState
from console.view import geometry as g
from console.view.scene import SceneStyle, SceneView

# -- geometry -----------------------------------------------------------------------------


def test_usage_colors_hit_the_stops_and_interpolate():
    stops = g.USAGE_STOPS
    c = g.usage_colors([0.0, 0.5, 1.0, 0.25, -3.0, 7.0, np.nan])
    assert c.dtype == np.uint8
    assert c[0].tolist() == list(stops[0])
    assert c[1].tolist() == list(stops[1])
    assert c[2].tolist() == list(stops[2])
    # halfway between green (40,180,80) and amber (235,190,40), by hand
    assert c[3].tolist() == [138, 185, 60]
    assert c[4].tolist() == list(stops[0])  # clipped below
    assert c[5].tolist() == list(stops[2])  # clipped above
    assert c[6].tolist() == list(stops[2])  # unknown leg shown as bad


def test_truss_colors_put_plates_first_and_legs_bay_major():
    usage = np.zeros((4, 3))
    usage[1, 2] = 1.0  # bay 1, diagonal leg
    c = g.truss_colors(5, usage, plate_color=(1, 2, 3))
    assert c.shape == (5 + 12, 2, 3)
    assert (c[:5] == [1, 2, 3]).all()
    assert (c[5 + 3 * 1 + 2] == g.USAGE_STOPS[2]).all()
    assert (c[5] == g.USAGE_STOPS[0]).all()
    with pytest.raises(ValueError, match="usage"):
        g.truss_colors(5, np.zeros((4, 2)))


def test_srgb_to_linear_reference_values():
    # IEC 61966-2-1: 128/255 -> 0.21586 (55.0 of 255); the linear toe below 0.04045
    out = g.srgb_to_linear([[0, 10, 128], [255, 188, 255]])
    assert out.tolist() == [[0, 1, 55], [255, 128, 255]]


def test_arc_points_by_hand():
    half = math.radians(30.0)
    arc = g.arc_points([[1.0, 2.0]], [[0.0, 2.0]], [0.5], [half], 5)[0]
    # -half is the clockwise side: +y turned clockwise by 30 deg points to +x
    np.testing.assert_allclose(arc[0], [1.0 + 0.5 * 0.5, 2.0 + 0.5 * math.sqrt(3) / 2], atol=1e-12)
    np.testing.assert_allclose(arc[-1], [1.0 - 0.25, 2.0 + 0.5 * math.sqrt(3) / 2], atol=1e-12)
    np.testing.assert_allclose(arc[2], [1.0, 2.5], atol=1e-12)
    np.testing.assert_allclose(np.hypot(arc[:, 0] - 1.0, arc[:, 1] - 2.0), 0.5, atol=1e-12)
    with pytest.raises(ValueError, match="centers"):
        g.arc_points([1.0, 2.0], [[0.0, 1.0]], [0.5], [half], 5)
    with pytest.raises(ValueError, match="n_arc"):
        g.arc_points([[1.0, 2.0]], [[0.0, 1.0]], [0.5], [half], 1)


def _mesh_area(v, f):
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    cross = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    return 0.5 * cross


def test_fan_mesh_area_is_the_inscribed_polygon_and_zero_radius_collapses():
    n, r, h = 9, 1.5, math.radians(20.0)
    v, f = g.fan_mesh([[0.0, 0.0], [3.0, 1.0]], [[1.0, 0.0], [0.0, -1.0]], [r, 0.0], [h, h], n)
    assert v.shape == (2 * (n + 1), 2) and f.shape == (2 * (n - 1), 3)
    area = _mesh_area(v, f)
    # n - 1 isosceles triangles with apex angle 2h/(n-1): closed form of the inscribed fan
    expected = 0.5 * r**2 * (n - 1) * math.sin(2 * h / (n - 1))
    assert np.all(area[: n - 1] > 0)  # counter-clockwise
    assert math.isclose(area[: n - 1].sum(), expected, rel_tol=1e-12)
    assert np.allclose(area[n - 1 :], 0.0)
    np.testing.assert_array_equal(f, g.fan_faces(2, n))


def test_dashed_polyline_keeps_about_half_of_a_dash_gap_line():
    pts = np.stack([np.zeros(201), np.linspace(0.0, 2.0, 201)], axis=1)
    seg = g.dashed_polyline(pts, 0.1, 0.1)
    kept = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1).sum()
    assert math.isclose(kept, 1.0, abs_tol=0.011)
    mids = seg.mean(axis=1)[:, 1]
    assert np.all(np.mod(mids, 0.2) < 0.1)
    with pytest.raises(ValueError, match="dash"):
        g.dashed_polyline(pts, 0.0, 0.1)


def test_offset_outline_is_at_the_offset_distance_from_a_square():
    square = [[0.0, 0.0], [0.0, 1.0], [1.0, 1.0], [1.0, 0.0]]  # clockwise on purpose
    out = g.offset_outline(square, 0.2, 7)
    # distance to the unit square, independently
    dx = np.maximum(0.0, np.abs(out[:, 0] - 0.5) - 0.5)
    dy = np.maximum(0.0, np.abs(out[:, 1] - 0.5) - 0.5)
    np.testing.assert_allclose(np.hypot(dx, dy), 0.2, atol=1e-12)
    np.testing.assert_allclose(out[0], out[-1])


def test_wall_polygon_and_convex_mesh_area():
    poly = g.wall_polygon([0.0, 0.0], [0.0, 2.0], 0.1)
    v, f = g.convex_mesh(poly)
    assert math.isclose(_mesh_area(v, f).sum(), 0.2, rel_tol=1e-12)
    assert g.point_in_convex([0.04, 1.0], poly)
    assert not g.point_in_convex([0.06, 1.0], poly)
    with pytest.raises(ValueError, match="differ"):
        g.wall_polygon([1.0, 1.0], [1.0, 1.0], 0.1)


def test_disk_mesh_area():
    v, f = g.disk_mesh(2.0, 64)
    assert math.isclose(_mesh_area(v, f).sum(), 0.5 * 64 * 4.0 * math.sin(2 * math.pi / 64))


def test_bay_quads_fill_only_the_asked_bays():
    # straight truss: plates 0.3 m wide at y = 0, 0.5, 1.0, 1.5
    plates = np.array([[[-0.15, y], [0.15, y]] for y in (0.0, 0.5, 1.0, 1.5)])
    v, f = g.bay_quads(plates, 4, [1])
    area = _mesh_area(v, f).reshape(3, 2).sum(axis=1)
    np.testing.assert_allclose(np.abs(area), [0.0, 0.15, 0.0], atol=1e-12)
    quad = v.reshape(3, 4, 2)[1]
    assert quad[:, 1].min() == 0.5 and quad[:, 1].max() == 1.0


@pytest.mark.parametrize("theta", [0.0, 0.3, -1.2, math.pi])
def test_heading_quat_turns_y_to_the_paper_tangent(theta):
    w, x, y, z = g.heading_quat(theta)
    turned = Rotation.from_quat([x, y, z, w]).apply([0.0, 1.0, 0.0])
    np.testing.assert_allclose(turned, [math.sin(theta), math.cos(theta), 0.0], atol=1e-12)


def test_plane_hit():
    assert g.plane_hit((1.0, 2.0, 10.0), (0.1, -0.2, -1.0)) == pytest.approx((2.0, 0.0))
    assert g.plane_hit((0.0, 0.0, 1.0), (1.0, 0.0, 0.0)) is None  # parallel
    assert g.plane_hit((0.0, 0.0, 1.0), (0.0, 0.0, 1.0)) is None  # pointing away
    assert g.plane_hit((0.0, 0.0, 1.0), (0.0, float("nan"), -1.0)) is None


def test_quantize_removes_noise_below_the_quantum():
    a = g.quantize([1.00001, 2.00049], 1e-3)
    b = g.quantize([0.99999, 1.99951], 1e-3)
    np.testing.assert_array_equal(a, b)


# -- the scene from snapshots ---------------------------------------------------------------


class FakeHandle:
    """Records property assignments like a viser scene handle."""

    def __init__(self, scene, kind, name, **props):
        object.__setattr__(self, "_props", dict(props))
        object.__setattr__(self, "_scene", scene)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "name", name)
        object.__setattr__(self, "removed", False)
        self._props.setdefault("visible", True)
        self._props.setdefault("position", (0.0, 0.0, 0.0))
        self._props.setdefault("wxyz", (1.0, 0.0, 0.0, 0.0))

    def __getattr__(self, key):
        return self._props[key]

    def __setattr__(self, key, value):
        self._scene.assignments.append((self.name, key))
        self._props[key] = value

    def remove(self):
        object.__setattr__(self, "removed", True)

    def on_drag(self, fn):
        return fn

    def on_click(self, fn=None, **kw):
        return fn if fn is not None else (lambda f: f)


class FakeScene:
    def __init__(self):
        self.nodes: dict[str, FakeHandle] = {}
        self.assignments: list[tuple[str, str]] = []
        self.background = None

    def _add(self, kind, name, **props):
        h = FakeHandle(self, kind, name, **props)
        self.nodes[name] = h
        return h

    def add_line_segments(self, name, points, colors, **kw):
        return self._add("lines", name, points=np.asarray(points), colors=np.asarray(colors), **kw)

    def add_mesh_simple(self, name, vertices, faces, **kw):
        return self._add("mesh", name, vertices=np.asarray(vertices), faces=np.asarray(faces), **kw)

    def add_label(self, name, text, **kw):
        return self._add("label", name, text=text, **kw)

    def add_point_cloud(self, name, points, colors, **kw):
        return self._add("points", name, points=np.asarray(points), colors=np.asarray(colors),
                         **kw)  # fmt: skip

    def set_background_image(self, image, format="auto", **kw):
        self.background = None if image is None else np.asarray(image)
        self.assignments.append(("/background", "image"))


@pytest.fixture(scope="module")
def snap():
    service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    service.submit(LoadScenario(name="section5"))
    return service.advance(0.1)


def _with_sensor(snap, sensor_id, **changes):
    sensors = tuple(
        dataclasses.replace(s, **changes) if s.id == sensor_id else s for s in snap.sensors
    )
    return dataclasses.replace(snap, sensors=sensors)


def test_truss_is_one_batched_object_coloured_by_usage(snap):
    scene = FakeScene()
    usage = np.array(snap.stroke_usage, dtype=float)
    usage[2, 1] = 1.0
    SceneView(scene).update(dataclasses.replace(snap, stroke_usage=usage))
    truss = scene.nodes["/arm/truss"]
    n_plates = snap.frames.shape[0]
    assert truss.points.shape == (snap.truss.shape[0], 2, 3)
    np.testing.assert_allclose(truss.points[..., :2], snap.truss, atol=1e-3)
    # per-vertex colours go to the browser as linear light (it encodes them to sRGB)
    assert (truss.colors[n_plates + 3 * 2 + 1] == g.srgb_to_linear(g.USAGE_STOPS[2])).all()
    assert (truss.colors[n_plates] == g.srgb_to_linear(g.USAGE_STOPS[0])).all()


def test_a_detecting_ir_sensor_draws_its_arc_at_the_sensor(snap):
    ir = next(s for s in snap.sensors if s.kind == "ir" and s.id == 4)
    scene = FakeScene()
    view = SceneView(scene)
    quiet = dataclasses.replace(
        snap,
        sensors=tuple(dataclasses.replace(s, detected=False) for s in snap.sensors),
        psm_active=(),
    )
    view.update(quiet)
    assert "/sensors/ir_arcs" not in scene.nodes or not scene.nodes["/sensors/ir_arcs"].visible
    view.update(_with_sensor(quiet, ir.id, detected=True))
    arcs = scene.nodes["/sensors/ir_arcs"]
    assert arcs.visible
    pts = arcs.points[..., :2].reshape(-1, 2).astype(float)
    rel = pts - np.asarray(ir.position)
    np.testing.assert_allclose(np.hypot(*rel.T), ir.max_range, atol=2e-3)
    # within the displayed opening of the sensor's axis, on the sensor's side
    cosang = rel @ np.asarray(ir.axis) / np.hypot(*rel.T)
    half = max(ir.half_angle, SceneStyle().ir_min_half_angle)
    assert np.all(cosang >= math.cos(half) - 1e-3)
    # dashed: fewer segments than a solid arc
    assert arcs.points.shape[0] == math.ceil((SceneStyle().n_arc - 1) / 2)


def test_a_pushing_ir_sensor_goes_to_the_push_layer(snap):
    scene = FakeScene()
    s = dataclasses.replace(_with_sensor(snap, 6, detected=True), psm_active=(6,))
    SceneView(scene).update(s)
    assert scene.nodes["/sensors/ir_push"].visible
    assert scene.nodes["/sensors/ir_push"].points.shape[0] == math.ceil(
        (SceneStyle().n_arc - 1) / 2
    )


def test_ultrasonic_cone_reaches_the_reading(snap):
    us = next(s for s in snap.sensors if s.kind == "us")
    scene = FakeScene()
    SceneView(scene).update(_with_sensor(snap, us.id, reading=1.25))
    n_arc = SceneStyle().n_arc
    us_ids = [s.id for s in snap.sensors if s.kind == "us"]
    k = us_ids.index(us.id)
    cones = scene.nodes["/sensors/us_cones"]
    fan = cones.vertices[k * (n_arc + 1) : (k + 1) * (n_arc + 1), :2].astype(float)
    np.testing.assert_allclose(fan[0], us.position, atol=1e-3)
    np.testing.assert_allclose(np.hypot(*(fan[1:] - fan[0]).T), 1.25, atol=2e-3)
    arcs = scene.nodes["/sensors/us_arcs"].points[..., :2].reshape(-1, 2).astype(float)
    d = np.hypot(*(arcs - np.asarray(us.position)).T)
    assert np.any(np.abs(d - 1.25) < 2e-3)


def test_an_unchanged_snapshot_sends_nothing(snap):
    scene = FakeScene()
    view = SceneView(scene)
    view.update(snap)
    scene.assignments.clear()
    view.update(snap)
    view.update(dataclasses.replace(snap, truss=snap.truss + 1e-5))  # below the quantum
    assert scene.assignments == []


def test_moving_an_obstacle_moves_only_its_node(snap):
    scene = FakeScene()
    view = SceneView(scene)
    view.update(snap)
    o = next(o for o in snap.obstacles if o.kind == "circle")
    moved = dataclasses.replace(o, points=np.asarray(o.points) + np.array([0.2, 0.0]))
    obstacles = tuple(moved if x.id == o.id else x for x in snap.obstacles)
    scene.assignments.clear()
    view.update(dataclasses.replace(snap, obstacles=obstacles))
    assert (f"/obstacles/{o.id}", "position") in scene.assignments
    assert all(name.startswith(f"/obstacles/{o.id}") for name, _ in scene.assignments)
    pos = scene.nodes[f"/obstacles/{o.id}"].position
    assert pos[:2] == pytest.approx(tuple(np.asarray(moved.points)[0]), abs=1e-3)
    assert view.hit(tuple(np.asarray(moved.points)[0])) == ("obstacle", o.id)


def test_polygon_and_removed_obstacles(snap):
    scene = FakeScene()
    view = SceneView(scene)
    square = ObstacleState("box", "polygon", np.array([[1, 1], [2, 1], [2, 2], [1, 2.0]]), 0.0,
                           False, 0.5)  # fmt: skip
    view.update(dataclasses.replace(snap, obstacles=(square,)))
    mesh = scene.nodes["/obstacles/box"]
    assert mesh.position[:2] == pytest.approx((1.5, 1.5))
    assert view.hit((1.9, 1.1)) == ("obstacle", "box")
    assert view.hit((2.1, 1.1)) is None
    view.update(dataclasses.replace(snap, obstacles=()))
    assert mesh.removed and view.obstacle_ids() == []


def test_faulted_and_escalated_bays_are_highlighted(snap):
    scene = FakeScene()
    view = SceneView(scene)
    view.update(snap)
    assert not scene.nodes["/arm/bays_fault"].visible
    fault = Fault("actuator_stall", "axis 7", "stalled", snap.t, bays=(2,))
    esc = Escalation((6,), (3, 4), "psm saturated", snap.t)
    view.update(dataclasses.replace(snap, faults=(fault,), escalations=(esc,)))
    bays = scene.nodes["/arm/bays_fault"]
    assert bays.visible
    area = np.abs(_mesh_area(bays.vertices[:, :2].astype(float), bays.faces))
    per_bay = area.reshape(-1, 2).sum(axis=1)
    assert per_bay[2] > 0.1 and np.allclose(np.delete(per_bay, 2), 0.0)
    esc_area = np.abs(_mesh_area(scene.nodes["/arm/bays_escalated"].vertices[:, :2].astype(float),
                                 scene.nodes["/arm/bays_escalated"].faces))  # fmt: skip
    per_bay = esc_area.reshape(-1, 2).sum(axis=1)
    assert np.nonzero(per_bay > 1e-6)[0].tolist() == [3, 4]


def test_via_points_path_and_pending_points(snap):
    scene = FakeScene()
    view = SceneView(scene)
    via = np.array([[0.5, 4.0, 0.2], [0.8, 3.5, 0.0]])
    view.update(dataclasses.replace(snap, via_points=via, via_index=0))
    assert scene.nodes["/via/0"].position[:2] == pytest.approx((0.5, 4.0), abs=1e-3)
    np.testing.assert_allclose(scene.nodes["/via/0"].wxyz, g.heading_quat(0.2), atol=1e-3)
    path = scene.nodes["/via/path"].points[..., :2].astype(float)
    np.testing.assert_allclose(path[0, 0], snap.end_pose[:2], atol=1e-3)
    np.testing.assert_allclose(path[-1, 1], [0.8, 3.5], atol=1e-3)
    assert view.hit((0.51, 4.0)) == ("via", 0)
    view.add_pending_via(snap.cycle, -0.5, 4.2, 0.0)
    view.update(dataclasses.replace(snap, via_points=via, via_index=0))
    assert scene.nodes["/via/2"].position[:2] == pytest.approx((-0.5, 4.2), abs=1e-3)
    newer = dataclasses.replace(snap, cycle=snap.cycle + 1, via_points=via[:1])
    view.update(newer)
    assert scene.nodes["/via/2"].removed and scene.nodes["/via/1"].removed


def test_layers_toggle_visibility(snap):
    scene = FakeScene()
    view = SceneView(scene)
    view.update(snap)
    view.set_layer("truss", False)
    assert not scene.nodes["/arm/truss"].visible
    view.set_layer("truss", True)
    assert scene.nodes["/arm/truss"].visible
    with pytest.raises(ValueError, match="layer"):
        view.set_layer("nope", True)


def test_end_poses_are_drawn_at_the_pose_pointing_along_the_paper_tangent(snap):
    scene = FakeScene()
    view = SceneView(scene)
    pose, target = np.array([0.4, 4.2, 0.5]), np.array([-0.3, 3.9, -1.1])
    view.update(dataclasses.replace(snap, end_pose=pose, end_target=target))
    size = SceneStyle().pose_size
    # the arrow tip of the actual pose: the farthest vertex, size ahead along u = (sin θ, cos θ)
    v = scene.nodes["/pose/actual"].vertices[:, :2].astype(float)
    tip = v[np.argmax(np.hypot(*(v - pose[:2]).T))]
    u = np.array([math.sin(pose[2]), math.cos(pose[2])])
    np.testing.assert_allclose(tip, pose[:2] + size * u, atol=2e-3)
    # the target: a ring of radius size/2 about the target and a tick along its tangent
    pts = scene.nodes["/pose/target"].points[..., :2].reshape(-1, 2).astype(float)
    d = np.hypot(*(pts - target[:2]).T)
    assert np.sum(np.abs(d - 0.5 * size) < 2e-3) >= 32
    far = pts[np.argmax(d)]
    u_t = np.array([math.sin(target[2]), math.cos(target[2])])
    np.testing.assert_allclose(far, target[:2] + 1.4 * size * u_t, atol=2e-3)
    # moving only the target sends only the target
    scene.assignments.clear()
    view.update(
        dataclasses.replace(snap, end_pose=pose, end_target=target + np.array([0.1, 0.0, 0.0]))
    )
    assert [a for a in scene.assignments if a[0].startswith("/pose")] == [
        ("/pose/target", "points")
    ]


def test_pushing_sensors_are_split_from_the_other_ir_arcs(snap):
    ir = [s for s in snap.sensors if s.kind == "ir"][:3]
    scene = FakeScene()
    s = snap
    for x in ir:
        s = _with_sensor(s, x.id, detected=True)
    SceneView(scene).update(dataclasses.replace(s, psm_active=(ir[1].id,)))
    per_arc = math.ceil((SceneStyle().n_arc - 1) / 2)
    others = [x for x in s.sensors if x.kind == "ir" and x.detected and x.id != ir[1].id]
    assert scene.nodes["/sensors/ir_arcs"].points.shape[0] == per_arc * len(others)
    push = scene.nodes["/sensors/ir_push"].points[..., :2].reshape(-1, 2).astype(float)
    np.testing.assert_allclose(
        np.hypot(*(push - np.asarray(ir[1].position)).T), ir[1].max_range, atol=2e-3
    )


# -- coverage, unseen obstacles, the obstacle map, the alarm, the via turn handle -------------


def test_in_sectors_by_hand():
    # a 90-degree cone (half 45) looking along +x from the origin, range 2
    inside = g.in_sectors(
        [[1.0, 0.0], [1.0, 0.99], [1.0, 1.01], [2.1, 0.0], [0.0, 0.0], [-0.5, 0.0]],
        [[0.0, 0.0]], [[3.0, 0.0]], [math.pi / 4], [2.0],
    )  # fmt: skip
    assert inside.tolist() == [[True, True, False, False, True, False]]
    with pytest.raises(ValueError, match="axes"):
        g.in_sectors([[0.0, 0.0]], [[0.0, 0.0]], [[1.0, 0.0], [0.0, 1.0]], [0.1], [1.0])


def _brute_force_meets(shape_points, apexes, axes, halves, radii):
    """Independent route: dense points filling the shape, tested one by one."""
    return np.any(g.in_sectors(shape_points, apexes, axes, halves, radii), axis=1)


def _disk_points(c, r, n=160):
    rho, phi = np.meshgrid(np.linspace(0.0, r, n // 4), np.linspace(0.0, 2 * np.pi, n))
    return np.stack([c[0] + rho.ravel() * np.cos(phi.ravel()),
                     c[1] + rho.ravel() * np.sin(phi.ravel())], axis=1)  # fmt: skip


def _polygon_points(v, n=120):
    v = np.asarray(v, dtype=float)
    lo, hi = v.min(axis=0), v.max(axis=0)
    x, y = np.meshgrid(np.linspace(lo[0], hi[0], n), np.linspace(lo[1], hi[1], n))
    pts = np.stack([x.ravel(), y.ravel()], axis=1)
    return pts[g.points_in_convex(pts, v)]


def test_a_thin_wall_across_a_narrow_cone_is_reached_though_no_vertex_is_inside():
    wall = g.wall_polygon([1.0, -1.0], [1.0, 1.0], 0.02)
    cone = ([[0.0, 0.0]], [[1.0, 0.0]], [math.radians(5.0)], [2.0])
    assert not np.any(g.in_sectors(wall, *cone))
    assert g.sectors_meet_polygon(wall, *cone).tolist() == [True]
    assert g.sectors_meet_polygon(wall, [[0.0, 0.0]], [[-1.0, 0.0]], [0.1], [2.0]).tolist() == [
        False
    ]
    # the wall beyond the cone's range, and a sensor inside the wall
    assert g.sectors_meet_polygon(wall, [[0.0, 0.0]], [[1.0, 0.0]], [0.1], [0.98]).tolist() == [
        False
    ]
    assert g.sectors_meet_polygon(wall, [[1.0, 0.0]], [[-1.0, 0.0]], [0.1], [0.5]).tolist() == [
        True
    ]


def test_sector_reach_matches_a_dense_point_test():
    rng = np.random.default_rng(3)
    k = 200
    apexes = rng.uniform(-1.0, 1.0, (k, 2))
    phi = rng.uniform(-np.pi, np.pi, k)
    axes = np.stack([np.cos(phi), np.sin(phi)], axis=1)
    halves = rng.uniform(0.05, 0.6, k)
    radii = rng.uniform(0.1, 1.5, k)
    c, r = np.array([0.3, -0.2]), 0.25
    exact = g.sectors_meet_circle(c, r, apexes, axes, halves, radii)
    dense = _brute_force_meets(_disk_points(c, r), apexes, axes, halves, radii)
    assert np.any(exact) and not np.all(exact)
    # a dense fill can only miss slivers: never a hit where the exact test has none
    assert not np.any(dense & ~exact)
    assert np.mean(exact == dense) > 0.97
    square = np.array([[0.1, 0.1], [0.5, 0.1], [0.5, 0.4], [0.1, 0.4]])
    exact = g.sectors_meet_polygon(square, apexes, axes, halves, radii)
    dense = _brute_force_meets(_polygon_points(square), apexes, axes, halves, radii)
    assert np.any(exact) and not np.all(exact)
    assert not np.any(dense & ~exact)
    assert np.mean(exact == dense) > 0.97


def test_heading_to_uses_the_paper_angle():
    assert g.heading_to((0.0, 0.0), (0.0, 1.0)) == pytest.approx(0.0)
    assert g.heading_to((1.0, 1.0), (2.0, 1.0)) == pytest.approx(math.pi / 2)  # +x: θ = π/2
    assert g.heading_to((0.0, 0.0), (-1.0, 0.0)) == pytest.approx(-math.pi / 2)
    assert g.heading_to((0.0, 0.0), (0.0, 0.0)) is None


def test_coverage_draws_every_sensor_of_the_layout(snap):
    scene = FakeScene()
    SceneView(scene).update(snap)
    n_arc = SceneStyle().n_arc
    n_us = sum(s.kind == "us" for s in snap.sensors)
    n_ir = sum(s.kind == "ir" for s in snap.sensors)
    cov = scene.nodes["/sensors/us_coverage"]
    assert cov.visible and cov.points.shape == (n_us * (n_arc - 1) + 2 * n_us, 2, 3)
    axes = scene.nodes["/sensors/ir_axes"]
    assert axes.points.shape == (n_ir, 2, 3)
    for k, ir in enumerate(s for s in snap.sensors if s.kind == "ir"):
        np.testing.assert_allclose(axes.points[k, 0, :2], ir.position, atol=1e-3)
        tip = np.asarray(ir.position) + ir.max_range * np.asarray(ir.axis)
        np.testing.assert_allclose(axes.points[k, 1, :2], tip, atol=2e-3)


def test_coverage_follows_a_larger_layout():
    """A layout of 60 sensors (not the testbed's 20 IR + 11 US) is drawn sensor by sensor."""
    from console.runtime.controller_config import ControllerConfig
    from planner.sensors import SensorArray, SensorSpec

    base = ControllerConfig.testbed()
    L = base.spec.length
    specs = [SensorSpec.infrared(i, L * (i + 0.5) / 40, 1 if i % 2 else -1) for i in range(40)]
    specs += [SensorSpec.ultrasonic(40 + i, L * (i + 0.5) / 20, 1 if i % 2 else -1)
              for i in range(20)]  # fmt: skip
    config = dataclasses.replace(base, sensors=SensorArray.from_specs(specs))
    service = LiveService(config, clock=VirtualClock())
    snap = service.advance(0.2)
    assert len(snap.sensors) == 60
    scene = FakeScene()
    SceneView(scene).update(snap)
    n_arc = SceneStyle().n_arc
    assert scene.nodes["/sensors/ir_axes"].points.shape == (40, 2, 3)
    assert scene.nodes["/sensors/us_coverage"].points.shape == (20 * (n_arc + 1), 2, 3)


def _circle(oid, xy, r, clearance=0.5):
    return ObstacleState(oid, "circle", np.array([xy], dtype=float), r, False, clearance)


def test_an_obstacle_no_cone_reaches_is_marked_unseen(snap):
    style = SceneStyle()
    scene = FakeScene()
    view = SceneView(scene)
    us = [s for s in snap.sensors if s.kind == "us"]
    ir = [s for s in snap.sensors if s.kind == "ir"]
    # straight ahead of a sonar, 1 m out: seen
    a = us[0]
    seen_xy = np.asarray(a.position) + 1.0 * np.asarray(a.axis)
    # far beyond every cone: unseen (independently: outside every sensor's range + radius)
    far = (6.0, -3.0)
    d = [np.hypot(*(np.asarray(s.position) - far)) - s.max_range for s in snap.sensors]
    assert min(d) > 0.05
    obstacles = (_circle("seen", seen_xy, 0.05), _circle("lost", far, 0.05))
    view.update(dataclasses.replace(snap, obstacles=obstacles))
    assert view.unseen_obstacles() == ["lost"]
    assert scene.nodes["/obstacles/lost"].color == style.unseen
    assert scene.nodes["/obstacles/seen"].color != style.unseen
    assert scene.nodes["/obstacles/lost/label"].text.endswith("unseen")
    # moved into an IR cone it is seen
    b = ir[0]
    into = np.asarray(b.position) + (0.5 * b.max_range + 0.02) * np.asarray(b.axis)
    view.update(dataclasses.replace(snap, obstacles=(obstacles[0], _circle("lost", into, 0.02))))
    assert view.unseen_obstacles() == []
    assert not scene.nodes["/obstacles/lost/label"].text.endswith("unseen")


class _WithMap:
    """A snapshot that also carries the obstacle map (the avoidance work adds the key)."""

    def __init__(self, snap, m):
        self._snap, self.obstacle_map = snap, m

    def __getattr__(self, name):
        return getattr(self._snap, name)


def test_the_obstacle_map_is_drawn_when_present(snap):
    scene = FakeScene()
    view = SceneView(scene)
    snap = dataclasses.replace(snap, obstacle_map=None)  # §5 runs with the map on
    view.update(snap)  # no map in the snapshot: nothing drawn
    assert "/sensors/obstacle_map" not in scene.nodes
    m = [[1.0, 2.0, 1.0], [1.1, 2.0, 0.0], [1.2, 2.0, 0.5]]
    view.update(_WithMap(snap, m))
    pts = scene.nodes["/sensors/obstacle_map"]
    assert pts.visible
    np.testing.assert_allclose(pts.points[:, :2], np.asarray(m)[:, :2], atol=1e-3)
    # darker with more weight: the weight-1 point is the darkest
    assert pts.colors.sum(axis=1).argmin() == 0
    view.update(_WithMap(snap, []))
    assert not scene.nodes["/sensors/obstacle_map"].visible


def test_the_scene_is_tinted_while_latched(snap):
    style = SceneStyle()
    scene = FakeScene()
    view = SceneView(scene)
    view.update(snap)
    assert scene.background is None
    view.update(dataclasses.replace(snap, estop=True))
    assert (scene.background == style.alarm_estop).all()
    assert scene.nodes["/alarm"].visible and "E-STOP" in scene.nodes["/alarm"].text
    fault = Fault("solver_nan", "fsm", "NaN", snap.t)
    view.update(dataclasses.replace(snap, faults=(fault,)))
    assert (scene.background == style.alarm_fault).all()
    assert "FAULT" in scene.nodes["/alarm"].text
    view.update(snap)
    assert scene.background is None and not scene.nodes["/alarm"].visible


def test_the_turn_handle_sits_ahead_of_the_pin_and_is_hit_there(snap):
    style = SceneStyle()
    scene = FakeScene()
    turns = []
    view = SceneView(scene, on_via_turn=lambda *a: turns.append(a))
    theta = 0.4
    view.update(dataclasses.replace(snap, via_points=np.array([[0.5, 4.0, theta]]), via_index=0))
    assert "/via/0/turn" in scene.nodes
    ahead = style.turn_offset * style.via_radius
    handle = (0.5 + ahead * math.sin(theta), 4.0 + ahead * math.cos(theta))
    assert view.hit(handle) == ("via_turn", 0)
    assert view.hit((0.5, 4.0)) == ("via", 0)
