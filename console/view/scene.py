"""Draws a :class:`~console.runtime.snapshot.Snapshot` into a viser scene, top-down on z = 0.

One :class:`SceneView` owns every scene handle and reuses it: a whole-scene update first
compares each layer's (quantised) inputs with the last drawn ones and skips the unchanged
layers without building anything, then sets only the properties whose values changed. The
changes of one update go out in one ``server.atomic()`` block, opened only when there is
something to send, so an arm standing still costs a few comparisons and no message.
Geometry is batched: the truss is one line-segment object (coloured per leg); the arcs of
all sensors are built in one vectorised pass, giving one mesh for all sonar cones (fixed
topology), one line-segment object for their distal arcs and one or two for the IR arcs.
Obstacles, via points and the poses are small nodes moved by their ``position`` / ``wxyz``
only; an obstacle whose points did not change is not looked at beyond its label.

Sensor coverage is drawn from the snapshot's sensors, which are the controller's layout
(``ControllerConfig.sensors``, whatever it holds): every sonar's full cone outlined faintly
and every IR sensor's axis out to its range, brighter while it reads. An obstacle that no
cone reaches (:func:`geometry.sectors_meet_circle`, :func:`geometry.sectors_meet_polygon`,
exact) is drawn in the "unseen" colour and its label says so.
The obstacle map of the avoidance work (``snap.obstacle_map``, rows (x, y, weight); absent
means "not available") is drawn as points shaded by weight when present.

Scene tree::

    /arm/truss /arm/reference /arm/modified /arm/bays_fault /arm/bays_escalated
    /sensors/us_coverage /sensors/ir_axes /sensors/obstacle_map
    /sensors/us_cones /sensors/us_arcs /sensors/ir_arcs /sensors/ir_push
    /obstacles/<id> (+ /halo, /label)   /via/<i> (+ /turn)   /via/path
    /pose/actual /pose/target   /scale/x<i> /scale/y<i>   /alarm
"""

from __future__ import annotations

import itertools
import math
import threading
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
    "coverage": True,
    "us_cones": True,
    "ir_arcs": True,
    "obstacles": True,
    "obstacle_map": True,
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
    coverage_quantum : float
        The "no sensor sees this obstacle" test is redone when a sensor or the obstacle
        moved by more than this (m; axis components likewise).
    turn_radius, turn_offset : float
        The orientation handle of a via point: a disk of ``turn_radius`` (m) at
        ``turn_offset`` via radii ahead of the pin along its heading.
    alarm_estop, alarm_fault : RGB
        Scene background while the e-stop / a fault is latched.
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
    us_field: RGB = (150, 175, 210)
    ir_axis_idle: RGB = (240, 205, 150)
    ir_axis_thickness: float = 0.012
    ir: RGB = (245, 150, 20)
    ir_push: RGB = (225, 30, 120)
    obstacle: RGB = (120, 120, 120)
    obstacle_near: RGB = (235, 130, 130)
    halo: RGB = (185, 185, 185)
    halo_near: RGB = (230, 90, 90)
    unseen: RGB = (170, 60, 210)
    map_point_size: float = 0.03
    alarm_estop: RGB = (255, 215, 215)
    alarm_fault: RGB = (255, 228, 190)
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
    coverage_quantum: float = 0.01
    turn_radius: float = 0.035
    turn_offset: float = 3.2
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
    unseen: bool | None = None
    seen_key: bytes | None = None  # the cones and place `seen_value` was found for
    seen_value: bool = False
    probe: np.ndarray | None = None  # (q, 2) outline points relative to ref
    extent: float = 0.0  # radius of the bounding circle about ref (m)
    probe_parts: tuple = ()  # probe in the two stages of the test, _probe_parts
    raw: tuple | None = None  # the snapshot input it was last placed from


@dataclass(frozen=True)
class _SensorLayout:
    """Per-sensor-set constants of the sensor layers (rows in snapshot order)."""

    key: bytes
    is_us: np.ndarray  # (k,) bool
    is_ir: np.ndarray  # (k,) bool
    us: np.ndarray  # indices of the sonars
    max_range: np.ndarray  # (k,) m
    basis: np.ndarray  # (k, n_arc, 2) arc directions, geometry.arc_basis
    basis_all: np.ndarray  # (k + n_us, n_arc, 2): basis, then the sonars' rows again
    ir_lit: np.ndarray  # (3,) uint8, linear-light colour of a detecting IR axis
    ir_idle: np.ndarray  # (3,) uint8, of an idle one
    z: np.ndarray  # (k,) layer height per sensor, float32
    faces: np.ndarray  # the sonar fans' faces


def _arc_segments(arcs: np.ndarray, *, dashed: bool = False) -> np.ndarray:
    """Segments along lifted arcs (m, n, 3) → (m · n_seg, 2, 3); dashed keeps the even ones.

    Same as :func:`geometry.arc_segments`, for points already lifted to 3-D.
    """
    step = 2 if dashed else 1
    a, b = arcs[:, :-1:step], arcs[:, 1::step]
    out = np.empty((*a.shape[:2], 2, 3), dtype=arcs.dtype)
    out[:, :, 0], out[:, :, 1] = a, b
    return out.reshape(-1, 2, 3)


#: The unseen-obstacle point test looks at every this many outline points first.
_PROBE_STRIDE = 8


def _probe_parts(probe: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The probe points (q, 2) in two stages: every ``_PROBE_STRIDE``-th, then the others."""
    rest = np.ones(probe.shape[0], dtype=bool)
    rest[::_PROBE_STRIDE] = False
    return probe[::_PROBE_STRIDE], probe[rest]


def _outline_probe(local: np.ndarray, spacing: float = 0.1) -> np.ndarray:
    """Points along a closed outline (k, 2), at most ``spacing`` (m) apart, vertices too."""
    a, b = local, np.roll(local, -1, axis=0)
    n = np.maximum(1, np.ceil(np.hypot(*(b - a).T) / spacing).astype(int))
    return np.concatenate(
        [a[i] + np.arange(n[i])[:, None] / n[i] * (b[i] - a[i]) for i in range(len(a))]
    )


@dataclass
class _Via:
    mesh: Any
    turn: Any = None
    state: str = ""


#: Interaction hooks the app installs: (client, obstacle id, xy, phase) and so on.
ObstacleDrag = Callable[[Any, str, tuple[float, float], str], None]
ViaDrag = Callable[[Any, int, tuple[float, float], str], None]
ViaClick = Callable[[Any, int, Any], None]
ViaTurn = Callable[[Any, int, float, str], None]


class SceneView:
    """Owns the scene nodes of the console and redraws them from snapshots.

    Parameters
    ----------
    scene : viser.SceneApi
        ``server.scene`` (drawn for every client).
    style : SceneStyle
    on_obstacle_drag, on_via_drag, on_via_click, on_via_turn : callable, optional
        Called from viser's callback threads when the user drags an obstacle, drags a via
        point, clicks one or drags its orientation handle (``on_via_turn(client, index,
        theta, phase)``, θ in rad clockwise from +y); None leaves those nodes inert
        (benchmarks, read-only views).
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
        on_via_turn: ViaTurn | None = None,
        atomic: Callable[[], Any] | None = None,
    ) -> None:
        self.scene = scene
        self.style = style if style is not None else SceneStyle()
        self.visible = dict(LAYERS)
        self.on_obstacle_drag = on_obstacle_drag
        self.on_via_drag = on_via_drag
        self.on_via_click = on_via_click
        self.on_via_turn = on_via_turn
        self._h: dict[str, Any] = {}
        self._nonempty: dict[str, bool] = {}
        self._layer_of: dict[str, str] = {}
        self._obstacles: dict[str, _Obstacle] = {}
        self._via: list[_Via] = []
        self._via_xy = np.zeros((0, 2))
        self._via_pose = np.zeros((0, 3))
        self._cones: tuple[np.ndarray, ...] | None = None  # apex, axis, half, range, key
        self._alarm: str | None = None
        self._pending: list[tuple[int, float, float, float]] = []
        self._n_us = -1
        self._n_bays = -1
        self._dragging: set[str] = set()
        self._sent: dict[tuple[int, str], Any] = {}
        self._keys: dict[str, bytes] = {}
        self._atomic = atomic
        self._batch: Any = None  # the open atomic block of the current update, if any
        self._updating: int | None = None  # thread ident running update()
        self._sensor_static: _SensorLayout | None = None
        self._pose_local: tuple | None = None
        self._truss_colors = np.zeros((0, 2, 3), dtype=np.uint8)
        self.updates = 0
        self.skipped_layers = 0
        #: Something changed besides the snapshot (a pending via point): redraw even if the
        #: snapshot is the same object as last time.
        self.dirty = False

    # -- public -------------------------------------------------------------------------
    def update(self, snap: Snapshot) -> None:
        """Redraw from ``snap``: only changed properties are sent."""
        self.dirty = False
        self._updating = threading.get_ident()
        try:
            self._update(snap, self.style)
        finally:
            self._updating = None
            self._end_batch()
        self.updates += 1

    def _update(self, snap: Snapshot, s: SceneStyle) -> None:
        self._draw_alarm(snap, s)
        self._draw_arm(snap, s)
        self._draw_sensors(snap, s)
        self._draw_map(snap, s)
        self._draw_obstacles(snap, s)
        self._draw_via(snap, s)
        self._draw_poses(snap, s)

    def unseen_obstacles(self) -> list[str]:
        """Ids of the drawn obstacles that no sensor cone reaches (as last drawn)."""
        return [oid for oid, ob in self._obstacles.items() if ob.unseen]

    def add_scale(self, x_range, y_range, step: float = 1.0) -> None:
        """Label the grid in metres: x values along y = ``y_range[0]``, y values along
        x = ``x_range[0]`` (m), every ``step`` m; drawn once, on the plane."""
        if not step > 0.0:
            raise ValueError(f"Expected `step` > 0, got {step!r}")
        (x0, x1), (y0, y1) = (tuple(map(float, r)) for r in (x_range, y_range))
        xs = np.arange(math.ceil(x0 / step), math.floor(x1 / step) + 1) * step
        ys = np.arange(math.ceil(y0 / step), math.floor(y1 / step) + 1) * step
        for i, x in enumerate(xs):
            self.scene.add_label(
                f"/scale/x{i}", f"x {x:g} m", position=(float(x), y0, 0.0),
                anchor="top-center", font_screen_scale=0.8,
            )  # fmt: skip
        for i, y in enumerate(ys):
            self.scene.add_label(
                f"/scale/y{i}", f"y {y:g} m", position=(x0, float(y), 0.0),
                anchor="center-left", font_screen_scale=0.8,
            )  # fmt: skip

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
        """What is drawn at plane point ``xy``: ("via", index), ("via_turn", index) for a
        via point's orientation handle, ("obstacle", id) or None."""
        p = np.asarray(xy, dtype=float)
        if self._via_pose.shape[0]:
            ahead = self.style.turn_offset * self.style.via_radius
            th = self._via_pose[:, 2]
            handles = self._via_pose[:, :2] + ahead * np.stack([np.sin(th), np.cos(th)], 1)
            d = np.hypot(*(handles - p).T)
            i = int(np.argmin(d))
            if d[i] <= 1.5 * self.style.turn_radius:
                return ("via_turn", i)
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
    def _begin(self) -> None:
        """Open the update's atomic block before its first message (once per update).

        Outside :meth:`update` (layer toggles, drags from viser's threads) it does nothing:
        those few messages go out at once.
        """
        if (
            self._batch is None
            and self._atomic is not None
            and self._updating == threading.get_ident()
        ):
            batch = self._atomic()
            batch.__enter__()
            self._batch = batch

    def _end_batch(self) -> None:
        batch, self._batch = self._batch, None
        if batch is not None:
            batch.__exit__(None, None, None)

    def _set(self, h, name: str, value) -> None:
        """Assign ``h.name = value`` unless it equals what this view last sent there."""
        key = (id(h), name)
        token = (value.shape, value.tobytes()) if isinstance(value, np.ndarray) else value
        if self._sent.get(key) != token:
            self._sent[key] = token
            self._begin()
            setattr(h, name, value)

    def _remove(self, *handles) -> None:
        """Remove a node (its children go with it) and forget what was sent to them all."""
        self._begin()
        for h in handles:
            for prop in ("points", "colors", "vertices", "position", "wxyz", "text"):
                self._sent.pop((id(h), prop), None)
        handles[0].remove()

    def _sent_as(self, h, name: str, value) -> None:
        """Record that ``h`` was created with ``h.name = value`` (nothing to send then)."""
        self._sent[(id(h), name)] = (
            (value.shape, value.tobytes()) if isinstance(value, np.ndarray) else value
        )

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
            visible = self.visible[self._layer_of[name]] and self._nonempty.get(name, True)
            if visible != h.visible:
                self._begin()
                h.visible = visible

    def _lines(
        self, name: str, layer: str, segments, color: RGB, thickness: float, z: float | None
    ):
        """Set a single-colour line-segment node; hidden when there is nothing to draw.

        ``segments`` is (m, 2, 2) in the plane, lifted to height ``z``, or (m, 2, 3)
        float32 already lifted when ``z`` is None.
        """
        nonempty = segments.shape[0] > 0
        h = self._h.get(name)
        if nonempty:
            pts = g.lift(segments, z) if z is not None else segments
            if h is None:
                self._begin()
                h = self.scene.add_line_segments(
                    name, pts, np.asarray(color, dtype=np.uint8), thickness=thickness
                )
                self._sent_as(h, "points", pts)
                self._h[name], self._layer_of[name] = h, layer
            else:
                self._set(h, "points", pts)
        if h is not None and self._nonempty.get(name) != nonempty:
            self._nonempty[name] = nonempty
            self._apply_visible(name)
        return h

    def _mesh(self, name: str, layer: str, vertices, faces, color: RGB, z: float | None, **kw):
        h = self._h.get(name)
        verts = g.lift(vertices, z) if z is not None else vertices
        if h is None or h.faces.shape != faces.shape:
            self._begin()
            if h is not None:
                self._remove(h)
            h = self.scene.add_mesh_simple(name, verts, faces, color=color, **kw)
            self._sent_as(h, "vertices", verts)
            self._h[name], self._layer_of[name] = h, layer
            self._apply_visible(name)
        else:
            self._set(h, "vertices", verts)
        return h

    # -- layers -------------------------------------------------------------------------
    def _draw_alarm(self, snap: Snapshot, s: SceneStyle) -> None:
        """Tint the scene and show a banner while the e-stop or a fault is latched."""
        state = "estop" if snap.estop else "fault" if snap.faults else ""
        if state == self._alarm:
            return
        self._alarm = state
        self._begin()
        if state:
            tint = s.alarm_estop if state == "estop" else s.alarm_fault
            self.scene.set_background_image(np.full((4, 4, 3), tint, dtype=np.uint8), "png")
        else:
            self.scene.set_background_image(None)
        text = {
            "estop": "E-STOP LATCHED: the arm holds. Re-arm in the panel to continue.",
            "fault": "FAULT LATCHED: the arm holds. Reset faults and re-arm in the panel.",
        }.get(state, "")
        h = self._h.get("/alarm")
        if h is None and state:
            h = self._h["/alarm"] = self.scene.add_label(
                "/alarm", text, position=(0.0, 5.45, 0.01), anchor="center-center",
                font_screen_scale=1.6,
            )  # fmt: skip
        elif h is not None:
            h.text = text if state else h.text
            h.visible = bool(state)

    def _draw_arm(self, snap: Snapshot, s: SceneStyle) -> None:
        truss = g.quantize(snap.truss, s.quantum)
        n_plates = snap.frames.shape[0]
        usage = g.quantize(snap.stroke_usage, s.usage_quantum)
        new_usage = not self._unchanged("usage", usage, n_plates)
        if not self._unchanged("truss", truss) or new_usage:
            pts = g.lift(truss, s.z["truss"])
            h = self._h.get("/arm/truss")
            if new_usage or h is None:
                self._truss_colors = g.srgb_to_linear(g.truss_colors(n_plates, usage, s.plate))
            colors = self._truss_colors
            if h is None or h.points.shape != pts.shape or colors.shape[0] != pts.shape[0]:
                self._begin()
                if h is not None:
                    self._remove(h)
                h = self.scene.add_line_segments(
                    "/arm/truss", pts, colors, thickness=s.truss_thickness
                )
                self._sent_as(h, "points", pts)
                self._sent_as(h, "colors", colors)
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
        # one row per sensor: id, x, y, axis x, axis y, half angle, max range, reading,
        # detected, is ultrasonic
        rows = np.fromiter(
            itertools.chain.from_iterable(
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
            ),
            dtype=float,
            count=10 * len(sensors),
        ).reshape(-1, 10)
        # drawn from the inputs rounded to the display resolution: equal keys, equal pictures
        q = g.quantize(rows, s.quantum)
        push = snap.psm_active
        if self._unchanged("sensors", q, push):
            return
        st = self._sensor_layout(rows, s)
        # the arcs of all sensors in one pass: a sonar's at its reading, an IR sensor's at
        # its range, opened at least ir_min_half_angle; lifted to each layer's height
        radius = np.where(st.is_us, q[:, 7], st.max_range)
        k = rows.shape[0]
        # coverage (the layout, whatever it holds): each cone and axis by its true opening;
        # redrawn when a pose or an IR flag changed, its sonars' far arcs then built in
        # the same pass as the arcs at the readings
        coverage = not self._unchanged("coverage", q[:, 1:5], q[:, 8])
        if coverage and st.us.shape[0]:
            sel = np.concatenate([np.arange(k), st.us])
            radius = np.concatenate([radius, st.max_range[st.us]])
            arcs = g.arcs_on_basis(q[sel, 1:3], q[sel, 3:5], radius, st.basis_all)
        else:
            arcs = g.arcs_on_basis(q[:, 1:3], q[:, 3:5], radius, st.basis)
        pts = np.empty((k, s.n_arc + 1, 3), dtype=np.float32)
        pts[:, 0, :2] = q[:, 1:3]
        pts[:, 1:, :2] = arcs[:k]
        pts[..., 2] = st.z[:, None]
        coarse = g.quantize(rows[:, 1:5], s.coverage_quantum).tobytes()
        self._cones = (q[:, 1:3].astype(float), q[:, 3:5].astype(float), rows[:, 5].copy(),
                       st.max_range, coarse)  # fmt: skip
        if coverage:
            self._draw_coverage(q, st, s, arcs[k:])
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

    def _draw_coverage(
        self, q: np.ndarray, st: _SensorLayout, s: SceneStyle, far: np.ndarray
    ) -> None:
        """Every sonar's full cone as a faint outline (a filled one costs a software
        renderer far too much) and every IR axis, bright while it detects.

        ``far`` (n_us, n_arc, 2) holds the sonars' arcs at their maximum range (m).
        """
        n_us = st.us.shape[0]
        if n_us:
            # the arcs' segments, then each cone's two straight edges (clockwise side
            # first), lifted to the layer's height in one go
            n_seg = far.shape[1] - 1
            segs = np.empty((n_us * n_seg + 2 * n_us, 2, 3), dtype=np.float32)
            arc = segs[: n_us * n_seg].reshape(n_us, n_seg, 2, 3)
            arc[:, :, 0, :2], arc[:, :, 1, :2] = far[:, :-1], far[:, 1:]
            c = q[st.us, 1:3]
            edges = segs[n_us * n_seg :].reshape(2, n_us, 2, 3)
            edges[:, :, 0, :2] = c
            edges[0, :, 1, :2], edges[1, :, 1, :2] = far[:, 0], far[:, -1]
            segs[..., 2] = s.z["us"]
            self._lines("/sensors/us_coverage", "coverage", segs, s.us_field, s.thin, None)
        ir = np.flatnonzero(st.is_ir)
        if ir.shape[0]:
            c, ax = q[ir, 1:3].astype(float), q[ir, 3:5].astype(float)
            norm = np.hypot(ax[:, 0], ax[:, 1])
            tip = c + ax * (st.max_range[ir] / np.where(norm > 0.0, norm, 1.0))[:, None]
            segs = g.lift(np.stack([c, tip], axis=1), s.z["ir"])
            lit = q[ir, 8] > 0.5
            colors = np.where(lit[:, None], st.ir_lit, st.ir_idle)
            colors = np.repeat(colors[:, None, :], 2, axis=1)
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
            # a new point count is sent as new arrays (viser's client reallocates the
            # buffers); creating the node again costs far more on the server
            if h is None:
                self._begin()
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

    def _sensor_layout(self, rows: np.ndarray, s: SceneStyle) -> _SensorLayout:
        """What does not change while the sensor set stays: kinds, openings, faces."""
        key = rows[:, [0, 5, 6, 9]].tobytes()
        st = self._sensor_static
        if st is None or st.key != key:
            is_us = rows[:, 9] > 0.5
            half = rows[:, 5]
            opening = np.where(is_us, half, np.maximum(half, s.ir_min_half_angle))
            us = np.flatnonzero(is_us)
            basis = g.arc_basis(opening, s.n_arc)
            st = self._sensor_static = _SensorLayout(
                key=key,
                is_us=is_us,
                is_ir=~is_us,
                us=us,
                max_range=rows[:, 6].copy(),
                basis=basis,
                basis_all=np.concatenate([basis, basis[us]]),
                ir_lit=g.srgb_to_linear(s.ir),
                ir_idle=g.srgb_to_linear(s.ir_axis_idle),
                z=np.where(is_us, s.z["us"], s.z["ir"]).astype(np.float32),
                faces=g.fan_faces(us.shape[0], s.n_arc),
            )
        return st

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
        obstacles = snap.obstacles
        placed = []
        for o in obstacles:
            ob = self._obstacles.get(o.id)
            raw = (o.kind, o.size, d_safe, np.asarray(o.points).tobytes())
            if ob is None or ob.raw != raw:
                ob = self._place_obstacle(o, ob, raw, d_safe, s)
            placed.append(ob)
        for o, ob, unseen in zip(obstacles, placed, self._unseen(placed, s), strict=True):
            c = float(o.clearance)
            finite = math.isfinite(c)
            near = finite and c < d_safe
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

    def _unseen(self, obs: list[_Obstacle], s: SceneStyle) -> list[bool]:
        """Whether no sensor cone reaches each of ``obs`` (all False without sensors).

        An obstacle is looked at again only when a cone or the obstacle moved by more than
        ``coverage_quantum`` (the arm creeping under PSM does not redo it every frame); the
        ones to look at are tested together, see :meth:`_find_unseen`.
        """
        if self._cones is None or not obs:
            return [False] * len(obs)
        apex, axis, half, rng, key = self._cones
        places = g.quantize(np.array([ob.ref for ob in obs]), s.coverage_quantum)
        todo = []
        for ob, place in zip(obs, places, strict=True):
            seen_key = key + place.tobytes()
            if ob.seen_key != seen_key:
                ob.seen_key = seen_key
                todo.append(ob)
        if todo:
            self._find_unseen(todo, apex, axis, half, rng)
        return [ob.seen_value for ob in obs]

    @staticmethod
    def _find_unseen(obs: list[_Obstacle], apex, axis, half, rng) -> None:
        """Set ``seen_value`` (True: no cone reaches it) of each of ``obs``, in one pass.

        ``apex``, ``axis`` (k, 2) m, ``half`` (k,) rad and ``rng`` (k,) m are the cones.
        Only the cones that can reach an obstacle's bounding circle are looked at. The
        common case is settled by a point test: the centre, or a point every 10 cm along
        the outline, inside one of those cones; it runs for all obstacles at once, first
        on every ``_PROBE_STRIDE``-th point and then on the others for the obstacles not
        settled yet (the same answer as testing all points). The exact tests
        (:func:`geometry.sectors_meet_circle`, :func:`geometry.sectors_meet_polygon`) run
        only for the obstacles none of whose points is inside.
        """
        refs = np.array([ob.ref for ob in obs])  # (n, 2)
        extent = np.array([ob.extent for ob in obs])  # (n,)
        dx = apex[None, :, 0] - refs[:, 0, None]  # (n, k)
        dy = apex[None, :, 1] - refs[:, 1, None]
        near = np.hypot(dx, dy) <= rng + extent[:, None]  # (n, k)
        open_ = near.any(axis=1)  # some cone may reach it, not settled yet
        for i, ob in enumerate(obs):
            ob.seen_value = not open_[i]
        for stage in (0, 1):
            look = np.flatnonzero(open_)
            if look.shape[0] == 0:
                return
            probes = [obs[i].probe_parts[stage] + obs[i].ref for i in look]
            sizes = np.array([p.shape[0] for p in probes])
            if not sizes.any():
                continue
            owner = np.repeat(np.arange(look.shape[0]), sizes)
            inside = g.in_sectors(np.concatenate(probes), apex, axis, half, rng)  # (k, P)
            hit = np.zeros(look.shape[0], dtype=bool)
            np.logical_or.at(hit, owner, np.any(inside & near[look][owner].T, axis=0))
            open_[look[hit]] = False
        for i in np.flatnonzero(open_):
            ob, m = obs[i], near[i]
            if ob.kind == "circle":
                meet = g.sectors_meet_circle(ob.ref, ob.size, apex[m], axis[m], half[m], rng[m])
            else:
                meet = g.sectors_meet_polygon(ob.local + ob.ref, apex[m], axis[m], half[m], rng[m])
            ob.seen_value = not bool(np.any(meet))

    def _place_obstacle(
        self, o: ObstacleState, ob: _Obstacle | None, raw: tuple, d_safe: float, s: SceneStyle
    ) -> _Obstacle:
        """(Re)build an obstacle whose shape changed, else move it; ``raw`` is its input."""
        pts = g.quantize(o.points, s.quantum)
        ref = pts.mean(axis=0) if o.kind != "circle" else pts[0]
        key = (o.kind, round(float(o.size), 4), d_safe, (pts - ref).round(4).tobytes())
        if ob is None or ob.key != key:
            self._begin()
            if ob is not None:
                self._remove(ob.mesh, ob.halo, ob.label)
            ob = self._new_obstacle(o, key, d_safe, s)
            self._obstacles[o.id] = ob
        if o.id in self._dragging:
            ob.raw = None  # look again once the drag ends
        else:
            ob.ref = ref.astype(float)
            self._set(ob.mesh, "position", (float(ref[0]), float(ref[1]), s.z["obstacles"]))
            ob.raw = raw
        return ob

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
        if o.kind == "circle":
            ob.extent, ob.probe = ob.size, np.zeros((1, 2))
        else:
            ob.extent, ob.probe = float(np.max(np.hypot(*local.T))), _outline_probe(local)
        ob.probe_parts = _probe_parts(ob.probe)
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
            ob.raw = None  # the next snapshot puts it where the controller has it
            self._set(ob.mesh, "position", (float(xy[0]), float(xy[1]), self.style.z["obstacles"]))
            if event.phase == "end":
                self._dragging.discard(oid)
            assert self.on_obstacle_drag is not None
            self.on_obstacle_drag(event.client, oid, (float(xy[0]), float(xy[1])), event.phase)

    def _draw_via(self, snap: Snapshot, s: SceneStyle) -> None:
        if self._pending:
            self._pending = [p for p in self._pending if p[0] >= snap.cycle]
        via = np.asarray(snap.via_points, dtype=float).reshape(-1, 3)
        pend = np.array([p[1:] for p in self._pending]).reshape(-1, 3)
        allv = np.concatenate([via, pend], axis=0) if pend.shape[0] else via
        self._via_xy = allv[:, :2].copy()
        self._via_pose = allv.copy()
        q = g.quantize(allv, s.quantum)
        index = (snap.via_index, via.shape[0])
        if not self._unchanged("via", q, index):
            self._draw_via_points(q, *index, s)
        rest = q[snap.via_index :, :2] if via.shape[0] else q[:, :2]
        end = g.quantize(snap.end_pose[:2], s.quantum)
        if not self._unchanged("via_path", rest, end):
            path = np.concatenate([end[None, :], rest], axis=0)
            segs = g.polyline_segments(path) if rest.shape[0] else np.zeros((0, 2, 2))
            self._lines("/via/path", "via", segs, s.path, s.thin, s.z["path"])

    def _draw_via_points(self, q: np.ndarray, via_index: int, n_via: int, s: SceneStyle) -> None:
        """Place the via markers: ``q`` (k, 3) quantised x, y, θ; queued ones first."""
        states = ["done" if i < via_index else "queued" for i in range(n_via)]
        states += ["pending"] * (q.shape[0] - n_via)
        while len(self._via) < q.shape[0]:
            self._begin()
            self._via.append(self._new_via(len(self._via), s))
        while len(self._via) > q.shape[0]:
            self._begin()
            self._remove(self._via.pop().mesh)
        for i, (v, st) in enumerate(zip(self._via, states, strict=True)):
            if f"via{i}" not in self._dragging:
                self._set(v.mesh, "position", (float(q[i, 0]), float(q[i, 1]), s.z["via"]))
                self._set(v.mesh, "wxyz", g.heading_quat(float(q[i, 2])))
            if st != v.state:
                v.state = st
                self._begin()
                v.mesh.color = {"done": s.via_done, "queued": s.via, "pending": s.via_pending}[st]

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
        if self.on_via_turn is not None:
            v.turn = self._new_turn_handle(i, mesh, s)
        if self.on_via_drag is not None:

            @mesh.on_drag
            def _(event) -> None:
                xy = event.end_position[:2]
                if event.phase == "start":
                    self._dragging.add(f"via{i}")
                self._keys.pop("via", None)  # the next snapshot places it again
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

    def _new_turn_handle(self, i: int, pin, s: SceneStyle):
        """The orientation handle of via point ``i``: a small ring ahead of the pin (a child,
        so it turns with it); dragging it turns the pin towards the pointer."""
        ahead = s.turn_offset * s.via_radius
        dv, df = g.disk_mesh(s.turn_radius, 20)
        stem = g.wall_polygon((0.0, 0.9 * s.via_radius), (0.0, ahead), 0.2 * s.turn_radius)
        sv, sf = g.convex_mesh(stem)
        verts = np.concatenate([dv + np.array([0.0, ahead]), sv], axis=0)
        faces = np.concatenate([df, sf + dv.shape[0]], axis=0)
        turn = self.scene.add_mesh_simple(
            f"/via/{i}/turn", g.lift(verts, 0.0005), faces, color=s.via, side="double",
        )  # fmt: skip

        @turn.on_drag
        def _(event) -> None:
            if i >= self._via_xy.shape[0]:
                return
            theta = g.heading_to(self._via_xy[i], event.end_position[:2])
            if theta is None:
                return
            if event.phase == "start":
                self._dragging.add(f"via{i}")
            self._keys.pop("via", None)  # the next snapshot places it again
            self._set(pin, "wxyz", g.heading_quat(theta))
            if event.phase == "end":
                self._dragging.discard(f"via{i}")
            assert self.on_via_turn is not None
            self.on_via_turn(event.client, i, theta, event.phase)

        return turn

    def _draw_poses(self, snap: Snapshot, s: SceneStyle) -> None:
        # drawn in world coordinates: one vertex update per moved pose, no position + wxyz
        q = g.quantize(np.concatenate([snap.end_pose, snap.end_target]), s.quantum)
        if self._unchanged("poses", q):
            return
        if self._pose_local is None:
            av, af = g.heading_arrow(s.pose_size, 0.6 * s.pose_size)
            dv, df = g.disk_mesh(0.2 * s.pose_size, 16)
            ring = g.polyline_segments(g.circle_outline((0.0, 0.0), 0.5 * s.pose_size, 32))
            tick = np.array([[[0.0, 0.5 * s.pose_size], [0.0, 1.4 * s.pose_size]]])
            faces = np.concatenate([df, af + dv.shape[0]], axis=0)
            self._pose_local = (np.concatenate([dv, av]), faces, np.concatenate([ring, tick]))
        verts, faces, segs = self._pose_local
        z = s.z["poses"]
        actual = g.lift(g.place(verts, q[:3]), z)
        target = g.lift(g.place(segs, q[3:]), z)
        h = self._h.get("/pose/actual")
        if h is None:
            self._begin()
            self._h["/pose/actual"] = self.scene.add_mesh_simple(
                "/pose/actual", actual, faces, color=s.actual, side="double"
            )
            self._h["/pose/target"] = self.scene.add_line_segments(
                "/pose/target", target, np.asarray(s.target, dtype=np.uint8),
                thickness=s.thin * 1.5,
            )  # fmt: skip
            self._layer_of["/pose/actual"] = self._layer_of["/pose/target"] = "poses"
            self._sent_as(self._h["/pose/actual"], "vertices", actual)
            self._sent_as(self._h["/pose/target"], "points", target)
        else:
            self._set(h, "vertices", actual)
            self._set(self._h["/pose/target"], "points", target)
