"""Pure numpy builders for the console's drawing: fans, arcs, dashes, outlines, colours.

Nothing here imports viser: every function maps snapshot arrays (m, rad, in the paper's
plane, see docs/CONVENTIONS.md) to vertex, face, segment or colour arrays that the scene
hands to viser as they are. Angles in the plane are measured the usual mathematical way
(counter-clockwise from +x) *only* inside the rotation helpers; headings of end poses and
via points use the paper's θ, clockwise from +y.
"""

from __future__ import annotations

import numpy as np

#: Colour stops of the stroke-usage gradient (0 = mid-stroke, 0.5, 1 = at a limit), RGB.
USAGE_STOPS = ((40, 180, 80), (235, 190, 40), (220, 40, 40))


def _as_points(name: str, value, *, ndim: int = 2) -> np.ndarray:
    arr = np.asarray(value, dtype=float)
    if arr.ndim != ndim or arr.shape[-1] != 2:
        want = "(k, 2)" if ndim == 2 else "(k, 2, 2)" if ndim == 3 else "(2,)"
        raise ValueError(f"Expected `{name}` to have shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"Expected `{name}` to be finite, got non-finite values")
    return arr


def _sector_rows(name: str, apexes, axes, radii, half_angles):
    """Sector inputs checked to one row each: apexes (k, 2) (called ``name``), unit axes
    (k, 2), radii (k,) m, half-angles (k,) rad."""
    c = _as_points(name, apexes)
    ax = _as_points("axes", axes)
    r = np.asarray(radii, dtype=float).reshape(-1)
    h = np.asarray(half_angles, dtype=float).reshape(-1)
    k = c.shape[0]
    if ax.shape[0] != k or r.shape[0] != k or h.shape[0] != k:
        raise ValueError(
            f"Expected `axes`, `radii`, `half_angles` to have {k} rows like `{name}`, got "
            f"{ax.shape[0]}, {r.shape[0]}, {h.shape[0]}"
        )
    return c, ax, r, h


def usage_colors(usage, stops=USAGE_STOPS) -> np.ndarray:
    """Stroke usage to RGB: piecewise-linear green → amber → red.

    Parameters
    ----------
    usage : array_like, shape (...)
        Leg stroke usage, 0 at mid-stroke and 1 at a limit; clipped to [0, 1]. NaN maps to
        the limit colour (an unknown leg is shown as a bad one).
    stops : sequence of 3 RGB triples
        Colours at usage 0, 0.5 and 1.

    Returns
    -------
    ndarray, shape (..., 3), uint8
    """
    u = np.asarray(usage, dtype=float)
    u = np.where(np.isfinite(u), np.clip(u, 0.0, 1.0), 1.0)
    c = np.asarray(stops, dtype=float)
    if c.shape != (3, 3):
        raise ValueError(f"Expected `stops` to have shape (3, 3), got {c.shape}")
    lo = u < 0.5
    w = np.where(lo, u / 0.5, (u - 0.5) / 0.5)[..., None]
    a = np.where(lo[..., None], c[0], c[1])
    b = np.where(lo[..., None], c[1], c[2])
    return np.rint(a + w * (b - a)).astype(np.uint8)


def truss_colors(n_plates: int, usage, plate_color=(110, 120, 135)) -> np.ndarray:
    """Per-vertex colours of the truss segments: plates in ``plate_color``, legs by usage.

    Parameters
    ----------
    n_plates : int
        Number of plate segments at the start of the truss array (n_bays + 1).
    usage : array_like, shape (n_bays, 3)
        Stroke usage of the legs (left, right, diagonal), bay-major like the truss.
    plate_color : RGB triple

    Returns
    -------
    ndarray, shape (n_plates + 3 n_bays, 2, 3), uint8
        Both ends of a segment get the same colour.
    """
    u = np.asarray(usage, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3:
        raise ValueError(f"Expected `usage` to have shape (n_bays, 3), got {u.shape}")
    plates = np.broadcast_to(np.asarray(plate_color, dtype=np.uint8), (n_plates, 3))
    legs = usage_colors(u.reshape(-1))
    per_segment = np.concatenate([plates, legs], axis=0)
    return np.repeat(per_segment[:, None, :], 2, axis=1)


def srgb_to_linear(rgb) -> np.ndarray:
    """sRGB colours (0–255) to linear-light values (0–255), the IEC 61966-2-1 transfer.

    The browser treats per-vertex colours as linear and encodes them to sRGB on output,
    while single colours are taken as sRGB; converting per-vertex colours first makes a
    leg drawn with (40, 180, 80) look like a line drawn with that single colour.

    Parameters
    ----------
    rgb : array_like, shape (..., 3), 0–255

    Returns
    -------
    ndarray, shape (..., 3), uint8
    """
    c = np.asarray(rgb, dtype=float) / 255.0
    lin = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.rint(255.0 * lin).astype(np.uint8)


def rotate(vectors, angles) -> np.ndarray:
    """Rotate 2-vectors counter-clockwise by ``angles`` (rad).

    Parameters
    ----------
    vectors : array_like, shape (..., 2)
    angles : array_like, broadcastable to vectors.shape[:-1]

    Returns
    -------
    ndarray, shape broadcast(...) + (2,)
    """
    v = np.asarray(vectors, dtype=float)
    a = np.asarray(angles, dtype=float)
    c, s = np.cos(a), np.sin(a)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def arc_basis(half_angles, n_arc: int) -> np.ndarray:
    """Cosines and sines of the arc sample angles φ_j = −h + 2 h j / (n_arc − 1).

    What :func:`arcs_on_basis` turns the boresight by; it depends only on the sensors'
    half angles, so a view computes it once per sensor set and no trigonometry per frame.

    Parameters
    ----------
    half_angles : array_like, shape (k,)
        Half-opening angles, rad.
    n_arc : int
        Points per arc, ≥ 2.

    Returns
    -------
    ndarray, shape (k, n_arc, 2)
        (cos φ_j, sin φ_j), φ from −half_angle (clockwise side) to +half_angle.
    """
    h = np.asarray(half_angles, dtype=float).reshape(-1)
    if n_arc < 2:
        raise ValueError(f"Expected `n_arc` >= 2, got {n_arc}")
    if not np.all(np.isfinite(h)):
        raise ValueError("Expected `half_angles` to be finite, got non-finite values")
    phi = h[:, None] * np.linspace(-1.0, 1.0, n_arc)[None, :]  # (k, n_arc)
    return np.stack([np.cos(phi), np.sin(phi)], axis=-1)


def arcs_on_basis(centers, axes, radii, basis) -> np.ndarray:
    """Points on circular arcs: centre + r · R(φ_j) · axis for the angles of ``basis``.

    Parameters
    ----------
    centers : array_like, shape (k, 2)
        Arc centres (the sensor positions), m.
    axes : array_like, shape (k, 2)
        Boresight directions (x, y); normalised here (a zero axis stays zero).
    radii : array_like, shape (k,)
        Arc radii, m (0 collapses the arc onto its centre).
    basis : ndarray, shape (k, n_arc, 2)
        From :func:`arc_basis`.

    Returns
    -------
    ndarray, shape (k, n_arc, 2)
    """
    c = np.asarray(centers, dtype=float)
    ax = np.asarray(axes, dtype=float)
    r = np.asarray(radii, dtype=float).reshape(-1)
    b = np.asarray(basis, dtype=float)
    k = c.shape[0]
    if c.shape != (k, 2) or ax.shape != (k, 2) or r.shape != (k,) or b.shape[::2] != (k, 2):
        raise ValueError(
            f"Expected `centers` (k, 2), `axes` (k, 2), `radii` (k,) and `basis` "
            f"(k, n_arc, 2) with one k, got {c.shape}, {ax.shape}, {r.shape}, {b.shape}"
        )
    norm = np.hypot(ax[:, 0], ax[:, 1])
    scale = r / np.where(norm > 0.0, norm, 1.0)  # radius over |axis|
    ux, uy = (scale * ax[:, 0])[:, None], (scale * ax[:, 1])[:, None]
    cos, sin = b[..., 0], b[..., 1]
    out = np.empty(b.shape)
    out[..., 0] = c[:, 0, None] + cos * ux - sin * uy
    out[..., 1] = c[:, 1, None] + sin * ux + cos * uy
    return out


def arc_points(centers, axes, radii, half_angles, n_arc: int) -> np.ndarray:
    """Points on circular arcs: centre + r · R(φ) · axis, φ from −half to +half angle.

    Parameters
    ----------
    centers : array_like, shape (k, 2)
        Arc centres (the sensor positions), m.
    axes : array_like, shape (k, 2)
        Unit boresight directions (x, y); normalised here.
    radii : array_like, shape (k,)
        Arc radii, m (≥ 0; 0 collapses the arc onto its centre).
    half_angles : array_like, shape (k,)
        Half-opening angles, rad.
    n_arc : int
        Points per arc, ≥ 2.

    Returns
    -------
    ndarray, shape (k, n_arc, 2)
        Ordered from −half_angle (clockwise side) to +half_angle.
    """
    c, ax, r, h = _sector_rows("centers", centers, axes, radii, half_angles)
    return arcs_on_basis(c, ax, r, arc_basis(h, n_arc))


def fan_mesh(centers, axes, radii, half_angles, n_arc: int) -> tuple[np.ndarray, np.ndarray]:
    """Filled circular sectors (sonar cones) as one triangle mesh with a fixed topology.

    Each sector is the apex (its centre) and ``n_arc`` points on its distal arc; a sector
    of radius 0 collapses onto its apex (zero-area triangles, drawn as nothing), so the
    face array is the same for any set of readings and only the vertices change.

    Parameters
    ----------
    centers, axes, radii, half_angles, n_arc
        As in :func:`arc_points`.

    Returns
    -------
    vertices : ndarray, shape (k (n_arc + 1), 2)
        Apex first, then the arc, per sector.
    faces : ndarray, shape (k (n_arc − 1), 3), uint32
        Counter-clockwise triangles (apex, arc j, arc j+1).
    """
    arcs = arc_points(centers, axes, radii, half_angles, n_arc)
    k = arcs.shape[0]
    apex = np.asarray(centers, dtype=float)[:, None, :]
    vertices = np.concatenate([apex, arcs], axis=1).reshape(-1, 2)
    return vertices, fan_faces(k, n_arc)


def fan_faces(k: int, n_arc: int) -> np.ndarray:
    """The face array of :func:`fan_mesh` for ``k`` sectors of ``n_arc`` arc points."""
    j = np.arange(n_arc - 1)
    base = (np.arange(k) * (n_arc + 1))[:, None]
    faces = np.stack([np.broadcast_to(base, (k, n_arc - 1)), base + 1 + j, base + 2 + j], -1)
    return faces.reshape(-1, 3).astype(np.uint32)


def polyline_segments(points) -> np.ndarray:
    """Consecutive point pairs of a polyline.

    Parameters
    ----------
    points : array_like, shape (p, 2)

    Returns
    -------
    ndarray, shape (p − 1, 2, 2)
    """
    p = _as_points("points", points)
    return np.stack([p[:-1], p[1:]], axis=1)


def arc_segments(arcs, *, dashed: bool = False) -> np.ndarray:
    """Line segments along arcs; ``dashed`` keeps every other one (even-indexed).

    Parameters
    ----------
    arcs : array_like, shape (k, n_arc, 2)
        From :func:`arc_points`.

    Returns
    -------
    ndarray, shape (k m, 2, 2)
        ``m = n_arc − 1`` solid, ``ceil((n_arc − 1) / 2)`` dashed.
    """
    a = np.asarray(arcs, dtype=float)
    if a.ndim != 3 or a.shape[-1] != 2:
        raise ValueError(f"Expected `arcs` to have shape (k, n_arc, 2), got {a.shape}")
    seg = np.stack([a[:, :-1], a[:, 1:]], axis=2)  # (k, n_arc-1, 2, 2)
    if dashed:
        seg = seg[:, ::2]
    return seg.reshape(-1, 2, 2)


def dashed_polyline(points, dash: float, gap: float) -> np.ndarray:
    """Dashes along a polyline: the segments whose midpoint's arc length falls in a dash.

    Parameters
    ----------
    points : array_like, shape (p, 2)
        Polyline vertices (m); the dash pattern starts at the first one.
    dash, gap : float
        Dash and gap lengths along the line (m), > 0.

    Returns
    -------
    ndarray, shape (q, 2, 2)
        The kept segments (q ≤ p − 1). With fine sampling the dashes approach length
        ``dash`` and the period ``dash + gap``.
    """
    if not (dash > 0.0 and gap > 0.0):
        raise ValueError(f"Expected `dash` and `gap` > 0, got {dash!r}, {gap!r}")
    seg = polyline_segments(points)
    lengths = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    mid = np.cumsum(lengths) - 0.5 * lengths
    return seg[np.mod(mid, dash + gap) < dash]


def disk_mesh(radius: float, n: int) -> tuple[np.ndarray, np.ndarray]:
    """A filled disk about the origin: centre then ``n`` rim points, ``n`` triangles.

    Returns
    -------
    vertices : ndarray, shape (n + 1, 2)
    faces : ndarray, shape (n, 3), uint32
    """
    if not radius > 0.0 or n < 3:
        raise ValueError(f"Expected `radius` > 0 and `n` >= 3, got {radius!r}, {n!r}")
    phi = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    rim = radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)
    vertices = np.concatenate([np.zeros((1, 2)), rim], axis=0)
    j = np.arange(n)
    faces = np.stack([np.zeros(n, dtype=int), 1 + j, 1 + (j + 1) % n], axis=1)
    return vertices, faces.astype(np.uint32)


def convex_mesh(vertices) -> tuple[np.ndarray, np.ndarray]:
    """Fan triangulation of a convex polygon (either orientation).

    Returns
    -------
    vertices : ndarray, shape (k, 2)
        Counter-clockwise.
    faces : ndarray, shape (k − 2, 3), uint32
    """
    v = ccw(_as_points("vertices", vertices))
    k = v.shape[0]
    if k < 3:
        raise ValueError(f"Expected `vertices` to have at least 3 rows, got {k}")
    j = np.arange(1, k - 1)
    faces = np.stack([np.zeros(k - 2, dtype=int), j, j + 1], axis=1)
    return v, faces.astype(np.uint32)


def ccw(vertices) -> np.ndarray:
    """The polygon's vertices in counter-clockwise order (shoelace sign), shape (k, 2)."""
    v = np.asarray(vertices, dtype=float)
    x, y = v[:, 0], v[:, 1]
    area2 = np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)
    return v if area2 >= 0.0 else v[::-1]


def wall_polygon(a, b, thickness: float) -> np.ndarray:
    """The rectangle of a wall: segment a–b widened by ``thickness`` (m), CCW (4, 2)."""
    a = np.asarray(a, dtype=float).reshape(2)
    b = np.asarray(b, dtype=float).reshape(2)
    d = b - a
    length = float(np.hypot(*d))
    if length == 0.0:
        raise ValueError("Expected wall end points `a` and `b` to differ, got equal points")
    n = np.array([-d[1], d[0]]) / length * (0.5 * thickness)
    return ccw(np.array([a - n, b - n, b + n, a + n]))


def offset_outline(vertices, distance: float, n_corner: int) -> np.ndarray:
    """Boundary of the set within ``distance`` of a convex polygon (rounded offset).

    Each edge is pushed out along its outward normal and consecutive edges are joined by
    circular arcs of radius ``distance`` about the shared vertex (the Minkowski sum of the
    polygon with a disk).

    Parameters
    ----------
    vertices : array_like, shape (k, 2)
        Convex polygon, either orientation.
    distance : float
        Offset (m), > 0.
    n_corner : int
        Points per corner arc, ≥ 2.

    Returns
    -------
    ndarray, shape (k n_corner + 1, 2)
        Closed polyline (last point equals the first), counter-clockwise.
    """
    v = ccw(_as_points("vertices", vertices))
    if not distance > 0.0 or n_corner < 2:
        raise ValueError(f"Expected `distance` > 0 and `n_corner` >= 2, got {distance}, {n_corner}")
    edges = np.roll(v, -1, axis=0) - v
    # outward normal of a CCW polygon edge (dx, dy) is (dy, -dx)
    normals = np.stack([edges[:, 1], -edges[:, 0]], axis=1)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    start = np.arctan2(np.roll(normals, 1, axis=0)[:, 1], np.roll(normals, 1, axis=0)[:, 0])
    end = np.arctan2(normals[:, 1], normals[:, 0])
    sweep = np.mod(end - start, 2.0 * np.pi)
    t = np.linspace(0.0, 1.0, n_corner)
    phi = start[:, None] + sweep[:, None] * t[None, :]
    pts = v[:, None, :] + distance * np.stack([np.cos(phi), np.sin(phi)], axis=-1)
    pts = pts.reshape(-1, 2)
    return np.concatenate([pts, pts[:1]], axis=0)


def circle_outline(center, radius: float, n: int) -> np.ndarray:
    """A closed circle polyline, shape (n + 1, 2) (last point equals the first)."""
    c = np.asarray(center, dtype=float).reshape(2)
    phi = np.linspace(0.0, 2.0 * np.pi, n + 1)
    phi[-1] = 0.0
    return c + radius * np.stack([np.cos(phi), np.sin(phi)], axis=1)


def bay_quads(truss, n_plates: int, bays) -> tuple[np.ndarray, np.ndarray]:
    """Filled quadrilaterals of bays: plate ``b`` to plate ``b + 1``, fixed topology.

    Parameters
    ----------
    truss : array_like, shape (n_segments, 2, 2)
        Plates first (left end, right end), then legs.
    n_plates : int
        Number of plates (n_bays + 1).
    bays : iterable of int
        Bays to fill; the others collapse onto a point (zero area).

    Returns
    -------
    vertices : ndarray, shape (4 n_bays, 2)
    faces : ndarray, shape (2 n_bays, 3), uint32
    """
    t = _as_points("truss", truss, ndim=3)
    n_bays = n_plates - 1
    lower, upper = t[:n_bays], t[1:n_plates]
    quads = np.stack([lower[:, 0], lower[:, 1], upper[:, 1], upper[:, 0]], axis=1)
    keep = np.zeros(n_bays, dtype=bool)
    for b in bays:
        if 0 <= int(b) < n_bays:
            keep[int(b)] = True
    quads[~keep] = quads[~keep, :1]
    base = 4 * np.arange(n_bays)[:, None]
    tri = np.array([0, 1, 2, 0, 2, 3])
    faces = (base + tri).reshape(-1, 3)
    return quads.reshape(-1, 2), faces.astype(np.uint32)


def heading_arrow(length: float, width: float) -> tuple[np.ndarray, np.ndarray]:
    """An arrow head pointing along +y from the origin (local frame), one triangle.

    Returns
    -------
    vertices : ndarray, shape (3, 2)
    faces : ndarray, shape (1, 3), uint32
    """
    v = np.array([[0.0, length], [-0.5 * width, 0.0], [0.5 * width, 0.0]])
    return ccw(v), np.array([[0, 1, 2]], dtype=np.uint32)


def heading_quat(theta: float) -> np.ndarray:
    """Quaternion (w, x, y, z) turning local +y to the heading θ (clockwise from +y).

    The paper's tangent is u = (sin θ, cos θ); that is +y rotated counter-clockwise about
    +z by −θ.
    """
    half = -0.5 * float(theta)
    return np.array([np.cos(half), 0.0, 0.0, np.sin(half)])


def place(points, pose) -> np.ndarray:
    """Local 2-D points (+y is forward) placed at a pose of the plane.

    ``world = (x, y) + R(−θ) · p``: the local +y axis turns to the paper's tangent
    u = (sin θ, cos θ), as :func:`heading_quat` does.

    Parameters
    ----------
    points : array_like, shape (..., 2)
        Local coordinates (m).
    pose : array_like, shape (3,)
        x (m), y (m), θ (rad, clockwise from +y).

    Returns
    -------
    ndarray, shape (..., 2)
    """
    x, y, theta = np.asarray(pose, dtype=float).reshape(3)
    return rotate(points, -theta) + np.array([x, y])


def lift(points, z: float = 0.0) -> np.ndarray:
    """Append a constant z to 2-D points: shape (..., 2) → (..., 3), float32."""
    p = np.asarray(points, dtype=np.float32)
    out = np.empty((*p.shape[:-1], 3), dtype=np.float32)
    out[..., :2] = p
    out[..., 2] = z
    return out


def quantize(values, quantum: float) -> np.ndarray:
    """Round to a multiple of ``quantum`` (display resolution, m), float32.

    Sensor noise below the quantum then yields bit-identical arrays, so unchanged geometry
    is recognised and not re-sent.
    """
    return (np.rint(np.asarray(values, dtype=float) / quantum) * quantum).astype(np.float32)


def plane_hit(ray_origin, ray_direction, z: float = 0.0) -> tuple[float, float] | None:
    """Where a ray meets the plane ``z`` (m): (x, y), or None if parallel or behind."""
    o = np.asarray(ray_origin, dtype=float).reshape(3)
    d = np.asarray(ray_direction, dtype=float).reshape(3)
    if not (np.all(np.isfinite(o)) and np.all(np.isfinite(d))) or abs(d[2]) < 1e-12:
        return None
    t = (z - o[2]) / d[2]
    if t < 0.0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def point_in_convex(point, vertices) -> bool:
    """Whether ``point`` (2,) lies inside or on a convex polygon (k, 2)."""
    v = ccw(_as_points("vertices", vertices))
    p = np.asarray(point, dtype=float).reshape(2)
    e = np.roll(v, -1, axis=0) - v
    w = p - v
    return bool(np.all(e[:, 0] * w[:, 1] - e[:, 1] * w[:, 0] >= 0.0))


def in_sectors(points, apexes, axes, half_angles, radii) -> np.ndarray:
    """Which points lie inside which circular sectors (sensor cones in the plane).

    A point q is inside sector k when ``|q − apex_k| ≤ radius_k`` and the angle between
    ``q − apex_k`` and ``axis_k`` is at most ``half_angle_k`` (the apex itself counts).

    Parameters
    ----------
    points : array_like, shape (p, 2)
        Query points (m).
    apexes : array_like, shape (k, 2)
        Sector apexes (sensor positions, m).
    axes : array_like, shape (k, 2)
        Boresight directions; normalised here (a zero axis sees only its apex).
    half_angles : array_like, shape (k,)
        Half-opening angles (rad), in [0, π].
    radii : array_like, shape (k,)
        Ranges (m), ≥ 0.

    Returns
    -------
    ndarray, shape (k, p), bool
    """
    q = _as_points("points", points)
    c, ax, r, h = _sector_rows("apexes", apexes, axes, radii, half_angles)
    # per coordinate (k, p): long inner loops, not (k, p, 2) ones of length 2
    dx = q[None, :, 0] - c[:, 0, None]
    dy = q[None, :, 1] - c[:, 1, None]
    dist = np.hypot(dx, dy)
    norm = np.hypot(ax[:, 0], ax[:, 1])
    unit = ax / np.where(norm > 0.0, norm, 1.0)[:, None]
    along = dx * unit[:, 0, None] + dy * unit[:, 1, None]
    # cos(angle) >= cos(half), written without dividing by the distance
    inside_angle = along >= dist * np.cos(h)[:, None] - 1e-12
    return (dist <= r[:, None]) & (inside_angle | (dist == 0.0))


def _sector_frame(apexes, axes, half_angles, radii):
    """Checked sector arrays: apexes (k, 2), unit axes (k, 2), half angles (k,), radii
    (k,) and the arc's end points (k, 2, 2) (clockwise side first)."""
    c, ax, r, h = _sector_rows("apexes", apexes, axes, radii, half_angles)
    norm = np.hypot(ax[:, 0], ax[:, 1])
    u = ax / np.where(norm > 0.0, norm, 1.0)[:, None]
    ends = c[:, None, :] + r[:, None, None] * rotate(u[:, None, :], np.stack([-h, h], 1))
    return c, u, h, r, ends


def _orient(a, b, c) -> np.ndarray:
    """Sign of the turn a → b → c (+1 left, −1 right, 0 collinear), over (..., 2)."""
    cross = (b[..., 0] - a[..., 0]) * (c[..., 1] - a[..., 1]) - (b[..., 1] - a[..., 1]) * (
        c[..., 0] - a[..., 0]
    )
    return np.sign(cross)


def _on_box(a, b, c) -> np.ndarray:
    """c lies in the bounding box of a–b (for collinear points: on the segment)."""
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    return np.all((lo <= c) & (c <= hi), axis=-1)


def _segments_cross(p0, p1, q0, q1) -> np.ndarray:
    """Whether segments p0–p1 and q0–q1 meet (touching counts), broadcasting over (..., 2)."""
    o1, o2 = _orient(p0, p1, q0), _orient(p0, p1, q1)
    o3, o4 = _orient(q0, q1, p0), _orient(q0, q1, p1)
    meet = (o1 * o2 < 0) & (o3 * o4 < 0)
    meet |= (o1 == 0) & _on_box(p0, p1, q0)
    meet |= (o2 == 0) & _on_box(p0, p1, q1)
    meet |= (o3 == 0) & _on_box(q0, q1, p0)
    meet |= (o4 == 0) & _on_box(q0, q1, p1)
    return meet


def _point_segment_distance(p, a, b) -> np.ndarray:
    """Distance from points p to segments a–b, broadcasting over (..., 2)."""
    d = b - a
    len2 = np.sum(d * d, axis=-1)
    t = np.clip(np.sum((p - a) * d, axis=-1) / np.where(len2 > 0.0, len2, 1.0), 0.0, 1.0)
    q = a + t[..., None] * d
    return np.hypot(*np.moveaxis(p - q, -1, 0))


def sectors_meet_circle(center, radius: float, apexes, axes, half_angles, radii) -> np.ndarray:
    """Which circular sectors (sensor cones in the plane) reach a disk, exactly.

    The disk meets sector k iff its centre lies inside the sector or within ``radius`` of
    the sector's boundary: one of its two straight edges, or its arc (the arc counts only
    where the centre's direction is inside the opening; elsewhere the nearest arc point is
    an end point, which the straight edges already have).

    Parameters
    ----------
    center : array_like, shape (2,)
        Disk centre (m).
    radius : float
        Disk radius (m), ≥ 0.
    apexes, axes, half_angles, radii
        The sectors, as in :func:`in_sectors` (k rows).

    Returns
    -------
    ndarray, shape (k,), bool
    """
    c0 = np.asarray(center, dtype=float).reshape(1, 2)
    a, u, h, r, ends = _sector_frame(apexes, axes, half_angles, radii)
    inside = in_sectors(c0, a, u, h, r)[:, 0]
    edge = np.minimum(
        _point_segment_distance(c0, a, ends[:, 0]), _point_segment_distance(c0, a, ends[:, 1])
    )
    d = c0 - a
    dist = np.hypot(d[:, 0], d[:, 1])
    in_opening = np.sum(d * u, axis=1) >= dist * np.cos(h) - 1e-12
    arc = np.where(in_opening, np.abs(dist - r), np.inf)
    return inside | (np.minimum(edge, arc) <= radius)


def sectors_meet_polygon(vertices, apexes, axes, half_angles, radii) -> np.ndarray:
    """Which circular sectors (sensor cones in the plane) reach a convex polygon, exactly.

    Two such regions meet iff one holds a point of the other (the apex inside the polygon,
    or a polygon vertex inside the sector) or their boundaries cross (a polygon edge meets
    one of the sector's straight edges or its arc).

    Parameters
    ----------
    vertices : array_like, shape (m, 2)
        Convex polygon (m), either orientation, m ≥ 3.
    apexes, axes, half_angles, radii
        The sectors, as in :func:`in_sectors` (k rows).

    Returns
    -------
    ndarray, shape (k,), bool
    """
    v = ccw(_as_points("vertices", vertices))
    a, u, h, r, ends = _sector_frame(apexes, axes, half_angles, radii)
    hit = points_in_convex(a, v) | np.any(in_sectors(v, a, u, h, r), axis=1)
    p0, p1 = v[None, :, :], np.roll(v, -1, axis=0)[None, :, :]  # (1, m, 2): the edges
    for side in (0, 1):  # the sector's straight edges
        hit |= np.any(_segments_cross(p0, p1, a[:, None, :], ends[:, None, side]), axis=1)
    # the arc: where an edge p0 + t (p1 − p0), t in [0, 1], meets |x − apex| = r
    d = p1 - p0
    f = p0 - a[:, None, :]
    qa = np.sum(d * d, axis=-1)
    qb = 2.0 * np.sum(f * d, axis=-1)
    qc = np.sum(f * f, axis=-1) - r[:, None] ** 2
    disc = qb * qb - 4.0 * qa * qc
    root = np.sqrt(np.maximum(disc, 0.0))
    for sign in (-1.0, 1.0):
        t = (-qb + sign * root) / (2.0 * qa)
        x = f + t[..., None] * d  # on the circle, relative to the apex
        ok = (disc >= 0.0) & (t >= 0.0) & (t <= 1.0)
        ok &= np.sum(x * u[:, None, :], axis=-1) >= r[:, None] * np.cos(h)[:, None] - 1e-12
        hit |= np.any(ok, axis=1)
    return hit


def weight_colors(weights, low=(235, 200, 235), high=(120, 0, 120)) -> np.ndarray:
    """Confidence weights in [0, 1] (clipped; NaN as 0) to RGB between ``low`` and ``high``.

    Returns
    -------
    ndarray, shape (m, 3), uint8
    """
    w = np.asarray(weights, dtype=float).reshape(-1)
    w = np.where(np.isfinite(w), np.clip(w, 0.0, 1.0), 0.0)[:, None]
    lo, hi = np.asarray(low, dtype=float), np.asarray(high, dtype=float)
    return np.rint(lo + w * (hi - lo)).astype(np.uint8)


def heading_to(origin, point) -> float | None:
    """The paper's heading θ (rad, clockwise from +y) of the direction origin → point, or
    None when the two coincide: u = (sin θ, cos θ) ∥ point − origin."""
    o = np.asarray(origin, dtype=float).reshape(2)
    p = np.asarray(point, dtype=float).reshape(2)
    d = p - o
    if not np.all(np.isfinite(d)) or float(np.hypot(*d)) == 0.0:
        return None
    return float(np.arctan2(d[0], d[1]))


def usage_gradient_css(stops=USAGE_STOPS) -> str:
    """A CSS ``linear-gradient`` from usage 0 to 1 through the stops (the legend bar)."""
    parts = ", ".join(f"rgb{tuple(int(v) for v in c)} {100 * k // 2}%" for k, c in enumerate(stops))
    return f"linear-gradient(to right, {parts})"


def points_in_convex(points, vertices) -> np.ndarray:
    """Which of ``points`` (p, 2) lie inside or on a convex polygon (k, 2): (p,) bool."""
    v = ccw(_as_points("vertices", vertices))
    p = _as_points("points", points)
    e = np.roll(v, -1, axis=0) - v  # (k, 2)
    w = p[:, None, :] - v[None, :, :]  # (p, k, 2)
    return np.all(e[None, :, 0] * w[..., 1] - e[None, :, 1] * w[..., 0] >= 0.0, axis=1)
