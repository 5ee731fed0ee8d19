"""The wall clock's waits, with a fake time source and sleep: deadlines, spin bounds, the
adaptive spin's rule and bad parameters (no wall-clock timing anywhere)."""

from __future__ import annotations

import itertools

import pytest

from console.runtime.clock import DEFAULT_SPIN, AdaptiveSpin, WakeLatency, WallClock
from console.runtime.realtime import FIXED_SPIN_S, RealtimeSettings

STEP = 1e-7  # what one read of the fake time source costs (s)


class FakeTime:
    """A time source that moves ``STEP`` per read and a sleep that returns ``lateness``
    seconds after its due time (one value per sleep from an iterable, or a constant).

    Records every sleep's request and the time spent spinning (reads after the last
    sleep of a wait)."""

    def __init__(self, lateness=0.0, start: float = 100.0):
        self.t = start
        self.late = itertools.repeat(lateness) if isinstance(lateness, float) else iter(lateness)
        self.sleeps: list[float] = []

    def time(self) -> float:
        t = self.t
        self.t += STEP
        return t

    def sleep(self, seconds: float) -> None:
        assert seconds > 0.0
        self.sleeps.append(seconds)
        self.t += seconds + next(self.late)


def clock_with(spin, lateness=0.0) -> tuple[WallClock, FakeTime]:
    fake = FakeTime(lateness)
    return WallClock(spin, time_fn=fake.time, sleep_fn=fake.sleep), fake


def wait(clock: WallClock, fake: FakeTime, ahead: float) -> tuple[float, float]:
    """Wait until ``ahead`` s from now; (how late it returned, how long it spun) in s."""
    due = clock.now() + ahead
    spun0 = clock.spun_s
    clock.sleep_until(due)
    return fake.t - (due + clock.origin), clock.spun_s - spun0


@pytest.mark.parametrize("spin", [0.0, 3e-4, AdaptiveSpin(), AdaptiveSpin(max_s=0.0)])
@pytest.mark.parametrize("lateness", [0.0, 4e-5, 2e-3])
def test_a_wait_returns_at_or_after_its_deadline(spin, lateness):
    clock, fake = clock_with(spin, lateness)
    for ahead in (1e-3, 5e-4, 2e-4, 1e-5, 0.0, -1e-3) * 40:
        late, _ = wait(clock, fake, ahead)
        assert late >= 0.0


def test_a_due_time_already_past_returns_without_sleeping_or_counting():
    clock, fake = clock_with(AdaptiveSpin())
    clock.sleep_until(clock.now() - 1.0)
    assert fake.sleeps == [] and clock.waits == 0 and clock.spun_s == 0.0


def test_a_fixed_spin_sleeps_until_spin_before_the_due_time_and_spins_the_rest():
    spin, lateness = 3e-4, 5e-5
    clock, fake = clock_with(spin, lateness)
    for _ in range(200):
        late, spun = wait(clock, fake, 1e-3)
        assert fake.sleeps[-1] == pytest.approx(1e-3 - spin, abs=3 * STEP)
        assert spun == pytest.approx(spin - lateness, abs=5 * STEP)
        assert late <= 2 * STEP
    assert not clock.adaptive and clock.spin_s == spin  # never adapted


def test_a_sleep_that_wakes_past_the_deadline_returns_at_once_without_spinning():
    clock, fake = clock_with(1e-4, lateness=5e-4)
    late, spun = wait(clock, fake, 1e-3)
    assert spun == 0.0
    assert late == pytest.approx(5e-4 - 1e-4, abs=3 * STEP)


@pytest.mark.parametrize("lateness", [0.0, 1e-5, 2e-4, 5e-3])
def test_the_adaptive_spin_never_spins_longer_than_its_bound(lateness):
    rule = AdaptiveSpin(max_s=1e-4, margin_s=5e-5, update_every=10, window=20)
    clock, fake = clock_with(rule, lateness)
    for _ in range(100):
        _, spun = wait(clock, fake, 1e-3)
        assert spun <= rule.max_s + 3 * STEP
        assert rule.min_s <= clock.spin_s <= rule.max_s


def test_the_adaptive_spin_starts_at_its_bound_and_follows_the_reported_lateness():
    rule = AdaptiveSpin(quantile=0.9, margin_s=2e-5, max_s=3e-4, update_every=10, window=10)
    lateness = [5e-5] * 20 + [2e-4] * 20 + [1e-3] * 20 + [1e-6] * 20
    clock, fake = clock_with(rule, lateness)
    spins = []
    for _ in range(len(lateness)):
        spins.append(clock.spin_s)
        wait(clock, fake, 2e-3)
    assert spins[0] == rule.max_s  # nothing measured yet: the bound
    assert spins[:11] == [rule.max_s] * 11  # updated after update_every samples
    # Each sample is the sleep's lateness plus one read of the fake clock (STEP).
    assert spins[15] == pytest.approx(5e-5 + STEP + rule.margin_s, abs=1e-12)
    assert spins[35] == pytest.approx(2e-4 + STEP + rule.margin_s, abs=1e-12)
    assert spins[55] == rule.max_s  # 1 ms late wake-ups: clipped to the bound
    assert spins[75] == pytest.approx(1e-6 + STEP + rule.margin_s, abs=1e-12)


def test_the_adaptive_spin_covers_its_quantile_of_the_window():
    # 90 prompt wake-ups and 10 late ones: p90 is the prompt one, p91 the late one.
    samples = [3e-5] * 90 + [4e-4] * 10
    for quantile, expected in ((0.9, 3e-5), (0.91, 4e-4), (0.5, 3e-5), (1.0, 4e-4)):
        wake = WakeLatency(AdaptiveSpin(quantile=quantile, margin_s=0.0, max_s=0.9, window=100))
        for s in samples[::-1]:
            wake.add(s)
        assert wake.quantile() == expected
        assert wake.update() == expected


def test_only_the_newest_window_of_samples_counts():
    wake = WakeLatency(AdaptiveSpin(quantile=1.0, margin_s=0.0, window=5, update_every=5))
    for s in [2e-4] * 5 + [1e-5, 2e-5, 3e-5, 4e-5, 5e-5]:
        wake.add(s)
    assert wake.pending
    assert wake.update() == 5e-5
    assert not wake.pending
    assert wake.samples == 10


def test_the_spin_stays_within_min_and_max():
    rule = AdaptiveSpin(quantile=0.5, margin_s=0.0, min_s=4e-5, max_s=1e-4, update_every=1)
    wake = WakeLatency(rule)
    wake.add(-1e-6)  # a sleep returning early: still a sample
    assert wake.update() == rule.min_s
    for _ in range(3):
        wake.add(1.0)
    assert wake.update() == rule.max_s
    assert WakeLatency(rule).quantile() == 0.0  # no samples


def test_the_default_realtime_settings_and_clock_adapt_and_the_fixed_spin_stays_selectable():
    assert RealtimeSettings().spin_s == DEFAULT_SPIN
    assert WallClock().adaptive and WallClock().spin is DEFAULT_SPIN
    fixed = WallClock(RealtimeSettings(spin_s=FIXED_SPIN_S).spin_s)
    assert not fixed.adaptive and fixed.spin == fixed.spin_s == FIXED_SPIN_S == 3e-4
    assert "p99" in DEFAULT_SPIN.describe() and "300 µs" in DEFAULT_SPIN.describe()


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"quantile": 0.0}, "`quantile` in \\(0, 1\\]"),
        ({"quantile": 1.5}, "`quantile` in \\(0, 1\\]"),
        ({"quantile": float("nan")}, "`quantile` in \\(0, 1\\]"),
        ({"margin_s": -1e-6}, "`margin_s` in \\[0, 1\\) s"),
        ({"max_s": 1.0}, "`max_s` in \\[0, 1\\) s"),
        ({"min_s": 2e-4, "max_s": 1e-4}, "`min_s` in \\[0, max_s = 0.0001\\] s, got 0.0002"),
        ({"min_s": -1e-6}, "`min_s` in"),
        ({"window": 0}, "`window` to be an integer >= 1, got 0"),
        ({"window": 2.5}, "`window` to be an integer >= 1, got 2.5"),
        ({"update_every": True}, "`update_every` to be an integer >= 1, got True"),
    ],
)
def test_bad_adaptive_spin_parameters_are_refused_with_what_is_expected(kwargs, message):
    with pytest.raises(ValueError, match=message):
        AdaptiveSpin(**kwargs)


@pytest.mark.parametrize("spin", [-1e-4, 1.0, float("nan"), float("inf"), "0.1", None, True])
def test_a_bad_spin_is_refused_by_the_clock_and_the_settings(spin):
    expected = "`spin_s` to be a duration in \\[0, 1\\) s or an AdaptiveSpin, got"
    with pytest.raises(ValueError, match=expected):
        WallClock(spin)
    with pytest.raises(ValueError, match=expected):
        RealtimeSettings(spin_s=spin)


def test_a_bad_quantile_request_is_refused():
    with pytest.raises(ValueError, match="`q` in \\(0, 1\\], got 0"):
        WakeLatency(DEFAULT_SPIN).quantile(0)
