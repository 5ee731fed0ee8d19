"""Draws a :class:`~console.runtime.snapshot.Snapshot` into a viser scene, top-down on z = 0.

One :class:`SceneView` owns every scene handle and reuses it: a whole-scene update sets
only the properties whose (quantised) values changed, and viser drops assignments equal to
the current value, so an arm standing still costs almost nothing to redraw. Geometry is
batched: the truss is one line-segment object (coloured per leg), all sonar cones one mesh
with a fixed topology, all IR arcs one or two line-segment objects. Obstacles, via points
and the poses are small nodes moved by their ``position`` / ``wxyz`` only.

Scene tree::

    /arm/truss /arm/reference /arm/modified /arm/bays_fault /arm/bays_escalated
    /sensors/us_cones /sensors/us_arcs /sensors/us_fields /sensors/ir_arcs /sensors/ir_push
    /obstacles/<id> (+ /halo, /label)   /via/<i>   /via/path   /pose/actual /pose/target
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from console.runtime.snapshot import ObstacleState, Snapshot
from console.view import geometry as g

RGB = tuple[int, int, int]

#: Scene layers the panel can show or hide, with their default visibility.
LAYERS: dict[str, bool] = {
    "truss": True,
    "reference": True,
    "modified": True,
    "us_cones": True,
    "us_fields": False,
    "ir_arcs": True,
    "obstacles": True,
    "labels": True,
    "via": True,
    "poses": True,
    "faults": True,
}


@dataclass(frozen=True)
class SceneStyle:
    """Colours (RGB 0–255), line thicknesses (m, world units), sampling and layering.

    Attributes
    ----------
    quantum : float
        Display resolution of positions (m): geometry is rounded to it before comparison,
        so sub-millimetre read-back noise does not re-send the truss every frame.
    usage_quantum : float
        Resolution of stroke usage for the leg colours.
    n_arc : int
        Points per sonar / IR arc.
    wall_min_thickness : float
        Walls thinner than this (m) are drawn this thick, so a zero-thickness wall shows.
    ir_min_half_angle : float
        IR detection arcs open at least this much either side of the axis (rad): the
        real IR cone (a few degrees) would be a 2 cm tick at its 10 cm range.
    dash, gap : float
        Dash pattern of the reference backbone (m).
    z : dict
        Height of each layer above the plane (m); all ≪ the camera distance.
    """

    plate: RGB = (95, 105, 125)
    reference: RGB = (150, 150, 150)
    modified: RGB = (30, 90, 200)
    us_cone: RGB = (70, 150, 235)
    us_cone_opacity: float = 0.35
    us_arc: RGB = (20, 80, 200)
    us_field: RGB = (170, 190, 215)
    ir: RGB = (245, 150, 20)
    ir_push: RGB = (225, 30, 120)
    obstacle: RGB = (120, 120, 120)
    obstacle_near: RGB = (235, 130, 130)
    halo: RGB = (185, 185, 185)
    halo_near: RGB = (230, 90, 90)
    via: RGB = (140, 60, 200)
    via_done: RGB = (190, 170, 210)
    via_pending: RGB = (200, 150, 240)
    path: RGB = (140, 60, 200)
    actual: RGB = (20, 20, 20)
    target: RGB = (0, 170, 170)
    fault: RGB = (230, 0, 0)
    escalation: RGB = (255, 140, 0)
    bay_opacity: float = 0.35
    wall_min_thickness: float = 0.04
    ir_min_half_angle: float = 0.6
    truss_thickness: float = 0.03
    backbone_thickness: float = 0.02
    arc_thickness: float = 0.025
    ir_thickness: float = 0.04
    thin: float = 0.01
    via_radius: float = 0.07
    pose_size: float = 0.18
    quantum: float = 1e-3
    usage_quantum: float = 0.02
    n_arc: int = 17
    n_circle: int = 48
    dash: float = 0.12
    gap: float = 0.08
    z: dict = field(
        default_factory=lambda: {
            "bays": -0.004,
            "obstacles": -0.003,
            "halo": -0.002,
            "us": -0.001,
            "reference": 0.001,
            "modified": 0.002,
            "ir": 0.003,
            "truss": 0.004,
            "path": 0.005,
            "via": 0.006,
            "poses": 0.007,
        }
    )


@dataclass
class _Obstacle:
    kind: str
    key: tuple
    ref: np.ndarray
    local: np.ndarray  # (k, 2) outline vertices relative to ref (circle: (1, 2) zeros)
    size: float
    mesh: Any
    halo: Any
    label: Any
    near: bool | None = None


@dataclass
class _Via:
    mesh: Any
    state: str = ""


#: Interaction hooks the app installs: (client, obstacle id, xy, phase) and so on.
ObstacleDrag = Callable[[Any, str, tuple[float, float], str], None]
ViaDrag = Callable[[Any, int, tuple[float, float], str], None]
ViaClick = Callable[[Any, int, Any], None]


class SceneView:
    """Owns the scene nodes of the console and redraws them from snapshots.

    Parameters
    ----------
    scene : viser.SceneApi
        ``server.scene`` (drawn for every client).
    style : SceneStyle
    on_obstacle_drag, on_via_drag, on_via_click : callable, optional
        Called from viser's callback threads when the user drags an obstacle, drags a via
        point or clicks one; None leaves those nodes inert (benchmarks, read-only views).
    atomic : callable, optional
        ``server.atomic``: one update is then applied by the browsers as a whole and wakes
        the server's event loop once instead of once per changed property.
    """

    def __init__(
        self,
        scene,
        style: SceneStyle | None = None,
        *,
        on_obstacle_drag: ObstacleDrag | None = None,
        on_via_drag: ViaDrag | None = None,
        on_via_click: ViaClick | None = None,
        atomic: Callable[[], Any] | None = None,
    ) -> None:
        self.scene = scene
        self.style = style if style is not None else SceneStyle()
        self.visible = dict(LAYERS)
        self.on_obstacle_drag = on_obstacle_drag
        self.on_via_drag = on_via_drag
        self.on_via_click = on_via_click
        self._h: dict[str, Any] = {}
        self._nonempty: dict[str, bool] = {}
        self._layer_of: dict[str, str] = {}
        self._obstacles: dict[str, _Obstacle] = {}
        self._via: list[_Via] = []
        self._via_xy = np.zeros((0, 2))
        self._pending: list[tuple[int, float, float, float]] = []
        self._n_us = -1
        self._n_bays = -1
        self._dragging: set[str] = set()
        self._sent: dict[tuple[int, str], Any] = {}
        self._keys: dict[str, bytes] = {}
        self._faces: dict[tuple[int, int], np.ndarray] = {}
        self._atomic = atomic
        self.updates = 0
        self.skipped_layers = 0
        #: Something changed besides the snapshot (a pending via point): redraw even if the
        #: snapshot is the same object as last time.
        self.dirty = False

    # -- public -------------------------------------------------------------------------
    def update(self, snap: Snapshot) -> None:
        """Redraw from ``snap``: only changed properties are sent."""
        s = self.style
        self.dirty = False
        if self._atomic is None:
            self._update(snap, s)
        else:
            with self._atomic():
                self._update(snap, s)
        self.updates += 1

    def _update(self, snap: Snapshot, s: SceneStyle) -> None:
        self._draw_arm(snap, s)
        self._draw_sensors(snap, s)
        self._draw_obstacles(snap, s)
        self._draw_via(snap, s)
        self._draw_poses(snap, s)

    def set_layer(self, layer: str, visible: bool) -> None:
        """Show or hide a layer (a key of :data:`LAYERS`)."""
        if layer not in self.visible:
            raise ValueError(f"Expected `layer` to be one of {sorted(self.visible)}, got {layer!r}")
        self.visible[layer] = bool(visible)
        for name, lay in self._layer_of.items():
            if lay == layer:
                self._apply_visible(name)
        if layer in ("obstacles", "labels"):
            for ob in self._obstacles.values():
                ob.mesh.visible = self.visible["obstacles"]
                ob.label.visible = self.visible["labels"] and self.visible["obstacles"]
        if layer == "via":
            for v in self._via:
                v.mesh.visible = self.visible["via"]

    def add_pending_via(self, cycle: int, x: float, y: float, theta: float) -> None:
        """Show an accepted via point at once, until a snapshot newer than ``cycle``."""
        self._pending.append((int(cycle), float(x), float(y), float(theta)))
        self.dirty = True

    def hit(self, xy: tuple[float, float]) -> tuple[str, Any] | None:
        """What is drawn at plane point ``xy``: ("via", index), ("obstacle", id) or None."""
        p = np.asarray(xy, dtype=float)
        if self._via_xy.shape[0]:
            d = np.hypot(*(self._via_xy - p).T)
            i = int(np.argmin(d))
            if d[i] <= 1.5 * self.style.via_radius:
                return ("via", i)
        for oid, ob in self._obstacles.items():
            if ob.kind == "circle":
                if np.hypot(*(p - ob.ref)) <= ob.size:
                    return ("obstacle", oid)
            elif g.point_in_convex(p - ob.ref, ob.local):
                return ("obstacle", oid)
        return None

    def obstacle_ids(self) -> list[str]:
        return list(self._obstacles)

    # -- handle bookkeeping -------------------------------------------------------------
    def _set(self, h, name: str, value) -> None:
        """Assign ``h.name = value`` unless it equals what this view last sent there."""
        key = (id(h), name)
        token = (value.shape, value.tobytes()) if isinstance(value, np.ndarray) else value
        if self._sent.get(key) != token:
            self._sent[key] = token
            setattr(h, name, value)

    def _unchanged(self, layer: str, *parts) -> bool:
        """True if the inputs of ``layer`` equal the last drawn ones (then skip it)."""
        key = b"|".join(
            p.tobytes() if isinstance(p, np.ndarray) else repr(p).encode() for p in parts
        )
        if self._keys.get(layer) == key:
            self.skipped_layers += 1
            return True
        self._keys[layer] = key
        return False

    def _apply_visible(self, name: str) -> None:
        h = self._h.get(name)
        if h is not None:
            h.visible = self.visible[self._layer_of[name]] and self._nonempty.get(name, True)

    def _lines(self, name: str, layer: str, segments2, color: RGB, thickness: float, z: float):
        """Set a single-colour line-segment node; hidden when there is nothing to draw."""
        segments2 = np.asarray(segments2)
        nonempty = segments2.shape[0] > 0
        h = self._h.get(name)
        if nonempty:
            pts = g.lift(segments2, z)
            if h is None:
                h = self.scene.add_line_segments(
                    name, pts, np.asarray(color, dtype=np.uint8), thickness=thickness
                )
                self._h[name], self._layer_of[name] = h, layer
            else:
                self._set(h, "points", pts)
        if h is not None and self._nonempty.get(name) != nonempty:
            self._nonempty[name] = nonempty
            self._apply_visible(name)
        return h

    def _mesh(self, name: str, layer: str, vertices2, faces, color: RGB, z: float, **kw):
        h = self._h.get(name)
        verts = g.lift(vertices2, z)
        if h is None or h.faces.shape != faces.shape:
            if h is not None:
                h.remove()
            h = self.scene.add_mesh_simple(name, verts, faces, color=color, **kw)
            self._h[name], self._layer_of[name] = h, layer
            self._apply_visible(name)
        else:
            self._set(h, "vertices", verts)
        return h

    # -- layers -------------------------------------------------------------------------
    def _draw_arm(self, snap: Snapshot, s: SceneStyle) -> None:
        truss = g.quantize(snap.truss, s.quantum)
        n_plates = snap.frames.shape[0]
        usage = g.quantize(snap.stroke_usage, s.usage_quantum)
        if not self._unchanged("truss", truss, usage):
            colors = g.srgb_to_linear(g.truss_colors(n_plates, usage, s.plate))
            pts = g.lift(truss, s.z["truss"])
            h = self._h.get("/arm/truss")
            if h is None or h.points.shape != pts.shape:
                if h is not None:
                    h.remove()
                h = self.scene.add_line_segments(
                    "/arm/truss", pts, colors, thickness=s.truss_thickness
                )
                self._h["/arm/truss"], self._layer_of["/arm/truss"] = h, "truss"
                self._apply_visible("/arm/truss")
            else:
                self._set(h, "points", pts)
                self._set(h, "colors", colors)
        ref = g.quantize(snap.reference, s.quantum)
        if not self._unchanged("reference", ref):
            self._lines(
                "/arm/reference", "reference", g.dashed_polyline(ref, s.dash, s.gap),
                s.reference, s.backbone_thickness, s.z["reference"],
            )  # fmt: skip
        mod = g.quantize(snap.modified, s.quantum)
        if not self._unchanged("modified", mod):
            self._lines(
                "/arm/modified", "modified", g.polyline_segments(mod), s.modified,
                s.backbone_thickness, s.z["modified"],
            )  # fmt: skip
        fault_bays = sorted({b for f in snap.faults for b in f.bays})
        esc_bays = sorted({b for e in snap.escalations for b in e.bays})
        for name, bays, color in (
            ("/arm/bays_fault", fault_bays, s.fault),
            ("/arm/bays_escalated", esc_bays, s.escalation),
        ):
            # hidden when empty: its vertices need no update then
            if (bays or name not in self._h) and not self._unchanged(name, truss, bays):
                v, f = g.bay_quads(truss, n_plates, bays)
                self._mesh(
                    name, "faults", v, f, color, s.z["bays"], opacity=s.bay_opacity, side="double"
                )
            nonempty = bool(bays)
            if self._nonempty.get(name) != nonempty:
                self._nonempty[name] = nonempty
                self._apply_visible(name)

    def _draw_sensors(self, snap: Snapshot, s: SceneStyle) -> None:
        sensors = snap.sensors
        if not sensors:
            return
        # one row per sensor: x, y, axis x, axis y, half angle, max range, reading, detected
        rows = np.array(
            [
                (
                    *x.position,
                    *x.axis,
                    x.half_angle,
                    x.max_range,
                    x.reading or 0.0,
                    bool(x.detected),
                )
                for x in sensors
            ]
        )
        push = set(snap.psm_active)
        is_push = np.array([x.id in push for x in sensors])
        if self._unchanged("sensors", g.quantize(rows, 1e-4), is_push, self.visible["us_fields"]):
            return
        is_us = np.array([x.kind == "us" for x in sensors])
        us = rows[is_us]
        if us.shape[0]:
            rng = g.quantize(us[:, 6], s.quantum)
            arcs = g.arc_points(us[:, :2], us[:, 2:4], rng, us[:, 4], s.n_arc)
            verts = np.concatenate([us[:, None, :2], arcs], axis=1).reshape(-1, 2)
            faces = self._fan_faces(us.shape[0], s.n_arc)
            self._mesh(
                "/sensors/us_cones", "us_cones", g.quantize(verts, s.quantum), faces,
                s.us_cone, s.z["us"], opacity=s.us_cone_opacity, side="double",
            )  # fmt: skip
            segs = g.arc_segments(arcs[rng > 0.0])
            self._lines(
                "/sensors/us_arcs", "us_cones", g.quantize(segs, s.quantum), s.us_arc,
                s.arc_thickness, s.z["us"],
            )  # fmt: skip
            if self.visible["us_fields"] or "/sensors/us_fields" in self._h:
                c = us[:, :2]
                far = g.arc_points(c, us[:, 2:4], us[:, 5], us[:, 4], s.n_arc)
                edges = np.concatenate(
                    [np.stack([c, far[:, 0]], 1), np.stack([c, far[:, -1]], 1)], axis=0
                )
                segs = np.concatenate([g.arc_segments(far), edges], axis=0)
                self._lines(
                    "/sensors/us_fields", "us_fields", g.quantize(segs, s.quantum), s.us_field,
                    s.thin, s.z["us"],
                )  # fmt: skip
        seen = ~is_us & (rows[:, 7] > 0.5)
        ir = rows[seen]
        half = np.maximum(ir[:, 4], s.ir_min_half_angle)
        arcs = g.arc_points(ir[:, :2], ir[:, 2:4], ir[:, 5], half, s.n_arc)
        pushing = is_push[seen]
        for name, sel, color in (
            ("/sensors/ir_arcs", ~pushing, s.ir),
            ("/sensors/ir_push", pushing, s.ir_push),
        ):
            segs = g.quantize(g.arc_segments(arcs[sel], dashed=True), s.quantum)
            self._lines(name, "ir_arcs", segs, color, s.ir_thickness, s.z["ir"])

    def _fan_faces(self, k: int, n_arc: int) -> np.ndarray:
        cached = self._faces.get((k, n_arc))
        if cached is None:
            cached = self._faces[(k, n_arc)] = g.fan_faces(k, n_arc)
        return cached

    def _obstacle_geometry(self, o: ObstacleState, d_safe: float, s: SceneStyle):
        pts = np.asarray(o.points, dtype=float)
        if o.kind == "circle":
            ref = pts[0]
            local = np.zeros((1, 2))
            v, f = g.disk_mesh(o.size, s.n_circle)
            halo = g.circle_outline((0.0, 0.0), o.size + d_safe, s.n_circle)
        else:
            poly = (
                g.wall_polygon(pts[0], pts[1], max(o.size, s.wall_min_thickness))
                if o.kind == "wall"
                else pts
            )
            ref = pts.mean(axis=0)
            local = g.ccw(poly - ref)
            v, f = g.convex_mesh(local)
            halo = g.offset_outline(local, d_safe, max(3, s.n_circle // 8))
        return ref, local, v, f, halo

    def _draw_obstacles(self, snap: Snapshot, s: SceneStyle) -> None:
        d_safe = float(snap.settings.get("safety_distance", 0.3)) or 0.3
        seen = set()
        for o in snap.obstacles:
            seen.add(o.id)
            pts = g.quantize(o.points, s.quantum)
            ref = pts.mean(axis=0) if o.kind != "circle" else pts[0]
            key = (o.kind, round(float(o.size), 4), d_safe, (pts - ref).round(4).tobytes())
            ob = self._obstacles.get(o.id)
            if ob is None or ob.key != key:
                if ob is not None:
                    ob.mesh.remove()
                ob = self._new_obstacle(o, key, d_safe, s)
                self._obstacles[o.id] = ob
            if o.id not in self._dragging:
                ob.ref = ref.astype(float)
                self._set(ob.mesh, "position", (float(ref[0]), float(ref[1]), s.z["obstacles"]))
            near = bool(np.isfinite(o.clearance) and o.clearance < d_safe)
            if near != ob.near:
                ob.near = near
                ob.mesh.color = s.obstacle_near if near else s.obstacle
                ob.halo.colors = np.asarray(s.halo_near if near else s.halo, dtype=np.uint8)
            text = o.id if not np.isfinite(o.clearance) else f"{o.id}  {100 * o.clearance:.0f} cm"
            self._set(ob.label, "text", text)
        for oid in [k for k in self._obstacles if k not in seen]:
            self._obstacles.pop(oid).mesh.remove()

    def _new_obstacle(self, o: ObstacleState, key, d_safe: float, s: SceneStyle) -> _Obstacle:
        ref, local, v, f, halo = self._obstacle_geometry(o, d_safe, s)
        name = f"/obstacles/{o.id}"
        mesh = self.scene.add_mesh_simple(
            name, g.lift(v, 0.0), f, color=s.obstacle, side="double",
            position=(float(ref[0]), float(ref[1]), s.z["obstacles"]),
            visible=self.visible["obstacles"],
        )  # fmt: skip
        halo_h = self.scene.add_line_segments(
            f"{name}/halo", g.lift(g.polyline_segments(halo), s.z["halo"] - s.z["obstacles"]),
            np.asarray(s.halo, dtype=np.uint8), thickness=s.thin,
        )  # fmt: skip
        top = float(np.max(local[:, 1])) if o.kind != "circle" else o.size
        label = self.scene.add_label(
            f"{name}/label", o.id, position=(0.0, top + 0.05, 0.01), anchor="bottom-center",
            visible=self.visible["labels"] and self.visible["obstacles"],
        )  # fmt: skip
        ob = _Obstacle(o.kind, key, ref, local, float(o.size), mesh, halo_h, label)
        if self.on_obstacle_drag is not None:
            self._bind_obstacle_drag(o.id, ob)
        return ob

    def _bind_obstacle_drag(self, oid: str, ob: _Obstacle) -> None:
        grab = {"offset": np.zeros(2)}

        @ob.mesh.on_drag
        def _(event) -> None:
            if event.phase == "start":
                grab["offset"] = ob.ref - np.asarray(event.start_position[:2])
                self._dragging.add(oid)
            xy = np.asarray(event.end_position[:2]) + grab["offset"]
            ob.ref = xy
            self._set(ob.mesh, "position", (float(xy[0]), float(xy[1]), self.style.z["obstacles"]))
            if event.phase == "end":
                self._dragging.discard(oid)
            assert self.on_obstacle_drag is not None
            self.on_obstacle_drag(event.client, oid, (float(xy[0]), float(xy[1])), event.phase)

    def _draw_via(self, snap: Snapshot, s: SceneStyle) -> None:
        self._pending = [p for p in self._pending if p[0] >= snap.cycle]
        via = np.asarray(snap.via_points, dtype=float).reshape(-1, 3)
        pend = np.array([p[1:] for p in self._pending]).reshape(-1, 3)
        allv = np.concatenate([via, pend], axis=0)
        states = ["done" if i < snap.via_index else "queued" for i in range(via.shape[0])]
        states += ["pending"] * pend.shape[0]
        while len(self._via) < allv.shape[0]:
            self._via.append(self._new_via(len(self._via), s))
        while len(self._via) > allv.shape[0]:
            self._via.pop().mesh.remove()
        q = g.quantize(allv, s.quantum)
        for i, (v, st) in enumerate(zip(self._via, states, strict=True)):
            if f"via{i}" not in self._dragging:
                self._set(v.mesh, "position", (float(q[i, 0]), float(q[i, 1]), s.z["via"]))
                self._set(v.mesh, "wxyz", g.heading_quat(float(q[i, 2])))
            if st != v.state:
                v.state = st
                v.mesh.color = {"done": s.via_done, "queued": s.via, "pending": s.via_pending}[st]
        self._via_xy = allv[:, :2].copy()
        rest = allv[snap.via_index :, :2] if via.shape[0] else pend[:, :2]
        path = np.concatenate([np.asarray(snap.end_pose[:2])[None, :], rest], axis=0)
        segs = (
            g.polyline_segments(g.quantize(path, s.quantum))
            if rest.shape[0]
            else np.zeros((0, 2, 2))
        )
        self._lines("/via/path", "via", segs, s.path, s.thin, s.z["path"])

    def _new_via(self, i: int, s: SceneStyle) -> _Via:
        dv, df = g.disk_mesh(s.via_radius, 24)
        av, af = g.heading_arrow(2.2 * s.via_radius, 1.2 * s.via_radius)
        av = av + np.array([0.0, 0.6 * s.via_radius])
        verts = np.concatenate([dv, av], axis=0)
        faces = np.concatenate([df, af + dv.shape[0]], axis=0)
        mesh = self.scene.add_mesh_simple(
            f"/via/{i}", g.lift(verts, 0.0), faces, color=s.via, side="double",
            visible=self.visible["via"],
        )  # fmt: skip
        v = _Via(mesh)
        if self.on_via_drag is not None:

            @mesh.on_drag
            def _(event) -> None:
                xy = event.end_position[:2]
                if event.phase == "start":
                    self._dragging.add(f"via{i}")
                self._set(mesh, "position", (float(xy[0]), float(xy[1]), self.style.z["via"]))
                if event.phase == "end":
                    self._dragging.discard(f"via{i}")
                assert self.on_via_drag is not None
                self.on_via_drag(event.client, i, (float(xy[0]), float(xy[1])), event.phase)

        if self.on_via_click is not None:

            @mesh.on_click(modifier="shift")
            def _(event) -> None:
                assert self.on_via_click is not None
                self.on_via_click(event.client, i, event.modifier)

        return v

    def _draw_poses(self, snap: Snapshot, s: SceneStyle) -> None:
        if "/pose/actual" not in self._h:
            av, af = g.heading_arrow(s.pose_size, 0.6 * s.pose_size)
            dv, df = g.disk_mesh(0.2 * s.pose_size, 16)
            verts = np.concatenate([dv, av], axis=0)
            faces = np.concatenate([df, af + dv.shape[0]], axis=0)
            self._h["/pose/actual"] = self.scene.add_mesh_simple(
                "/pose/actual", g.lift(verts, 0.0), faces, color=s.actual, side="double"
            )
            ring = g.polyline_segments(g.circle_outline((0.0, 0.0), 0.5 * s.pose_size, 32))
            tick = np.array([[[0.0, 0.5 * s.pose_size], [0.0, 1.4 * s.pose_size]]])
            self._h["/pose/target"] = self.scene.add_line_segments(
                "/pose/target", g.lift(np.concatenate([ring, tick]), 0.0),
                np.asarray(s.target, dtype=np.uint8), thickness=s.thin * 1.5,
            )  # fmt: skip
            self._layer_of["/pose/actual"] = self._layer_of["/pose/target"] = "poses"
        for name, pose in (("/pose/actual", snap.end_pose), ("/pose/target", snap.end_target)):
            q = g.quantize(pose, s.quantum)
            h = self._h[name]
            self._set(h, "position", (float(q[0]), float(q[1]), s.z["poses"]))
            self._set(h, "wxyz", g.heading_quat(float(q[2])))
