"""Contact between the arm's bays and the obstacles: which bay overlaps which obstacle, by how
much (the ground truth an emulator knows; on hardware, contact switches on the bays).

The bay region
--------------
Bay i is the plane region its truss spans, with the mechanism's width: the base plate's
nodes BL_i, BR_i and the top plate's TR_i, TL_i (``planner.mechanism.plate_nodes``: left
node −w/2 along n, right node +w/2). It is the union of its two leg triangles,
(BL, BR, TR) (the right and diagonal legs) and (BL, TR, TL) (the diagonal and left legs),
each convex whatever the leg lengths, so the test is exact also for a sheared,
non-convex quadrilateral. Obstacles are the world's solid convex shapes
(``planner.world``): circles, convex polygons, thick walls (rectangles) and
zero-thickness walls (segments).

Overlap depth
-------------
For a triangle T and a convex obstacle O the overlap depth is the penetration depth, the
length of the shortest translation that separates them (0 when they only touch or are
apart):

* polygon or segment O, by the separating-axis theorem: over the unit normals a of the
  edges of T and O,

  .. math::

      d = \\max\\Big(0, \\min_a \\min\\big[\\max_T a·p - \\min_O a·p,\\;
                                    \\max_O a·p - \\min_T a·p\\big]\\Big),

  the shorter of the two shifts along a that part the projections (so a segment, whose
  projection on its own normal is a single point, has a depth too);

* circle (centre c, radius r): d = max(0, r − sd(c, T)), with sd the signed distance of c
  to T (negative inside).

A bay's depth is the larger of its two triangles'. A broad phase (:func:`near_pairs`)
first drops every (bay, obstacle) pair whose obstacle is farther from the centre of each
half of the bay (split at the legs' midpoints) than that half's farthest corner (exact
signed distances, as ``PlacedWorld.obstacle_distances``): such a pair cannot overlap.
Only the pairs left (none while the arm is clear) go through the narrow phase above, one
obstacle at a time, vectorised over its bays.

Both phases also bound the distance of a clear pair from below, which lets a caller skip
later tests while nothing has moved by more (``console.runtime.contact``): the broad
phase's gap (:func:`screen_gaps`: the centre's signed distance less the half's radius) and
the narrow phase before it is clipped at 0 (:func:`signed_overlaps`: minus the exact
distance for a circle, minus the widest gap between the projections on one tested axis
for a polygon or segment).
"""

from __future__ import annotations

import numpy as np

from planner.world import Circle, PlacedWorld, Wall, _distance_columns

_NEXT = np.array([1, 2, 0])  # a triangle's next vertex


def bay_triangles(nodes: np.ndarray) -> np.ndarray:
    """The two leg triangles of every bay.

    Parameters
    ----------
    nodes : ndarray, shape (n_bays + 1, 2, 2)
        Plate nodes ``[plate, node, xy]`` (m), node 0 left, node 1 right
        (``ChainState.nodes``).

    Returns
    -------
    ndarray, shape (n_bays, 2, 3, 2)
        ``[bay, triangle, vertex, xy]`` (m): (BL, BR, TR) then (BL, TR, TL).
    """
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 3 or nodes.shape[1:] != (2, 2) or nodes.shape[0] < 2:
        raise ValueError(f"Expected `nodes` to have shape (n_bays + 1, 2, 2), got {nodes.shape}")
    bl, br = nodes[:-1, 0], nodes[:-1, 1]
    tl, tr = nodes[1:, 0], nodes[1:, 1]
    tri = np.empty((nodes.shape[0] - 1, 2, 3, 2))
    tri[:, 0, 0], tri[:, 0, 1], tri[:, 0, 2] = bl, br, tr
    tri[:, 1, 0], tri[:, 1, 1], tri[:, 1, 2] = bl, tr, tl
    return tri


def bay_overlaps(nodes: np.ndarray, placed: PlacedWorld, near=None) -> np.ndarray:
    """Overlap depth of every bay with every obstacle (see the module docstring).

    Parameters
    ----------
    nodes : ndarray, shape (n_bays + 1, 2, 2)
        Plate nodes of the realised arm (m).
    placed : PlacedWorld
        The obstacles at that time.
    near : ndarray of bool, shape (n_bays, n_obstacles), optional
        The pairs to test (a superset of those that overlap, e.g. :func:`near_pairs` of
        nodes within its ``margin`` of these); default :func:`near_pairs` of ``nodes``.

    Returns
    -------
    ndarray, shape (n_bays, n_obstacles)
        Penetration depth (m, >= 0; 0: no overlap), obstacles in world order.
    """
    if not isinstance(placed, PlacedWorld):
        raise ValueError(f"Expected `placed` to be a PlacedWorld, got {type(placed).__name__}")
    nodes = np.asarray(nodes, dtype=float)
    if nodes.ndim != 3 or nodes.shape[1:] != (2, 2) or nodes.shape[0] < 2:
        raise ValueError(f"Expected `nodes` to have shape (n_bays + 1, 2, 2), got {nodes.shape}")
    near = near_pairs(nodes, placed) if near is None else near
    if near is None:
        return np.zeros((nodes.shape[0] - 1, len(placed.home)))
    return np.maximum(signed_overlaps(nodes, placed, near), 0.0)


def signed_overlaps(nodes: np.ndarray, placed: PlacedWorld, near: np.ndarray) -> np.ndarray:
    """The narrow phase of :func:`bay_overlaps` before it is clipped at 0, for given pairs.

    Where positive it is the overlap depth; where negative, minus a lower bound on the
    distance between the bay and the obstacle: for a circle −(sd(c, T) − r), the exact
    distance; for a polygon or segment minus the widest gap between the projections on
    one of the tested axes (a projection onto a unit axis does not lengthen any
    distance). Over a bay, the larger of its two triangles' values.

    Parameters
    ----------
    nodes : ndarray, shape (n_bays + 1, 2, 2)
        Plate nodes (m), as for :func:`bay_overlaps` (not checked here).
    placed : PlacedWorld
        The obstacles.
    near : ndarray of bool, shape (n_bays, n_obstacles)
        The pairs to test.

    Returns
    -------
    ndarray, shape (n_bays, n_obstacles)
        Signed overlap (m) of the tested pairs; −inf for the others (nothing known).
    """
    out = np.full((nodes.shape[0] - 1, len(placed.home)), -np.inf)
    tri = bay_triangles(nodes)
    for j in np.flatnonzero(near.any(axis=0)).tolist():
        bays = np.flatnonzero(near[:, j])
        shape = placed.obstacles[j]
        t = tri[bays].reshape(-1, 3, 2)  # (2 m, 3, 2)
        if isinstance(shape, Circle):
            d = shape.radius - _signed_distance(t, shape.center)
        else:
            d = _sat_depth(t, _outline(shape))
        out[bays, j] = d.reshape(-1, 2).max(axis=1)
    return out


def near_pairs(nodes: np.ndarray, placed: PlacedWorld, margin: float = 0.0) -> np.ndarray | None:
    """The broad phase of :func:`bay_overlaps`: (bay, obstacle) pairs that may overlap.

    Parameters
    ----------
    nodes : ndarray, shape (n_bays + 1, 2, 2)
        Plate nodes (m), as for :func:`bay_overlaps` (not checked here).
    placed : PlacedWorld
        The obstacles.
    margin : float
        Also keep pairs up to this much farther apart (m, >= 0): for nodes known only
        within ``margin`` of the arm to be tested.

    Returns
    -------
    ndarray of bool, shape (n_bays, n_obstacles), or None
        True where the obstacle's signed distance to the centre of either half of the bay
        (base plate to the legs' midpoints, midpoints to top plate) is less than that
        half's radius about it (its farthest corner) plus ``margin``; None when no pair
        is (the common case, in one small distance query).
    """
    gap = screen_gaps(nodes, placed, margin)
    if gap is None:
        return None
    near = gap < 0.0
    return near if near.any() else None


def screen_gaps(nodes: np.ndarray, placed: PlacedWorld, margin: float = 0.0) -> np.ndarray | None:
    """What :func:`near_pairs` decides on: per (bay, obstacle), how far the pair is from
    being kept.

    For bay b and obstacle j the gap is min over the two halves h of the bay of
    ``sd(c_h, O_j) − (r_h + margin)``, with c_h the mean of the half's four corners and
    r_h its farthest corner's distance from c_h; the pair is near when the gap is < 0.
    Every point of a bay lies within r_h of c_h for one of its halves and the signed
    distance is 1-Lipschitz, so ``gap + margin`` is a lower bound on the distance between
    the bay and the obstacle (m; <= 0: they may overlap).

    Returns
    -------
    ndarray, shape (n_bays, n_obstacles), or None
        The gaps (m); None for a world without obstacles.
    """
    if not placed.home:
        return None
    n_bays = nodes.shape[0] - 1
    base, top = nodes[:-1], nodes[1:]
    mid = base + top
    mid *= 0.5  # the legs' midpoints (left, right)
    halves = np.concatenate([np.concatenate([base, mid], axis=1),
                             np.concatenate([mid, top], axis=1)])  # (2 n_bays, 4, 2)  # fmt: skip
    centre = halves.sum(axis=1)
    centre *= 0.25
    off = halves - centre[:, None]
    radius = np.sqrt((off * off).sum(axis=2).max(axis=1))
    radius += margin
    cols, owners = _distance_columns(placed._geometry, centre)
    if len(cols) == 1:  # circles only, or polygons and walls only: owners in world order
        gap = cols[0]
    else:
        gap = np.empty((2 * n_bays, len(placed.home)))
        for block, owner in zip(cols, owners, strict=True):
            gap[:, owner] = block
    gap = gap - radius[:, None]  # sign: that of block - radius, so gap < 0 iff block < radius
    return np.fmin(gap[:n_bays], gap[n_bays:])  # a NaN half (NaN nodes) is not near


def _outline(shape) -> np.ndarray:
    """Vertices (k, 2) of a convex polygon, a thick wall's rectangle or a segment (k = 2)."""
    return shape.outline() if isinstance(shape, Wall) else np.asarray(shape.vertices)


def _signed_distance(tri: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Signed distance (m, negative inside) of point c (2,) to each triangle (m, 3, 2)."""
    a = tri
    e = a[:, _NEXT] - a  # (m, 3, 2) edge vectors
    w = c[None, None, :] - a
    e2 = (e * e).sum(axis=2)
    t = np.clip((w * e).sum(axis=2) / np.where(e2 > 0.0, e2, 1.0), 0.0, 1.0)  # 0: a point
    q = w - t[..., None] * e
    dist = np.sqrt((q * q).sum(axis=2)).min(axis=1)
    cross = e[..., 0] * w[..., 1] - e[..., 1] * w[..., 0]  # (m, 3)
    inside = (cross >= 0.0).all(axis=1) | (cross <= 0.0).all(axis=1)
    return np.where(inside, -dist, dist)


def _sat_depth(tri: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Separating-axis overlap (m; <= 0: apart) of each triangle (m, 3, 2) with one convex
    polygon or segment ``poly`` (k, 2)."""
    m = tri.shape[0]
    e_t = tri[:, _NEXT] - tri  # (m, 3, 2)
    e_p = (np.roll(poly, -1, axis=0) - poly) if poly.shape[0] > 2 else (poly[1:] - poly[:1])
    axes = np.concatenate([e_t, np.broadcast_to(e_p, (m, *e_p.shape))], axis=1)
    axes = np.stack([-axes[..., 1], axes[..., 0]], axis=-1)  # edge normals (m, a, 2)
    norm = np.sqrt((axes * axes).sum(axis=2))
    axes = axes / np.where(norm > 0.0, norm, 1.0)[..., None]  # a zero-length edge: no axis
    pt = np.einsum("mvk,mak->mav", tri, axes)  # (m, a, 3) projections of the triangle
    pp = np.einsum("vk,mak->mav", poly, axes)  # (m, a, k) of the obstacle
    # the shortest shift along each axis that separates the two intervals (either way)
    overlap = np.minimum(pt.max(axis=2) - pp.min(axis=2), pp.max(axis=2) - pt.min(axis=2))
    return np.where(norm > 0.0, overlap, np.inf).min(axis=1)
