"""Partial shape modification (PSM), paper §3.4, (3.4.1)-(3.4.6).

The reference backbone (from the FSM or any planner) is resampled at n + 1 nodes
s_i = s_0 + i·Δs, uniform in its arc-length parameter. Each detecting sensor k (arc length
s_k, side σ_k = ±1, amplitude A_k ≥ 0 in metres) adds a local sensor response function
(:mod:`planner.response`) to the prescribed node displacement

.. math::

    δp_i = τ_i \\sum_k -σ_k\\, A_k\\, f(s_i - s_k)\\, n(s_k),

along its measurement axis n(s_k), the reference backbone normal *at the sensor point*
(the sensors are rigidly attached, so the axis is taken where the sensor sits and is the same
for every node it displaces), pointing away from the obstacle (a sensor on side +1 looks along
+n, so the push is along −n).

End constraints (τ_i)
---------------------
The base is fixed, δp_0 = 0 (``base_hold="pose"`` also holds δp_1 = 0, i.e. the base tangent).
At the tip the paper holds δp_n = 0 (``hold="position"``) or δp_n = δp_{n−1} = 0 (``hold="pose"``,
position and orientation). The paper just zeroes those entries; when an LSRF overlaps the held
nodes that leaves a step in δp, i.e. a large stretch of the last free segment. Instead δp is
multiplied by a taper τ_i = S(min(d_base, d_tip) / T): d is the arc-length distance from node i
to the last held node at either end, T = ``taper_length`` (default: the LSRF half-width) and
S(t) = 3t² − 2t³ on t clipped to [0, 1] (C¹, S(0) = 0, S(1) = 1). Held nodes get τ = 0
exactly. ``taper_length=0`` is the paper's plain zeroing. The taper also shrinks the response of
sensors within T of an end: a sensor at the held tip cannot move the backbone at all.

Closed form (3.4.4)-(3.4.6)
---------------------------
With δl = 0, (3.4.3) reduces to the block lower-triangular system (3.4.4),
δp_i = Σ_{k≤i} l_k δu_k, whose solution is δu_i = (δp_i − δp_{i−1}) / l_i. In the
exact-tangent form the new segment vector is v'_i = l_i u'_i = v_i + (δp_i − δp_{i−1}) and the
new node is p'_i = p_i + δp_i; both are O(n) and never accumulate a sum, so held nodes and
the held end segment are reproduced bit for bit. Segment lengths change inside the bump:
the result reports the stretch |v'_i| / |v_i| of every segment.

Amplitude models
----------------
* Binary IR: :class:`IRPushModel` with :func:`update_ir_push` — while a sensor detects, its
  push grows at ``growth_rate`` (m/s) up to ``cap`` (m); when the detection clears it relaxes
  at ``relax_rate`` (m/s) or exponentially with ``relax_time_constant`` (s). The state is a
  frozen :class:`PSMState`; the update is a pure function of (state, detections, dt).
* Ultrasonic ranges: :func:`ultrasonic_amplitude`, A = gain · max(0, d_safe − d), d the range
  along the measurement axis (the sensor model of §3.2).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import Literal

import numpy as np

from planner._checks import arc_lengths, count, finite_array, non_negative, positive
from planner.backbone import Backbone, _cached, _interp, normal
from planner.bounds import Bounds
from planner.response import ResponseFunction

Hold = Literal["position", "pose"]
HOLDS: tuple[str, ...] = ("position", "pose")

_min_all = np.minimum.reduce
_max_all = np.maximum.reduce


def smoothstep(t) -> np.ndarray:
    """S(t) = 3t² − 2t³ on t clipped to [0, 1]; shape (*,) → (*,)."""
    t = np.clip(np.asarray(t, dtype=float), 0.0, 1.0)
    return t * t * (3.0 - 2.0 * t)


def end_taper(s, *, hold: Hold = "pose", base_hold: Hold = "position", taper_length: float):
    """The end-constraint taper τ_i applied to δp (module docstring).

    Parameters
    ----------
    s : array_like, shape (n+1,)
        Node arc lengths (m), strictly increasing, n ≥ 3.
    hold : {"position", "pose"}
        Tip constraint: δp_n = 0, or δp_n = δp_{n−1} = 0.
    base_hold : {"position", "pose"}
        Base constraint: δp_0 = 0, or δp_0 = δp_1 = 0.
    taper_length : float
        T (m, ≥ 0); 0 zeroes only the held nodes.

    Returns
    -------
    ndarray, shape (n+1,)
        τ in [0, 1]; exactly 0 at held nodes.
    """
    s = finite_array("s", s, (None,))
    n = count("n (len(s) - 1)", s.size - 1, 3)
    _check_hold("hold", hold)
    _check_hold("base_hold", base_hold)
    taper_length = non_negative("taper_length", taper_length)
    i_base = 1 if base_hold == "pose" else 0
    i_tip = n - 1 if hold == "pose" else n
    d = np.minimum(s - s[i_base], s[i_tip] - s)
    tau = (d > 0.0).astype(float) if taper_length == 0.0 else smoothstep(d / taper_length)
    tau[: i_base + 1] = 0.0
    tau[i_tip:] = 0.0
    return tau


def _check_hold(name: str, value) -> None:
    if value not in HOLDS:
        raise ValueError(f"Expected `{name}` to be one of {HOLDS}, got {value!r}")


def _segment_rotation(v: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Signed angle (rad, clockwise like θ) from segment v to w; (n, 2), (n, 2) → (n,).

    Exactly 0 when w == v: the cross term v_y v_x − v_x v_y cancels bit for bit.
    """
    vx, vy, wx, wy = v[:, 0], v[:, 1], w[:, 0], w[:, 1]
    cross = vy * wx - vx * wy
    dot = vx * wx + vy * wy
    return np.arctan2(cross, dot)


@dataclass(frozen=True, eq=False)
class PSMResult:
    """One PSM deformation of the resampled reference backbone.

    Attributes
    ----------
    reference : Backbone
        The resampled reference (n segments, uniform in s).
    displacement : ndarray, shape (n+1, 2)
        δp_i (m), (x, y) per node; 0 at held nodes.
    points : ndarray, shape (n+1, 2)
        Deformed nodes p'_i = p_i + δp_i (m).
    segments : ndarray, shape (n, 2)
        Deformed segment vectors v'_i = v_i + δp_i − δp_{i−1} (m), (3.4.5)-(3.4.6).
    segment_stretch : ndarray, shape (n,)
        |v'_i| / |v_i| (dimensionless; 1 = unchanged, > 1 extension, < 1 compression).
    max_stretch : float
        max_i |v'_i| / |v_i|.
    active : ndarray of bool, shape (k,)
        Sensors with a positive amplitude, in the planner's sensor order.
    """

    reference: Backbone
    displacement: np.ndarray
    points: np.ndarray
    segments: np.ndarray
    segment_stretch: np.ndarray
    max_stretch: float
    active: np.ndarray

    @property
    def n(self) -> int:
        """Number of segments."""
        return self.segments.shape[0]

    @classmethod
    def _of(cls, planner: PSMPlanner, dp, pts, seg, stretch, max_stretch, active) -> PSMResult:
        """Construct from the arrays :meth:`PSMPlanner.deform` just made (read-only), skipping
        the dataclass machinery; keeps the planner's reference segments v_i and steps Δs for
        the lazy reports (the same values they would recompute)."""
        obj = object.__new__(cls)
        obj.__dict__.update(
            reference=planner.reference,
            displacement=dp,
            points=pts,
            segments=seg,
            segment_stretch=stretch,
            max_stretch=max_stretch,
            active=active,
            _ref_segments=planner._v,
            _ref_steps=planner._ds,
        )
        return obj

    @property
    def min_stretch(self) -> float:
        """min_i |v'_i| / |v_i| (dimensionless)."""
        return float(self.segment_stretch.min())

    @_cached
    def segment_rotation(self) -> np.ndarray:
        """Rotation of each segment from the reference (rad, clockwise), shape (n,)."""
        v = self.__dict__.get("_ref_segments")
        if v is None:  # built by the dataclass constructor, not by a planner
            v = np.diff(self.reference.points, axis=0)
        return _segment_rotation(v, self.segments)

    @_cached
    def theta(self) -> np.ndarray:
        """Deformed node tangent angles (rad), shape (n+1,).

        θ'_i = θ_i + r_i with r_i the mean rotation of the two segments at node i (the end
        nodes take their own segment's): the reference's continuous θ is kept where the curve
        is not deformed, and a held end segment leaves θ(L) unchanged exactly.
        """
        rot = self.segment_rotation
        r = np.empty(rot.size + 1)
        r[0], r[-1] = rot[0], rot[-1]
        mid = r[1:-1]
        np.add(rot[1:], rot[:-1], out=mid)
        mid *= 0.5
        r += self.reference.theta  # θ'_i = θ_i + r_i
        return r

    @_cached
    def backbone(self) -> Backbone:
        """The deformed backbone on the reference parameter s (built on first access).

        Its ``stretch`` is |Δp'| / Δs per segment (relative to the parameter, as everywhere in
        :class:`Backbone`); ``segment_stretch`` is relative to the reference chords instead.
        """
        return Backbone._through(
            self.points, self.reference.s, self.theta, self.__dict__.get("_ref_steps")
        )

    def segments_outside(self, min_stretch: float, max_stretch: float) -> np.ndarray:
        """Indices (0-based, segment i joins nodes i and i+1) whose stretch leaves the limits.

        Parameters
        ----------
        min_stretch, max_stretch : float
            Allowed stretch range (dimensionless), e.g. from the mechanism's leg strokes.

        Returns
        -------
        ndarray of int, shape (m,)
        """
        lo, hi = positive("min_stretch", min_stretch), positive("max_stretch", max_stretch)
        if lo > hi:
            raise ValueError(f"Expected `min_stretch` <= `max_stretch`, got {lo} > {hi}")
        st = self.segment_stretch
        return np.flatnonzero((st < lo) | (st > hi))


class PSMPlanner:
    """Precomputed PSM for one reference backbone and one set of sensors.

    Everything that does not depend on the amplitudes — the resampled reference, the response
    weights f(s_i − s_k) τ_i and the push directions −σ_k n(s_k) — is built once, so
    :meth:`deform` is one (n+1, k) × (k, 2) product and a few O(n) vector operations. The
    weights are stored dense: (n+1)·k·8 bytes, 25 MB for n = 100 000 and 31 sensors.

    Parameters
    ----------
    reference : Backbone
        Any reference backbone (FSM output, arbitrary curve); resampled uniformly in s.
    sensor_s : array_like, shape (k,)
        Sensor arc lengths s_k (m) in [s_0, L], k ≥ 1.
    sensor_side : array_like, shape (k,)
        +1 for a sensor looking along the right-hand normal n, −1 along −n.
    response : ResponseFunction
        The LSRF (shape and half-width) used by every sensor.
    n : int
        Number of PSM segments n_d (default 100, ≥ 3).
    hold : {"position", "pose"}
        Tip constraint (default "pose": position and orientation held).
    base_hold : {"position", "pose"}
        Base constraint (default "position": δp_0 = 0 as in the paper).
    taper_length : float, optional
        End taper length T (m, ≥ 0); default the response half-width; 0 = paper zeroing.
    """

    def __init__(
        self,
        reference: Backbone,
        sensor_s,
        sensor_side,
        response: ResponseFunction,
        *,
        n: int = 100,
        hold: Hold = "pose",
        base_hold: Hold = "position",
        taper_length: float | None = None,
    ):
        if not isinstance(reference, Backbone):
            raise ValueError(
                f"Expected `reference` to be a Backbone, got {type(reference).__name__}"
            )
        if not isinstance(response, ResponseFunction):
            raise ValueError(
                f"Expected `response` to be a ResponseFunction, got {type(response).__name__}"
            )
        n = count("n", n, 3)
        length = reference.length
        s_k = arc_lengths("sensor_s", sensor_s, length)
        if s_k.size < 1:
            raise ValueError("Expected `sensor_s` to hold at least 1 sensor, got 0")
        side = finite_array("sensor_side", sensor_side, (s_k.size,)).copy()
        if not np.all(np.abs(side) == 1.0):
            raise ValueError(f"Expected `sensor_side` to hold only +1 or -1, got {side}")
        taper = response.half_width if taper_length is None else taper_length
        taper = non_negative("taper_length", taper)

        s0 = float(reference.s[0])
        if s0 < 0.0:  # the resampled nodes would leave [0, L]: the check names them
            arc_lengths("s", np.linspace(s0, length, n + 1), length)
        if hold in HOLDS and base_hold in HOLDS:  # the amplitude-free part, memoised
            s, ds, weights = _cached_weights(s0, length, n, s_k.tobytes(), response, hold,
                                             base_hold, taper)  # fmt: skip
        else:  # an invalid hold: raises as end_taper does
            s, ds, weights = _resampled_weights(s0, length, n, s_k, response, hold, base_hold,
                                                taper)  # fmt: skip
        # The reference resampled at s, linearly as Backbone.at (s lies in [0, L] already).
        rs, rp = reference.s, reference.points
        points = np.stack([_interp(s, rs, rp[:, 0], None, None),
                           _interp(s, rs, rp[:, 1], None, None)], axis=-1)  # fmt: skip
        theta = _interp(s, rs, reference.theta, None, None)
        stretch = _interp(s, rs, reference.stretch, None, None)
        if _min_all(stretch) > 0.0:  # finite and positive, as interpolated from the reference
            for arr in (points, theta, stretch):
                arr.setflags(write=False)
            self.reference = Backbone._trusted(s, points, theta, stretch)
        else:  # pragma: no cover - rounding of a near-zero stretch; the check reports it
            self.reference = Backbone(s, points, theta, stretch)
        self.sensor_s = s_k
        self.sensor_side = side
        self.response = response
        self.hold = hold
        self.base_hold = base_hold
        self.taper_length = taper

        self._weights = weights
        self._ds = ds
        normals = normal(_interp(s_k, rs, reference.theta, None, None))  # n(s_k), as Backbone.at
        self._directions = -side[:, None] * normals
        self._p = points
        self._v = np.diff(points, axis=0)
        seg_len = np.hypot(self._v[:, 0], self._v[:, 1])
        if np.any(seg_len <= 0.0):
            raise ValueError("Expected `reference` to have no zero-length segments when resampled")
        self._inv_len = 1.0 / seg_len
        for arr in (self.sensor_s, self.sensor_side, self._directions, self._v, self._inv_len):
            arr.flags.writeable = False

    @property
    def n(self) -> int:
        """Number of PSM segments n_d."""
        return self._v.shape[0]

    @property
    def k(self) -> int:
        """Number of sensors."""
        return self.sensor_s.size

    @property
    def weights(self) -> np.ndarray:
        """f(s_i − s_k) τ_i, shape (n+1, k) (dimensionless; a copy)."""
        return self._weights.copy()

    @property
    def directions(self) -> np.ndarray:
        """Push directions −σ_k n(s_k), shape (k, 2) (unit vectors, (x, y); a copy)."""
        return self._directions.copy()

    def displacement(self, amplitudes) -> np.ndarray:
        """δp for the given amplitudes, shape (n+1, 2) (m); see :meth:`deform`."""
        return self.deform(amplitudes).displacement

    def deform(self, amplitudes) -> PSMResult:
        """Deform the reference away from the detecting sensors.

        Parameters
        ----------
        amplitudes : array_like, shape (k,)
            A_k ≥ 0 (m): the peak push of each sensor's LSRF; 0 = no detection.

        Returns
        -------
        PSMResult
        """
        try:
            a = np.asarray(amplitudes, dtype=float)
        except (TypeError, ValueError):
            self._raise_bad_amplitudes(amplitudes)
        if a.shape != self.sensor_s.shape or not (_min_all(a) >= 0.0 and _max_all(a) < math.inf):
            self._raise_bad_amplitudes(amplitudes)  # (NaN fails both comparisons)
        dp = self._weights @ (a[:, None] * self._directions)  # LSRF sum along n(s_k)
        pts = self._p + dp  # p' = p + δp, (3.4.1)
        seg = dp[1:] - dp[:-1]
        seg += self._v  # v'_i = v_i + δp_i − δp_{i−1}, (3.4.5)-(3.4.6)
        stretch = np.hypot(seg[:, 0], seg[:, 1])
        stretch *= self._inv_len
        max_stretch = float(_max_all(stretch))
        active = a > 0.0
        for arr in (dp, pts, seg, stretch, active):
            arr.setflags(write=False)
        return PSMResult._of(self, dp, pts, seg, stretch, max_stretch, active)

    def _raise_bad_amplitudes(self, amplitudes):
        a = finite_array("amplitudes", amplitudes, self.sensor_s.shape)
        if np.any(a < 0.0):
            raise ValueError(f"Expected `amplitudes` to be >= 0 m, got min {a.min():g}")
        raise AssertionError("unreachable: amplitudes passed every check")  # pragma: no cover


def _resampled_weights(s0, length, n, s_k, response, hold, base_hold, taper):
    """The amplitude- and curve-independent part of a :class:`PSMPlanner`.

    Returns the nodes s = linspace(s0, L, n+1) (m), their steps Δs (n,) (m) and the response
    weights f(s_i − s_k) τ_i, (n+1, k) (dimensionless), all read-only.
    """
    s = np.linspace(s0, length, n + 1)
    if not (s[1:] > s[:-1]).all():
        raise ValueError("Expected `s` to be strictly increasing")
    tau = end_taper(s, hold=hold, base_hold=base_hold, taper_length=taper)
    weights = np.ascontiguousarray(response(s[:, None] - s_k[None, :]) * tau[:, None])
    ds = s[1:] - s[:-1]
    for arr in (s, ds, weights):
        arr.setflags(write=False)
    return s, ds, weights


@functools.lru_cache(maxsize=8)
def _cached_weights(s0, length, n, s_k_bytes, response, hold, base_hold, taper):
    """:func:`_resampled_weights` memoised on its (hashable) inputs, ``s_k`` as float64 bytes.

    A controller rebuilds its planner whenever the FSM moves the reference, with the same
    sensors, response and grid every time: only the reference part is recomputed then.
    """
    s_k = np.frombuffer(s_k_bytes, dtype=np.float64)
    return _resampled_weights(s0, length, n, s_k, response, hold, base_hold, taper)


# -- amplitude models ---------------------------------------------------------------------
@dataclass(frozen=True)
class PSMState:
    """Per-sensor PSM amplitudes carried between fast-loop cycles.

    Attributes
    ----------
    amplitudes : ndarray, shape (k,)
        Current push A_k (m), ≥ 0.
    """

    amplitudes: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self):
        a = finite_array("amplitudes", self.amplitudes, (None,)).copy()
        if np.any(a < 0.0):
            raise ValueError(f"Expected `amplitudes` to be >= 0 m, got min {a.min():g}")
        a.setflags(write=False)
        object.__setattr__(self, "amplitudes", a)

    @classmethod
    def _of(cls, amplitudes: np.ndarray) -> PSMState:
        """Construct from a fresh float64 (k,) array known finite and ≥ 0 (owned by the
        state), without the checks and the copy; the array is made read-only."""
        obj = object.__new__(cls)
        amplitudes.setflags(write=False)
        obj.__dict__["amplitudes"] = amplitudes
        return obj

    @classmethod
    def zeros(cls, k: int) -> PSMState:
        """No push on any of k sensors."""
        return cls(np.zeros(count("k", k, 0)))


#: The valid range of every numeric field of :class:`IRPushModel` (field name -> Bounds),
#: checked by its ``__post_init__`` (``relax_rate`` and ``relax_time_constant`` when set).
#: Read-only; import it to expose a field elsewhere with the same range.
IR_PUSH_BOUNDS: MappingProxyType[str, Bounds] = MappingProxyType(
    {
        "growth_rate": Bounds.non_negative(),
        "cap": Bounds.positive(),
        "relax_rate": Bounds.positive(),
        "relax_time_constant": Bounds.positive(),
        "release_below": Bounds.non_negative(),
    }
)


@dataclass(frozen=True)
class IRPushModel:
    """Push of a binary (detect / clear) IR sensor. Default values are assumed, not the paper's.

    The valid range of each numeric field is :data:`IR_PUSH_BOUNDS` (checked on construction).

    Attributes
    ----------
    growth_rate : float
        dA/dt while detecting (m/s, ≥ 0). Default 0.2 m/s: the cap is reached in 0.5 s.
        0 means no growth: a detection holds the push where it is (min(cap, A + 0·dt) = A)
        and starts none, so new detections leave the PSM inert while it stays switched on.
    cap : float
        Largest push (m, > 0). Default 0.10 m, the paper's "unacceptably close" ~10 cm.
    relax_rate : float or None
        −dA/dt after the detection clears (m/s, > 0); default 0.1 m/s. Exactly one of
        ``relax_rate`` and ``relax_time_constant`` is set.
    relax_time_constant : float or None
        Exponential relaxation dA/dt = −A/τ (s, > 0), integrated exactly: A ← A e^{−dt/τ}.
    release_below : float
        Amplitudes below this (m, ≥ 0) are set to 0 while relaxing, so an exponential decay
        ends and the sensor reports inactive. Default 1e-4 m.
    """

    growth_rate: float = 0.2
    cap: float = 0.10
    relax_rate: float | None = 0.1
    relax_time_constant: float | None = None
    release_below: float = 1e-4

    def __post_init__(self):
        if (self.relax_rate is None) == (self.relax_time_constant is None):
            raise ValueError(
                "Expected exactly one of `relax_rate` and `relax_time_constant`, got "
                f"{self.relax_rate!r} and {self.relax_time_constant!r}"
            )
        for name, bounds in IR_PUSH_BOUNDS.items():
            value = getattr(self, name)
            if value is not None or name not in ("relax_rate", "relax_time_constant"):
                bounds.check(name, value)

    @classmethod
    def exponential(
        cls, time_constant: float, growth_rate: float = 0.2, cap: float = 0.10
    ) -> IRPushModel:
        """A push that relaxes exponentially with the given time constant (s)."""
        return cls(growth_rate, cap, relax_rate=None, relax_time_constant=time_constant)


def update_ir_push(
    state: PSMState, detected, dt: float, model: IRPushModel | None = None, held=None
) -> PSMState:
    """Advance the binary-IR push by one fast-loop step.

    Parameters
    ----------
    state : PSMState
        Amplitudes A (m), shape (k,).
    detected : array_like of bool, shape (k,)
        True where the sensor currently detects an obstacle.
    dt : float
        Time step (s, ≥ 0).
    model : IRPushModel, optional
        Rates and cap; default ``IRPushModel()``.
    held : array_like of bool, shape (k,), optional
        Sensors whose push is kept as it is this step (a detection that cleared only
        recently); default none.

    Returns
    -------
    PSMState
        Detecting: A ← min(cap, A + growth_rate·dt). Clear: A ← max(0, A − relax_rate·dt) or
        A ← A e^{−dt/τ}, then A ← 0 where A < release_below.
    """
    model = IRPushModel() if model is None else model
    if not isinstance(state, PSMState):
        raise ValueError(f"Expected `state` to be a PSMState, got {type(state).__name__}")
    if not (type(dt) is float and 0.0 <= dt < math.inf):  # the common case passes as it is
        dt = non_negative("dt", dt)
    det = np.asarray(detected)
    if det.shape != state.amplitudes.shape or det.dtype != bool:
        raise ValueError(
            f"Expected `detected` to be a bool array of shape {state.amplitudes.shape}, "
            f"got {det.dtype} {det.shape}"
        )
    a = state.amplitudes
    grown = np.minimum(model.cap, a + model.growth_rate * dt)
    if model.relax_rate is not None:
        relaxed = np.maximum(0.0, a - model.relax_rate * dt)
    else:
        relaxed = a * np.exp(-dt / model.relax_time_constant)
    relaxed = np.where(relaxed < model.release_below, 0.0, relaxed)
    if held is not None:
        keep = np.asarray(held)
        if keep.shape != det.shape or keep.dtype != bool:
            raise ValueError(
                f"Expected `held` to be a bool array of shape {det.shape}, "
                f"got {keep.dtype} {keep.shape}"
            )
        relaxed = np.where(keep, a, relaxed)
    out = np.where(det, grown, relaxed)
    if type(model) is IRPushModel and out.dtype == np.float64:
        return PSMState._of(out)  # finite, ≥ 0: min(cap, ·), max(0, ·) or A e^{−dt/τ} of A ≥ 0
    return PSMState(out)


def ultrasonic_amplitude(distance, safety_distance: float, gain: float = 1.0, cap=None):
    """Push proportional to the intrusion into a safety distance: A = gain·max(0, d_safe − d).

    Parameters
    ----------
    distance : array_like, shape (k,)
        Measured ranges d (m, ≥ 0); +inf means no echo (no push). NaN is rejected.
    safety_distance : float
        d_safe (m, > 0).
    gain : float
        Push per metre of intrusion (dimensionless, ≥ 0; default 1).
    cap : float, optional
        Largest push (m, > 0); default unbounded (at most gain·d_safe anyway).

    Returns
    -------
    ndarray, shape (k,)
        A (m).
    """
    d = np.atleast_1d(np.asarray(distance, dtype=float))
    if d.ndim != 1:
        raise ValueError(f"Expected `distance` to have shape (k,), got {d.shape}")
    if np.any(np.isnan(d)) or np.any(d < 0.0):
        raise ValueError("Expected `distance` to be >= 0 m or +inf (no echo), got NaN or < 0")
    d_safe = positive("safety_distance", safety_distance)
    gain = non_negative("gain", gain)
    out = gain * np.maximum(0.0, d_safe - d)
    if cap is not None:
        out = np.minimum(out, positive("cap", cap))
    return out
