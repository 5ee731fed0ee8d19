"""Local sensor response functions: closed-form values, unimodal two-sensor sums, input checks."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner.response import ResponseFunction, adjacent_spacing, default_half_width


def is_unimodal(values, rtol=1e-12) -> bool:
    """Non-decreasing, then a (possibly flat) top, then non-increasing.

    Differences within rtol·max|f| count as flat, so a plateau's rounding noise is not a mode.
    """
    f = np.asarray(values, dtype=float)
    d = np.diff(f)
    tol = rtol * max(np.abs(f).max(), np.finfo(float).tiny)
    signs = np.sign(np.where(np.abs(d) <= tol, 0.0, d))
    signs = signs[signs != 0]
    return not np.any((signs[:-1] < 0) & (signs[1:] > 0))


def reference_lobe(shape, x, w, kappa=0.4):
    """The documented formulas, written out independently of the module."""
    x = np.abs(np.asarray(x, dtype=float))
    if shape == "triangle":
        out = np.maximum(0.0, 1.0 - x / w)
    elif shape == "raised_cosine":
        out = 0.5 * (1.0 + np.cos(np.pi * x / w))
    else:
        sig = kappa * w
        g = np.exp(-0.5 * (x / sig) ** 2)
        e = np.exp(-0.5 * (w / sig) ** 2)
        out = (g - e) / (1.0 - e)
    return np.where(x < w, out, 0.0)


SHAPES = [
    ResponseFunction.triangle,
    ResponseFunction.raised_cosine,
    lambda w: ResponseFunction.gaussian(w, 0.6),
]


def test_checker_itself():
    assert is_unimodal([0, 1, 2, 2, 2, 1, 0])
    assert is_unimodal([0, 0, 1, 1 - 1e-17, 1, 0])  # rounding noise on a plateau
    assert not is_unimodal([0, 2, 1, 2, 0])
    assert not is_unimodal([0, 1, 0, 0, 1, 0])


@pytest.mark.parametrize("shape", ["triangle", "raised_cosine", "gaussian"])
def test_values_match_closed_form(shape):
    w = 0.37
    rf = ResponseFunction(shape, w)
    x = np.linspace(-1.0, 1.0, 2001)
    np.testing.assert_allclose(rf(x), reference_lobe(shape, x, w), rtol=0, atol=1e-15)
    assert rf(0.0) == 1.0
    assert rf(w) == 0.0 and rf(-w) == 0.0
    assert np.all(rf(np.array([w, 1.5 * w, -3 * w])) == 0.0)


@pytest.mark.parametrize("make", SHAPES)
def test_single_lobe_unimodal_and_in_range(make):
    rf = make(0.5)
    v = rf(np.linspace(-1.0, 1.0, 1001))
    assert is_unimodal(v)
    assert v.min() >= 0.0 and v.max() <= 1.0


def test_raised_cosine_is_smooth_at_support_edge():
    w, h = 0.4, 1e-6
    rf = ResponseFunction.raised_cosine(w)
    slope_inside = (rf(w) - rf(w - h)) / h  # = −f''·h/2 = O(1e-5) for a C¹ lobe
    assert abs(slope_inside) < 1e-4
    tri = ResponseFunction.triangle(w)
    assert (tri(w) - tri(w - h)) / h == pytest.approx(-1.0 / w)  # the triangle has a kink


def two_sensor_sum(rf, d, a1, a2, offset=0.013, nodes=401):
    s = np.linspace(-3.0 * d, 4.0 * d, nodes) + offset  # sensors off the nodes
    return a1 * rf(s) + a2 * rf(s - d)


@given(
    d=st.floats(0.05, 1.0),
    ratio=st.floats(1.0, 3.0),
    a1=st.floats(0.0, 1.0),
    a2=st.floats(0.0, 1.0),
    make=st.sampled_from(SHAPES[:2]),
)
def test_adjacent_sum_unimodal_for_any_amplitudes(d, ratio, a1, a2, make):
    rf = make(ratio * d)
    assert d <= rf.max_unimodal_spacing
    assert is_unimodal(two_sensor_sum(rf, d, a1, a2))


@given(d=st.floats(0.05, 1.0), a1=st.floats(0.0, 1.0), a2=st.floats(0.0, 1.0))
def test_gaussian_unimodal_within_its_spacing_bound(d, a1, a2):
    rf = ResponseFunction.gaussian(1.0, sigma_fraction=0.6)
    d = d * rf.max_unimodal_spacing  # d ≤ min(2σ, w) = w
    assert is_unimodal(two_sensor_sum(rf, d, a1, a2, nodes=801))


@pytest.mark.parametrize("make", SHAPES[:2])
def test_equal_amplitudes_flat_top_at_default_width(make):
    """w = 1.1 d: the triangle's sum is flat between the sensors; both are unimodal."""
    d = 0.5
    rf = make(1.1 * d)
    s = np.linspace(0.0, d, 51)
    g = rf(s) + rf(s - d)
    assert is_unimodal(two_sensor_sum(rf, d, 1.0, 1.0))
    if rf.shape == "triangle":
        np.testing.assert_allclose(g, 2.0 - d / (1.1 * d), rtol=1e-14)


@pytest.mark.parametrize(
    "rf, d",
    [
        (ResponseFunction.triangle(0.8), 1.0),
        (ResponseFunction.raised_cosine(0.9), 1.0),
        (ResponseFunction.gaussian(1.1), 1.0),  # κ = 0.4: needs w ≥ 1.25 d
    ],
)
def test_where_unimodality_fails(rf, d):
    assert d > rf.max_unimodal_spacing
    assert not is_unimodal(two_sensor_sum(rf, d, 1.0, 1.0))


def test_gaussian_spacing_bound_is_two_sigma():
    rf = ResponseFunction.gaussian(1.0, 0.4)
    assert rf.max_unimodal_spacing == pytest.approx(0.8)
    assert is_unimodal(two_sensor_sum(rf, 0.79, 1.0, 1.0, nodes=2001))
    assert not is_unimodal(two_sensor_sum(rf, 0.85, 1.0, 1.0, nodes=2001))


def test_default_half_width_and_spacing():
    s = np.array([0.0, 0.5, 1.2, 1.6, 2.0])
    assert adjacent_spacing(s[::-1]) == pytest.approx(0.7)
    assert default_half_width(s) == pytest.approx(1.1 * 0.7)
    assert default_half_width(s, factor=1.3) == pytest.approx(1.3 * 0.7)
    sides = np.array([1, -1, 1, -1, 1])
    # same-side neighbours: +1 at 0, 1.2, 2.0 (gaps 1.2, 0.8); −1 at 0.5, 1.6 (gap 1.1)
    assert adjacent_spacing(s, sides) == pytest.approx(1.2)
    uniform = np.linspace(0.0, 4.88, 31)
    assert default_half_width(uniform) == pytest.approx(1.1 * 4.88 / 30)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: ResponseFunction("box", 1.0), "shape"),
        (lambda: ResponseFunction.triangle(-0.1), "half_width"),
        (lambda: ResponseFunction.triangle(0.0), "half_width"),
        (lambda: ResponseFunction.raised_cosine(float("nan")), "half_width"),
        (lambda: ResponseFunction.gaussian(1.0, -1.0), "sigma_fraction"),
        (lambda: ResponseFunction.triangle(1.0)(np.array([0.0, np.nan])), "offset"),
        (lambda: adjacent_spacing([1.0]), "sensor_s"),
        (lambda: adjacent_spacing([[0.0, 1.0]]), "sensor_s"),
        (lambda: adjacent_spacing([0.0, np.inf]), "sensor_s"),
        (lambda: adjacent_spacing([0.0, 1.0], [1.0]), "sides"),
        (lambda: default_half_width([0.0, 1.0], factor=0.0), "factor"),
    ],
)
def test_bad_input_names_argument(call, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        call()
