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
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from planner._checks import count, finite_array, non_negative, positive

N_AXES = 30


class ActuatorFaultCause(StrEnum):
    """Why an axis stopped following commands."""

    STALL = "stall"
    NON_FINITE_COMMAND = "non_finite_command"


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
        self._deadband = spec.deadband_lsb * self._lsb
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
        self._blocked = np.zeros(n, dtype=bool)
        self._faulted = np.zeros(n, dtype=bool)
        self._faults: list[ActuatorFault] = []
        self._full_scale = (1 << spec.adc_bits) - 1
        self._code = self._convert()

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
        n = self.spec.n_axes
        try:
            arr = np.asarray(targets, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Expected `targets` to be numeric, got {type(targets)}") from exc
        if arr.shape != (n,):
            raise ValueError(f"Expected `targets` to have shape ({n},), got {arr.shape}")
        bad = ~np.isfinite(arr)
        if bad.any():
            for axis in np.flatnonzero(bad & ~self._faulted):
                self._latch(
                    int(axis),
                    ActuatorFaultCause.NON_FINITE_COMMAND,
                    f"non-finite target {arr[axis]!r} rejected; axis holds",
                )
            return False
        new = np.where(self._faulted, self._target, arr)
        if self._t > self._t_cmd:
            vff = (new - self._target) / (self._t - self._t_cmd)
            self._vff = np.clip(vff, -self.spec.v_max, self.spec.v_max)
        self._t_cmd = self._t
        self._target = new
        return True

    def block(self, axis: int, blocked: bool = True) -> None:
        """Test hook: jam (or free) ``axis`` so that it cannot move."""
        self._blocked[self._axis(axis)] = bool(blocked)

    def clear_faults(self) -> None:
        """Forget latched faults; faulted axes hold where they are until commanded."""
        self._faults.clear()
        self._faulted[:] = False
        self._over[:] = 0.0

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
        s = self.spec
        lo, hi, vmax, dv = self._lo, self._hi, s.v_max, s.a_max * h
        mn, mx = np.minimum, np.maximum
        # 1. reference generator (velocity / acceleration limited, braking in time)
        e = self._target - self._r
        abs_e = np.abs(e)
        v_des = np.copysign(mn(np.sqrt(2.0 * s.a_max * abs_e), vmax), e)
        if t_end - self._t_cmd <= s.feedforward_s:
            v_des = mx(mn(v_des + self._vff, vmax), -vmax)
        dvr = v_des - self._vr
        vr = self._vr + mx(mn(dvr, dv, out=dvr), -dv, out=dvr)
        r = self._r + vr * h
        abs_vr = np.abs(vr)
        arrive = (abs_e <= abs_vr * h) & (abs_vr <= dv)
        if np.count_nonzero(arrive):
            r[arrive] = self._target[arrive]
            vr[arrive] = 0.0
        r_in = mx(mn(r, hi), lo)
        vr[r_in != r] = 0.0  # the reference rests at a stroke end
        self._r, self._vr = r_in, vr
        # 2. potentiometer read-back
        self._code = self._convert()
        xm = lo + self._code * self._lsb
        # 3. servo velocity command, slew-limited
        ef = r_in - xm
        ef[np.abs(ef) <= self._deadband] = 0.0
        vc_des = mx(mn(vr + s.kp * ef, vmax), -vmax)
        dvc = vc_des - self._vc
        self._vc = self._vc + mx(mn(dvc, dv, out=dvc), -dv, out=dvc)
        # 4. motor first-order lag (exact discretisation)
        v = self._v + (self._vc - self._v) * (-math.expm1(-h / s.tau_s))
        v[self._blocked] = 0.0
        # 5. lead screw with hard stops
        x = self._x + v * h
        x_in = mx(mn(x, hi), lo)
        v[x_in != x] = 0.0  # stopped by the hard stop
        self._x, self._v = x_in, v
        # 6. stall detection on the following error
        over = np.abs(r_in - xm) > s.stall_error_m
        self._over = (self._over + h) * over
        stalled = (self._over >= s.stall_time_s - 1e-12) & ~self._faulted
        if np.count_nonzero(stalled):
            for axis in np.flatnonzero(stalled):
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
        """ADC codes (whole numbers held as floats), shape (n_axes,)."""
        s = self.spec
        q = (self._x - self._lo) * self._inv_lsb
        if s.adc_noise_lsb > 0.0:
            q += s.adc_noise_lsb * self._rng.standard_normal(q.shape)
        np.rint(q, out=q)
        return np.maximum(np.minimum(q, self._full_scale, out=q), 0.0, out=q)

    def _latch(self, axis, cause, detail, *, t=None, hold_at=None) -> None:
        self._faulted[axis] = True
        self._faults.append(ActuatorFault(axis, self._t if t is None else t, cause, detail))
        if hold_at is None:  # stop where the reference can brake to
            vr = self._vr[axis]
            hold_at = self._r[axis] + vr * abs(vr) / (2.0 * self.spec.a_max)
        else:
            self._r[axis], self._vr[axis] = hold_at, 0.0
        self._target[axis] = min(max(hold_at, self._lo[axis]), self._hi[axis])

    def _axis(self, axis: int) -> int:
        n = self.spec.n_axes
        if isinstance(axis, bool) or not isinstance(axis, int | np.integer) or not 0 <= axis < n:
            raise ValueError(f"Expected `axis` to be an int in 0..{n - 1}, got {axis!r}")
        return int(axis)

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
