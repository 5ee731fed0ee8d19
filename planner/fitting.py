"""Fitting a backbone curve to the VGT arm: curve → 30 leg commands → realised shape.

The paper turns a continuous (FSM) or discretised (PSM) backbone into actuator
displacements by a "fitting" process (§2, §3.4, after (3.4.6)). For a VGT arm whose
plate centres sit on the backbone at the stations s_i = i L / n_bays:

1. the target plate frames are the backbone's points and tangent angles at s_i (linear
   interpolation between nodes, as :meth:`Backbone.at`; a PSM-stretched backbone is read
   at its own parameter s);
2. each bay's three legs are the distances between the nodes of consecutive target
   plates: the bay inverse kinematics of their relative frame, computed in world axes
   (a bay has 3 DOF, so any nearby relative frame is met exactly);
3. the legs are clamped to [min + margin, max − margin];
4. the forward kinematics of the clamped legs, chained from the base, gives the realised
   plate frames and end pose, and the fit error per station.

Without an active clamp the realised frames equal the targets to rounding (~1e-12).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from planner._checks import finite_array, positive
from planner.backbone import Backbone, _cached, _interp, _interp_complex
from planner.mechanism import (
    ChainState,
    VGTSpec,
    _bay_forward_c,
    _bay_quality_c,
    _compose_c,
    _world_legs_c,
    _zview,
)
from planner.pose import Pose, wrap_angle


@dataclass(frozen=True)
class FitResult:
    """A backbone fitted to the arm. n = ``spec.n_bays``; legs are (left, right, diagonal).

    The fit computes the fields; the reports (``clamped``, ``usage``, ``demand``,
    ``quality``, ``singular``, ``realisable``, ``position_error``, ``angle_error``) are
    derived from them on first access and cached, so a fast loop that only needs the
    commands and the realised shape does not pay for them. A result of :func:`fit_backbone`
    also computes ``relative`` and ``frames`` (the forward kinematics of the commands) on
    first access, with the same operations as the eager fit: a loop that only sends the
    commands does not chain the bays.

    Attributes
    ----------
    spec : VGTSpec
        The mechanism.
    target : ndarray, shape (n+1, 3)
        Plate frames read off the backbone at the stations (x m, y m, θ rad).
    legs_ideal : ndarray, shape (n, 3)
        Leg lengths that meet the targets exactly, before clamping (m).
    legs : ndarray, shape (n, 3)
        Leg commands after clamping to [min + margin, max − margin] (m).
    relative : ndarray, shape (n, 3)
        Realised relative bay frames (dx m, dy m, dθ rad).
    frames : ndarray, shape (n+1, 3)
        Realised plate frames by forward kinematics of the commands (x m, y m, θ rad).
    """

    spec: VGTSpec
    target: np.ndarray
    legs_ideal: np.ndarray
    legs: np.ndarray
    relative: np.ndarray
    frames: np.ndarray

    def __post_init__(self):
        for arr in (self.target, self.legs_ideal, self.legs, self.relative, self.frames):
            arr.setflags(write=False)

    @classmethod
    def _of(cls, spec, target, legs_ideal, legs, base) -> FitResult:
        """Construct from freshly computed arrays (owned by the result), skipping the
        dataclass machinery; the arrays are made read-only as in ``__init__``. ``relative``
        and ``frames`` are left to :meth:`__getattr__`, chained from ``base`` (3,), the
        base plate frame (read-only, never mutated)."""
        obj = object.__new__(cls)
        obj.__dict__.update(spec=spec, target=target, legs_ideal=legs_ideal, legs=legs, _base=base)
        target.setflags(write=False)
        legs_ideal.setflags(write=False)
        legs.setflags(write=False)
        return obj

    def __getattr__(self, name: str):
        """``relative`` and ``frames`` of a result made by :meth:`_of`, on first access.

        Only called when the normal lookup fails, i.e. for those two fields before they are
        computed (and for names that do not exist: AttributeError as usual).
        """
        d = self.__dict__
        if name in ("relative", "frames") and "_base" in d:
            rel, rz = _bay_forward_c(d["legs"], d["spec"]._consts)
            frames = _compose_c(d["_base"], rel, rz)
            rel.setflags(write=False)
            frames.setflags(write=False)
            d["relative"], d["frames"] = rel, frames
            return d[name]
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    @_cached
    def _quality(self) -> tuple[np.ndarray, np.ndarray]:
        return _bay_quality_c(self.legs, self.spec._consts)

    @property
    def quality(self) -> np.ndarray:
        """Triangle quality of each realised bay, (n,) (see :mod:`planner.mechanism`)."""
        return self._quality[0]

    @property
    def realisable(self) -> np.ndarray:
        """False for bays whose commands admit no assembly, bool (n,).

        Impossible when ``spec.regular_within_strokes``.
        """
        return self._quality[1]

    @_cached
    def clamped(self) -> np.ndarray:
        """Legs whose ideal length lay outside the command range, bool (n, 3)."""
        return self.legs != self.legs_ideal

    @_cached
    def usage(self) -> np.ndarray:
        """Stroke usage of the commands |leg − mid| / half_stroke, (n, 3): 0 mid, 1 a limit."""
        u = self.legs - self.spec.leg_mid
        np.abs(u, out=u)
        u /= self.spec.half_stroke
        return u

    @_cached
    def demand(self) -> np.ndarray:
        """Stroke usage the ideal legs would need, (n, 3) (> 1: beyond a limit)."""
        u = self.legs_ideal - self.spec.leg_mid
        np.abs(u, out=u)
        u /= self.spec.half_stroke
        return u

    @_cached
    def singular(self) -> np.ndarray:
        """Realised bays with quality below ``spec.singular_quality``, bool (n,)."""
        return self.quality < self.spec.singular_quality

    @_cached
    def position_error(self) -> np.ndarray:
        """|realised − target| plate position per station, (n+1,) (m)."""
        d = self.frames[:, :2] - self.target[:, :2]
        return np.hypot(d[:, 0], d[:, 1])

    @_cached
    def angle_error(self) -> np.ndarray:
        """|realised − target| plate angle per station, wrapped to [0, π], (n+1,) (rad)."""
        return np.abs(wrap_angle(self.frames[:, 2] - self.target[:, 2]))

    @property
    def end_pose(self) -> Pose:
        """Realised end pose (x, y, θ) of the last plate."""
        return Pose(*(float(v) for v in self.frames[-1]))

    @property
    def end_error(self) -> np.ndarray:
        """target − realised end pose, shape (3,) (m, m, rad; angle wrapped)."""
        return Pose(*(float(v) for v in self.frames[-1])).error_to(
            Pose(*(float(v) for v in self.target[-1]))
        )

    @property
    def max_position_error(self) -> float:
        """Largest station position error (m)."""
        return float(self.position_error.max())

    @property
    def max_angle_error(self) -> float:
        """Largest station angle error (rad)."""
        return float(self.angle_error.max())

    @property
    def any_clamped(self) -> bool:
        """True when at least one leg command was clamped."""
        return bool(self.clamped.any())

    @property
    def clamped_bays(self) -> np.ndarray:
        """Indices of bays with at least one clamped leg, shape (k,)."""
        return np.flatnonzero(self.clamped.any(axis=1))

    def chain(self) -> ChainState:
        """The realised arm as a :class:`ChainState` (nodes, truss segments, backbone)."""
        return ChainState(self.spec, self.legs, self.relative, self.frames)


def fit_backbone(
    backbone: Backbone, spec: VGTSpec, *, base=None, length_rtol: float = 1e-9
) -> FitResult:
    """Fit a backbone curve to the arm and report the realised shape.

    Parameters
    ----------
    backbone : Backbone
        The curve to fit, continuous-sampled or discretised (e.g. PSM output); its
        parameter length must equal ``spec.length``.
    spec : VGTSpec
        The mechanism.
    base : array_like, shape (3,), optional
        World frame (x m, y m, θ rad) of the fixed base plate. Default: the backbone's
        own frame at s = 0, so station 0 is met exactly.
    length_rtol : float
        Relative tolerance on |backbone.length − spec.length| (default 1e-9).

    Returns
    -------
    FitResult
    """
    if not isinstance(backbone, Backbone):
        raise ValueError(f"Expected `backbone` to be a Backbone, got {type(backbone).__name__}")
    if not isinstance(spec, VGTSpec):
        raise ValueError(f"Expected `spec` to be a VGTSpec, got {type(spec).__name__}")
    if type(length_rtol) is float and 0.0 < length_rtol < math.inf:
        rtol = length_rtol  # the common case, without the general number check
    else:
        rtol = positive("length_rtol", length_rtol)
    if abs(backbone.length - spec.length) > rtol * spec.length:
        raise ValueError(
            f"Expected `backbone` to have parameter length spec.length = {spec.length:g} m, "
            f"got {backbone.length:g} m"
        )
    b = None if base is None else finite_array("base", base, (3,)).copy()  # kept by the fit
    return _fit(backbone, spec, b)


def _fit(backbone: Backbone, spec: VGTSpec, base: np.ndarray | None) -> FitResult:
    """The unchecked hot path of :func:`fit_backbone`."""
    c = spec._consts
    s = spec.stations
    bs = backbone.s
    pts = backbone.points  # (n+1, 2), C-contiguous as Backbone stores it
    if not pts.flags.c_contiguous:
        pts = np.ascontiguousarray(pts)
    target = np.empty((s.shape[0], 3))
    tz = _zview(target)
    tz[:] = _interp_complex(s, bs, _zview(pts), None, None)  # linear, as Backbone.at
    theta = target[:, 2]
    theta[:] = _interp(s, bs, backbone.theta, None, None)
    if base is None:
        base = target[0]
        ideal = _world_legs_c(tz, theta, c)
    else:
        start = target.copy()
        start[0] = base
        ideal = _world_legs_c(_zview(start), start[:, 2], c)
    legs = np.maximum(ideal, spec.command_min)
    np.minimum(legs, spec.command_max, out=legs)
    base.setflags(write=False)
    return FitResult._of(spec, target, ideal, legs, base)  # frames chained on first access
