"""The world model: obstacles, their motion, and distance / beam-cone queries (paper §3.2).

Obstacles are solid convex sets in the plane (``x`` lateral, ``y`` forward, metres):
:class:`Circle`, :class:`ConvexPolygon` and :class:`Wall` (a segment; with a thickness it is
the solid rectangle around the segment). Each has a stable string ``id``. A
:class:`MovingObstacle` pairs a shape (its *home* geometry) with a motion law that gives
the translation offset (2,) at time t: :class:`Static`, :class:`Linear`, :class:`Waypoints`,
:class:`Periodic`. The :class:`World` is an immutable value; the operator moves an obstacle
with :meth:`World.with_moved`, which returns a new world holding it at that offset.

:meth:`World.at` gives a :class:`PlacedWorld` snapshot (geometry packed into flat arrays)
that answers:

* :meth:`PlacedWorld.distance`: signed distance (negative inside) to the nearest obstacle.
* :meth:`PlacedWorld.cone_query` / :meth:`PlacedWorld.nearest_in_cone`: the nearest
  obstacle point inside a sensor's beam cone — the quantity a real range sensor measures
  (§3.2: "the nearest point of the obstacle lying within beam pattern cone"), which is in
  general *not* the obstacle point nearest to the sensor.

Cone query, derivation
----------------------
The cone with apex a, unit axis u and half-angle α < π/2 is
C = {p : (p − a)·u ≥ |p − a| cos α}, a convex set. For a convex obstacle O we want
min |p − a| over O ∩ C (then compared with the range limit). f(p) = |p − a| is convex, so
the constrained minimiser p* is unique in distance and is one of:

1. the unconstrained nearest point of O, if it lies in C (if p* were interior to C it would
   be a local, hence global, minimiser of f over O);
2. otherwise a point of ∂C, i.e. of one of the two boundary rays r±(t) = a + t v±,
   v± = u rotated by ±α; O ∩ r± is a segment, whose nearest point is its entry point,
   on ∂O.

Polygons and walls are handled edge by edge (every candidate below is a true point of
O ∩ C, and p* is among them): for each edge, (1) its nearest point to a if inside C and
(2) its crossings with r±; plus distance 0 when a lies inside a solid polygon. Vertices
need no separate candidate: a vertex that is the constrained minimiser of an edge ∩ C is
either that edge's unconstrained nearest point or lies on a boundary ray. A ray crossing
exactly at a vertex is kept by an edge-parameter slack ``tol``. Circles use (1) with the
centre direction and (2) with the ray–circle entry root t = c / (b + sqrt(b² − c)),
b = v·(centre − a), c = |centre − a|² − r² (the stable form of b − sqrt(b² − c)).

A broad phase over all (sensor, obstacle) pairs drops those whose bounding circle is out
of range or outside the cone's half-planes, and the zero-thickness walls (whose bounding
circle is as long as the wall) whose *line* is out of range — an exact shortcut: such a
pair has no candidate within range, by a margin far above rounding (``_broad_phase``,
:data:`LINE_SKIP_MARGIN`); the candidates of the surviving pairs are then
evaluated at once as flat numpy arrays (see ``_cone_kernel``). The distance-only query of
the fast loop (``_cone_distance``) evaluates a small narrow phase pair by pair on Python
floats instead, with the same operations and the same bits (``_cone_distance_scalar``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

import numpy as np

from planner._checks import finite_array, non_negative, positive

# -- helpers ------------------------------------------------------------------------------


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr = np.array(arr, dtype=float)
    arr.setflags(write=False)
    return arr


def _check_id(owner: str, value) -> str:
    if not isinstance(value, str) or not value:
        raise ValueError(f"Expected {owner} `id` to be a non-empty string, got {value!r}")
    return value


def _time(name: str, t) -> float:
    try:
        v = float(t)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `{name}` to be a number (s), got {t!r}") from exc
    if not math.isfinite(v):
        raise ValueError(f"Expected `{name}` to be finite (s), got {t!r}")
    return v


# -- obstacle shapes ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Circle:
    """A solid disc.

    Attributes
    ----------
    id : str
        Stable obstacle identifier.
    center : ndarray, shape (2,)
        Centre (x, y) in m (home position; the motion law's offset is added).
    radius : float
        Radius (m), > 0.
    """

    id: str
    center: np.ndarray
    radius: float

    def __post_init__(self):
        _check_id("Circle", self.id)
        c = finite_array(f"{self.id}.center", self.center, (2,))
        object.__setattr__(self, "center", _readonly(c))
        object.__setattr__(self, "radius", positive(f"{self.id}.radius", self.radius))

    def translated(self, offset) -> Circle:
        """This circle moved by ``offset`` (2,) m."""
        return Circle(self.id, self.center + np.asarray(offset, dtype=float), self.radius)


@dataclass(frozen=True, eq=False)
class ConvexPolygon:
    """A solid convex polygon.

    Attributes
    ----------
    id : str
        Stable obstacle identifier.
    vertices : ndarray, shape (k, 2)
        Vertices (x, y) in m, k >= 3, stored counter-clockwise (either order is accepted
        and clockwise input is reversed). The polygon must be simple, convex and of
        non-zero area; exactly collinear vertices are allowed, consecutive duplicates not.
    """

    id: str
    vertices: np.ndarray

    def __post_init__(self):
        _check_id("ConvexPolygon", self.id)
        name = f"{self.id}.vertices"
        v = finite_array(name, self.vertices, (None, 2))
        if v.shape[0] < 3:
            raise ValueError(f"Expected `{name}` to hold at least 3 vertices, got {v.shape[0]}")
        e = np.roll(v, -1, axis=0) - v
        if np.any(np.hypot(e[:, 0], e[:, 1]) == 0.0):
            raise ValueError(f"Expected polygon {self.id!r} to have no repeated vertices")
        area2 = float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - np.roll(v[:, 0], -1) * v[:, 1]))
        if area2 == 0.0:
            raise ValueError(f"Expected polygon {self.id!r} to have non-zero area")
        if area2 < 0.0:  # clockwise: reverse to counter-clockwise
            v = v[::-1].copy()
            e = np.roll(v, -1, axis=0) - v
        en = np.roll(e, -1, axis=0)
        turn_cross = e[:, 0] * en[:, 1] - e[:, 1] * en[:, 0]
        turn = np.arctan2(turn_cross, np.sum(e * en, axis=1))
        # Convex and simple ⇔ every turn is left (or straight) and the turns sum to one
        # full revolution (a star polygon winds 2, 3, ... times).
        if np.any(turn_cross < 0.0) or round(float(np.sum(turn)) / (2.0 * np.pi)) != 1:
            raise ValueError(
                f"Expected polygon {self.id!r} to be convex and simple, got a non-convex "
                "or self-intersecting vertex list"
            )
        object.__setattr__(self, "vertices", _readonly(v))

    def translated(self, offset) -> ConvexPolygon:
        """This polygon moved by ``offset`` (2,) m."""
        return ConvexPolygon(self.id, self.vertices + np.asarray(offset, dtype=float))


@dataclass(frozen=True, eq=False)
class Wall:
    """A wall: the segment a–b, or with ``thickness`` > 0 the solid rectangle around it.

    Attributes
    ----------
    id : str
        Stable obstacle identifier.
    a, b : ndarray, shape (2,)
        End points (x, y) in m, distinct.
    thickness : float
        Full thickness (m), >= 0; the rectangle extends thickness/2 to either side of a–b
        (not beyond the end points). 0 is a zero-width segment (no inside).
    """

    id: str
    a: np.ndarray
    b: np.ndarray
    thickness: float = 0.0

    def __post_init__(self):
        _check_id("Wall", self.id)
        a = finite_array(f"{self.id}.a", self.a, (2,))
        b = finite_array(f"{self.id}.b", self.b, (2,))
        if np.array_equal(a, b):
            raise ValueError(f"Expected wall {self.id!r} to have distinct end points, got {a}")
        th = non_negative(f"{self.id}.thickness", self.thickness)
        object.__setattr__(self, "a", _readonly(a))
        object.__setattr__(self, "b", _readonly(b))
        object.__setattr__(self, "thickness", th)

    def translated(self, offset) -> Wall:
        """This wall moved by ``offset`` (2,) m."""
        off = np.asarray(offset, dtype=float)
        return Wall(self.id, self.a + off, self.b + off, self.thickness)

    def outline(self) -> np.ndarray:
        """Boundary vertices (k, 2) m: (a, b) for a segment, the CCW rectangle otherwise."""
        if self.thickness == 0.0:
            return np.stack([self.a, self.b])
        d = self.b - self.a
        n = np.array([-d[1], d[0]]) / np.hypot(d[0], d[1]) * (0.5 * self.thickness)
        return np.stack([self.a - n, self.b - n, self.b + n, self.a + n])


Obstacle = Circle | ConvexPolygon | Wall


# -- motion laws --------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class Static:
    """No motion: the obstacle sits at a constant ``offset`` (2,) m from its home geometry."""

    offset: np.ndarray = (0.0, 0.0)  # type: ignore[assignment]

    def __post_init__(self):
        object.__setattr__(self, "offset", _readonly(finite_array("offset", self.offset, (2,))))

    def at(self, t: float) -> np.ndarray:
        """Offset (2,) m at time ``t`` (s)."""
        _time("t", t)
        return self.offset

    def delayed(self, dt: float) -> Static:
        """The same (no) motion ``dt`` seconds later: itself."""
        _time("dt", dt)
        return self

    @property
    def rest_span(self) -> tuple[float, float]:
        """(a, b) s: the offset is the same at every t <= a, and at every t >= b (here
        always: (inf, -inf))."""
        return (math.inf, -math.inf)

    @property
    def is_static(self) -> bool:
        return True


@dataclass(frozen=True, eq=False)
class Linear:
    """Straight-line motion at constant velocity between a start and an optional stop time.

    offset(t) = start + velocity · (clip(t, start_time, stop_time) − start_time): the
    obstacle waits at ``start`` before ``start_time`` and holds still after ``stop_time``.

    Attributes
    ----------
    start : ndarray, shape (2,)
        Offset at ``start_time`` (m).
    velocity : ndarray, shape (2,)
        Velocity (m/s).
    start_time : float
        Time the motion begins (s).
    stop_time : float or None
        Time it ends (s), >= start_time; None: never stops.
    """

    start: np.ndarray
    velocity: np.ndarray
    start_time: float = 0.0
    stop_time: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "start", _readonly(finite_array("start", self.start, (2,))))
        v = finite_array("velocity", self.velocity, (2,))
        object.__setattr__(self, "velocity", _readonly(v))
        t0 = _time("start_time", self.start_time)
        object.__setattr__(self, "start_time", t0)
        if self.stop_time is not None:
            t1 = _time("stop_time", self.stop_time)
            if t1 < t0:
                raise ValueError(
                    f"Expected `stop_time` >= `start_time` = {t0:g} s, got {self.stop_time!r}"
                )
            object.__setattr__(self, "stop_time", t1)

    @property
    def rest_span(self) -> tuple[float, float]:
        """(a, b) s: the offset is the same at every t <= a (it waits at ``start``), and at
        every t >= b (it holds after ``stop_time``; inf if it never stops)."""
        return (self.start_time, math.inf if self.stop_time is None else self.stop_time)

    def delayed(self, dt: float) -> Linear:
        """The same motion ``dt`` seconds later: offset'(t) = offset(t − dt)."""
        dt = _time("dt", dt)
        stop = None if self.stop_time is None else self.stop_time + dt
        return Linear(self.start, self.velocity, self.start_time + dt, stop)

    def at(self, t: float) -> np.ndarray:
        """Offset (2,) m at time ``t`` (s)."""
        t = _time("t", t)
        t_end = math.inf if self.stop_time is None else self.stop_time
        return self.start + self.velocity * (min(max(t, self.start_time), t_end) - self.start_time)

    @cached_property
    def _floats(self) -> tuple[float, float, float, float, float, float]:
        """(start x, y, velocity x, y, start time, stop time or inf) as Python floats."""
        t_end = math.inf if self.stop_time is None else self.stop_time
        sx, sy = self.start.tolist()
        vx, vy = self.velocity.tolist()
        return sx, sy, vx, vy, self.start_time, t_end

    def _offset(self, t: float) -> tuple[float, float]:
        """:meth:`at` for a checked float ``t``, on Python floats: the same operations
        (start + velocity · elapsed, per component), so the same bits."""
        sx, sy, vx, vy, t0, t1 = self._floats
        dt = min(max(t, t0), t1) - t0
        return sx + vx * dt, sy + vy * dt

    @property
    def is_static(self) -> bool:
        return False


@dataclass(frozen=True, eq=False)
class Waypoints:
    """Piecewise-linear motion through timed waypoints, holding at the first and last.

    Attributes
    ----------
    times : ndarray, shape (k,)
        Waypoint times (s), strictly increasing, k >= 1.
    positions : ndarray, shape (k, 2)
        Offsets (m) at those times.
    """

    times: np.ndarray
    positions: np.ndarray

    def __post_init__(self):
        t = finite_array("times", self.times, (None,))
        if t.size < 1:
            raise ValueError("Expected `times` to hold at least 1 waypoint, got 0")
        if np.any(np.diff(t) <= 0.0):
            raise ValueError("Expected `times` to be strictly increasing")
        p = finite_array("positions", self.positions, (t.size, 2))
        object.__setattr__(self, "times", _readonly(t))
        object.__setattr__(self, "positions", _readonly(p))

    @property
    def rest_span(self) -> tuple[float, float]:
        """(a, b) s: the offset is the same at every t <= a (the first waypoint's time), and
        at every t >= b (the last's)."""
        return (float(self.times[0]), float(self.times[-1]))

    def delayed(self, dt: float) -> Waypoints:
        """The same motion ``dt`` seconds later: offset'(t) = offset(t − dt)."""
        return Waypoints(self.times + _time("dt", dt), self.positions)

    def at(self, t: float) -> np.ndarray:
        """Offset (2,) m at time ``t`` (s): linear interpolation, constant outside."""
        t = _time("t", t)
        return np.array(
            [
                np.interp(t, self.times, self.positions[:, 0]),
                np.interp(t, self.times, self.positions[:, 1]),
            ]
        )

    @property
    def is_static(self) -> bool:
        return False


@dataclass(frozen=True, eq=False)
class Periodic:
    """Harmonic motion: offset(t) = center + amplitude ⊙ sin(2π t / period + phase).

    Equal amplitudes with phases (π/2, 0) trace a circle; phase (0, 0) a line.

    Attributes
    ----------
    center : ndarray, shape (2,)
        Mean offset (m).
    amplitude : ndarray, shape (2,)
        Amplitude per axis (m).
    period : float
        Period (s), > 0.
    phase : ndarray, shape (2,)
        Phase per axis (rad); a scalar is used for both axes.
    """

    center: np.ndarray
    amplitude: np.ndarray
    period: float
    phase: np.ndarray = (0.0, 0.0)  # type: ignore[assignment]

    def __post_init__(self):
        object.__setattr__(self, "center", _readonly(finite_array("center", self.center, (2,))))
        a = finite_array("amplitude", self.amplitude, (2,))
        object.__setattr__(self, "amplitude", _readonly(a))
        object.__setattr__(self, "period", positive("period", self.period))
        ph = finite_array("phase", np.broadcast_to(np.asarray(self.phase, dtype=float), (2,)))
        object.__setattr__(self, "phase", _readonly(ph))

    @property
    def rest_span(self) -> tuple[float, float]:
        """(a, b) s as for the other laws: a periodic motion never rests, (-inf, inf)."""
        return (-math.inf, math.inf)

    def delayed(self, dt: float) -> Periodic:
        """The same motion ``dt`` seconds later: offset'(t) = offset(t − dt), the phase
        moved by −2π dt / period."""
        shift = 2.0 * np.pi * _time("dt", dt) / self.period
        return Periodic(self.center, self.amplitude, self.period, self.phase - shift)

    def at(self, t: float) -> np.ndarray:
        """Offset (2,) m at time ``t`` (s)."""
        t = _time("t", t)
        return self.center + self.amplitude * np.sin(2.0 * np.pi * t / self.period + self.phase)

    @property
    def is_static(self) -> bool:
        return False


MotionLaw = Static | Linear | Waypoints | Periodic


@dataclass(frozen=True, eq=False)
class MovingObstacle:
    """An obstacle shape (home geometry) and the motion law that translates it."""

    shape: Obstacle
    motion: MotionLaw = Static()

    def __post_init__(self):
        if not isinstance(self.shape, Circle | ConvexPolygon | Wall):
            raise ValueError(
                f"Expected `shape` to be a Circle, ConvexPolygon or Wall, got "
                f"{type(self.shape).__name__}"
            )
        if not isinstance(self.motion, Static | Linear | Waypoints | Periodic):
            raise ValueError(
                f"Expected `motion` to be Static, Linear, Waypoints or Periodic, got "
                f"{type(self.motion).__name__}"
            )

    @property
    def id(self) -> str:
        return self.shape.id

    def delayed(self, dt: float) -> MovingObstacle:
        """The same obstacle moving ``dt`` seconds later (s)."""
        return MovingObstacle(self.shape, self.motion.delayed(dt))


# -- packed geometry ----------------------------------------------------------------------


LINE_SKIP_MARGIN = 1e-9
"""Relative rounding margin (dimensionless) of the broad phase's wall-line test: a pair is
dropped only if the apex is farther from the wall's line than the range R by more than
``LINE_SKIP_MARGIN · (1 + 1.5 R + |p0| + |d| + 1.5 (|b| + r))`` (1-norms of the edge start,
edge vector and bounding circle, m), orders of magnitude above the ~1e-15 relative
rounding of the narrow phase's candidates and of the test itself, so dropping the pair
changes no result (see :func:`_broad_phase`)."""


class _Geometry(NamedTuple):
    """All obstacles as flat arrays (obstacle index = position in the world's list).

    Edge groups: one group per polygon / wall, its edges stored contiguously, CCW for
    polygons; groups appear in obstacle order. ``obs_py`` and ``edge_py`` repeat the
    translation-invariant fields as Python floats for the scalar narrow phase
    (:func:`_cone_distance_scalar`), so a query on a few pairs converts nothing per call.
    """

    circ_c: np.ndarray  # (nc, 2) centres
    circ_r: np.ndarray  # (nc,) radii
    circ_owner: np.ndarray  # (nc,) obstacle index
    edge_p0: np.ndarray  # (ne, 2) edge start points
    edge_d: np.ndarray  # (ne, 2) edge vectors p1 − p0
    edge_inv_len2: np.ndarray  # (ne,) 1 / |d|²
    edge_owner: np.ndarray  # (ne,) obstacle index
    grp_owner: np.ndarray  # (ng,) obstacle index
    grp_count: np.ndarray  # (ng,) edges per group
    grp_solid: np.ndarray  # (ng,) bool: has an inside (polygon, thick wall)
    grp_start: np.ndarray  # (ng,) first edge index of each group
    grp_single: bool  # every group has one edge (zero-thickness walls only)
    grp_any_solid: bool  # some group has an inside
    obs_circle: np.ndarray  # (n,) circle index, −1 for polygons / walls
    obs_edge_start: np.ndarray  # (n,) first edge index (0 for circles)
    obs_edge_count: np.ndarray  # (n,) number of edges (0 for circles)
    obs_solid: np.ndarray  # (n,) bool: polygon or thick wall
    bound_c: np.ndarray  # (n, 2) bounding-circle centres
    bound_r: np.ndarray  # (n,) bounding-circle radii
    bound_rows: np.ndarray  # (2, 2n): [[x..., −y...], [y..., x...]] of the centres
    obs_py: tuple  # (n,) of (edge start, edge count, solid, bounding radius); count 0: circle
    edge_py: tuple  # (ne,) of (d_x, d_y, 1 / |d|²)
    line_obs: np.ndarray  # (nl,) obstacle index of each zero-thickness wall
    line_nrm: np.ndarray  # (2, n) unit normal n̂ of each such wall's line, 0 for others
    line_c: np.ndarray  # (n,) p0·n̂ (m): the line is {p : p·n̂ = line_c}; 0 for others
    line_slack: np.ndarray  # (n,) rounding slack of the line test (m), inf for others

    def translated(self, offsets: np.ndarray) -> _Geometry:
        """Every obstacle j moved by offsets[j] (n, 2).

        A pure shift: the positions (centres, edge starts, bounding centres and their
        projection rows, wall lines) move by ``+ offsets[j]``; the translation-invariant
        fields (radii, edge vectors, counts, their Python-float copies) are shared.
        """
        bc = self.bound_c + offsets
        line_c, line_slack = self.line_c, self.line_slack
        if self.line_obs.size and np.count_nonzero(offsets[self.line_obs]):  # a wall moved
            nrm = self.line_nrm  # the lines move by off·n̂; p0 and b by |off| at most
            line_c = line_c + (offsets[:, 0] * nrm[0] + offsets[:, 1] * nrm[1])
            line_slack = line_slack + (2.5 * LINE_SKIP_MARGIN) * np.abs(offsets).sum(axis=1)
            line_slack.setflags(write=False)
        return self._replace(
            circ_c=self.circ_c + offsets[self.circ_owner],
            edge_p0=self.edge_p0 + offsets[self.edge_owner],
            bound_c=bc,
            bound_rows=_bound_rows(bc),
            line_c=line_c,
            line_slack=line_slack,
        )


def _bound_rows(bc: np.ndarray) -> np.ndarray:
    """u @ rows = [b·u for each centre b, b·u⊥ for each b] with u⊥ = (u_y, −u_x).

    ``bc`` (n, 2) centres; returns the C-contiguous (2, 2n) [[x..., −y...], [y..., x...]].
    """
    n = bc.shape[0]
    rows = np.empty((2, 2 * n))
    x, y = bc[:, 0], bc[:, 1]
    rows[0, :n] = x
    np.negative(y, out=rows[0, n:])
    rows[1, :n] = y
    rows[1, n:] = x
    return rows


def _pack(shapes: tuple[Obstacle, ...]) -> _Geometry:
    n = len(shapes)
    cc, cr, co = [], [], []
    p0, dd, eo = [], [], []
    go, gn, gs, gst = [], [], [], []
    lines = []  # zero-thickness walls
    obs_circle = np.full(n, -1, dtype=np.intp)
    obs_start = np.zeros(n, dtype=np.intp)
    obs_count = np.zeros(n, dtype=np.intp)
    obs_solid = np.zeros(n, dtype=bool)
    bc = np.zeros((n, 2))
    br = np.zeros(n)
    n_edges = 0
    for j, sh in enumerate(shapes):
        if isinstance(sh, Circle):
            obs_circle[j] = len(cc)
            cc.append(sh.center)
            cr.append(sh.radius)
            co.append(j)
            bc[j], br[j] = sh.center, sh.radius
            continue
        if isinstance(sh, Wall):
            verts, solid = sh.outline(), sh.thickness > 0.0
        else:
            verts, solid = sh.vertices, True
        if solid:  # closed CCW boundary
            starts, vecs = verts, np.roll(verts, -1, axis=0) - verts
        else:  # a zero-thickness wall: the single edge a → b
            starts, vecs = verts[:1], verts[1:] - verts[:1]
        p0.append(starts)
        dd.append(vecs)
        eo.extend([j] * len(starts))
        go.append(j)
        gn.append(len(starts))
        gs.append(solid)
        gst.append(n_edges)
        if not solid:
            lines.append(j)
        obs_start[j], obs_count[j], obs_solid[j] = n_edges, len(starts), solid
        n_edges += len(starts)
        mid = 0.5 * (verts.min(axis=0) + verts.max(axis=0))
        bc[j], br[j] = mid, float(np.max(np.hypot(*(verts - mid).T)))
    e2 = np.zeros((0, 2))
    edge_d = np.concatenate(dd) if dd else e2
    edge_p0 = np.concatenate(p0) if p0 else e2
    edge_inv_len2 = 1.0 / np.sum(edge_d * edge_d, axis=1) if dd else np.zeros(0)
    obs_py = tuple(
        zip(obs_start.tolist(), obs_count.tolist(), obs_solid.tolist(), br.tolist(), strict=True)
    )
    # Zero-thickness walls: the line through each one's single edge (see _broad_phase).
    line_obs = np.array(lines, dtype=np.intp)
    line_nrm = np.zeros((2, n))
    line_c = np.zeros(n)
    line_slack = np.full(n, np.inf)
    if line_obs.size:
        le = obs_start[line_obs]
        ld, lp = edge_d[le], edge_p0[le]
        nrm = np.stack([-ld[:, 1], ld[:, 0]]) / np.hypot(ld[:, 0], ld[:, 1])
        line_nrm[:, line_obs] = nrm
        line_c[line_obs] = lp[:, 0] * nrm[0] + lp[:, 1] * nrm[1]
        # |p0| + |d| + 1.5 (|b| + r) (1-norms, m) bounds the coordinates of the edge and of
        # any apex passing the range test |b − a| <= R + r (the R term is in _broad_phase).
        scale = np.abs(lp).sum(axis=1) + np.abs(ld).sum(axis=1)
        scale += 1.5 * (np.abs(bc[line_obs]).sum(axis=1) + br[line_obs])
        line_slack[line_obs] = LINE_SKIP_MARGIN * (1.0 + scale)
    br.setflags(write=False)  # derived thresholds are memoised on identity (_reaches)
    line_slack.setflags(write=False)
    edge_py = tuple(
        (x, y, il) for (x, y), il in zip(edge_d.tolist(), edge_inv_len2.tolist(), strict=True)
    )
    return _Geometry(
        circ_c=np.array(cc, dtype=float).reshape(-1, 2),
        circ_r=np.array(cr, dtype=float),
        circ_owner=np.array(co, dtype=np.intp),
        edge_p0=edge_p0,
        edge_d=edge_d,
        edge_inv_len2=edge_inv_len2,
        edge_owner=np.array(eo, dtype=np.intp),
        grp_owner=np.array(go, dtype=np.intp),
        grp_count=np.array(gn, dtype=np.intp),
        grp_solid=np.array(gs, dtype=bool),
        grp_start=np.array(gst, dtype=np.intp),
        grp_single=all(c == 1 for c in gn),
        grp_any_solid=any(gs),
        obs_circle=obs_circle,
        obs_edge_start=obs_start,
        obs_edge_count=obs_count,
        obs_solid=obs_solid,
        bound_c=bc,
        bound_r=br,
        bound_rows=_bound_rows(bc),
        obs_py=obs_py,
        edge_py=edge_py,
        line_obs=line_obs,
        line_nrm=line_nrm,
        line_c=line_c,
        line_slack=line_slack,
    )


# -- query results ------------------------------------------------------------------------


@dataclass(frozen=True)
class ConeHit:
    """The nearest obstacle point inside one beam cone.

    Attributes
    ----------
    distance : float
        |point − apex| (m), >= 0 (0 when the apex is inside an obstacle).
    point : tuple[float, float]
        The obstacle point (x, y) (m).
    obstacle_id : str
        Which obstacle it belongs to.
    """

    distance: float
    point: tuple[float, float]
    obstacle_id: str


@dataclass(frozen=True, eq=False)
class ConeHits:
    """Cone-query results for k cones (misses have distance inf, point NaN, obstacle −1).

    Attributes
    ----------
    distance : ndarray, shape (k,)
        Distance from each apex to the nearest obstacle point in its cone (m), inf if none
        within ``max_range``.
    point : ndarray, shape (k, 2)
        That point (x, y) (m); NaN for misses.
    obstacle : ndarray, shape (k,)
        Index into ``ids`` of the obstacle hit, −1 for misses.
    ids : tuple[str, ...]
        Obstacle ids of the placed world, in index order.
    """

    distance: np.ndarray
    point: np.ndarray
    obstacle: np.ndarray
    ids: tuple[str, ...]

    @property
    def hit(self) -> np.ndarray:
        """Boolean mask (k,) of cones that see an obstacle within range."""
        return self.obstacle >= 0

    @property
    def obstacle_ids(self) -> tuple[str | None, ...]:
        """Obstacle id per cone (k,), None for misses."""
        return tuple(self.ids[j] if j >= 0 else None for j in self.obstacle.tolist())

    def __len__(self) -> int:
        return self.distance.shape[0]

    def __getitem__(self, i: int) -> ConeHit | None:
        j = int(self.obstacle[i])
        if j < 0:
            return None
        p = self.point[i]
        return ConeHit(float(self.distance[i]), (float(p[0]), float(p[1])), self.ids[j])


# -- the kernels --------------------------------------------------------------------------


# Candidate kinds of the cone kernel (for recovering the winning point).
_C_NEAR, _E_NEAR, _RAY_P, _RAY_M, _INSIDE = 0, 1, 2, 3, 4
_SIGN = np.array([[1.0], [-1.0]])  # rows: the boundary rays v+ and v−


class _Broad(NamedTuple):
    """Surviving (sensor, obstacle) pairs of the broad phase and its frame quantities.

    si, oj : (m,) sensor and obstacle index of each pair, sensor-major; along, lat, d2 :
    (k, n) (b − a)·u, (b − a)·u⊥ and |b − a|² for every pair (m, m²).
    """

    si: np.ndarray
    oj: np.ndarray
    along: np.ndarray
    lat: np.ndarray
    d2: np.ndarray


_REACH_MEMO: dict = {}
_REACH_MEMO_SIZE = 8
"""Entries kept by :func:`_reaches` (a speed setting: a fast loop asks with the same few
sensor arrays and obstacle geometries every cycle)."""
_REACH_MEMO_MAX_PAIRS = 4096
"""Largest sensors × obstacles query whose thresholds :func:`_reaches` keeps (bounds the
memo's memory; for larger queries recomputing them is a small part of the work)."""


def _frozen(arr: np.ndarray) -> bool:
    """Whether ``arr`` can never change: read-only and owning its data (not a view)."""
    return not arr.flags.writeable and arr.base is None


def _reaches(g: _Geometry, max_range: np.ndarray):
    """Thresholds of the broad phase for ranges ``max_range`` (k,) (m) on geometry ``g``.

    Returns (R + r)² (k, n) (m², range test on the bounding circles) and
    R (1 + 1.5 margin) + slack (k, n) (m, the wall-line test; None without such walls).
    Memoised on the identity of the arrays they derive from when those can never change
    (read-only and owning their data, as a sensor array's and a packed geometry's are).
    """
    r, slack = g.bound_r, g.line_slack
    key = (id(max_range), id(r), id(slack))
    hit = _REACH_MEMO.get(key)
    if hit is not None and hit[0] is max_range and hit[1] is r and hit[2] is slack:
        return hit[3], hit[4]
    reach = max_range[:, None] + r
    reach2 = reach * reach
    line = None
    if g.line_obs.size:
        line = (max_range * (1.0 + 1.5 * LINE_SKIP_MARGIN))[:, None] + slack
    if (
        reach2.size <= _REACH_MEMO_MAX_PAIRS
        and _frozen(max_range)
        and _frozen(r)
        and _frozen(slack)
    ):
        if len(_REACH_MEMO) >= _REACH_MEMO_SIZE:
            _REACH_MEMO.clear()
        _REACH_MEMO[key] = (max_range, r, slack, reach2, line)
    return reach2, line


def _broad_phase(g: _Geometry, apex, axis, cos_a, sin_a, max_range) -> _Broad | None:
    """Pairs whose bounding circle can meet the cone (see :func:`_cone_kernel`), or None.

    A zero-thickness wall (edge p0 + t d) is also dropped when the apex a lies farther
    than the range from the wall's *line* (|a·n̂ − p0·n̂| > R + slack, see
    :data:`LINE_SKIP_MARGIN`): its bounding circle is as long as the wall, but every
    candidate of the narrow phase is then beyond the range, the edge's nearest point
    (|q| >= the line distance) as well as its ray crossings (|s| = |cross(w, d)| / |cross(v,
    d)| >= |cross(w, d)| / |d| for a unit ray v, whatever the angle), up to rounding far
    below the margin; so the results do not change, bit for bit.
    """
    k = apex.shape[0]
    n = g.bound_r.shape[0]
    if k == 0 or n == 0:
        return None
    proj = axis @ g.bound_rows  # (k, 2n): b·u, then b·u⊥
    m = axis * apex  # (u_x a_x, u_y a_y)
    along = proj[:, :n] - (m[:, 0] + m[:, 1])[:, None]  # (b − a)·u, (k, n)
    m = axis[:, ::-1] * apex  # (u_y a_x, u_x a_y)
    lat = proj[:, n:] - (m[:, 0] - m[:, 1])[:, None]  # (b − a)·u⊥
    d2 = along * along + lat * lat
    reach2, line_reach = _reaches(g, max_range)
    keep = d2 <= reach2
    if line_reach is not None:  # zero-thickness walls: the apex's distance to the line
        keep &= np.abs(apex @ g.line_nrm - g.line_c) <= line_reach  # true for the others
    if not keep.any():  # nothing in range: the cone tests would drop nothing more
        return None
    r = g.bound_r
    keep &= along >= -r
    keep &= np.abs(lat) * cos_a[:, None] - along * sin_a[:, None] <= r
    si, oj = np.nonzero(keep)
    if si.size == 0:
        return None
    return _Broad(si, oj, along, lat, d2)


def _cone_candidates(g: _Geometry, apex, axis, cos_a, sin_a, tol, broad: _Broad):
    """Candidate points of k cones for the broad phase's pairs (:func:`_cone_kernel`).

    Returns ``(d_all, s_all, o_parts, elem_parts, block_kind, block_end, vx, vy)``:
    candidate distances (c,) and their sensors (c,) (flat), and the per-block pieces that
    recover the winning obstacle and point.
    """
    si, oj, along, lat, d2 = broad
    ux, uy = axis[:, 0], axis[:, 1]
    ax_, ay_ = apex[:, 0], apex[:, 1]
    r = g.bound_r
    cos_tol = cos_a - tol
    inf = np.inf
    # The boundary rays' directions, rows v+ and v− (2, k).
    vx = ux * cos_a + _SIGN * (uy * sin_a)
    vy = uy * cos_a - _SIGN * (ux * sin_a)
    d_parts, s_parts, o_parts, elem_parts = [], [], [], []
    block_kind, block_end = [], []  # candidate kind of each block and its end offset
    n_cand = 0
    circ = g.obs_circle[oj]
    is_c = circ >= 0

    with np.errstate(invalid="ignore", divide="ignore"):
        if is_c.any():  # -- circles, from the broad-phase frame quantities ----------------
            cs, co = si[is_c], oj[is_c]
            al, la, w2 = along[cs, co], lat[cs, co], d2[cs, co]
            rad = r[co]
            w = np.sqrt(w2)
            cc = w2 - rad * rad  # < 0: apex inside
            d_parts.append(np.where(cc <= 0.0, 0.0, np.where(al >= w * cos_tol[cs], w - rad, inf)))
            b = (al * cos_a[cs]) + _SIGN * (la * sin_a[cs])  # v± · (centre − apex), (2, m)
            disc = b * b - cc
            ok = (disc >= 0.0) & (b > 0.0) & (cc >= 0.0)
            t = np.where(ok, cc / (b + np.sqrt(np.abs(disc))), inf)  # entry root, stable form
            d_parts.append(t.ravel())
            s_parts += [cs, cs, cs]
            o_parts += [co, co, co]
            m = cs.size
            block_kind += [_C_NEAR, _RAY_P, _RAY_M]
            block_end += [n_cand + m, n_cand + 2 * m, n_cand + 3 * m]
            n_cand += 3 * m
            ci = circ[is_c]
            elem_parts += [ci, ci, ci]

        if not is_c.all():  # -- polygon / wall edges: one candidate per (sensor, edge) ----
            pe, oe = si[~is_c], oj[~is_c]
            cnt = g.obs_edge_count[oe]
            first = np.cumsum(cnt) - cnt  # where each pair's edges start in the flat list
            ei = np.repeat(g.obs_edge_start[oe] - first, cnt)  # edge index − flat position
            ei += np.arange(ei.size)
            es, eo = np.repeat(pe, cnt), np.repeat(oe, cnt)
            dx, dy = g.edge_d[ei].T
            p0x, p0y = g.edge_p0[ei].T
            eux, euy = ux[es], uy[es]
            wx = p0x - ax_[es]  # edge start − apex
            wy = p0y - ay_[es]
            t = np.minimum(np.maximum(-(wx * dx + wy * dy) * g.edge_inv_len2[ei], 0.0), 1.0)
            qx, qy = wx + t * dx, wy + t * dy  # nearest edge point − apex
            q = np.sqrt(qx * qx + qy * qy)
            d_parts.append(np.where(qx * eux + qy * euy >= q * cos_tol[es], q, inf))
            cwd = wx * dy - wy * dx  # cross(w, d) >= 0 ⇔ apex left of (inside) a CCW edge
            rvx, rvy = vx[:, es], vy[:, es]  # (2, me)
            den = rvx * dy - rvy * dx  # cross(v, d); 0 when parallel (then te is inf/NaN)
            s = cwd / den  # apex + s v = p0 + te d
            te = (wx * rvy - wy * rvx) / den
            s = np.where((te >= -tol) & (te <= 1.0 + tol) & (s >= 0.0), s, inf)
            d_parts.append(s.ravel())
            s_parts += [es, es, es]
            o_parts += [eo, eo, eo]
            m = es.size
            block_kind += [_E_NEAR, _RAY_P, _RAY_M]
            block_end += [n_cand + m, n_cand + 2 * m, n_cand + 3 * m]
            n_cand += 3 * m
            elem_parts += [ei, ei, ei]
            solid = g.obs_solid[oe]
            if solid.any():  # apex inside a solid polygon: all its edges have it on the left
                inside = (np.minimum.reduceat(cwd, first) >= 0.0) & solid
                d_parts.append(np.where(inside, 0.0, inf))
                s_parts.append(pe)
                o_parts.append(oe)
                block_kind.append(_INSIDE)
                block_end.append(n_cand + pe.size)
                elem_parts.append(oe)

    return (
        np.concatenate(d_parts),
        np.concatenate(s_parts),
        o_parts,
        elem_parts,
        block_kind,
        block_end,
        vx,
        vy,
    )


SCALAR_MAX_WORK = 100
"""Largest narrow phase (circle pairs + polygon / wall edges of the surviving pairs) that
:func:`_cone_distance` evaluates with Python floats rather than numpy arrays: below it the
fixed cost of ~80 array operations dominates (the two cost about the same at ~100 on the
testbed's 20-44 IR). A speed setting only: both paths give the same bits."""


SCALAR_EDGE_LIST = 400
"""Most edges in a world for which :func:`_cone_distance_scalar` converts every edge start
to Python floats once per query rather than each surviving pair's edges (a speed setting:
the same values either way)."""


def _cone_distance(
    g: _Geometry, apex, axis, cos_a, sin_a, max_range, tol, *, scalar_max=SCALAR_MAX_WORK
) -> np.ndarray:
    """Distance (k,) to the nearest obstacle point in each cone (inf: none within range).

    The distances of :func:`_cone_kernel` (the same values; a zero takes its sign from
    the last zero candidate, as ``np.minimum.at`` does), without the sort that identifies
    the winning obstacle and point: a binary sensor needs only the distance. A narrow
    phase of at most ``scalar_max`` circle pairs + edges runs on Python floats
    (:func:`_cone_distance_scalar`), a larger one on arrays; ``scalar_max=-1`` forces the
    arrays.
    """
    broad = _broad_phase(g, apex, axis, cos_a, sin_a, max_range)
    if broad is None:
        return np.full(apex.shape[0], np.inf)
    if broad.si.size <= scalar_max:  # cheap bound first: work >= pairs
        oj = broad.oj.tolist()
        obs = g.obs_py
        work = 0
        for j in oj:
            work += obs[j][1] or 1
        if work <= scalar_max:
            return _cone_distance_scalar(g, apex, axis, cos_a, sin_a, max_range, tol, broad, oj)
    cand = _cone_candidates(g, apex, axis, cos_a, sin_a, tol, broad)
    dist = np.full(apex.shape[0], np.inf)
    np.minimum.at(dist, cand[1], cand[0])
    dist[dist > max_range] = np.inf
    return dist


def _cone_distance_scalar(g, apex, axis, cos_a, sin_a, max_range, tol, broad, oj) -> np.ndarray:
    """:func:`_cone_distance` on Python floats, pair by pair (for small narrow phases).

    The same candidates as :func:`_cone_candidates` with the same floating-point
    operations, so the same bits: a minimum is exact in any order, except for the sign of
    a zero, which ``np.minimum.at`` takes from the last zero candidate in block order
    (circles, edge nearest points, v+ crossings, v− crossings, insides); only a crossing
    can be −0 (apex on the edge's line), so those are tracked. Per pair of sensor (apex a,
    axis u, rays v± = u cos α ± u⊥ sin α) and obstacle,

    * circle (centre c, radius ρ; w = |c − a| from the broad phase): 0 if a is inside,
      w − ρ if c − a is in the cone, and each ray's entry root c / (b + sqrt(b² − c)),
      b = v±·(c − a), c = w² − ρ²;
    * polygon / wall edge p0 + t d: its nearest point to a (t clipped to [0, 1]) if in the
      cone, and its crossings a + s v± = p0 + t d with t in [−tol, 1 + tol], s >= 0; 0 if a
      is left of every edge of a solid one.
    """
    sqrt, inf = math.sqrt, math.inf
    R = max_range.tolist()
    # Nearest candidate so far per sensor, starting just beyond range: a candidate counts
    # only if below it (<= R), which skips the rest of its tests for far edges.
    dist = np.nextafter(max_range, inf).tolist()
    A, U = apex.tolist(), axis.tolist()
    CA, SA = cos_a.tolist(), sin_a.tolist()
    along, lat, d2 = broad.along, broad.lat, broad.d2
    obs, edges, p0 = g.obs_py, g.edge_py, g.edge_p0
    if p0.shape[0] <= SCALAR_EDGE_LIST:  # all edge starts as floats at once
        p0 = p0.tolist()
    t_lo, t_hi = -tol, 1.0 + tol
    inside_of = set()  # sensors inside a solid polygon: +0 whatever else is found
    zero_cross = {}  # sensor → [sign of its last zero crossing of v+, of v−] (rare)
    for s, j in zip(broad.si.tolist(), oj, strict=True):
        if s in inside_of:
            continue
        best = dist[s]
        ca, sa = CA[s], SA[s]
        cos_tol = ca - tol
        e0, ne, solid, rad = obs[j]
        if ne == 0:  # -- a circle, from the broad-phase frame quantities ------------------
            w2 = d2.item(s, j)
            cc = w2 - rad * rad
            if cc <= 0.0:  # apex inside
                dist[s] = 0.0
                continue
            al, la = along.item(s, j), lat.item(s, j)
            w = sqrt(w2)
            if al >= w * cos_tol and w - rad < best:
                best = w - rad
            x, y = al * ca, la * sa
            for b in (x + y, x - y):  # v± · (centre − apex)
                disc = b * b - cc
                if disc >= 0.0 and b > 0.0:
                    t = cc / (b + sqrt(disc))  # entry root, stable form
                    if t < best:
                        best = t
            dist[s] = best
            continue
        # -- polygon / wall edges ----------------------------------------------------------
        ax_, ay_ = A[s]
        ux, uy = U[s]
        x, y = ux * ca, uy * sa
        v1x, v2x = x + y, x - y  # v+, v−
        x, y = uy * ca, ux * sa
        v1y, v2y = x - y, x + y
        inside = solid
        starts = p0[e0 : e0 + ne]
        for e, (px, py) in enumerate(starts if type(starts) is list else starts.tolist(), e0):
            dx, dy, inv_len2 = edges[e]
            wx, wy = px - ax_, py - ay_  # edge start − apex
            t = -(wx * dx + wy * dy) * inv_len2
            t = 0.0 if t < 0.0 else (1.0 if t > 1.0 else t)
            qx, qy = wx + t * dx, wy + t * dy  # nearest edge point − apex
            q = sqrt(qx * qx + qy * qy)
            if q < best and qx * ux + qy * uy >= q * cos_tol:
                best = q
            cwd = wx * dy - wy * dx  # >= 0 ⇔ apex left of (inside) a CCW edge
            if cwd < 0.0:
                inside = False
            # The crossings a + s v± = p0 + te d (none if parallel, den = 0), v+ then v−.
            den = v1x * dy - v1y * dx
            if den != 0.0:
                sv = cwd / den
                if 0.0 <= sv <= best and t_lo <= (wx * v1y - wy * v1x) / den <= t_hi:
                    best = sv
                    if sv == 0.0:
                        zero_cross.setdefault(s, [None, None])[0] = sv
            den = v2x * dy - v2y * dx
            if den != 0.0:
                sv = cwd / den
                if 0.0 <= sv <= best and t_lo <= (wx * v2y - wy * v2x) / den <= t_hi:
                    best = sv
                    if sv == 0.0:
                        zero_cross.setdefault(s, [None, None])[1] = sv
        if inside:
            inside_of.add(s)
            best = 0.0
        dist[s] = best
    for s, (z_plus, z_minus) in zero_cross.items():
        if dist[s] == 0.0 and s not in inside_of:
            dist[s] = z_plus if z_minus is None else z_minus
    return np.array([d if d <= r else inf for d, r in zip(dist, R, strict=True)])


def _cone_kernel(g: _Geometry, apex, axis, cos_a, sin_a, max_range, tol):
    """Nearest obstacle point in k cones; see the module docstring for the derivation.

    apex, axis : (k, 2) (axis unit); cos_a, sin_a, max_range : (k,). Returns distance (k,)
    (inf where none in range), obstacle index (k,) (−1) and point (k, 2) (NaN).

    Each sensor's frame has the axis u and the right-hand perpendicular u⊥ = (u_y, −u_x);
    the boundary rays are v± = u cos α ± u⊥ sin α. Broad phase over (sensor, obstacle)
    pairs with each obstacle's bounding circle (centre b, radius r; for a circle, itself),
    in that frame (along = (b − a)·u, lat = (b − a)·u⊥): a pair can hit only if
    |b − a| <= R + r (range), along >= −r (C lies ahead of the apex) and
    |lat| cos α − along sin α <= r (C lies between the boundary rays' lines). Circles are
    then finished from the same along / lat; polygon and wall edges are evaluated for the
    surviving pairs only, as flat arrays with the two boundary rays stacked as rows.
    """
    k = apex.shape[0]
    dist = np.full(k, np.inf)
    owner = np.full(k, -1, dtype=np.intp)
    point = np.full((k, 2), np.nan)
    broad = _broad_phase(g, apex, axis, cos_a, sin_a, max_range)
    if broad is None:
        return dist, owner, point
    cand = _cone_candidates(g, apex, axis, cos_a, sin_a, tol, broad)
    d_all, s_all, o_parts, elem_parts, block_kind, block_end, vx, vy = cand
    # -- per-sensor minimum: sort by (sensor, distance), take each sensor's first ---------
    order = np.lexsort((d_all, s_all))
    ss = s_all[order]
    lead = np.empty(ss.size, dtype=bool)
    lead[0] = True
    np.not_equal(ss[1:], ss[:-1], out=lead[1:])
    win, sens = order[lead], ss[lead]
    best = d_all[win]
    ok = best <= max_range[sens]
    if not ok.any():
        return dist, owner, point
    win, sens, best = win[ok], sens[ok], best[ok]
    dist[sens] = best
    owner[sens] = np.concatenate(o_parts)[win]
    # -- the winning points: apex + distance · (unit direction of the candidate) -----------
    kind = np.array(block_kind)[np.searchsorted(block_end, win, side="right")]
    elem = np.concatenate(elem_parts)[win]
    a = apex[sens]
    row = (kind == _RAY_M).astype(np.intp)
    direction = np.empty((sens.size, 2))
    direction[:, 0] = vx[row, sens]  # rays: v±
    direction[:, 1] = vy[row, sens]
    near_c, near_e = kind == _C_NEAR, kind == _E_NEAR
    if near_c.any():  # towards the circle's centre
        direction[near_c] = g.circ_c[elem[near_c]] - a[near_c]
    if near_e.any():  # towards the edge's nearest point
        e = elem[near_e]
        w = g.edge_p0[e] - a[near_e]
        t = np.clip(-np.sum(w * g.edge_d[e], axis=1) * g.edge_inv_len2[e], 0.0, 1.0)
        direction[near_e] = w + t[:, None] * g.edge_d[e]
    norm = np.hypot(direction[:, 0], direction[:, 1])
    norm[norm == 0.0] = 1.0  # zero distance: the point is the apex whatever the direction
    point[sens] = a + (best / norm)[:, None] * direction
    return dist, owner, point


def _distance_columns(g: _Geometry, pts: np.ndarray):
    """Signed distances of pts (k, 2) (m) to each circle and each edge group.

    Returns a list of (k, m) column blocks and the matching list of (m,) obstacle
    indices: circles |p − c| − ρ; edge groups the nearest edge point (edge parameter
    clipped to [0, 1]), negated when p is left of every edge of a solid group.
    """
    cols, owners = [], []
    if g.circ_r.size:
        dx = pts[:, 0:1] - g.circ_c[None, :, 0]
        dy = pts[:, 1:2] - g.circ_c[None, :, 1]
        cols.append(np.hypot(dx, dy) - g.circ_r[None, :])
        owners.append(g.circ_owner)
    if g.grp_owner.size:
        dx, dy = g.edge_d[None, :, 0], g.edge_d[None, :, 1]
        wx = g.edge_p0[None, :, 0] - pts[:, 0:1]
        wy = g.edge_p0[None, :, 1] - pts[:, 1:2]
        # t in [0, 1] (min/max rather than clip: they differ only in the sign of a zero t,
        # which |·| below does not see)
        t = np.minimum(np.maximum(-(wx * dx + wy * dy) * g.edge_inv_len2, 0.0), 1.0)
        de = np.hypot(wx + t * dx, wy + t * dy)
        # one edge per group: the group minimum is that edge's (and no group is solid)
        dg = de if g.grp_single else np.minimum.reduceat(de, g.grp_start, axis=1)
        if g.grp_any_solid:
            cross = np.minimum.reduceat(wx * dy - wy * dx, g.grp_start, axis=1)
            dg = np.where((cross >= 0.0) & g.grp_solid, -dg, dg)
        cols.append(dg)
        owners.append(g.grp_owner)
    return cols, owners


def _distance_kernel(g: _Geometry, pts: np.ndarray):
    """Signed distance (k,) (m, negative inside) and owner (k,) (−1 for an empty world) of
    pts (k, 2) (m): per point, the smallest over obstacles (the first on ties)."""
    k = pts.shape[0]
    cols, owners = _distance_columns(g, pts)
    if not cols:
        return np.full(k, np.inf), np.full(k, -1, dtype=np.intp)
    if len(cols) == 1 and cols[0].shape[1] == 1:  # one obstacle: nothing to choose
        return cols[0][:, 0], np.full(k, owners[0][0], dtype=np.intp)
    cand = np.concatenate(cols, axis=1)
    j = np.argmin(cand, axis=1)
    return cand[np.arange(k), j], np.concatenate(owners)[j]


# -- the world and its snapshots ----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class PlacedWorld:
    """Immutable snapshot of every obstacle placed at one time, with geometric queries.

    Build it with :meth:`World.at` (or :meth:`PlacedWorld.of` for fixed shapes).

    Attributes
    ----------
    t : float
        The time of the snapshot (s).
    home : tuple of Circle | ConvexPolygon | Wall
        The obstacles' home shapes, in world order.
    offsets : ndarray, shape (n, 2)
        Translation of each obstacle from its home shape (m).
    """

    t: float
    home: tuple[Obstacle, ...]
    offsets: np.ndarray
    _geometry: _Geometry

    @classmethod
    def of(cls, *shapes: Obstacle, t: float = 0.0) -> PlacedWorld:
        """A snapshot of the given shapes as they are (no motion).

        The snapshot ``World.static(*shapes).at(t)`` is, without evaluating motion laws:
        every offset is the static +0.
        """
        world = World.static(*shapes)  # validates the shapes and their ids
        t = _time("t", t)
        off = np.zeros((len(world.obstacles), 2))
        off.setflags(write=False)
        return cls(t, world._shapes, off, world._home.translated(off))

    @cached_property
    def obstacles(self) -> tuple[Obstacle, ...]:
        """The placed (translated) shapes, in world order."""
        return tuple(
            sh.translated(off) if off.any() else sh
            for sh, off in zip(self.home, self.offsets, strict=True)
        )

    @cached_property
    def ids(self) -> tuple[str, ...]:
        """Obstacle ids in index order."""
        return tuple(o.id for o in self.home)

    @cached_property
    def _ids_or_none(self) -> tuple[str | None, ...]:
        """``ids`` then None, so that index −1 (no obstacle) looks up None."""
        return (*self.ids, None)

    def distance(self, point):
        """Signed distance to the nearest obstacle (negative inside a solid obstacle).

        Parameters
        ----------
        point : array_like, shape (2,) or (k, 2)
            Query point(s) (x, y) in m.

        Returns
        -------
        (float, str | None) for one point, or (ndarray (k,), tuple of k ids) for k points.
        The distance is inf and the id None when the world is empty. A zero-thickness wall
        has no inside: its distance is never negative.
        """
        p = finite_array("point", point)
        single = p.shape == (2,)
        if not single and (p.ndim != 2 or p.shape[1] != 2):
            raise ValueError(f"Expected `point` to have shape (2,) or (k, 2), got {p.shape}")
        d, j = _distance_kernel(self._geometry, p.reshape(-1, 2))
        if single:
            i = int(j[0])
            return float(d[0]), (self.ids[i] if i >= 0 else None)
        ids = self.ids
        if len(ids) == 1:  # every point's nearest is the one obstacle
            return d, ids * d.shape[0]
        return d, tuple(map(self._ids_or_none.__getitem__, j.tolist()))

    def obstacle_distances(self, points) -> np.ndarray:
        """Signed distance of every point to every obstacle (negative inside a solid one).

        Parameters
        ----------
        points : array_like, shape (k, 2)
            Query points (x, y) in m.

        Returns
        -------
        ndarray, shape (k, n)
            Column j is the distance (m) to obstacle j (world order, see :attr:`ids`);
            ``distance(points)`` is its row-wise minimum. n = 0 for an empty world.
        """
        p = finite_array("points", points, (None, 2))
        cols, owners = _distance_columns(self._geometry, p)
        out = np.empty((p.shape[0], len(self.home)))
        for block, owner in zip(cols, owners, strict=True):
            out[:, owner] = block
        return out

    def cone_query(self, apex, axis, half_angle, max_range, *, tol: float = 1e-9) -> ConeHits:
        """Nearest obstacle point inside each of k beam cones (exact; see module docstring).

        Parameters
        ----------
        apex : array_like, shape (k, 2)
            Cone apexes (sensor positions) (x, y) in m.
        axis : array_like, shape (k, 2)
            Cone axes (measurement directions); normalised here, must be non-zero.
        half_angle : float or array_like, shape (k,)
            Half-angles α (rad), 0 <= α < π/2.
        max_range : float or array_like, shape (k,)
            Range limits (m), > 0: points farther than this are not reported.
        tol : float
            Slack (dimensionless) on cos α for the in-cone test of nearest points, and on
            the edge parameter of ray–edge crossings, so that points exactly on the cone
            boundary or rays through a vertex are not lost to rounding. Default 1e-9.

        Returns
        -------
        ConeHits
        """
        a = finite_array("apex", apex, (None, 2))
        k = a.shape[0]
        u = _unit_axes(finite_array("axis", axis, (k, 2)))
        ha = finite_array("half_angle", np.broadcast_to(np.asarray(half_angle, float), (k,)))
        if np.any(ha < 0.0) or np.any(ha >= 0.5 * np.pi):
            raise ValueError(f"Expected `half_angle` in [0, π/2) rad, got {half_angle!r}")
        r = finite_array("max_range", np.broadcast_to(np.asarray(max_range, float), (k,)))
        if np.any(r <= 0.0):
            raise ValueError(f"Expected `max_range` to be > 0 m, got {max_range!r}")
        tol = non_negative("tol", tol)
        return self._cone_query(a, u, np.cos(ha), np.sin(ha), r, tol)

    def _cone_query(self, apex, axis, cos_a, sin_a, max_range, tol=1e-9) -> ConeHits:
        """:meth:`cone_query` without input checks (unit axes, cos/sin of α precomputed)."""
        d, j, p = _cone_kernel(self._geometry, apex, axis, cos_a, sin_a, max_range, tol)
        return ConeHits(d, p, j, self.ids)

    def _cone_distance(self, apex, axis, cos_a, sin_a, max_range, tol=1e-9) -> np.ndarray:
        """``_cone_query(...).distance`` alone (k,) (m, inf: none), without finding points."""
        return _cone_distance(self._geometry, apex, axis, cos_a, sin_a, max_range, tol)

    def nearest_in_cone(
        self, apex, axis, half_angle: float, max_range: float, *, tol: float = 1e-9
    ) -> ConeHit | None:
        """The nearest obstacle point in one cone (see :meth:`cone_query`), or None.

        ``apex`` and ``axis`` have shape (2,) (m; axis normalised here).
        """
        a = finite_array("apex", apex, (2,))
        u = finite_array("axis", axis, (2,))
        return self.cone_query(a[None], u[None], half_angle, max_range, tol=tol)[0]


def _unit_axes(u: np.ndarray) -> np.ndarray:
    n = np.hypot(u[:, 0], u[:, 1])
    if np.any(n == 0.0):
        raise ValueError("Expected `axis` to be non-zero vectors, got a zero vector")
    return u / n[:, None]


@dataclass(frozen=True, eq=False)
class World:
    """Obstacles and their motion (an immutable value).

    Attributes
    ----------
    obstacles : tuple[MovingObstacle, ...]
        Shapes with their motion laws; ids must be unique.
    """

    obstacles: tuple[MovingObstacle, ...] = ()

    def __post_init__(self):
        items = tuple(self.obstacles)
        for o in items:
            if not isinstance(o, MovingObstacle):
                raise ValueError(
                    f"Expected `obstacles` to hold MovingObstacle values, got {type(o).__name__}"
                )
        ids = [o.id for o in items]
        dup = sorted({i for i in ids if ids.count(i) > 1})
        if dup:
            raise ValueError(f"Expected unique obstacle ids, got duplicates {dup}")
        object.__setattr__(self, "obstacles", items)

    def delayed(self, dt: float) -> World:
        """This world with every motion ``dt`` seconds later (s): a scenario's times made
        relative to the moment it is loaded."""
        return World(tuple(o.delayed(dt) for o in self.obstacles))

    @classmethod
    def static(cls, *shapes: Obstacle) -> World:
        """A world of motionless shapes."""
        return cls(tuple(MovingObstacle(s) for s in shapes))

    @classmethod
    def of(cls, *items: Obstacle | MovingObstacle | tuple[Obstacle, MotionLaw]) -> World:
        """A world from shapes (static), MovingObstacle values or (shape, motion) pairs."""
        out = []
        for it in items:
            if isinstance(it, MovingObstacle):
                out.append(it)
            elif isinstance(it, tuple):
                out.append(MovingObstacle(*it))
            else:
                out.append(MovingObstacle(it))
        return cls(tuple(out))

    @cached_property
    def ids(self) -> tuple[str, ...]:
        """Obstacle ids in world order."""
        return tuple(o.id for o in self.obstacles)

    @cached_property
    def _shapes(self) -> tuple[Obstacle, ...]:
        """The obstacles' home shapes, in world order."""
        return tuple(o.shape for o in self.obstacles)

    @cached_property
    def _home(self) -> _Geometry:
        return _pack(self._shapes)

    @cached_property
    def _static_offsets(self) -> np.ndarray:
        off = np.zeros((len(self.obstacles), 2))
        for i, o in enumerate(self.obstacles):
            if o.motion.is_static:
                off[i] = o.motion.offset
        return off

    @cached_property
    def _moving(self) -> tuple[tuple[int, object], ...]:
        """(index, offset function of t) of each moving obstacle (Linear: on floats)."""
        return tuple(
            (i, o.motion._offset if isinstance(o.motion, Linear) else o.motion.at)
            for i, o in enumerate(self.obstacles)
            if not o.motion.is_static
        )

    @cached_property
    def _rest_spans(self) -> tuple[tuple[float, float], ...]:
        """The ``rest_span`` of each moving obstacle, in world order."""
        return tuple(o.motion.rest_span for o in self.obstacles if not o.motion.is_static)

    def rest_phase(self, t: float) -> tuple[bool, ...] | None:
        """Where every moving obstacle rests at time ``t`` (s): for each, in world order,
        False while it waits before its motion, True once it holds after it; None when one
        of them is moving at ``t``. Two times with the same phase have the same
        :meth:`offsets`, bit for bit (each law gives its resting offset by the same
        operations at every time of a rest); () for a world without motion."""
        out = []
        for a, b in self._rest_spans:
            if t <= a:
                out.append(False)
            elif t >= b:
                out.append(True)
            else:
                return None
        return tuple(out)

    def offsets(self, t: float) -> np.ndarray:
        """Offsets (n, 2) m of every obstacle at time ``t`` (s), in world order."""
        t = _time("t", t)
        off = self._static_offsets.copy()
        for i, offset in self._moving:
            off[i] = offset(t)
        return off

    def at(self, t: float) -> PlacedWorld:
        """The snapshot of every obstacle placed by its motion law at time ``t`` (s)."""
        off = self.offsets(t)
        off.setflags(write=False)
        return PlacedWorld(float(t), self._shapes, off, self._home.translated(off))

    def index(self, obstacle_id: str) -> int:
        """Position of obstacle ``obstacle_id`` in world order (ValueError if unknown)."""
        try:
            return self.ids.index(obstacle_id)
        except ValueError:
            raise ValueError(
                f"Expected `obstacle_id` to be one of {list(self.ids)}, got {obstacle_id!r}"
            ) from None

    def with_moved(self, obstacle_id: str, offset) -> World:
        """A new world in which the operator holds ``obstacle_id`` at ``offset`` (2,) m.

        The obstacle's scripted motion is replaced by :class:`Static` at that offset from
        its home geometry (for a circle at the origin, the offset is its centre).
        """
        i = self.index(obstacle_id)
        moved = MovingObstacle(self.obstacles[i].shape, Static(offset))
        return World((*self.obstacles[:i], moved, *self.obstacles[i + 1 :]))

    def with_obstacle(self, item: Obstacle | MovingObstacle) -> World:
        """A new world with one more obstacle (static if a bare shape is given)."""
        item = item if isinstance(item, MovingObstacle) else MovingObstacle(item)
        return World((*self.obstacles, item))

    def without(self, obstacle_id: str) -> World:
        """A new world without obstacle ``obstacle_id``."""
        i = self.index(obstacle_id)
        return World(self.obstacles[:i] + self.obstacles[i + 1 :])
