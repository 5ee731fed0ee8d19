"""Thirty DC-motor lead-screw axes with their position servo, vectorised over the axes (§4.1).

"Each DOF consists of a D.C. servo motor which drives a lead screw. Each lead screw is
instrumented with a linear potentiometer." (§4.1). The paper gives no motor, screw or
servo data; every number below is an assumption kept in :class:`ActuatorSpec`.

Axis i is leg j of bay b with i = 3 b + j (bay-major, 10 bays x 3 legs); positions are leg
lengths in m. Per integration sub-step h (all axes at once):

1. Reference generator: the reference r moves toward the target with velocity at most
   ``v_max`` and acceleration at most ``a_max`` (desired speed
   min(v_max, sqrt(2 a_max |target - r|)), so it brakes in time); r stays inside the stroke.
2. ADC: the potentiometer reading x_m = x_min + q lsb with
   q = clip(round((x - x_min) / lsb + σ ξ), 0, 2^bits - 1), lsb = stroke / (2^bits - 1),
   ξ ~ N(0, 1) from a seeded generator, σ = ``adc_noise_lsb``.
3. Servo: velocity command v_c = clip(v_r + k_p e, ±v_max), e = r - x_m zeroed inside a
   deadband of ``deadband_lsb``, slewed by at most a_max h per step.
4. Motor: first-order lag of time constant τ, discretised exactly,
   v ← v + (v_c - v)(1 - e^{-h/τ}). A convex combination of slew-limited commands, so
   |v| <= v_max and |Δv| <= a_max h hold for the true motion too.
5. Lead screw: x ← x + v h, clipped at the hard stops (velocity zeroed into a stop); a
   blocked axis (test hook :meth:`LeadScrewAxes.block`) does not move.
6. Stall: when |r - x_m| > ``stall_error_m`` continuously for ``stall_time_s`` the axis
   latches a stall fault.

Faults latch per axis and make it hold: a stalled axis's reference is reset to where it
is; an axis sent a non-finite target keeps the point where its reference can stop. A
faulted axis ignores commands until :meth:`LeadScrewAxes.clear_faults`. A command with any
non-finite entry is rejected whole (nothing is written) and latches a fault on those axes.
Velocity is zeroed on hitting a stop or a block, so the acceleration bound holds for free
motion only.

Time enters only as the argument of :meth:`LeadScrewAxes.update`; long intervals are
split into sub-steps of at most ``max_step_s``.

The sub-step runs ~1000 times per second of emulated time, so it is written for speed
without changing a bit of the result: ufuncs write into preallocated buffers; step 1 is
skipped while every reference rests on its target (it would change nothing); the clips
at the hard stops are skipped while every r and x is further from its stops than it can
travel (2 v_max h per sub-step: |vr| and |v| never exceed v_max beyond rounding, being
clipped or convex combinations of clipped values); stall times are not updated while all
are 0 and no axis is over the bound.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from planner._checks import count, finite_array, non_negative, positive

N_AXES = 30

# ufuncs bound once: the servo step calls them ~60 times on 30-element arrays
_add, _sub, _mul, _min, _max = np.add, np.subtract, np.multiply, np.minimum, np.maximum
_clamp = getattr(np, "_core", None) or np.core  # numpy 2: _core; 1.26: core
_clamp = _clamp.umath.clip  # the clip ufunc: min(max(x, lo), hi) in one call
# For lo < hi, both non-zero, _clamp(x, lo, hi) is _max(_min(x, hi), lo), bit for bit: above
# hi both give hi, below lo both lo, in between x, NaN stays NaN; only a zero bound could
# differ (the sign of a zero). The servo's velocity and slew bounds ±v_max, ±a_max h are
# non-zero (v_max, a_max > 0; a step with a_max h = 0 keeps the two calls).
_abs, _sqrt, _copysign, _rint = np.abs, np.sqrt, np.copysign, np.rint
_le, _ge, _ne, _and = np.less_equal, np.greater_equal, np.not_equal, np.logical_and
_count, _copyto, _putmask = np.count_nonzero, np.copyto, np.putmask


class ActuatorFaultCause(StrEnum):
    """Why an axis stopped following commands."""

    STALL = "stall"
    NON_FINITE_COMMAND = "non_finite_command"


def check_targets(targets, n_axes: int) -> np.ndarray:
    """``targets`` as a float array of shape (n_axes,) (m; non-finite entries kept: the
    axes latch those). Raises ValueError naming what is wrong."""
    try:
        arr = np.asarray(targets, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"Expected `targets` to be numeric, got {type(targets)}") from exc
    if arr.shape != (n_axes,):
        raise ValueError(f"Expected `targets` to have shape ({n_axes},), got {arr.shape}")
    return arr


def check_axis(axis, n_axes: int) -> int:
    """``axis`` as an int in 0..n_axes - 1; raises ValueError otherwise."""
    if isinstance(axis, bool) or not isinstance(axis, int | np.integer) or not 0 <= axis < n_axes:
        raise ValueError(f"Expected `axis` to be an int in 0..{n_axes - 1}, got {axis!r}")
    return int(axis)


@dataclass(frozen=True)
class ActuatorFault:
    """A latched actuator fault: axis index (3 bay + leg), time (s), cause, explanation."""

    axis: int
    t: float
    cause: ActuatorFaultCause
    detail: str

    def __str__(self) -> str:
        return f"axis {self.axis} (bay {self.axis // 3}, leg {self.axis % 3}): {self.detail}"


@dataclass(frozen=True)
class ActuatorSpec:
    """Servo, motor, ADC and fault constants (all assumed; the paper gives none).

    Attributes
    ----------
    n_axes : int
        Number of axes (30: 10 bays x 3 legs).
    min_length, max_length : float or tuple of float, shape (n_axes,)
        Hard stops (m): leg length fully retracted / extended, one value for all axes or
        one per axis (assumed 0.40 / 0.60 m; :meth:`from_leg_limits` takes a mechanism's
        per-leg limits).
    v_max : float
        Velocity limit (m/s; assumed 25 mm/s for a small DC lead-screw drive).
    a_max : float
        Acceleration limit (m/s²).
    tau_s : float
        Motor first-order lag time constant (s).
    kp : float
        Position-loop gain (1/s); with τ it sets damping 1 / (2 sqrt(kp τ)) (0.79 here).
    deadband_lsb : float
        Position errors up to this many ADC LSB are not corrected (stops the quantisation
        limit cycle at rest).
    adc_bits : int
        Potentiometer ADC resolution (bits; assumed 12: 0.049 mm LSB over 0.2 m).
    adc_noise_lsb : float
        Standard deviation of the read-back noise before quantisation (LSB).
    stall_error_m : float
        Following-error bound |r - x_m| for the stall detector (m).
    stall_time_s : float
        How long the bound must be exceeded before a stall latches (s).
    max_step_s : float
        Longest integration sub-step (s); the servo runs at >= 1 kHz.
    feedforward_s : float
        Velocity feed-forward window (s): the reference generator adds the commanded
        velocity, estimated from the last two commands, for this long after a command
        (0 disables). Without it a target that moves steadily is followed with a lag that
        grows with the square of the speed (the braking law), different on every axis, so
        the arm would leave the planned shape while it moves.
    """

    n_axes: int = N_AXES
    min_length: float | tuple[float, ...] = 0.40
    max_length: float | tuple[float, ...] = 0.60
    v_max: float = 0.025
    a_max: float = 0.25
    tau_s: float = 0.02
    kp: float = 20.0
    deadband_lsb: float = 1.0
    adc_bits: int = 12
    adc_noise_lsb: float = 0.5
    stall_error_m: float = 0.005
    stall_time_s: float = 0.1
    max_step_s: float = 1e-3
    feedforward_s: float = 5e-3

    def __post_init__(self):
        count("n_axes", self.n_axes)
        for name in ("v_max", "a_max", "tau_s", "kp", "stall_error_m", "stall_time_s"):
            positive(name, getattr(self, name))
        positive("max_step_s", self.max_step_s)
        non_negative("feedforward_s", self.feedforward_s)
        count("adc_bits", self.adc_bits, minimum=2)
        non_negative("adc_noise_lsb", self.adc_noise_lsb)
        non_negative("deadband_lsb", self.deadband_lsb)
        for name in ("min_length", "max_length"):
            arr = finite_array(name, getattr(self, name))
            if arr.ndim == 1 and arr.shape == (self.n_axes,):
                object.__setattr__(self, name, tuple(float(v) for v in arr))
            elif arr.ndim == 0:
                object.__setattr__(self, name, float(arr))
            else:
                raise ValueError(
                    f"Expected `{name}` to be a scalar or have shape ({self.n_axes},), "
                    f"got {arr.shape}"
                )
        if not np.all((0.0 <= self.lower) & (self.lower < self.upper)):
            raise ValueError(
                f"Expected 0 <= `min_length` < `max_length` on every axis, got "
                f"{self.min_length!r} and {self.max_length!r}"
            )

    @classmethod
    def from_leg_limits(cls, lower, upper, **kwargs) -> ActuatorSpec:
        """Spec with per-leg hard stops (m), shape (3,) per bay (tiled) or (n_axes,)."""
        n = kwargs.get("n_axes", N_AXES)
        lo = finite_array("lower", lower)
        hi = finite_array("upper", upper)
        if lo.shape == (3,) and hi.shape == (3,) and n % 3 == 0:
            lo, hi = np.tile(lo, n // 3), np.tile(hi, n // 3)
        return cls(min_length=tuple(lo.tolist()), max_length=tuple(hi.tolist()), **kwargs)

    @property
    def lower(self) -> np.ndarray:
        """Retracted hard stops (m), shape (n_axes,)."""
        return np.broadcast_to(np.asarray(self.min_length, dtype=float), (self.n_axes,)).copy()

    @property
    def upper(self) -> np.ndarray:
        """Extended hard stops (m), shape (n_axes,)."""
        return np.broadcast_to(np.asarray(self.max_length, dtype=float), (self.n_axes,)).copy()

    @property
    def stroke(self) -> np.ndarray:
        """upper - lower (m), shape (n_axes,)."""
        return self.upper - self.lower

    @property
    def lsb(self) -> np.ndarray:
        """Read-back quantum (m), shape (n_axes,): stroke / (2^bits - 1)."""
        return self.stroke / ((1 << self.adc_bits) - 1)


class _StepBuffers:
    """Scratch arrays and constants of :meth:`LeadScrewAxes._step`, shape (n_axes,) unless
    stated (``bounds``, ``within``: (2, n_axes)).

    The constants are the spec's scalars broadcast to arrays (an array operand is cheaper
    for a ufunc than a Python float); ``hv``, ``dv``, ``ndv`` and ``lag`` depend on the
    sub-step h and are selected by :meth:`set_step`.
    """

    __slots__ = (
        "abs_e", "abs_ef", "bounds", "dv", "dv_nonzero", "e", "ef", "full_scale", "h", "hv",
        "kp", "lag", "m1", "m2", "ndv", "noise", "noise_lsb", "nvmax", "per_h", "r_spare",
        "room_backoff", "tmp", "two_a", "vmax", "within", "x_spare", "xm", "zero",
    )  # fmt: skip

    def __init__(self, spec: ActuatorSpec):
        n = spec.n_axes
        # constants
        self.vmax = np.full(n, spec.v_max)  # m/s
        self.nvmax = np.full(n, -spec.v_max)
        self.two_a = np.full(n, 2.0 * spec.a_max)  # m/s²
        self.kp = np.full(n, spec.kp)  # 1/s
        # deadband (m) and stall bound (m) on |r - x_m|, rows of one array
        self.bounds = np.stack([spec.deadband_lsb * spec.lsb, np.full(n, spec.stall_error_m)])
        self.noise_lsb = np.full(n, spec.adc_noise_lsb)  # LSB
        self.full_scale = np.full(n, float((1 << spec.adc_bits) - 1))  # largest code
        self.zero = np.zeros(n)
        # per sub-step h (set_step)
        self.h = math.nan  # the h (s) that hv, dv, ndv and lag hold
        self.hv = self.dv = self.ndv = self.lag = self.zero
        self.per_h: dict[float, tuple[np.ndarray, ...]] = {}
        self.room_backoff = 1  # sub-steps to wait after a room measurement found little
        # scratch
        self.e, self.abs_e, self.tmp = np.empty(n), np.empty(n), np.empty(n)  # m, m, any
        self.noise = np.empty(n)  # LSB
        self.xm, self.ef, self.abs_ef = np.empty(n), np.empty(n), np.empty(n)  # m
        self.r_spare, self.x_spare = np.empty(n), np.empty(n)  # m: swapped with _r, _x
        self.m1, self.m2 = np.empty(n, dtype=bool), np.empty(n, dtype=bool)
        self.within = np.empty((2, n), dtype=bool)  # |r - x_m| <= bounds

    def set_step(self, h: float, spec: ActuatorSpec, *, keep: int = 64) -> None:
        """Point ``hv``, ``dv``, ``ndv``, ``lag`` at the constants of sub-step ``h`` (s).

        The virtual clock's steps differ by an ulp or so from call to call; the constants of
        the last ``keep`` distinct values of h are kept (then all are dropped and rebuilt).
        """
        consts = self.per_h.get(h)
        if consts is None:
            if len(self.per_h) >= keep:
                self.per_h.clear()
            n, dv = spec.n_axes, spec.a_max * h
            consts = (np.full(n, h), np.full(n, dv), np.full(n, -dv))
            consts += (np.full(n, -math.expm1(-h / spec.tau_s)),)  # 1 - e^{-h/τ}
            self.per_h[h] = consts
        self.h = h
        self.hv, self.dv, self.ndv, self.lag = consts
        self.dv_nonzero = spec.a_max * h != 0.0  # see _clamp


class LeadScrewAxes:
    """The emulated actuators: state of all axes and their servo, advanced in time.

    Parameters
    ----------
    spec : ActuatorSpec
        Constants.
    initial : array_like, shape (n_axes,), optional
        Initial leg lengths (m), inside the stroke; default mid-stroke.
    t0 : float
        Time of the initial state (s).
    seed : int
        Seed of the ADC noise generator.
    """

    def __init__(
        self,
        spec: ActuatorSpec | None = None,
        initial=None,
        *,
        t0: float = 0.0,
        seed: int = 0,
    ):
        spec = ActuatorSpec() if spec is None else spec
        self.spec = spec
        n = spec.n_axes
        if initial is None:
            x = 0.5 * (spec.lower + spec.upper)
        else:
            x = finite_array("initial", initial, (n,)).copy()
            outside = np.flatnonzero((x < spec.lower) | (x > spec.upper))
            if outside.size:
                i = int(outside[0])
                raise ValueError(
                    f"Expected `initial` inside the stroke, got axis {i} at {x[i]:g} m outside "
                    f"[{spec.lower[i]:g}, {spec.upper[i]:g}] m ({outside.size} axes outside)"
                )
        if not math.isfinite(t0):
            raise ValueError(f"Expected `t0` to be a finite time in s, got {t0!r}")
        self._rng = np.random.default_rng(seed)
        self._lo, self._hi, self._lsb = spec.lower, spec.upper, spec.lsb
        self._inv_lsb = 1.0 / self._lsb
        self._t = float(t0)
        self._x = x  # true leg lengths (m)
        self._v = np.zeros(n)  # true velocities (m/s)
        self._vc = np.zeros(n)  # servo velocity command (m/s)
        self._r = x.copy()  # reference (m)
        self._vr = np.zeros(n)  # reference velocity (m/s)
        self._target = x.copy()  # commanded leg lengths (m)
        self._t_cmd = float(t0)  # time of the last command (s)
        self._vff = np.zeros(n)  # commanded velocity estimate for feed-forward (m/s)
        self._over = np.zeros(n)  # time the following error has been over the bound (s)
        self._over_any = False  # some entry of _over is non-zero
        self._ref_rest = True  # r = target and vr = 0 on every axis
        self._room = -math.inf  # least distance (m) of any r, x from its stops, or less
        self._room_wait = 0  # sub-steps until _room is measured again
        self._vff_any = False  # some entry of _vff is non-zero
        self._blocked = np.zeros(n, dtype=bool)
        self._any_blocked = False
        self._faulted = np.zeros(n, dtype=bool)
        self._faults: list[ActuatorFault] = []
        self._work = _StepBuffers(spec)
        self._code = np.empty(n)  # ADC codes, rewritten in place by _convert
        self._convert()

    # -- commands and hooks -----------------------------------------------------------
    def command(self, targets) -> bool:
        """Set the target leg lengths (m), shape (n_axes,), bay-major (i = 3 bay + leg).

        Targets beyond the stroke are accepted: the axis runs to its hard stop. Returns
        False (nothing written) when any entry is non-finite; those axes latch a fault and
        hold. Faulted axes keep holding whatever is sent.

        Raises
        ------
        ValueError
            If ``targets`` does not have shape (n_axes,) or is not numeric.
        """
        arr = check_targets(targets, self.spec.n_axes)
        finite = np.isfinite(arr)
        if _count(finite) < arr.shape[0]:
            bad = ~finite
            for axis in np.flatnonzero(bad & ~self._faulted):
                self._latch(
                    int(axis),
                    ActuatorFaultCause.NON_FINITE_COMMAND,
                    f"non-finite target {arr[axis]!r} rejected; axis holds",
                )
            return False
        # faulted axes keep their targets (no fault latched: every axis takes the command)
        new = np.where(self._faulted, self._target, arr) if self._faults else arr.copy()
        if self._t > self._t_cmd:
            vff = (new - self._target) / (self._t - self._t_cmd)
            self._vff = np.clip(vff, -self.spec.v_max, self.spec.v_max)
            self._vff_any = bool(_count(self._vff))
        if self._ref_rest and _count(new != self._target):
            self._ref_rest = False
        self._t_cmd = self._t
        self._target = new
        return True

    def block(self, axis: int, blocked: bool = True) -> None:
        """Test hook: jam (or free) ``axis`` so that it cannot move."""
        self._blocked[self._axis(axis)] = bool(blocked)
        self._any_blocked = bool(self._blocked.any())

    def clear_faults(self) -> None:
        """Forget latched faults; faulted axes hold where they are until commanded."""
        self._faults.clear()
        self._faulted[:] = False
        self._over[:] = 0.0
        self._over_any = False

    # -- time --------------------------------------------------------------------------
    def update(self, t: float) -> None:
        """Advance the axes to time ``t`` (s) in sub-steps of at most ``max_step_s``."""
        dt = t - self._t
        if not dt >= 0.0 or not math.isfinite(t):
            raise ValueError(f"Expected `t` to be finite and >= the last time {self._t}, got {t!r}")
        if dt == 0.0:
            return
        steps = max(1, math.ceil(dt / self.spec.max_step_s - 1e-9))
        h = dt / steps
        for k in range(steps):
            self._step(h, self._t + (k + 1) * h)
        self._t = float(t)

    def _step(self, h: float, t_end: float) -> None:
        # The arithmetic is that of the module docstring, element by element in the same
        # order, written into preallocated buffers (``out=``) with array operands: a ufunc on
        # 30 elements costs mostly its call, so fewer calls and no temporaries is what counts.
        s, w = self.spec, self._work
        if h != w.h:
            w.set_step(h, s)
        lo, hi, vmax, nvmax, dv, ndv, tmp = self._lo, self._hi, w.vmax, w.nvmax, w.dv, w.ndv, w.tmp
        # 1. reference generator; when every reference rests on its target (vr = 0,
        # r = target) and no feed-forward is due, the step would leave r and vr as they are
        ref_rests = self._ref_rest and not (
            self._vff_any and t_end - self._t_cmd <= s.feedforward_s
        )
        # hard stops: while every r and x is further from its stops than they can travel,
        # clipping them is the identity and is skipped
        travel = 2.0 * s.v_max * h  # > |vr| h, |v| h (v_max up to rounding, see docstring)
        self._room -= travel
        clip = self._room <= 0.0
        if not ref_rests:
            self._advance_reference(t_end, clip)
        r, vr = self._r, self._vr
        # 2. potentiometer read-back
        self._convert()
        xm = w.xm
        _mul(self._code, self._lsb, out=xm)
        _add(lo, xm, out=xm)
        # 3. servo velocity command, slew-limited
        ef, abs_ef, within = w.ef, w.abs_ef, w.within
        _sub(r, xm, out=ef)
        _abs(ef, out=abs_ef)
        _le(abs_ef, w.bounds, out=within)  # [inside the deadband; inside the stall bound]
        _putmask(ef, within[0], 0.0)
        _mul(ef, w.kp, out=tmp)
        if not ref_rests:  # vr = +0 otherwise, and +0 + y is y for every y here (y != -0)
            _add(vr, tmp, out=tmp)
        _clamp(tmp, nvmax, vmax, out=tmp)
        vc = self._vc
        _sub(tmp, vc, out=tmp)
        if w.dv_nonzero:
            _clamp(tmp, ndv, dv, out=tmp)
        else:
            _min(tmp, dv, out=tmp)
            _max(tmp, ndv, out=tmp)
        _add(vc, tmp, out=vc)
        # 4. motor first-order lag (exact discretisation)
        v = self._v
        _sub(vc, v, out=tmp)
        _mul(tmp, w.lag, out=tmp)
        _add(v, tmp, out=v)
        if self._any_blocked:
            _putmask(v, self._blocked, 0.0)
        # 5. lead screw with hard stops
        x, m = self._x, w.m1
        _mul(v, w.hv, out=tmp)
        _add(x, tmp, out=x)
        if clip:
            x_in = w.x_spare
            _min(x, hi, out=x_in)
            _max(x_in, lo, out=x_in)
            _ne(x_in, x, out=m)
            if _count(m):
                _putmask(v, m, 0.0)  # stopped by the hard stop
            self._x, w.x_spare = x_in, x
            self._measure_room(travel)
        # 6. stall detection on the following error |r - x_m|; the times are all exactly 0
        # while no axis is over the bound, so they need no update then
        over_now = s.n_axes - _count(within[1])
        if over_now or self._over_any:
            over = self._over
            _add(over, w.hv, out=over)
            _putmask(over, within[1], 0.0)
            self._over_any = over_now > 0
            _ge(over, s.stall_time_s - 1e-12, out=m)
            if _count(m):
                self._stall(m, xm, t_end)

    def _measure_room(self, travel: float) -> None:
        """Set ``_room``, the least distance (m) of any r or x from its stops.

        Close to a stop the distance would be used up at once; the measurement is then
        repeated only after a wait that doubles each time (up to 64 sub-steps).
        """
        if self._room_wait:
            self._room_wait -= 1
            return
        w, tmp, lo, hi = self._work, self._work.tmp, self._lo, self._hi
        room = math.inf
        for a in (self._r, self._x):
            _sub(a, lo, out=tmp)
            room = min(room, float(tmp.min()))
            _sub(hi, a, out=tmp)
            room = min(room, float(tmp.min()))
        if room > 2.0 * travel:
            self._room, w.room_backoff = room, 1
        else:
            self._room_wait, w.room_backoff = w.room_backoff, min(2 * w.room_backoff, 64)

    def _advance_reference(self, t_end: float, clip: bool) -> None:
        """Step 1 of the servo step: move r and vr (in place) toward the targets; clip r
        into the stroke if ``clip``."""
        s, w = self.spec, self._work
        target, r, vr = self._target, self._r, self._vr
        vmax, nvmax, dv, ndv, tmp = w.vmax, w.nvmax, w.dv, w.ndv, w.tmp
        e, abs_e, m1, m2 = w.e, w.abs_e, w.m1, w.m2
        # desired speed min(v_max, sqrt(2 a_max |e|)) toward the target, plus feed-forward
        _sub(target, r, out=e)
        _abs(e, out=abs_e)
        _mul(abs_e, w.two_a, out=tmp)
        _sqrt(tmp, out=tmp)
        _min(tmp, vmax, out=tmp)
        _copysign(tmp, e, out=tmp)
        if t_end - self._t_cmd <= s.feedforward_s:
            _add(tmp, self._vff, out=tmp)
            _clamp(tmp, nvmax, vmax, out=tmp)
        # acceleration limit, then r += vr h (unclipped into r: the old r is not needed)
        _sub(tmp, vr, out=tmp)
        if w.dv_nonzero:
            _clamp(tmp, ndv, dv, out=tmp)
        else:
            _min(tmp, dv, out=tmp)
            _max(tmp, ndv, out=tmp)
        _add(vr, tmp, out=vr)
        _mul(vr, w.hv, out=tmp)
        _add(r, tmp, out=r)
        # arrival: |e| <= |vr| h and |vr| <= a_max h (|vr h| is |vr| h exactly)
        _abs(tmp, out=tmp)
        _le(abs_e, tmp, out=m1)
        _abs(vr, out=tmp)
        _le(tmp, dv, out=m2)
        _and(m1, m2, out=m1)
        arrived = _count(m1)
        if arrived:
            _copyto(r, target, where=m1)
            _putmask(vr, m1, 0.0)
        clipped = 0
        if clip:
            r_in = w.r_spare
            _min(r, self._hi, out=r_in)
            _max(r_in, self._lo, out=r_in)
            _ne(r_in, r, out=m1)
            clipped = _count(m1)
            if clipped:
                _putmask(vr, m1, 0.0)  # the reference rests at a stroke end
            self._r, w.r_spare = r_in, r
        # every axis arrived and none clipped: r = target and vr = 0 everywhere
        self._ref_rest = arrived == s.n_axes and not clipped

    def _stall(self, over_time: np.ndarray, xm: np.ndarray, t_end: float) -> None:
        """Latch stall faults on the axes ``over_time`` (bool, shape (n_axes,)) flags."""
        s = self.spec
        for axis in np.flatnonzero(over_time & ~self._faulted):
            err = float(self._r[axis] - xm[axis])
            self._latch(
                int(axis),
                ActuatorFaultCause.STALL,
                f"stall: following error {err * 1e3:.2f} mm beyond "
                f"{s.stall_error_m * 1e3:g} mm for {s.stall_time_s:g} s",
                t=t_end,
                hold_at=float(xm[axis]),
            )

    def _convert(self) -> np.ndarray:
        """ADC codes (whole numbers held as floats), shape (n_axes,), into ``self._code``."""
        s, q = self.spec, self._code
        _sub(self._x, self._lo, out=q)
        _mul(q, self._inv_lsb, out=q)
        if s.adc_noise_lsb > 0.0:
            noise = self._work.noise
            self._rng.standard_normal(out=noise)
            _mul(noise, self._work.noise_lsb, out=noise)
            _add(q, noise, out=q)
        _rint(q, out=q)
        _min(q, self._work.full_scale, out=q)
        return _max(q, self._work.zero, out=q)

    def _latch(self, axis, cause, detail, *, t=None, hold_at=None) -> None:
        self._faulted[axis] = True
        self._ref_rest = False
        self._room = -math.inf  # r may be set to x_m, possibly an ulp beyond a stop
        self._faults.append(ActuatorFault(axis, self._t if t is None else t, cause, detail))
        if hold_at is None:  # stop where the reference can brake to
            vr = self._vr[axis]
            hold_at = self._r[axis] + vr * abs(vr) / (2.0 * self.spec.a_max)
        else:
            self._r[axis], self._vr[axis] = hold_at, 0.0
        self._target[axis] = min(max(hold_at, self._lo[axis]), self._hi[axis])

    def _axis(self, axis: int) -> int:
        return check_axis(axis, self.spec.n_axes)

    # -- read-back ---------------------------------------------------------------------
    @property
    def t(self) -> float:
        """Time of the current state (s)."""
        return self._t

    def measured_lengths(self) -> np.ndarray:
        """Potentiometer read-back (m), shape (n_axes,), quantised to ``spec.lsb``."""
        return self._lo + self._code * self._lsb

    def adc_codes(self) -> np.ndarray:
        """Raw ADC codes, shape (n_axes,), ints in 0..2^bits - 1."""
        return self._code.astype(np.int64)

    @property
    def faults(self) -> tuple[ActuatorFault, ...]:
        """Latched faults, oldest first."""
        return tuple(self._faults)

    @property
    def faulted(self) -> np.ndarray:
        """Axes with a latched fault, bool shape (n_axes,)."""
        return self._faulted.copy()

    @property
    def targets(self) -> np.ndarray:
        """Current target leg lengths (m), shape (n_axes,)."""
        return self._target.copy()

    @property
    def true_lengths(self) -> np.ndarray:
        """Emulator truth (tests, the world model): leg lengths (m), shape (n_axes,)."""
        return self._x.copy()

    @property
    def true_velocities(self) -> np.ndarray:
        """Emulator truth: leg velocities (m/s), shape (n_axes,)."""
        return self._v.copy()
