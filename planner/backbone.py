"""The planar backbone curve and its forward kinematics (2.1)-(2.4).

.. math::

    x_1(s) = \\int_0^s l(σ) \\sin θ(σ)\\, dσ, \\qquad x_2(s) = \\int_0^s l(σ) \\cos θ(σ)\\, dσ

θ is measured clockwise from the x2 axis, so the unit tangent is u = (sin θ, cos θ) and
the normal n = ∂u/∂θ = (cos θ, −sin θ) points to the right of the direction of travel
(+x for a straight backbone along +y). The integrals are evaluated with the cumulative
trapezoid rule on a uniform grid of n segments (n + 1 nodes): second-order accurate.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner._checks import arc_lengths, count, finite_array, positive
from planner.modes import ModalShape
from planner.pose import Pose

try:  # the compiled kernels behind np.interp, without its Python dispatch (same results)
    from numpy._core.multiarray import interp as _interp
    from numpy._core.multiarray import interp_complex as _interp_complex
except ImportError:  # pragma: no cover - numpy < 2
    try:
        from numpy.core.multiarray import interp as _interp
        from numpy.core.multiarray import interp_complex as _interp_complex
    except ImportError:
        _interp = _interp_complex = np.interp
"""``_interp(x, xp, fp, None, None)`` is ``np.interp(x, xp, fp)`` for float64 ``fp``, and
``_interp_complex`` the same for complex ``fp``: linear interpolation, clamped at the ends."""


class _cached:
    """A lock-free ``functools.cached_property`` for the frozen result dataclasses.

    On first access the value is computed and stored in the instance ``__dict__``, which then
    shadows this (non-data) descriptor, exactly as ``functools.cached_property``; unlike it
    (before Python 3.12) no lock is taken. The cached values are pure functions of the
    frozen fields, so two threads racing on a first access only compute the value twice.
    """

    def __init__(self, fn):
        self.fn = fn
        self.name = fn.__name__
        self.__doc__ = fn.__doc__

    def __set_name__(self, owner, name):
        self.name = name

    def __get__(self, obj, owner=None):
        if obj is None:
            return self
        value = obj.__dict__[self.name] = self.fn(obj)
        return value


def tangent(theta) -> np.ndarray:
    """Unit tangent u = (sin θ, cos θ); θ of shape (*,) → (*, 2)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.sin(theta), np.cos(theta)], axis=-1)


def normal(theta) -> np.ndarray:
    """Right-hand unit normal n = ∂u/∂θ = (cos θ, −sin θ); θ of shape (*,) → (*, 2)."""
    theta = np.asarray(theta, dtype=float)
    return np.stack([np.cos(theta), -np.sin(theta)], axis=-1)


def _sample(name: str, fn, s: np.ndarray) -> np.ndarray:
    """Evaluate a shape function ``fn`` on the grid ``s`` (n+1,), checking the result."""
    if not callable(fn):
        raise ValueError(f"Expected `{name}` to be a callable of s, got {type(fn).__name__}")
    out = finite_array(f"{name}(s)", fn(s))
    if out.shape not in ((), s.shape):
        raise ValueError(f"Expected `{name}(s)` to have shape ({s.size},), got {out.shape}")
    return np.broadcast_to(out, s.shape)


def _chord_stretch(points: np.ndarray, s: np.ndarray, ds: np.ndarray | None) -> np.ndarray:
    """Node stretch of a polyline on parameter s: l = |Δp| / Δs per segment, each interior
    node the mean of its two segments', the ends their own; (n+1, 2), (n+1,) → (n+1,).

    ``ds`` is ``s[1:] - s[:-1]`` if the caller holds it, else None.
    """
    seg = points[1:] - points[:-1]
    seg_l = np.hypot(seg[:, 0], seg[:, 1])
    seg_l /= s[1:] - s[:-1] if ds is None else ds
    st = np.empty(s.size)
    st[0], st[-1] = seg_l[0], seg_l[-1]
    mid = st[1:-1]
    np.add(seg_l[1:], seg_l[:-1], out=mid)
    mid *= 0.5
    return st


def cumulative_trapezoid(f: np.ndarray, h: float) -> np.ndarray:
    """∫_0^{s_j} f ds at every node of a uniform grid; f of shape (n+1, ...) → (n+1, ...)."""
    out = np.empty_like(f, dtype=float)
    out[0] = 0.0
    np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0, out=out[1:])
    return out


@dataclass(frozen=True)
class Frames:
    """Points on a backbone with their tangent angles.

    Attributes
    ----------
    points : ndarray, shape (k, 2)
        Positions (m).
    theta : ndarray, shape (k,)
        Tangent angles (rad, clockwise from x2).
    """

    points: np.ndarray
    theta: np.ndarray

    @property
    def tangents(self) -> np.ndarray:
        """Unit tangents, shape (k, 2)."""
        return tangent(self.theta)

    @property
    def normals(self) -> np.ndarray:
        """Right-hand unit normals, shape (k, 2)."""
        return normal(self.theta)


@dataclass(frozen=True)
class Backbone:
    """A planar backbone curve sampled at n + 1 nodes.

    Attributes
    ----------
    s : ndarray, shape (n+1,)
        Arc-length parameter of each node (m), increasing from 0 to L. For a curve that has
        been stretched (PSM) this is the parameter of the reference curve, not the chord length.
    points : ndarray, shape (n+1, 2)
        Node positions (x, y) (m); ``points[0]`` is the base.
    theta : ndarray, shape (n+1,)
        Tangent angle at each node (rad, clockwise from the x2 axis), unwrapped.
    stretch : ndarray, shape (n+1,)
        Local tangent length l(s) = 1 + ε(s) at each node (dimensionless, > 0).
    """

    s: np.ndarray
    points: np.ndarray
    theta: np.ndarray
    stretch: np.ndarray

    def __post_init__(self):
        s = finite_array("s", self.s, (None,))
        n1 = s.size
        if n1 < 2:
            raise ValueError(f"Expected `s` to hold at least 2 nodes, got {n1}")
        if not (s[1:] > s[:-1]).all():
            raise ValueError("Expected `s` to be strictly increasing")
        pts = finite_array("points", self.points, (n1, 2))
        th = finite_array("theta", self.theta, (n1,))
        st = finite_array("stretch", self.stretch, (n1,))
        if not (st > 0).all():
            raise ValueError("Expected `stretch` l(s) = 1 + ε(s) to be > 0 everywhere (2.2)")
        for name, arr in (("s", s), ("points", pts), ("theta", th), ("stretch", st)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def _trusted(cls, s, points, theta, stretch) -> Backbone:
        """Construct without validation or copies, for hot loops whose arrays are known good
        (float64, right shapes, finite, s increasing, stretch > 0) and never mutated later."""
        obj = object.__new__(cls)
        obj.__dict__.update(s=s, points=points, theta=theta, stretch=stretch)
        return obj

    # -- named constructors -------------------------------------------------------------
    @classmethod
    def from_shape_functions(
        cls,
        theta: Callable[[np.ndarray], np.ndarray],
        length: float,
        n: int = 100,
        stretch: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> Backbone:
        """Integrate (2.3)-(2.4) for shape functions of arc length.

        Parameters
        ----------
        theta : callable
            θ(s): s of shape (n+1,) in metres → angles (rad) of shape (n+1,).
        length : float
            Parameter length L (m); the curve length is ∫ l ds.
        n : int
            Number of grid segments (n + 1 nodes).
        stretch : callable, optional
            l(s) = 1 + ε(s) > 0; s (m) of shape (n+1,) → (n+1,). Default: inextensible, 1.
        """
        length = positive("length", length)
        n = count("n", n, 1)
        s = np.linspace(0.0, length, n + 1)
        th = _sample("theta", theta, s)
        st = np.ones_like(s) if stretch is None else _sample("stretch", stretch, s)
        return cls._integrate(s, th, st)

    @classmethod
    def from_modes(cls, shape: ModalShape, length: float, n: int = 100) -> Backbone:
        """Integrate the modal shape (2.5) over a uniform grid of n segments on [0, L]."""
        if not isinstance(shape, ModalShape):
            raise ValueError(f"Expected `shape` to be a ModalShape, got {type(shape).__name__}")
        length = positive("length", length)
        n = count("n", n, 1)
        s = np.linspace(0.0, length, n + 1)
        sigma = s / length
        return cls._integrate(s, shape.theta(sigma), shape.stretch(sigma))

    @classmethod
    def straight(cls, length: float, n: int = 100) -> Backbone:
        """The straight backbone along +y (θ ≡ 0, l ≡ 1)."""
        return cls.from_shape_functions(lambda s: np.zeros_like(s), length, n)

    @classmethod
    def from_points(cls, points, s=None, theta=None) -> Backbone:
        """A discretised backbone through given nodes (e.g. the PSM's deformed curve).

        Parameters
        ----------
        points : array_like, shape (n+1, 2)
            Node positions (m), base first.
        s : array_like, shape (n+1,), optional
            Arc-length parameter of the nodes (m). Default: cumulative chord length
            (then l ≡ 1). With a reference parameter, l = |Δp| / Δs per segment.
        theta : array_like, shape (n+1,), optional
            Node tangent angles (rad). Default: each interior node takes the mean of its two
            segment directions; the end nodes take their own segment's direction.
        """
        pts = finite_array("points", points, (None, 2))
        if pts.shape[0] < 2:
            raise ValueError(f"Expected `points` to hold at least 2 nodes, got {pts.shape[0]}")
        seg = np.diff(pts, axis=0)
        seg_len = np.hypot(seg[:, 0], seg[:, 1])
        if np.any(seg_len <= 0):
            raise ValueError("Expected consecutive `points` to be distinct (zero-length segment)")
        if s is None:
            s_arr = np.concatenate([[0.0], np.cumsum(seg_len)])
        else:
            s_arr = finite_array("s", s, (pts.shape[0],))
            if np.any(np.diff(s_arr) <= 0):
                raise ValueError("Expected `s` to be strictly increasing")
        seg_l = seg_len / np.diff(s_arr)
        seg_theta = np.unwrap(np.arctan2(seg[:, 0], seg[:, 1]))
        if theta is None:
            th = np.concatenate([[seg_theta[0]], 0.5 * (seg_theta[1:] + seg_theta[:-1])])
            th = np.append(th, seg_theta[-1])
        else:
            th = finite_array("theta", theta, (pts.shape[0],))
        st = np.concatenate([[seg_l[0]], 0.5 * (seg_l[1:] + seg_l[:-1]), [seg_l[-1]]])
        return cls(s_arr, pts, th, st)

    @classmethod
    def _through(
        cls, points: np.ndarray, s: np.ndarray, theta: np.ndarray, ds: np.ndarray | None = None
    ) -> Backbone:
        """:meth:`from_points` with ``s`` and ``theta`` given, without checks (hot loops).

        ``points`` (n+1, 2), ``s`` (n+1,) increasing, ``theta`` (n+1,): all finite float64,
        consecutive points distinct; none of them mutated afterwards. ``ds`` (n,), optional,
        is ``s[1:] - s[:-1]`` when the caller already holds it (the same values).

        The stretch, |Δp| / Δs per segment averaged at the nodes as in :meth:`from_points`,
        is computed on first access (:meth:`__getattr__`): the fast loops that build these
        curves read the points and angles only.
        """
        obj = object.__new__(cls)
        obj.__dict__.update(s=s, points=points, theta=theta, _ds=ds)
        return obj

    def __getattr__(self, name: str):
        """``stretch`` of a curve made by :meth:`_through`, on first access.

        Only called when the normal lookup fails, i.e. for that field before it is computed
        (and for names that do not exist: AttributeError as usual).
        """
        d = self.__dict__
        if name == "stretch" and "_ds" in d:
            st = d["stretch"] = _chord_stretch(d["points"], d["s"], d["_ds"])
            return st
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @classmethod
    def _integrate(cls, s: np.ndarray, theta: np.ndarray, stretch: np.ndarray) -> Backbone:
        integrand = stretch[:, None] * tangent(theta)  # l(s) u(s), (2.1)
        pts = cumulative_trapezoid(integrand, s[1] - s[0])  # (2.3), (2.4)
        return cls(s, pts, theta, stretch)

    # -- queries ------------------------------------------------------------------------
    @property
    def length(self) -> float:
        """Parameter length L = s[-1] (m)."""
        return float(self.s[-1])

    @property
    def n(self) -> int:
        """Number of segments (nodes − 1)."""
        return self.s.size - 1

    @property
    def tangents(self) -> np.ndarray:
        """Unit tangents at the nodes, shape (n+1, 2)."""
        return tangent(self.theta)

    @property
    def normals(self) -> np.ndarray:
        """Right-hand unit normals at the nodes, shape (n+1, 2)."""
        return normal(self.theta)

    @property
    def end_pose(self) -> Pose:
        """End-effector pose (x(L), y(L), θ(L))."""
        return Pose(float(self.points[-1, 0]), float(self.points[-1, 1]), float(self.theta[-1]))

    @property
    def segment_lengths(self) -> np.ndarray:
        """Chord length of each segment (m), shape (n,)."""
        d = np.diff(self.points, axis=0)
        return np.hypot(d[:, 0], d[:, 1])

    def at(self, s) -> Frames:
        """Points and tangent angles at arbitrary arc lengths, linearly interpolated.

        ``s`` is array_like of shape (k,) (m) in [0, L]; returns :class:`Frames` of k points.
        """
        q = arc_lengths("s", s, self.length)
        x = np.interp(q, self.s, self.points[:, 0])
        y = np.interp(q, self.s, self.points[:, 1])
        th = np.interp(q, self.s, self.theta)
        return Frames(np.stack([x, y], axis=-1), th)
