"""A fast cycle's frame as Foxglove draws it and plots it.

:class:`SceneBuilder` maps a :class:`~console.runtime.publisher.Frame` to

* a ``foxglove.SceneUpdate`` (protobuf) in the frame ``base`` (the paper's plane, m, z = 0
  up out of it): the truss (plates grey, legs coloured by stroke usage, green at
  mid-stroke through amber to red at a limit), the commanded and reference backbone
  curves, ultrasonic cones with their echo arcs, infrared arcs (red when they see
  something), the obstacles (circles, convex polygons, walls; moving ones orange), the via
  points as arrows along their heading and the path through them, the end-effector trail;
* a ``foxglove.FrameTransforms`` with the end effector's frame ``end`` in ``base``;
* a ``metrics`` dict of plain numbers for the Plot panel (see :func:`metrics_record`).

Headings: the paper's θ is clockwise from +y (docs/CONVENTIONS.md), so the direction of
a pose is (sin θ, cos θ) and its rotation about +z is φ = π/2 − θ.

Coordinates are rounded to multiples of 2⁻¹⁶ m (15 µm) before they are written: far below
what a viewer shows, and it leaves the low bits of every double zero so the chunks
compress well. Nothing here feeds replay (that compares the ``cycle`` channel).
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np
from foxglove_schemas_protobuf.ArrowPrimitive_pb2 import ArrowPrimitive
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CylinderPrimitive_pb2 import CylinderPrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.LinePrimitive_pb2 import LinePrimitive
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TriangleListPrimitive_pb2 import TriangleListPrimitive
from google.protobuf.timestamp_pb2 import Timestamp

from console.runtime.publisher import clearances
from planner.mechanism import stroke_usage
from planner.world import Circle, ConvexPolygon

BASE_FRAME = "base"
END_FRAME = "end"
QUANTUM = 2.0**-16  # m: coordinates are written as multiples of this
USAGE_BINS = 8  # legs are drawn in this many stroke-usage colours
N_ARC = 9  # points on a sensor's arc
TRAIL_POINTS = 400  # end-effector positions kept in the trail (40 s at 10 Hz)

#: Colour stops of the stroke-usage gradient (0 = mid-stroke, 0.5, 1 = at a limit), RGB.
USAGE_STOPS = ((40, 180, 80), (235, 190, 40), (220, 40, 40))


def _color(r: float, g: float, b: float, a: float = 1.0) -> Color:
    return Color(r=r / 255.0, g=g / 255.0, b=b / 255.0, a=a)


PLATE = _color(110, 120, 135)
BACKBONE = _color(40, 200, 230)
REFERENCE = _color(150, 150, 220, 0.6)
CONE = _color(120, 160, 255, 0.35)
ECHO = _color(70, 120, 255)
IR_IDLE = _color(200, 120, 120, 0.35)
IR_HIT = _color(255, 40, 40)
STATIC = _color(130, 130, 140, 0.8)
MOVING = _color(240, 150, 40, 0.8)
VIA = _color(230, 80, 200)
VIA_DONE = _color(160, 160, 160, 0.6)
PATH = _color(230, 80, 200, 0.6)
TRAIL = _color(250, 250, 250, 0.7)


def usage_color(u: float) -> Color:
    """Stroke usage (0 mid-stroke … 1 at a limit, clipped) to the gradient's colour."""
    u = min(max(u, 0.0), 1.0) if math.isfinite(u) else 1.0
    c = np.asarray(USAGE_STOPS, dtype=float)
    a, b, w = (c[0], c[1], u / 0.5) if u < 0.5 else (c[1], c[2], (u - 0.5) / 0.5)
    rgb = a + w * (b - a)
    return _color(*rgb)


_BIN_COLORS = tuple(usage_color((k + 0.5) / USAGE_BINS) for k in range(USAGE_BINS))


def _q(a) -> list:
    """Coordinates rounded to :data:`QUANTUM`, as nested lists."""
    return (np.rint(np.asarray(a, dtype=float) / QUANTUM) * QUANTUM).tolist()


def timestamp(t: float) -> Timestamp:
    """A protobuf timestamp of controller time ``t`` (s, >= 0)."""
    ns = round(t * 1e9)
    return Timestamp(seconds=ns // 1_000_000_000, nanos=ns % 1_000_000_000)


#: One ``points`` entry of a LinePrimitive as protobuf bytes: field 5 (length-delimited)
#: holding a Point3 of 18 bytes, x (field 1, double) and y (field 2, double); z = 0 omitted.
_POINT = np.dtype([("tag", "u1"), ("len", "u1"), ("tx", "u1"), ("x", "<f8"), ("ty", "u1"),
                   ("y", "<f8")])  # fmt: skip


def _points_bytes(points) -> bytes:
    """The ``points`` field of a LinePrimitive, encoded in numpy (one C pass instead of a
    protobuf call per point): ``points`` (k, 2) m, rounded to :data:`QUANTUM`."""
    p = np.asarray(points, dtype=float).reshape(-1, 2)
    rec = np.empty(len(p), dtype=_POINT)
    rec["tag"], rec["len"], rec["tx"], rec["ty"] = 0x2A, 18, 0x09, 0x11
    q = np.rint(p / QUANTUM) * QUANTUM
    rec["x"], rec["y"] = q[:, 0], q[:, 1]
    return rec.tobytes()


def _field(tag: int, data: bytes) -> bytes:
    """A length-delimited protobuf field: ``tag`` (field number << 3 | 2), length, data."""
    n, length = len(data), bytearray()
    while True:
        b, n = n & 0x7F, n >> 7
        length.append(b | 0x80 if n else b)
        if not n:
            return bytes((tag,)) + bytes(length) + data


_LINE_HEADS: dict[tuple, bytes] = {}


def _line(kind: int, points, color: Color, thickness: float) -> bytes:
    """A serialized line primitive through ``points`` (k, 2) m, ``thickness`` in pixels:
    its fixed fields (encoded once per kind, colour and thickness) and then the points."""
    key = (kind, color.r, color.g, color.b, color.a, thickness)
    head = _LINE_HEADS.get(key)
    if head is None:
        line = LinePrimitive(type=kind, color=color, thickness=thickness, scale_invariant=True)
        line.pose.orientation.w = 1.0
        head = _LINE_HEADS[key] = line.SerializeToString()
    return head + _points_bytes(points)


def _segments(segs, color: Color, thickness: float) -> bytes:
    """A serialized LINE_LIST of segments ``segs`` (n, 2, 2) m."""
    return _line(LinePrimitive.LINE_LIST, np.asarray(segs).reshape(-1, 2), color, thickness)


def _entity(entity_id: str, lines=()) -> bytes:
    """A serialized ``SceneEntity``: its id (field 3) and the serialized ``lines`` (11)."""
    return _field(0x1A, entity_id.encode()) + b"".join(_field(0x5A, line) for line in lines)


def _heading_pose(x: float, y: float, theta: float):
    phi = math.pi / 2.0 - theta
    return {
        "position": {"x": x, "y": y},
        "orientation": {"z": math.sin(phi / 2.0), "w": math.cos(phi / 2.0)},
    }


_ENTITY = 0x12  # SceneUpdate.entities (field 2)
_FRAME_ID = _field(0x12, BASE_FRAME.encode())  # SceneEntity.frame_id (field 2)


class SceneBuilder:
    """Builds the scene and transforms of frames; keeps the end-effector trail.

    What does not change between two scenes is encoded once: the obstacles while the
    placed world is the same object (the controller places it again only when something
    moved), the via-point arrows while the via points and the index of the next one are
    equal; each trail point when it is added.
    """

    def __init__(self) -> None:
        self.trail: deque = deque(maxlen=TRAIL_POINTS)  # each point's encoding (m)
        self._obstacles_key: tuple | None = None
        self._obstacles_bytes = b""
        self._arrows_key: tuple | None = None
        self._arrows_bytes = b""

    def scene_bytes(self, f) -> bytes:
        """The serialized ``SceneUpdate`` of frame ``f`` (entities replace those of the
        same id), built from the entities' encodings (protobuf messages concatenate)."""
        end = f.chain.frames[-1]
        self.trail.append(_points_bytes(end[:2]))
        head = _field(0x0A, timestamp(f.t).SerializeToString()) + _FRAME_ID
        key = (f.placed, f.world)
        if self._obstacles_key is None or any(
            a is not b for a, b in zip(key, self._obstacles_key, strict=True)
        ):
            self._obstacles_key = key
            self._obstacles_bytes = self._obstacles(f)
        bodies = (
            self._truss(f),
            self._backbone(f),
            self._sensors(f),
            self._obstacles_bytes,
            self._via_bytes(f, end),
        )
        return b"".join(_field(_ENTITY, head + body) for body in bodies)

    def scene(self, f) -> SceneUpdate:
        """The ``SceneUpdate`` of frame ``f`` (:meth:`scene_bytes`, parsed)."""
        return SceneUpdate.FromString(self.scene_bytes(f))

    def transforms(self, f) -> FrameTransforms:
        """``end`` in ``base`` for frame ``f``."""
        x, y, theta = (float(v) for v in f.chain.frames[-1])
        pose = _heading_pose(x, y, theta)
        tf = FrameTransform(parent_frame_id=BASE_FRAME, child_frame_id=END_FRAME)
        tf.timestamp.CopyFrom(timestamp(f.t))
        tf.translation.x, tf.translation.y = pose["position"]["x"], pose["position"]["y"]
        tf.rotation.z, tf.rotation.w = pose["orientation"]["z"], pose["orientation"]["w"]
        return FrameTransforms(transforms=[tf])

    @staticmethod
    def _truss(f) -> bytes:
        chain = f.chain
        segs = chain.segments()
        n_plates = chain.frames.shape[0]
        usage = stroke_usage(chain.legs, chain.spec).reshape(-1)
        bins = np.minimum((np.nan_to_num(usage, nan=1.0) * USAGE_BINS).astype(int), USAGE_BINS - 1)
        legs = segs[n_plates:]
        lines = [_segments(segs[:n_plates], PLATE, 3.0)]
        for k in np.unique(bins).tolist():
            lines.append(_segments(legs[bins == k], _BIN_COLORS[k], 2.0))
        return _entity("truss", lines)

    @staticmethod
    def _backbone(f) -> bytes:
        return _entity(
            "backbone",
            [
                _line(LinePrimitive.LINE_STRIP, f.reference, REFERENCE, 1.5),
                _line(LinePrimitive.LINE_STRIP, f.modified, BACKBONE, 2.5),
            ],
        )

    @staticmethod
    def _sensors(f) -> bytes:
        specs = f.sensors.specs
        k = len(specs)
        if k == 0:
            return _entity("sensors")
        us = np.array([sp.kind == "us" for sp in specs])
        half = np.array([sp.half_angle for sp in specs])
        reach = np.array([sp.max_range for sp in specs])
        readings = [f.latest.get(sp.id) for sp in specs]
        seen = np.array([r is not None and bool(r.detected) for r in readings])
        echo = np.array([r.distance if r is not None and r.detected else 0.0 for r in readings])
        c = np.asarray(f.positions, dtype=float)[:k]
        a = np.asarray(f.axes, dtype=float)[:k]
        phi = np.arctan2(a[:, 1], a[:, 0])[:, None] + half[:, None] * np.linspace(-1, 1, N_ARC)
        unit = np.stack((np.cos(phi), np.sin(phi)), axis=-1)  # (k, N_ARC, 2)
        arcs = c[:, None, :] + reach[:, None, None] * unit
        pairs = np.stack((arcs[:, :-1], arcs[:, 1:]), axis=2)  # (k, N_ARC-1, 2, 2)
        sides = np.stack(
            (np.stack((c, arcs[:, 0]), axis=1), np.stack((c, arcs[:, -1]), axis=1)), axis=1
        )  # (k, 2, 2, 2): apex to both ends of the arc
        cones = np.concatenate((pairs, sides), axis=1)[us]
        echoes = c[:, None, :] + echo[:, None, None] * unit
        echoes = np.stack((echoes[:, :-1], echoes[:, 1:]), axis=2)[us & seen]
        ir_idle, ir_hit = pairs[~us & ~seen], pairs[~us & seen]
        lines = [
            _segments(group, color, width)
            for group, color, width in (
                (cones, CONE, 1.0),
                (echoes, ECHO, 3.0),
                (ir_idle, IR_IDLE, 1.5),
                (ir_hit, IR_HIT, 3.0),
            )
            if len(group)
        ]
        return _entity("sensors", lines)

    @staticmethod
    def _obstacles(f) -> bytes:
        world = f.world
        cylinders, triangles = [], []
        for shape in f.placed.obstacles:
            moving = not world.obstacles[world.index(shape.id)].motion.is_static
            color = MOVING if moving else STATIC
            if isinstance(shape, Circle):
                cx, cy = _q(shape.center)
                d = 2.0 * shape.radius
                cyl = CylinderPrimitive(color=color)
                cyl.pose.position.x, cyl.pose.position.y = cx, cy
                cyl.pose.orientation.w = 1.0
                cyl.size.x, cyl.size.y, cyl.size.z = d, d, 0.02
                cylinders.append(cyl)
                continue
            if isinstance(shape, ConvexPolygon):
                verts = np.asarray(shape.vertices, dtype=float)
            else:  # a wall: the rectangle of its thickness around a-b
                a, b = np.asarray(shape.a, float), np.asarray(shape.b, float)
                u = (b - a) / np.linalg.norm(b - a)
                n = np.array([-u[1], u[0]]) * (shape.thickness / 2.0)
                verts = np.array([a - n, b - n, b + n, a + n])
            tri = TriangleListPrimitive(color=color)
            tri.pose.orientation.w = 1.0
            pts = _q(verts)
            add = tri.points.add
            for i in range(1, len(pts) - 1):  # a fan: the shapes are convex
                for x, y in (pts[0], pts[i], pts[i + 1]):
                    add(x=x, y=y)
            triangles.append(tri)
        return SceneEntity(
            id="obstacles", cylinders=cylinders, triangles=triangles
        ).SerializeToString()

    def _via_bytes(self, f, end) -> bytes:
        """The ``via`` entity, serialized: arrows along the via points' headings (done ones
        grey), the path from the end effector through those ahead, the trail."""
        key = (f.via, f.via_index)
        if key != self._arrows_key:  # poses are frozen dataclasses of floats
            self._arrows_key = key
            arrows = []
            for i, v in enumerate(f.via):
                x, y, theta = (float(c) for c in v.as_array())
                arrow = ArrowPrimitive(
                    shaft_length=0.15, shaft_diameter=0.02, head_length=0.06,
                    head_diameter=0.05, color=VIA_DONE if i < f.via_index else VIA,
                )  # fmt: skip
                pose = _heading_pose(x, y, theta)
                arrow.pose.position.x, arrow.pose.position.y = _q([x, y])
                arrow.pose.orientation.z = pose["orientation"]["z"]
                arrow.pose.orientation.w = pose["orientation"]["w"]
                arrows.append(arrow)
            self._arrows_bytes = SceneEntity(id="via", arrows=arrows).SerializeToString()
        lines = []
        ahead = [v.as_array()[:2] for v in f.via[f.via_index :]]
        if ahead:
            lines.append(_line(LinePrimitive.LINE_STRIP, [end[:2], *ahead], PATH, 2.0))
        if len(self.trail) > 1:
            lines.append(_line(LinePrimitive.LINE_STRIP, (), TRAIL, 1.5) + b"".join(self.trail))
        return self._arrows_bytes + b"".join(_field(0x5A, line) for line in lines)


def metrics_record(f, previous: tuple[float, int] | None) -> dict:
    """Plain numbers of frame ``f`` for the Plot panel (SI units).

    ``end_error`` is target − end pose (m, m, rad, and the planar norm m); ``clearance``
    the least distance (m) of the realised truss to each obstacle and to any; ``stroke``
    the legs' largest and mean stroke usage; ``psm`` / ``fsm`` how many modules are active
    and the largest PSM amplitude (m); ``period`` the controller time since the previous
    metrics record ``previous`` = (t s, cycle) over the fast cycles between (s); ``loops``
    each loop's achieved rate
    (Hz), lateness p50/p99/max (s) and overruns (wall clock only; empty on the virtual
    clock); ``faults`` how many are latched and their names.
    """
    chain = f.chain
    end = chain.frames[-1]
    err = f.target - end
    err_theta = (float(err[2]) + math.pi) % (2.0 * math.pi) - math.pi
    near = clearances(f.placed, chain.segments())
    usage = stroke_usage(chain.legs, chain.spec)
    amps = f.psm_amplitudes
    return {
        "t": f.t,
        "cycle": f.cycle,
        "mode": f.mode,
        "safety": f.safety,
        "end_error": {
            "x": float(err[0]),
            "y": float(err[1]),
            "theta": err_theta,
            "norm": math.hypot(float(err[0]), float(err[1])),
        },
        "clearance": {
            "min": min(near) if near else None,
            **dict(zip(f.placed.ids, near, strict=True)),
        },
        "stroke": {"max": float(usage.max()), "mean": float(usage.mean())},
        "psm": {"active": len(f.psm_active), "max_amplitude": float(amps.max(initial=0.0))},
        "fsm": {"active": len(f.fsm_active)},
        "period": (
            None
            if previous is None or f.cycle <= previous[1]
            else (f.t - previous[0]) / (f.cycle - previous[1])
        ),
        "loops": {
            lt.name: {
                "rate_hz": lt.rate_hz,
                "lateness_p50": lt.lateness_p50,
                "lateness_p99": lt.lateness_p99,
                "lateness_max": lt.lateness_max,
                "overruns": lt.overruns,
            }
            for lt in f.timing
        },
        "faults": {"count": len(f.faults), "names": [x.name for x in f.faults]},
    }
