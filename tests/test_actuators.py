"""Lead-screw axes and their servo: limits, hard stops, ADC read-back, faults (§4.1)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from console.runtime.clock import VirtualClock
from console.testbed.actuators import ActuatorFaultCause, ActuatorSpec, LeadScrewAxes

DT = 1e-3  # servo period (s)
QUIET = ActuatorSpec(adc_noise_lsb=0.0)
LSB = 0.2 / 4095  # 12-bit ADC over the 0.40-0.60 m stroke


def simulate(axes, seconds, clock=None):
    """Step ``axes`` every DT on a virtual clock; true lengths, shape (steps + 1, 30)."""
    clock = VirtualClock(axes.t) if clock is None else clock
    xs = [axes.true_lengths]
    for _ in range(round(seconds / DT)):
        axes.update(clock.advance(DT))
        xs.append(axes.true_lengths)
    return np.array(xs)


def test_spec_lsb_is_the_documented_12_bit_quantum():
    assert ActuatorSpec().lsb == pytest.approx(LSB, rel=1e-15)


@pytest.mark.parametrize("spec", [QUIET, ActuatorSpec()], ids=["quiet", "noisy"])
def test_step_is_followed_within_velocity_and_acceleration_limits(spec):
    axes = LeadScrewAxes(spec)
    target = axes.targets
    target[0] += 0.05
    target[7] -= 0.03
    target[12] += 0.002  # short move: never reaches v_max
    assert axes.command(target)
    xs = simulate(axes, 3.0)
    v = np.diff(xs, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.abs(v).max() <= spec.v_max * (1 + 1e-9)
    assert np.abs(a).max() <= spec.a_max * (1 + 1e-6)
    assert np.abs(v[:, 0]).max() >= 0.99 * spec.v_max  # the long move does cruise at v_max
    # a 50 mm move at 25 mm/s with 0.1 s ramps needs 2.1 s; it has 3 s to settle
    assert xs[-1, [0, 7, 12]] == pytest.approx(target[[0, 7, 12]], abs=3 * LSB)
    assert xs[1600, 0] - xs[0, 0] == pytest.approx(0.025 * 1.6 - 0.025 * 0.1 / 2, abs=1e-3)
    assert axes.faults == ()


@pytest.mark.parametrize(("target", "stop"), [(0.75, 0.60), (0.1, 0.40)])
def test_command_beyond_the_stroke_stops_at_the_hard_stop(target, stop):
    axes = LeadScrewAxes(QUIET)
    cmd = axes.targets
    cmd[4] = target
    axes.command(cmd)
    xs = simulate(axes, 5.0)  # 0.1 m at 25 mm/s: 4.1 s
    assert 0.40 <= xs[:, 4].min() and xs[:, 4].max() <= 0.60
    assert xs[-1, 4] == pytest.approx(stop, abs=LSB)
    assert axes.true_velocities[4] == pytest.approx(0.0, abs=1e-6)
    assert axes.faults == ()


def test_per_leg_hard_stops_from_mechanism_limits():
    lower, upper = (0.388, 0.388, 0.43), (0.588, 0.588, 0.65)  # left, right, diagonal
    spec = ActuatorSpec.from_leg_limits(lower, upper, adc_noise_lsb=0.0)
    assert spec.lower[[0, 1, 2, 27, 29]] == pytest.approx([0.388, 0.388, 0.43, 0.388, 0.43])
    assert spec.lsb[2] == pytest.approx(0.22 / 4095) and spec.lsb[0] == pytest.approx(0.2 / 4095)
    axes = LeadScrewAxes(spec)
    assert axes.true_lengths[:3] == pytest.approx([0.488, 0.488, 0.54])
    axes.command(np.full(30, 0.7))
    xs = simulate(axes, 6.0)
    assert xs[-1, :3] == pytest.approx([0.588, 0.588, 0.65], abs=0.22 / 4095)
    assert np.all(xs[:, 0::3] <= 0.588) and np.all(xs[:, 2::3] <= 0.65)
    with pytest.raises(ValueError, match=r"shape \(30,\)"):
        ActuatorSpec(min_length=(0.4, 0.4), max_length=0.6)
    with pytest.raises(ValueError, match=r"axis 2 at 0\.4 m outside"):
        LeadScrewAxes(spec, initial=np.full(30, 0.4))


def test_adc_read_back_is_quantised_to_the_lsb():
    rng = np.random.default_rng(3)
    initial = rng.uniform(0.40, 0.60, 30)
    quiet = LeadScrewAxes(QUIET, initial)
    expected = 0.40 + np.round((initial - 0.40) / LSB) * LSB  # computed here, not by the code
    assert quiet.measured_lengths() == pytest.approx(expected, abs=1e-12)
    noisy = LeadScrewAxes(ActuatorSpec(adc_noise_lsb=0.5), initial, seed=1)
    residuals = []
    for k in range(1, 201):
        noisy.update(k * DT)
        m = noisy.measured_lengths()
        steps = (m - 0.40) / LSB
        assert steps == pytest.approx(np.round(steps), abs=1e-6)  # whole LSBs only
        residuals.append((m - noisy.true_lengths) / LSB)
    spread = np.std(residuals)
    assert 0.4 < spread < 1.0  # sqrt(0.5² + 1/12) ≈ 0.58 LSB
    assert abs(np.mean(residuals)) < 0.1


def test_adc_noise_is_seeded():
    a, b, c = (LeadScrewAxes(seed=s) for s in (7, 7, 8))
    for axes in (a, b, c):
        simulate(axes, 0.05)
    assert np.array_equal(a.adc_codes(), b.adc_codes())
    assert not np.array_equal(a.adc_codes(), c.adc_codes())


def test_blocked_axis_raises_a_stall_fault_after_the_documented_time():
    spec = QUIET
    axes = LeadScrewAxes(spec)
    axes.block(9)
    cmd = axes.targets
    cmd[9] += 0.05
    cmd[10] += 0.05  # free axis, same move: no fault
    axes.command(cmd)
    clock = VirtualClock()
    t_fault = None
    while t_fault is None and clock.now() < 1.0:
        axes.update(clock.advance(DT))
        if axes.faults:
            t_fault = axes.faults[0].t
    # The reference leaves the jammed axis behind: 1.25 mm during the 0.1 s ramp to
    # 25 mm/s, the remaining 3.75 mm of the 5 mm bound in 0.15 s; then 0.1 s over the bound.
    t_cross = spec.v_max / spec.a_max + (spec.stall_error_m - 0.5 * spec.v_max**2 / spec.a_max) / (
        spec.v_max
    )
    assert t_cross == pytest.approx(0.25)
    assert t_fault == pytest.approx(t_cross + spec.stall_time_s, abs=3e-3)
    (fault,) = axes.faults
    assert fault.axis == 9 and fault.cause is ActuatorFaultCause.STALL
    assert "bay 3, leg 0" in str(fault)
    # latched: the axis holds where it is and ignores commands until cleared
    x9 = axes.true_lengths[9]
    axes.block(9, False)
    cmd[9] = 0.58
    axes.command(cmd)
    simulate(axes, 0.5, clock)
    assert axes.true_lengths[9] == pytest.approx(x9, abs=LSB)
    axes.clear_faults()
    axes.command(cmd)
    simulate(axes, 3.5, clock)  # 80 mm at 25 mm/s
    assert axes.true_lengths[9] == pytest.approx(0.58, abs=2 * LSB)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_command_is_rejected_and_the_axis_holds(bad):
    axes = LeadScrewAxes(QUIET)
    simulate(axes, 0.1)
    x0, old = axes.true_lengths, axes.targets
    cmd = old + 0.03
    cmd[3] = bad
    assert axes.command(cmd) is False
    assert np.array_equal(axes.targets, old)  # nothing written
    (fault,) = axes.faults
    assert fault.axis == 3 and fault.cause is ActuatorFaultCause.NON_FINITE_COMMAND
    simulate(axes, 1.0)
    assert axes.true_lengths == pytest.approx(x0, abs=LSB)  # no axis moved
    # later valid commands move the others; the faulted axis keeps holding
    cmd[3] = old[3] + 0.03
    assert axes.command(cmd)
    simulate(axes, 2.0)
    assert axes.true_lengths[3] == pytest.approx(x0[3], abs=LSB)
    assert np.delete(axes.true_lengths, 3) == pytest.approx(np.delete(cmd, 3), abs=2 * LSB)


def test_non_finite_command_while_moving_brakes_within_the_limits():
    axes = LeadScrewAxes(QUIET)
    cmd = axes.targets
    cmd[0] += 0.05
    axes.command(cmd)
    xs = simulate(axes, 0.5)
    cmd[0] = np.nan
    axes.command(cmd)
    xs = np.vstack([xs, simulate(axes, 1.0)[1:]])
    v = np.diff(xs[:, 0]) / DT
    assert np.abs(np.diff(v)).max() / DT <= 0.25 * (1 + 1e-6)
    assert abs(v[-1]) < 1e-6  # stopped
    # stopping distance from 25 mm/s at 0.25 m/s² is 1.25 mm, plus servo lag
    assert xs[-1, 0] - xs[500, 0] == pytest.approx(0.00125, abs=1e-3)


def test_sub_stepping_matches_stepping_at_the_servo_rate():
    a, b = LeadScrewAxes(seed=2), LeadScrewAxes(seed=2)
    cmd = a.targets + 0.01
    a.command(cmd)
    b.command(cmd)
    simulate(a, 0.5)
    b.update(0.5)  # one call: 500 sub-steps of 1 ms
    assert a.true_lengths == pytest.approx(b.true_lengths, abs=1e-12)


def test_bad_inputs_are_refused():
    axes = LeadScrewAxes()
    with pytest.raises(ValueError, match=r"shape \(30,\)"):
        axes.command(np.zeros(29))
    axes.update(0.1)
    with pytest.raises(ValueError, match="last time"):
        axes.update(0.05)
    with pytest.raises(ValueError, match="inside the stroke"):
        LeadScrewAxes(initial=np.full(30, 0.7))
    with pytest.raises(ValueError, match="min_length"):
        ActuatorSpec(min_length=0.6, max_length=0.4)
    with pytest.raises(ValueError, match="axis"):
        axes.block(30)


class ReferenceAxes:
    """The servo of the module docstring written out plainly (new arrays every sub-step),
    to check the buffered, branch-skipping :class:`LeadScrewAxes` bit for bit."""

    def __init__(self, spec, initial, seed):
        self.s, self.rng = spec, np.random.default_rng(seed)
        self.lo, self.hi, self.lsb = spec.lower, spec.upper, spec.lsb
        self.x = np.array(initial, dtype=float)
        self.v, self.vc, self.vr, self.over = (np.zeros(spec.n_axes) for _ in range(4))
        self.r, self.target, self.vff = self.x.copy(), self.x.copy(), np.zeros(spec.n_axes)
        self.t = self.t_cmd = 0.0
        self.blocked = np.zeros(spec.n_axes, dtype=bool)
        self.faulted = np.zeros(spec.n_axes, dtype=bool)
        self.faults = []
        self.code = self.convert()

    def convert(self):
        q = (self.x - self.lo) * (1.0 / self.lsb)
        if self.s.adc_noise_lsb > 0.0:
            q = q + self.s.adc_noise_lsb * self.rng.standard_normal(self.s.n_axes)
        return np.maximum(np.minimum(np.rint(q), (1 << self.s.adc_bits) - 1), 0.0)

    def command(self, arr):
        arr = np.asarray(arr, dtype=float)
        if not np.isfinite(arr).all():
            for i in np.flatnonzero(~np.isfinite(arr) & ~self.faulted):
                vr = self.vr[i]
                self.latch(i, self.t, self.r[i] + vr * abs(vr) / (2.0 * self.s.a_max))
            return False
        new = np.where(self.faulted, self.target, arr)
        if self.t > self.t_cmd:
            vff = (new - self.target) / (self.t - self.t_cmd)
            self.vff = np.clip(vff, -self.s.v_max, self.s.v_max)
        self.t_cmd, self.target = self.t, new
        return True

    def latch(self, i, t, hold_at, stall=False):
        self.faulted[i] = True
        self.faults.append((int(i), t))
        if stall:
            self.r[i], self.vr[i] = hold_at, 0.0
        self.target[i] = min(max(hold_at, self.lo[i]), self.hi[i])

    def update(self, t):
        if t == self.t:
            return
        steps = max(1, math.ceil((t - self.t) / self.s.max_step_s - 1e-9))
        h = (t - self.t) / steps
        for k in range(steps):
            self.step(h, self.t + (k + 1) * h)
        self.t = t

    def step(self, h, t_end):
        s, lo, hi, vmax, dv = self.s, self.lo, self.hi, self.s.v_max, self.s.a_max * h
        e = self.target - self.r
        v_des = np.copysign(np.minimum(np.sqrt(2.0 * s.a_max * np.abs(e)), vmax), e)
        if t_end - self.t_cmd <= s.feedforward_s:
            v_des = np.clip(v_des + self.vff, -vmax, vmax)
        vr = self.vr + np.clip(v_des - self.vr, -dv, dv)
        r = self.r + vr * h
        arrive = (np.abs(e) <= np.abs(vr) * h) & (np.abs(vr) <= dv)
        r[arrive], vr[arrive] = self.target[arrive], 0.0
        self.r = np.clip(r, lo, hi)
        vr[self.r != r] = 0.0
        self.vr, self.code = vr, self.convert()
        xm = lo + self.code * self.lsb
        ef = self.r - xm
        ef[np.abs(ef) <= s.deadband_lsb * self.lsb] = 0.0
        vc_des = np.clip(vr + s.kp * ef, -vmax, vmax)
        self.vc = self.vc + np.clip(vc_des - self.vc, -dv, dv)
        v = self.v + (self.vc - self.v) * (-math.expm1(-h / s.tau_s))
        v[self.blocked] = 0.0
        x = self.x + v * h
        self.x = np.clip(x, lo, hi)
        v[self.x != x] = 0.0
        self.v = v
        self.over = (self.over + h) * (np.abs(self.r - xm) > s.stall_error_m)
        for i in np.flatnonzero((self.over >= s.stall_time_s - 1e-12) & ~self.faulted):
            self.latch(i, t_end, float(xm[i]), stall=True)


def bits(a):
    return np.asarray(a, dtype=float).view(np.int64)


@pytest.mark.parametrize("near_stops", [False, True], ids=["mid", "near_stops"])
@pytest.mark.parametrize(
    "spec",
    [
        ActuatorSpec(),
        ActuatorSpec(adc_noise_lsb=0.0, feedforward_s=0.0),
        ActuatorSpec(stall_error_m=5e-4, stall_time_s=0.02, min_length=0.0, max_length=0.2),
    ],
    ids=["default", "quiet", "stalls"],
)
def test_fast_step_equals_the_plain_servo_bit_for_bit(spec, near_stops):
    # Rests (every reference on its target), moves, runs into and rests at the hard stops,
    # jams, stalls, non-finite targets, uneven time steps.
    rng = np.random.default_rng(11)
    lo, hi = spec.lower, spec.upper
    if near_stops:
        initial = np.where(rng.random(30) < 0.5, lo + rng.uniform(0, 2e-3, 30), hi - 2e-3)
        initial[:3], initial[3:6] = lo[:3], hi[3:6]
    else:
        initial = 0.5 * (lo + hi) + rng.uniform(-0.02, 0.02, 30)
    fast, ref = LeadScrewAxes(spec, initial, seed=5), ReferenceAxes(spec, initial, seed=5)
    t, rests, skips = 0.0, 0, 0
    for k in range(3000):
        phase = (k // 500) % 2  # alternately busy and quiet
        if phase and k % 500 == 0:  # every target into the stroke: the references come to rest
            assert fast.command(np.clip(fast.targets, lo, hi)) == ref.command(
                np.clip(ref.target, lo, hi)
            )
        elif rng.random() < (0.3 if phase == 0 else 0.002):
            cmd = fast.true_lengths + rng.normal(0, 2e-3, 30) * (rng.random(30) < 0.4)
            if rng.random() < 0.1:
                cmd[rng.integers(30)] = rng.uniform(-0.1, 0.8)  # beyond a stop
            if rng.random() < 0.1:
                cmd = fast.targets  # the same again
            if rng.random() < 0.02:
                cmd[rng.integers(30)] = np.nan
            assert fast.command(cmd) == ref.command(cmd)
        if k in (700, 1600):
            fast.block(k % 30)
            ref.blocked[k % 30] = True
        if k == 2200:
            fast.block(700 % 30, False)
            ref.blocked[700 % 30] = False
        t += rng.choice([1e-3, 1e-3 * (1 + 1e-12), 2e-3, 1.3e-3, 0.0])
        fast.update(t)
        ref.update(t)
        rests += fast._ref_rest
        skips += fast._room > 0.0  # the next sub-step skips clipping at the stops
        assert np.array_equal(bits(fast.true_lengths), bits(ref.x)), k
        assert np.array_equal(bits(fast.true_velocities), bits(ref.v)), k
        assert np.array_equal(fast.adc_codes(), ref.code.astype(np.int64)), k
        assert np.array_equal(bits(fast.targets), bits(ref.target)), k
        assert [(f.axis, f.t) for f in fast.faults] == ref.faults, k
    assert rests > 100  # the resting-reference path was taken
    assert skips > 1000 if not near_stops else skips < 2000  # clipping skipped, or not
    assert fast.faults  # and faults happened


def test_the_one_call_clamp_is_the_min_then_max_of_the_servo_bounds():
    from console.testbed.actuators import _clamp

    rng = np.random.default_rng(2)
    hi = np.full(64, 0.025)  # v_max; and a_max h below
    for bound in (hi, np.full(64, 0.25 * 1e-3), np.full(64, 5e-324)):
        x = rng.normal(0.0, 2 * bound[0], 64)
        x[:8] = [bound[0], -bound[0], 0.0, -0.0, np.inf, -np.inf, np.nan, np.nextafter(bound[0], 1)]
        got = _clamp(x, -bound, bound, out=np.empty(64))
        want = np.maximum(np.minimum(x, bound), -bound)
        assert bits(got).tolist() == bits(want).tolist()
