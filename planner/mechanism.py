"""The planar variable-geometry-truss (VGT) arm of paper §4.1: spec, bay kinematics, chain.

The testbed is a 30-DOF planar robot made of ten bays of 3 DOF; each DOF is a DC servo
driving a lead screw with a linear potentiometer (§4.1). The paper gives no dimensions
except the overall length (~16 ft, 4.88 m); every other number in :class:`VGTSpec` is
assumed and marked so.

One bay
-------
A bay joins a *base plate* and a *top plate*, rigid segments of width w with a node at
each end. In a plate's frame (origin at the plate centre, local +y forward along the
backbone, local +x the right-hand normal, docs/CONVENTIONS.md) the nodes sit at
(∓w/2, 0): index 0 is the *left* node (−x), index 1 the *right* node (+x). Three
prismatic legs join the plates:

* leg 0, left side:  base-left  → top-left,
* leg 1, right side: base-right → top-right,
* leg 2, diagonal:   base-left  → top-right.

A frame is (x, y, θ) with θ clockwise from +y; a point with local coordinates (a, b)
lies at p + a n(θ) + b u(θ), n = (cos θ, −sin θ), u = (sin θ, cos θ). The *relative
frame* of a bay, (dx, dy, dθ), is the top plate's frame expressed in the base plate's
frame; chaining is θ_{i+1} = θ_i + dθ_i, p_{i+1} = p_i + dx_i n(θ_i) + dy_i u(θ_i).

Forward kinematics (legs → relative frame) intersects two pairs of circles: the top-right
node from the base plate and the diagonal and right legs (triangle base-left, base-right,
top-right), then the top-left node from the diagonal and the left leg (triangle
base-left, top-right, top-left). The assembly mode is the ordinary one: top-right above
the base plate, top-left on the left of the diagonal. Inverse kinematics is the three
node distances.

Singular cases
--------------
A bay is singular when either triangle flattens. Each triangle gets the scale-free
quality q = 4√3 A / (a² + b² + c²) (1 for an equilateral triangle, 0 when flat) with the
area from Heron's formula. A leg set that violates a triangle inequality has no
assembly (Heron's 16A² < 0): it is reported ``realisable = False`` with q = 0. The forward
kinematics never raises and never returns NaN: it returns the nearest flattened assembly
(triangle height clamped to 0) and reports ``quality`` = min over the two triangles,
``singular`` = quality < ``spec.singular_quality`` (which includes every unrealisable
bay) and ``realisable``. With ``strict=True`` it raises :class:`BaySingularity` naming
the singular bays instead.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import NamedTuple

import numpy as np

from planner._checks import count, finite_array, non_negative, positive
from planner.backbone import Backbone, _cached
from planner.pose import Pose

_SQRT3 = math.sqrt(3.0)
_min_reduce = np.minimum.reduce

LEG_NAMES = ("left", "right", "diagonal")
"""Order of the three legs of a bay (the last axis of every legs array)."""


def _read_only(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


class BaySingularity(ValueError):
    """Raised (only with ``strict=True``) when bays are singular or have no assembly.

    Attributes
    ----------
    bays : tuple of int
        Indices of the offending bays (0 = the bay at the base).
    quality : ndarray, shape (len(bays),)
        Their triangle quality (0 when a triangle inequality is violated).
    """

    def __init__(self, bays, quality):
        self.bays = tuple(int(b) for b in bays)
        self.quality = np.asarray(quality, dtype=float)
        detail = ", ".join(f"{b} (q={q:.3g})" for b, q in zip(self.bays, self.quality, strict=True))
        super().__init__(f"Singular or unrealisable bay(s): {detail}")


@dataclass(frozen=True)
class VGTSpec:
    """Every dimension of the VGT arm, in one place (m unless stated).

    The nominal configuration has every leg at mid-stroke: the side legs at
    ``bay_height = (side_min + side_max) / 2`` and the diagonal at
    ``sqrt(plate_width² + bay_height²)``, which must lie inside the diagonal stroke.

    Attributes
    ----------
    n_bays : int
        Number of bays (paper §4.1: 10).
    plate_width : float
        Distance between the two leg nodes of a plate, w (assumed).
    side_min, side_max : float
        Stroke limits of the two side legs (assumed; lead-screw stroke).
    diagonal_min, diagonal_max : float
        Stroke limits of the diagonal leg (assumed).
    stroke_margin : float
        Fitted leg commands are clamped to [min + margin, max − margin] (assumed).
    singular_quality : float
        A bay whose triangle quality falls below this is flagged singular
        (dimensionless, in (0, 1); assumed).
    """

    n_bays: int
    plate_width: float
    side_min: float
    side_max: float
    diagonal_min: float
    diagonal_max: float
    stroke_margin: float
    singular_quality: float

    def __post_init__(self):
        count("n_bays", self.n_bays, 1)
        for name in ("plate_width", "side_min", "side_max", "diagonal_min", "diagonal_max"):
            object.__setattr__(self, name, positive(name, getattr(self, name)))
        margin = non_negative("stroke_margin", self.stroke_margin)
        object.__setattr__(self, "stroke_margin", margin)
        q = positive("singular_quality", self.singular_quality)
        if q >= 1.0:
            raise ValueError(f"Expected `singular_quality` to lie in (0, 1), got {q!r}")
        object.__setattr__(self, "singular_quality", q)
        for kind in ("side", "diagonal"):
            lo, hi = getattr(self, f"{kind}_min"), getattr(self, f"{kind}_max")
            if lo >= hi:
                raise ValueError(f"Expected `{kind}_min` < `{kind}_max`, got {lo!r} >= {hi!r}")
            if 2.0 * margin >= hi - lo:
                raise ValueError(
                    f"Expected `stroke_margin` < half the {kind} stroke "
                    f"({0.5 * (hi - lo):g} m), got {margin!r}"
                )
        d0 = self.nominal_legs[2]
        if not self.diagonal_min + margin < d0 < self.diagonal_max - margin:
            raise ValueError(
                "Expected the nominal diagonal sqrt(plate_width² + bay_height²) = "
                f"{d0:g} m inside [`diagonal_min` + margin, `diagonal_max` − margin] = "
                f"[{self.diagonal_min + margin:g}, {self.diagonal_max - margin:g}]"
            )

    # -- named constructors -------------------------------------------------------------
    @classmethod
    def centred(
        cls,
        *,
        n_bays: int,
        plate_width: float,
        bay_height: float,
        side_stroke: float,
        diagonal_stroke: float,
        stroke_margin: float,
        singular_quality: float,
    ) -> VGTSpec:
        """Strokes centred on the nominal bay: side = h ± side_stroke, diagonal = d0 ± ...

        ``side_stroke`` and ``diagonal_stroke`` are half-strokes (m); d0 = sqrt(w² + h²).
        """
        h = positive("bay_height", bay_height)
        w = positive("plate_width", plate_width)
        ds = positive("side_stroke", side_stroke)
        dd = positive("diagonal_stroke", diagonal_stroke)
        d0 = math.hypot(w, h)
        return cls(n_bays, w, h - ds, h + ds, d0 - dd, d0 + dd, stroke_margin, singular_quality)

    @classmethod
    def paper(cls) -> VGTSpec:
        """The assumed testbed of §4.1: 10 bays over ~16 ft (4.88 m).

        Only the overall length is the paper's; the bay height 0.488 m follows from it.
        Assumed: plate width 0.30 m, half-strokes ±0.10 m on every leg (side 0.388-0.588 m,
        about ±20 %; diagonal about ±17 %), 5 mm stroke margin, singular below q = 0.1.
        With these strokes every leg set inside the strokes is realisable
        (:attr:`regular_within_strokes`); a constant bend of up to ~0.59 rad per bay
        (curvature ~1.2 /m) fits inside the command range, a sharper one is clamped.
        """
        return cls.centred(
            n_bays=10,  # paper §4.1
            plate_width=0.30,  # assumed
            bay_height=4.88 / 10,  # paper §4.1: ~16 ft over ten bays
            side_stroke=0.10,  # assumed
            diagonal_stroke=0.10,  # assumed
            stroke_margin=0.005,  # assumed
            singular_quality=0.1,  # assumed
        )

    # -- derived ------------------------------------------------------------------------
    @cached_property
    def bay_height(self) -> float:
        """Nominal bay height h = mid-stroke of the side legs (m)."""
        return 0.5 * (self.side_min + self.side_max)

    @cached_property
    def length(self) -> float:
        """Backbone length L = n_bays × bay_height (m)."""
        return self.n_bays * self.bay_height

    @cached_property
    def stations(self) -> np.ndarray:
        """Plate arc-length stations s_i = i L / n_bays, shape (n_bays + 1,) (m)."""
        return _read_only(np.linspace(0.0, self.length, self.n_bays + 1))

    @cached_property
    def _station_steps(self) -> np.ndarray:
        """Station spacings s_{i+1} − s_i, shape (n_bays,) (m)."""
        s = self.stations
        return _read_only(s[1:] - s[:-1])

    @cached_property
    def nominal_legs(self) -> np.ndarray:
        """Legs of the straight bay (left, right, diagonal), shape (3,) (m)."""
        h = self.bay_height
        return _read_only(np.array([h, h, math.hypot(self.plate_width, h)]))

    @cached_property
    def leg_min(self) -> np.ndarray:
        """Lower stroke limits (left, right, diagonal), shape (3,) (m)."""
        return _read_only(np.array([self.side_min, self.side_min, self.diagonal_min]))

    @cached_property
    def leg_max(self) -> np.ndarray:
        """Upper stroke limits (left, right, diagonal), shape (3,) (m)."""
        return _read_only(np.array([self.side_max, self.side_max, self.diagonal_max]))

    @cached_property
    def leg_mid(self) -> np.ndarray:
        """Mid-stroke lengths, shape (3,) (m)."""
        return _read_only(0.5 * (self.leg_min + self.leg_max))

    @cached_property
    def half_stroke(self) -> np.ndarray:
        """Half-strokes (max − min) / 2, shape (3,) (m)."""
        return _read_only(0.5 * (self.leg_max - self.leg_min))

    @cached_property
    def command_min(self) -> np.ndarray:
        """Lowest leg command min + margin, shape (3,) (m)."""
        return _read_only(self.leg_min + self.stroke_margin)

    @cached_property
    def command_max(self) -> np.ndarray:
        """Highest leg command max − margin, shape (3,) (m)."""
        return _read_only(self.leg_max - self.stroke_margin)

    @cached_property
    def _consts(self) -> _Consts:
        """Plate-width scalars of the bay kernels (0-d arrays)."""
        return _kernel_consts(self.plate_width)

    @property
    def regular_within_strokes(self) -> bool:
        """True when every leg set inside the strokes has an assembly (no flat triangle).

        Both triangles have sides (w, side, diagonal); they stay non-degenerate for all
        stroke combinations iff diagonal_max < side_min + w and side_max < diagonal_min + w
        (and diagonal_min + side_min > w, implied by the nominal diagonal inside strokes).
        """
        w = self.plate_width
        return (
            self.diagonal_max < self.side_min + w
            and self.side_max < self.diagonal_min + w
            and w < self.side_min + self.diagonal_min
        )


# -- validation helpers -----------------------------------------------------------------
def _spec(spec) -> VGTSpec:
    if not isinstance(spec, VGTSpec):
        raise ValueError(f"Expected `spec` to be a VGTSpec, got {type(spec).__name__}")
    return spec


def _rows(name: str, value, width: int) -> tuple[np.ndarray, bool]:
    """(k, width) float array from (width,) or (k, width); flag whether it was a single row."""
    try:
        single = np.ndim(value) == 1
    except ValueError:  # ragged nesting
        single = False
    if single:
        return np.ascontiguousarray(finite_array(name, value, (width,))[None]), True
    return np.ascontiguousarray(finite_array(name, value, (None, width))), False


def _legs(legs, spec: VGTSpec, shape=None) -> tuple[np.ndarray, bool]:
    if shape is None:
        arr, single = _rows("legs", legs, 3)
    else:
        arr, single = finite_array("legs", legs, shape), False
    if np.any(arr <= 0.0):
        raise ValueError("Expected every leg length in `legs` to be > 0 (m)")
    return arr, single


# -- one bay ------------------------------------------------------------------------------
class BayForward(NamedTuple):
    """Forward kinematics of k bays.

    Attributes
    ----------
    relative : ndarray, shape (k, 3)
        Top-plate frame in the base-plate frame, (dx m, dy m, dθ rad clockwise).
    quality : ndarray, shape (k,)
        min of the two triangles' qualities (1 equilateral, 0 flat or no assembly).
    singular : ndarray of bool, shape (k,)
        quality < ``spec.singular_quality``.
    realisable : ndarray of bool, shape (k,)
        False where a triangle inequality is violated (no assembly exists).

    For a single bay (legs of shape (3,)) ``relative`` has shape (3,) and the others are
    0-d.
    """

    relative: np.ndarray
    quality: np.ndarray
    singular: np.ndarray
    realisable: np.ndarray


def _cview(a: np.ndarray) -> np.ndarray:
    """Complex view x + iy of columns 0-1 of a row-contiguous (k, ≥2) float array, shape (k,).

    Writes through the view land in ``a``; a plane point is a complex number here, and a
    local vector (a, b) in a frame at angle θ is e^{−iθ}(a + ib) in world axes, since
    n(θ) = e^{−iθ} and u(θ) = i e^{−iθ}.
    """
    return a[:, :2].view(complex)[:, 0]


def _zview(a: np.ndarray) -> np.ndarray:
    """:func:`_cview` of a C-contiguous (k, ≥2) float array, built in one step (cheaper)."""
    return np.ndarray((a.shape[0],), complex, a, 0, (a.strides[0],))


class _Consts(NamedTuple):
    """Scalars of the bay kernels as read-only 0-d float64 arrays.

    A 0-d array operand costs a ufunc less than a Python float (no scalar conversion) and
    gives the same result bit for bit; on arrays of ten bays that overhead dominates.
    """

    w: np.ndarray  # plate width w (m)
    hw: np.ndarray  # w / 2
    inv2w: np.ndarray  # 1 / (2w)
    ww: np.ndarray  # w²
    half: np.ndarray  # 0.5
    zero: np.ndarray  # 0.0
    ww4: np.ndarray  # 4 w² (as (4 w) w)
    sqrt3: np.ndarray  # √3


@lru_cache(maxsize=32)
def _kernel_consts(w: float) -> _Consts:
    """The kernel scalars for plate width ``w`` (m), cached per width."""
    vals = (w, 0.5 * w, 0.5 / w, w * w, 0.5, 0.0, 4.0 * w * w, _SQRT3)
    return _Consts(*(_read_only(np.array(v)) for v in vals))


def _exp_minus_i(theta: np.ndarray) -> np.ndarray:
    """e^{−iθ} = n(θ) as complex, shape of ``theta`` (rad).

    Same value, bit for bit, as ``np.exp(-1j * theta)`` (whose argument is 0 − iθ), built
    without the complex-scalar product.
    """
    arg = np.zeros(theta.shape, dtype=complex)
    np.negative(theta, out=arg.imag)
    return np.exp(arg, out=arg)


def _bay_forward(legs: np.ndarray, w: float) -> np.ndarray:
    """Unchecked FK: legs (k, 3) → relative frames (k, 3) (dx, dy, dθ).

    In the base plate's axes, with base-left as origin: triangle 1 (sides w, l2, l3) puts
    top-right at e = a1 + i y1, a1 = (l3² − l2² + w²) / 2w, y1 = sqrt(l3² − a1²) ≥ 0
    (above the plate). Triangle 2 (sides d = |e| = l3, l1, w) puts top-left at
    (α + iβ) e, α = (l1² − w² + d²) / 2d², β = sqrt(l1²/d² − α²) ≥ 0 (left of the
    diagonal). A negative radicand (no assembly) is clamped to 0: the flattened
    triangle, with d² = a1² > l3² for triangle 1.
    """
    return _bay_forward_c(legs, _kernel_consts(w))[0]


def _bay_forward_c(legs: np.ndarray, c: _Consts) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_bay_forward` with cached scalars; returns (relative (k, 3), its complex view)."""
    sq = legs * legs
    s0, s1, s2 = sq[:, 0], sq[:, 1], sq[:, 2]
    k = legs.shape[0]
    e = np.empty(k, dtype=complex)  # top-right − base-left
    a1 = e.real
    np.subtract(s2, s1, out=a1)
    a1 *= c.inv2w
    a1 += c.hw
    a1a1 = a1 * a1
    y1 = e.imag
    np.subtract(s2, a1a1, out=y1)
    np.sqrt(np.maximum(y1, c.zero, out=y1), out=y1)
    d2 = np.maximum(s2, a1a1)  # d² = a1² + y1²
    g = s0 - c.ww
    g /= d2
    g *= c.half  # α = 1/2 + g
    z = np.empty(k, dtype=complex)  # 1 − α − iβ
    np.subtract(c.half, g, out=z.real)
    g += c.half
    bsq = s0 / d2
    g *= g
    bsq -= g
    np.sqrt(np.maximum(bsq, c.zero, out=bsq), out=bsq)
    np.negative(bsq, out=z.imag)
    v = e * z  # top-right − top-left = w n(dθ) = w e^{−i dθ} (not in place: same rounding)
    rel = np.empty((k, 3))
    np.arctan2(np.negative(v.imag), v.real, out=rel[:, 2])
    rc = _zview(rel)
    a1 -= c.hw  # top-right, plate centre as origin
    v *= c.half
    np.subtract(e, v, out=rc)  # top-plate centre = top-right − v/2
    return rel, rc


def _bay_quality(legs: np.ndarray, w: float) -> tuple[np.ndarray, np.ndarray]:
    """Unchecked quality (k,) and realisable (k,) of legs (k, 3), from Heron's formula.

    Triangle 1 has sides (w, l2, l3), triangle 2 (l3, l1, w); for sides (a, b, c),
    16A² = 4a²c² − (a² + c² − b²)², and q = √3 sqrt(16A²) / (a² + b² + c²).
    """
    return _bay_quality_c(legs, _kernel_consts(w))


def _bay_quality_c(legs: np.ndarray, c: _Consts) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_bay_quality` with cached scalars (the same operations in the same order)."""
    sq = legs * legs
    s2 = sq[:, 2:3]
    t = s2 + c.ww
    sr = sq[:, 1::-1]  # columns: triangle 1 (l2²), triangle 2 (l1²)
    u = t - sr
    u *= u
    h16 = np.subtract(c.ww4 * s2, u, out=u)  # 16 A² = 4w² l3² − (l3² + w² − l²)²
    q = np.maximum(h16, c.zero)
    np.sqrt(q, out=q)
    q *= c.sqrt3
    t = t + sr  # a² + b² + c²
    q /= t
    return np.minimum(q[:, 0], q[:, 1]), _min_reduce(h16, axis=1) >= c.zero


def _world_legs(frames: np.ndarray, w: float) -> np.ndarray:
    """Unchecked IK from world plate frames (n+1, 3) → legs (n, 3), the node distances."""
    return _world_legs_c(_cview(frames), frames[:, 2], _kernel_consts(w))


def _world_legs_c(p: np.ndarray, theta: np.ndarray, c: _Consts) -> np.ndarray:
    """:func:`_world_legs` from plate centres p (n+1,) complex and angles θ (n+1,) (rad)."""
    h = _exp_minus_i(theta)
    h *= c.hw  # (w/2) n(θ)
    left = p - h
    right = p + h
    d = np.empty((p.shape[0] - 1, 3), dtype=complex)
    np.subtract(left[1:], left[:-1], out=d[:, 0])  # left side
    np.subtract(right[1:], right[:-1], out=d[:, 1])  # right side
    np.subtract(right[1:], left[:-1], out=d[:, 2])  # diagonal: base-left → top-right
    return np.abs(d)


def _bay_inverse(rel: np.ndarray, w: float) -> np.ndarray:
    """Unchecked IK: relative frames (k, 3) → legs (k, 3); base nodes at ∓w/2."""
    c = _cview(rel)
    h = (0.5 * w) * np.exp(-1j * rel[:, 2])  # (w/2) n(dθ)
    d = np.empty((rel.shape[0], 3), dtype=complex)
    d[:, 0] = c - h + 0.5 * w  # top-left − base-left
    d[:, 1] = c + h - 0.5 * w  # top-right − base-right
    d[:, 2] = c + h + 0.5 * w  # top-right − base-left
    return np.abs(d)


def _raise_if_singular(singular: np.ndarray, quality: np.ndarray) -> None:
    if np.any(singular):
        idx = np.flatnonzero(singular)
        raise BaySingularity(idx, quality[idx])


def bay_forward(legs, spec: VGTSpec, *, strict: bool = False) -> BayForward:
    """Forward kinematics of bays: leg lengths → relative top-plate frames.

    Parameters
    ----------
    legs : array_like, shape (k, 3) or (3,)
        Leg lengths (left, right, diagonal) (m), each > 0.
    spec : VGTSpec
        Supplies the plate width and the singularity threshold.
    strict : bool
        Raise :class:`BaySingularity` if any bay is singular (default: report only).

    Returns
    -------
    BayForward
        ``relative`` (k, 3), ``quality``, ``singular``, ``realisable`` (k,). Never NaN:
        an unrealisable bay gets its nearest flattened assembly.
    """
    spec = _spec(spec)
    arr, single = _legs(legs, spec)
    rel = _bay_forward(arr, spec.plate_width)
    q, ok = _bay_quality(arr, spec.plate_width)
    sing = q < spec.singular_quality
    if strict:
        _raise_if_singular(sing, q)
    if single:
        return BayForward(rel[0], q[0], sing[0], ok[0])
    return BayForward(rel, q, sing, ok)


def bay_inverse(relative, spec: VGTSpec) -> np.ndarray:
    """Inverse kinematics of bays: relative top-plate frames → leg lengths.

    Parameters
    ----------
    relative : array_like, shape (k, 3) or (3,)
        Top-plate frame in the base-plate frame (dx m, dy m, dθ rad clockwise).
    spec : VGTSpec
        Supplies the plate width.

    Returns
    -------
    ndarray, shape (k, 3) or (3,)
        Leg lengths (left, right, diagonal) (m): the node distances. No stroke check.
    """
    spec = _spec(spec)
    arr, single = _rows("relative", relative, 3)
    out = _bay_inverse(arr, spec.plate_width)
    return out[0] if single else out


# -- strokes ------------------------------------------------------------------------------
def stroke_usage(legs, spec: VGTSpec) -> np.ndarray:
    """Stroke usage |leg − mid| / half_stroke per leg: 0 at mid-stroke, 1 at a limit.

    ``legs`` has shape (k, 3) or (3,) (m); the result has the same shape (> 1 outside).
    """
    spec = _spec(spec)
    arr, single = _legs(legs, spec)
    out = np.abs(arr - spec.leg_mid) / spec.half_stroke
    return out[0] if single else out


def clamp_legs(legs, spec: VGTSpec) -> tuple[np.ndarray, np.ndarray]:
    """Clamp leg commands into [min + margin, max − margin].

    ``legs`` has shape (k, 3) or (3,) (m). Returns (clamped legs, mask of the legs that
    were moved), both of the input's shape.
    """
    spec = _spec(spec)
    arr, single = _legs(legs, spec)
    out = np.clip(arr, spec.command_min, spec.command_max)
    moved = out != arr
    return (out[0], moved[0]) if single else (out, moved)


# -- frames along the chain -----------------------------------------------------------------
def _compose(base: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """Chain relative frames (n, 3) from a base frame (3,) → world frames (n+1, 3).

    θ_{i+1} = θ_i + dθ_i and p_{i+1} = p_i + dx_i n(θ_i) + dy_i u(θ_i).
    """
    return _compose_c(base, rel, _cview(rel))


def _compose_c(base: np.ndarray, rel: np.ndarray, rc: np.ndarray) -> np.ndarray:
    """:func:`_compose` given the complex view ``rc`` (n,) of the relative offsets."""
    out = np.empty((rel.shape[0] + 1, 3))
    out[0] = base
    th = out[:, 2]
    tail = th[1:]
    np.add.accumulate(rel[:, 2], out=tail)
    tail += base[2]
    r = _exp_minus_i(th[:-1]) * rc  # dx n(θ_i) + dy u(θ_i) (not in place: same rounding)
    p = _zview(out)
    tail = p[1:]
    np.add.accumulate(r, out=tail)
    tail += p[0]
    return out


def _relative(frames: np.ndarray) -> np.ndarray:
    """World frames (n+1, 3) → relative frames (n, 3): each plate in the previous one's frame."""
    p = _cview(frames)
    rel = np.empty((frames.shape[0] - 1, 3))
    np.multiply(p[1:] - p[:-1], np.exp(1j * frames[:-1, 2]), out=_cview(rel))
    np.subtract(frames[1:, 2], frames[:-1, 2], out=rel[:, 2])
    return rel


def compose_frames(relative, base=(0.0, 0.0, 0.0)) -> np.ndarray:
    """World plate frames from relative bay frames.

    Parameters
    ----------
    relative : array_like, shape (n, 3)
        Relative frames (dx m, dy m, dθ rad) of bays 0 … n−1.
    base : array_like, shape (3,)
        World frame (x m, y m, θ rad) of plate 0, the base plate.

    Returns
    -------
    ndarray, shape (n+1, 3)
        World frames (x, y, θ) of plates 0 … n.
    """
    rel = np.ascontiguousarray(finite_array("relative", relative, (None, 3)))
    b = finite_array("base", base, (3,))
    return _compose(b, rel)


def relative_frames(frames) -> np.ndarray:
    """Relative bay frames from world plate frames (the inverse of :func:`compose_frames`).

    ``frames`` has shape (n+1, 3) (x m, y m, θ rad); returns shape (n, 3) (dx, dy, dθ).
    """
    f = np.ascontiguousarray(finite_array("frames", frames, (None, 3)))
    if f.shape[0] < 2:
        raise ValueError(f"Expected `frames` to hold at least 2 plates, got {f.shape[0]}")
    return _relative(f)


def _plate_nodes(frames: np.ndarray, w: float) -> np.ndarray:
    p = _cview(frames)
    h = (0.5 * w) * np.exp(-1j * frames[:, 2])  # (w/2) n(θ)
    nodes = np.stack([p - h, p + h], axis=1)  # (n+1, 2) complex: left, right
    return nodes.view(float).reshape(frames.shape[0], 2, 2)


def plate_nodes(frames, spec: VGTSpec) -> np.ndarray:
    """Node positions of every plate.

    ``frames`` (n+1, 3): world plate frames (x m, y m, θ rad). Returns shape (n+1, 2, 2):
    ``[plate, node, xy]`` with node 0 the left (−n side) and node 1 the right (+n side).
    """
    spec = _spec(spec)
    f = np.ascontiguousarray(finite_array("frames", frames, (None, 3)))
    return _plate_nodes(f, spec.plate_width)


def truss_segments(frames, spec: VGTSpec) -> np.ndarray:
    """Line segments of the truss, for drawing.

    Parameters
    ----------
    frames : array_like, shape (n+1, 3)
        World plate frames (x m, y m, θ rad), base plate first.
    spec : VGTSpec
        Supplies the plate width.

    Returns
    -------
    ndarray, shape (n+1 + 3n, 2, 2)
        ``[segment, end, xy]`` (m). Rows 0 … n are the plates (left node → right node);
        then, for bay i = 0 … n−1, rows n+1+3i … n+3+3i are its legs in the order
        left side, right side, diagonal (from the base plate to the top plate).
    """
    nodes = plate_nodes(frames, spec)
    n = nodes.shape[0] - 1
    legs = np.empty((n, 3, 2, 2))
    legs[:, 0, 0], legs[:, 0, 1] = nodes[:-1, 0], nodes[1:, 0]  # left side
    legs[:, 1, 0], legs[:, 1, 1] = nodes[:-1, 1], nodes[1:, 1]  # right side
    legs[:, 2, 0], legs[:, 2, 1] = nodes[:-1, 0], nodes[1:, 1]  # diagonal
    return np.concatenate([nodes, legs.reshape(3 * n, 2, 2)], axis=0)


# -- the chain ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ChainState:
    """The shape of the whole arm for one set of leg lengths.

    Attributes
    ----------
    spec : VGTSpec
        The mechanism.
    legs : ndarray, shape (n_bays, 3)
        Leg lengths (left, right, diagonal) of each bay (m).
    relative : ndarray, shape (n_bays, 3)
        Relative frame of each bay (dx m, dy m, dθ rad).
    frames : ndarray, shape (n_bays + 1, 3)
        World frame (x m, y m, θ rad) of each plate, base plate first.

    The bay reports ``quality``, ``singular`` and ``realisable`` (see the module
    docstring) are derived from the legs on first access.
    """

    spec: VGTSpec
    legs: np.ndarray
    relative: np.ndarray
    frames: np.ndarray

    def __post_init__(self):
        for arr in (self.legs, self.relative, self.frames):
            arr.setflags(write=False)

    @classmethod
    def _of(cls, spec, legs, relative, frames) -> ChainState:
        """Construct from freshly computed arrays (owned by the state), skipping the
        dataclass machinery; the arrays are made read-only as in ``__init__``."""
        obj = object.__new__(cls)
        obj.__dict__.update(spec=spec, legs=legs, relative=relative, frames=frames)
        legs.setflags(write=False)
        relative.setflags(write=False)
        frames.setflags(write=False)
        return obj

    @_cached
    def _quality(self) -> tuple[np.ndarray, np.ndarray]:
        return _bay_quality(self.legs, self.spec.plate_width)

    @property
    def quality(self) -> np.ndarray:
        """Triangle quality of each bay, shape (n_bays,) (1 equilateral, 0 flat)."""
        return self._quality[0]

    @property
    def realisable(self) -> np.ndarray:
        """False for bays whose legs admit no assembly (drawn flattened), shape (n_bays,)."""
        return self._quality[1]

    @property
    def singular(self) -> np.ndarray:
        """quality < ``spec.singular_quality``, shape (n_bays,)."""
        return self._quality[0] < self.spec.singular_quality

    @property
    def usage(self) -> np.ndarray:
        """Stroke usage |leg − mid| / half_stroke, shape (n_bays, 3) (0 mid, 1 at a limit)."""
        return np.abs(self.legs - self.spec.leg_mid) / self.spec.half_stroke

    @property
    def end_pose(self) -> Pose:
        """World frame of the last plate, as (x, y, θ)."""
        return Pose(*(float(v) for v in self.frames[-1]))

    @property
    def nodes(self) -> np.ndarray:
        """Plate node positions, shape (n_bays + 1, 2, 2); see :func:`plate_nodes`."""
        return _plate_nodes(self.frames, self.spec.plate_width)

    def segments(self) -> np.ndarray:
        """Truss line segments, shape (n_bays + 1 + 3 n_bays, 2, 2); see :func:`truss_segments`."""
        return truss_segments(self.frames, self.spec)

    def backbone(self) -> Backbone:
        """The backbone through the plate centres: nodes at the stations s_i = i L / n_bays.

        Node angles are the plate angles; the stretch is chord / station spacing.
        """
        f = self.frames
        spec = self.spec
        return Backbone._through(
            np.ascontiguousarray(f[:, :2]), spec.stations, f[:, 2].copy(), spec._station_steps
        )


def _chain(spec: VGTSpec, legs: np.ndarray, base: np.ndarray) -> ChainState:
    rel, rc = _bay_forward_c(legs, spec._consts)
    return ChainState._of(spec, legs, rel, _compose_c(base, rel, rc))


_ORIGIN = (0.0, 0.0, 0.0)
"""The default base frame of :func:`chain_forward` (x m, y m, θ rad)."""
_ORIGIN_ARRAY = _read_only(np.zeros(3))
_min_all = np.minimum.reduce
_max_all = np.maximum.reduce


def _owned_legs(legs, n_bays: int) -> np.ndarray | None:
    """A C-contiguous copy of ``legs`` when it is already a valid (n_bays, 3) float64 array
    (every entry finite and > 0), else None (then the checked path reports the problem)."""
    if type(legs) is not np.ndarray or legs.dtype != np.float64 or legs.shape != (n_bays, 3):
        return None
    arr = legs.copy()
    # min > 0 and max < inf: every entry finite and positive (NaN fails the min comparison)
    if _min_all(arr, axis=None) > 0.0 and _max_all(arr, axis=None) < math.inf:
        return arr
    return None


def chain_forward(legs, spec: VGTSpec, *, base=_ORIGIN, strict: bool = False) -> ChainState:
    """Forward kinematics of the whole arm: legs → plate frames, end pose, truss.

    Parameters
    ----------
    legs : array_like, shape (n_bays, 3)
        Leg lengths (left, right, diagonal) of each bay, base bay first (m), each > 0.
    spec : VGTSpec
        The mechanism.
    base : array_like, shape (3,)
        World frame (x m, y m, θ rad) of the base plate. Default: origin, along +y.
    strict : bool
        Raise :class:`BaySingularity` if any bay is singular (default: report only).
    """
    spec = _spec(spec)
    arr = _owned_legs(legs, spec.n_bays)
    if arr is None:
        arr = _legs(legs, spec, (spec.n_bays, 3))[0].copy()
    b = _ORIGIN_ARRAY if base is _ORIGIN else finite_array("base", base, (3,))
    state = _chain(spec, arr, b)
    if strict:
        _raise_if_singular(state.singular, state.quality)
    return state
