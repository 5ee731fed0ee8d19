"""The scene draws what it drew before its cost work (issue #19 regression), bit for bit.

``_Before`` is the scene view with the layer methods as they were before the vectorised
unseen-obstacle test, the one-pass cone outlines and the in-place obstacle map (copied
verbatim): both views draw the same seeded snapshots into recording scenes, and after
every update each node's properties (arrays compared by dtype, shape and bytes) must be
the same. Only how the map's node gets a new point count differs (re-created before,
updated in place now), which the node state does not show.
"""

from __future__ import annotations

import dataclasses
import math
from collections import Counter

import numpy as np
import pytest
from test_view_scene import FakeScene

from console.headless.library import ScenarioLibrary
from console.runtime.clock import VirtualClock
from console.runtime.commands import LoadScenario
from console.runtime.live import LiveService
from console.runtime.snapshot import ObstacleState, Snapshot
from console.view import geometry as g
from console.view.scene import (
    SceneStyle,
    SceneView,
    _arc_segments,
    _Obstacle,
    _outline_probe,
    _SensorLayout,
)


class _Before(SceneView):
    """The layer methods before the cost work."""

    def _draw_sensors(self, snap: Snapshot, s: SceneStyle) -> None:
        sensors = snap.sensors
        if not sensors:
            return
        # one row per sensor: id, x, y, axis x, axis y, half angle, max range, reading,
        # detected, is ultrasonic
        rows = np.array(
            [
                (
                    x.id,
                    *x.position,
                    *x.axis,
                    x.half_angle,
                    x.max_range,
                    x.reading or 0.0,
                    bool(x.detected),
                    x.kind == "us",
                )
                for x in sensors
            ],
            dtype=float,
        )
        # drawn from the inputs rounded to the display resolution: equal keys, equal pictures
        q = g.quantize(rows, s.quantum)
        push = snap.psm_active
        if self._unchanged("sensors", q, push):
            return
        st = self._sensor_layout(rows, s)
        # the arcs of all sensors in one pass: a sonar's at its reading, an IR sensor's at
        # its range, opened at least ir_min_half_angle; lifted to each layer's height
        radius = np.where(st.is_us, q[:, 7], st.max_range)
        pts = np.empty((rows.shape[0], s.n_arc + 1, 3), dtype=np.float32)
        pts[:, 0, :2] = q[:, 1:3]
        pts[:, 1:, :2] = g.arcs_on_basis(q[:, 1:3], q[:, 3:5], radius, st.basis)
        pts[..., 2] = st.z[:, None]
        # coverage (the layout, whatever it holds): each cone and axis by its true opening
        coarse = g.quantize(rows[:, 1:5], s.coverage_quantum).tobytes()
        self._cones = (q[:, 1:3].astype(float), q[:, 3:5].astype(float), rows[:, 5].copy(),
                       st.max_range, coarse)  # fmt: skip
        if not self._unchanged("coverage", q[:, 1:5], q[:, 8]):  # poses, IR flags
            self._draw_coverage_before(q, st, s)
        if st.us.shape[0]:
            fans = pts[st.us]
            self._mesh(
                "/sensors/us_cones", "us_cones", fans.reshape(-1, 3), st.faces, s.us_cone,
                None, opacity=s.us_cone_opacity, side="double",
            )  # fmt: skip
            self._lines(
                "/sensors/us_arcs", "us_cones", _arc_segments(fans[q[st.us, 7] > 0.0, 1:]),
                s.us_arc, s.arc_thickness, None,
            )  # fmt: skip
        seen = st.is_ir & (q[:, 8] > 0.5)
        pushing = seen & np.isin(q[:, 0], push) if push else np.zeros_like(seen)
        for name, sel, color in (
            ("/sensors/ir_arcs", seen & ~pushing, s.ir),
            ("/sensors/ir_push", pushing, s.ir_push),
        ):
            segs = _arc_segments(pts[sel, 1:], dashed=True)
            self._lines(name, "ir_arcs", segs, color, s.ir_thickness, None)

    def _draw_coverage_before(self, q: np.ndarray, st: _SensorLayout, s: SceneStyle) -> None:
        """Every sonar's full cone as a faint outline (a filled one costs a software
        renderer far too much) and every IR axis, bright while it detects."""
        if st.us.shape[0]:
            c = q[st.us, 1:3]
            far = g.arcs_on_basis(c, q[st.us, 3:5], st.max_range[st.us], st.basis[st.us])
            edges = np.concatenate(
                [np.stack([c, far[:, 0]], 1), np.stack([c, far[:, -1]], 1)], axis=0
            )
            segs = np.concatenate([g.arc_segments(far), edges], axis=0)
            self._lines("/sensors/us_coverage", "coverage", segs, s.us_field, s.thin, s.z["us"])
        ir = np.flatnonzero(st.is_ir)
        if ir.shape[0]:
            c, ax = q[ir, 1:3].astype(float), q[ir, 3:5].astype(float)
            norm = np.hypot(ax[:, 0], ax[:, 1])
            tip = c + ax * (st.max_range[ir] / np.where(norm > 0.0, norm, 1.0))[:, None]
            segs = g.lift(np.stack([c, tip], axis=1), s.z["ir"])
            lit = q[ir, 8] > 0.5
            colors = np.where(lit[:, None], np.asarray(s.ir), np.asarray(s.ir_axis_idle))
            colors = np.repeat(g.srgb_to_linear(colors)[:, None, :], 2, axis=1)
            h = self._h.get("/sensors/ir_axes")
            if h is None or h.points.shape != segs.shape:
                self._begin()
                if h is not None:
                    self._remove(h)
                h = self.scene.add_line_segments(
                    "/sensors/ir_axes", segs, colors, thickness=s.ir_axis_thickness
                )
                self._sent_as(h, "points", segs)
                self._sent_as(h, "colors", colors)
                self._h["/sensors/ir_axes"], self._layer_of["/sensors/ir_axes"] = h, "coverage"
                self._apply_visible("/sensors/ir_axes")
            else:
                self._set(h, "points", segs)
                self._set(h, "colors", colors)

    def _draw_map(self, snap: Snapshot, s: SceneStyle) -> None:
        """The obstacle map's points (x, y, weight) when the snapshot carries one."""
        raw = getattr(snap, "obstacle_map", None)
        m = np.zeros((0, 3)) if raw is None else np.asarray(raw, dtype=float).reshape(-1, 3)
        m = m[np.all(np.isfinite(m), axis=1)]
        q = g.quantize(m, s.quantum)
        name = "/sensors/obstacle_map"
        if self._unchanged("obstacle_map", q):
            return
        h = self._h.get(name)
        nonempty = q.shape[0] > 0
        if nonempty:
            pts = g.lift(q[:, :2], s.z["obstacles"] + 0.0005)
            colors = g.weight_colors(q[:, 2])
            if h is None or h.points.shape != pts.shape:
                self._begin()
                if h is not None:
                    self._remove(h)
                h = self.scene.add_point_cloud(
                    name, pts, colors, point_size=s.map_point_size, point_shape="circle",
                    precision="float32", point_shading="flat",
                )  # fmt: skip
                self._sent_as(h, "points", pts)
                self._sent_as(h, "colors", colors)
                self._h[name], self._layer_of[name] = h, "obstacle_map"
                self._apply_visible(name)
            else:
                self._set(h, "points", pts)
                self._set(h, "colors", colors)
        if h is not None and self._nonempty.get(name) != nonempty:
            self._nonempty[name] = nonempty
            self._apply_visible(name)

    def _draw_obstacles(self, snap: Snapshot, s: SceneStyle) -> None:
        d_safe = float(snap.settings.get("safety_distance", 0.3)) or 0.3
        obstacles = snap.obstacles
        for o in obstacles:
            ob = self._obstacles.get(o.id)
            raw = (o.kind, o.size, d_safe, np.asarray(o.points).tobytes())
            if ob is None or ob.raw != raw:
                ob = self._place_obstacle(o, ob, raw, d_safe, s)
            c = float(o.clearance)
            finite = math.isfinite(c)
            near = finite and c < d_safe
            unseen = self._unseen(ob, s)
            if near != ob.near or unseen != ob.unseen:
                ob.near, ob.unseen = near, unseen
                self._begin()
                ob.mesh.color = s.unseen if unseen else s.obstacle_near if near else s.obstacle
                ob.halo.colors = np.asarray(s.halo_near if near else s.halo, dtype=np.uint8)
            text = f"{o.id}  {100 * c:.0f} cm" if finite else o.id
            self._set(ob.label, "text", f"{text} · unseen" if unseen else text)
        if len(self._obstacles) != len(obstacles):
            seen = {o.id for o in obstacles}
            for oid in [k for k in self._obstacles if k not in seen]:
                self._begin()
                ob = self._obstacles.pop(oid)
                self._remove(ob.mesh, ob.halo, ob.label)

    def _unseen(self, ob: _Obstacle, s: SceneStyle) -> bool:
        """No sensor cone reaches the obstacle (False without sensors in the snapshot).

        Looked at again only when a cone or the obstacle moved by more than
        ``coverage_quantum`` (the arm creeping under PSM does not redo it every frame).
        """
        if self._cones is None:
            return False
        apex, axis, half, rng, key = self._cones
        seen_key = key + g.quantize(ob.ref, s.coverage_quantum).tobytes()
        if ob.seen_key == seen_key:
            return ob.seen_value
        ob.seen_key = seen_key
        # only the cones that can reach the obstacle's bounding circle are looked at
        extent = ob.size if ob.kind == "circle" else float(np.max(np.hypot(*ob.local.T)))
        near = np.hypot(*(apex - ob.ref).T) <= rng + extent
        apex, axis, half, rng = apex[near], axis[near], half[near], rng[near]
        if apex.shape[0] == 0:
            ob.seen_value = True
            return True
        # the common case first: the centre, or a point every 10 cm along the outline,
        # inside a cone; the exact test only when none is
        if ob.probe is None:
            ob.probe = np.zeros((1, 2)) if ob.kind == "circle" else _outline_probe(ob.local)
        if np.any(g.in_sectors(ob.probe + ob.ref, apex, axis, half, rng)):
            ob.seen_value = False
        elif ob.kind == "circle":
            seen = g.sectors_meet_circle(ob.ref, ob.size, apex, axis, half, rng)
            ob.seen_value = not bool(np.any(seen))
        else:
            seen = g.sectors_meet_polygon(ob.local + ob.ref, apex, axis, half, rng)
            ob.seen_value = not bool(np.any(seen))
        return ob.seen_value


def _state(scene: FakeScene) -> dict:
    """Every live node's properties, arrays as (dtype, shape, bytes)."""
    out = {}
    for name, h in scene.nodes.items():
        if h.removed:
            continue
        props = {}
        for key, value in h._props.items():
            if isinstance(value, np.ndarray):
                value = (str(value.dtype), value.shape, value.tobytes())
            props[key] = value
        out[name] = (h.kind, props)
    bg = scene.background
    out["/background"] = None if bg is None else bg.tobytes()
    return out


@pytest.fixture(scope="module")
def section5():
    """Snapshots of §5 every 0.5 s for 8 s (obstacles approaching, PSM deforming)."""
    service = LiveService(clock=VirtualClock(), scenarios=ScenarioLibrary())
    service.submit(LoadScenario(name="section5"))
    snaps = [service.advance(0.5) for _ in range(16)]
    service.stop()
    return snaps


def _unit(v):
    v = np.asarray(v, dtype=float)
    return v / np.hypot(*v)


def _extra_obstacles(snap, rng) -> tuple:
    """Obstacles that take every path of the unseen test: random disks and a triangle,
    one far from every cone, a disk that only overlaps a sonar's straight edge (its
    centre outside the cone) and a wall across an IR cone between its probe points."""
    us = [s for s in snap.sensors if s.kind == "us"]
    ir = [s for s in snap.sensors if s.kind == "ir"]
    a = us[rng.integers(len(us))]
    r = 0.5 * a.max_range
    side = g.rotate(_unit(a.axis), a.half_angle + 0.15)
    edge_disk = np.asarray(a.position) + r * side
    b = ir[rng.integers(len(ir))]
    u = _unit(b.axis)
    mid = np.asarray(b.position) + 0.5 * b.max_range * u
    n = np.array([-u[1], u[0]])
    wall = np.stack([mid - 0.33 * n, mid + 0.37 * n])
    tri = rng.uniform(-1.0, 1.0, 2) + np.array([0.0, 3.0]) + rng.uniform(-0.2, 0.2, (3, 2))
    out = [
        ObstacleState("far", "circle", np.array([[6.0, -3.0]]), 0.05, False, np.inf),
        ObstacleState("edge", "circle", edge_disk[None], r * np.sin(0.2), False, 0.4),
        ObstacleState("across", "wall", wall, 0.01, False, 0.2),
        ObstacleState("tri", "polygon", tri, 0.0, False, 0.8),
    ]
    for i in range(int(rng.integers(0, 4))):
        xy = rng.uniform([-1.5, 0.0], [1.5, 5.5])
        out.append(ObstacleState(f"r{i}", "circle", xy[None], rng.uniform(0.02, 0.3), False,
                                 float(rng.uniform(0.0, 1.0))))  # fmt: skip
    return tuple(out)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_scene_draws_what_it_drew_before(section5, seed, monkeypatch):
    rng = np.random.default_rng(seed)
    exact = {"n": 0}
    for name in ("sectors_meet_circle", "sectors_meet_polygon"):
        fn = getattr(g, name)

        def counted(*a, _fn=fn, **kw):
            exact["n"] += 1
            return _fn(*a, **kw)

        monkeypatch.setattr(g, name, counted)
    before, after = FakeScene(), FakeScene()
    views = (_Before(before), SceneView(after))
    unseen = set()
    for k, snap in enumerate(section5):
        if k % 3 != 2:  # every third frame the §5 scene alone
            snap = dataclasses.replace(
                snap,
                obstacles=snap.obstacles + _extra_obstacles(snap, rng),
                obstacle_map=rng.uniform([-1.5, 0.0, 0.0], [1.5, 5.5, 1.0],
                                         (int(rng.integers(0, 40)), 3)),
            )  # fmt: skip
        for view in views:
            view.update(snap)
        assert views[1].unseen_obstacles() == views[0].unseen_obstacles()
        unseen |= set(views[0].unseen_obstacles())
        assert _state(after) == _state(before), f"frame {k}"
    # the test ran on an unseen obstacle, and on ones only the exact tests find (they
    # meet a cone by construction)
    assert "far" in unseen and not unseen & {"edge", "across"}
    assert exact["n"] > 0

    # the same property messages, but for the map's (re-created before, updated now)
    def sent(scene):
        return Counter(a for a in scene.assignments if a[0] != "/sensors/obstacle_map")

    assert sent(after) == sent(before)
