"""Backbone forward kinematics (2.1)-(2.4) against quadrature, closed forms and geometry.

References are independent of the code under test: scipy.integrate.quad on shape functions
written out by hand here, the two-mode Bessel closed form, exact straight/constant-angle
curves, and finite differences of the tangent.
"""

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.special import j0

from planner.backbone import Backbone, normal, tangent
from planner.modes import ModalShape, ModeSet

QUAD = {"epsabs": 1e-13, "epsrel": 1e-13, "limit": 200}
TWO_PI = 2.0 * np.pi


# -- random smooth, non-periodic shape functions (written out independently) ---------------
def random_shape_functions(seed: int, extensible: bool):
    """θ(s), l(s) with polynomial, exponential and incommensurate-sine parts on [0, L]."""
    rng = np.random.default_rng(seed)
    length = rng.uniform(0.5, 3.0)
    c = rng.uniform(-1.0, 1.0, 5)
    w = np.sqrt(2.0) * rng.uniform(2.0, 4.0)  # not a multiple of 2π/L: non-periodic

    def theta(s):
        x = np.asarray(s) / length
        return c[0] * x + c[1] * x**2 + c[2] * np.sin(w * x + c[3]) + 0.5 * c[4] * np.exp(-x)

    if not extensible:
        return length, theta, None
    e = rng.uniform(-0.15, 0.15, 3)
    v = np.sqrt(3.0) * rng.uniform(1.0, 3.0)

    def stretch(s):
        x = np.asarray(s) / length
        return 1.0 + e[0] + e[1] * np.cos(v * x) + e[2] * x**3

    return length, theta, stretch


def quad_points(theta, stretch, s_values):
    """x(s), y(s) by adaptive quadrature of (2.3)-(2.4); shape (k, 2)."""
    ell = stretch if stretch is not None else (lambda s: 1.0)
    out = []
    for s in s_values:
        x = quad(lambda q: ell(q) * np.sin(theta(q)), 0.0, s, **QUAD)[0]
        y = quad(lambda q: ell(q) * np.cos(theta(q)), 0.0, s, **QUAD)[0]
        out.append((x, y))
    return np.array(out)


def observed_order(errors):
    """log2 of successive error ratios for grids that double."""
    e = np.asarray(errors)
    return np.log2(e[:-1] / e[1:])


@pytest.mark.parametrize("extensible", [False, True])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_from_shape_functions_matches_quad_at_second_order(seed, extensible):
    length, theta, stretch = random_shape_functions(seed, extensible)
    fractions = np.array([0.25, 0.5, 1.0])  # nodes of every grid below (n divisible by 4)
    ref = quad_points(theta, stretch, fractions * length)
    errors = []
    for n in (40, 80, 160, 320):
        bb = Backbone.from_shape_functions(theta, length, n, stretch=stretch)
        nodes = np.rint(fractions * n).astype(int)
        errors.append(np.abs(bb.points[nodes] - ref).max())
        np.testing.assert_allclose(bb.theta, theta(bb.s), atol=1e-15)
        if extensible:
            np.testing.assert_allclose(bb.stretch, stretch(bb.s), atol=1e-15)
    assert errors[-1] < 1e-4 * length
    order = observed_order(errors)
    assert np.all((order > 1.8) & (order < 2.2)), (errors, order)


def fourier_by_hand(a, b):
    """θ(σ), l(σ) of ModeSet.fourier(5, 3), written from its documented mode order."""

    def theta(sig):
        return (
            a[0] * sig
            + a[1] * np.sin(TWO_PI * sig)
            + a[2] * (1.0 - np.cos(TWO_PI * sig))
            + a[3] * np.sin(2 * TWO_PI * sig)
            + a[4] * (1.0 - np.cos(2 * TWO_PI * sig))
        )

    def stretch(sig):
        return 1.0 + b[0] + b[1] * np.cos(TWO_PI * sig) + b[2] * np.sin(TWO_PI * sig)

    return theta, stretch


@pytest.mark.parametrize("seed", [3, 4, 5])
@pytest.mark.parametrize("n_stretch", [0, 3])
def test_from_modes_matches_quad_at_second_order(seed, n_stretch):
    rng = np.random.default_rng(seed)
    length = rng.uniform(0.5, 3.0)
    a = rng.uniform(-1.5, 1.5, 5)
    a[0] = rng.choice([-1, 1]) * rng.uniform(0.5, 1.5)  # the non-periodic σ mode is active
    b = rng.uniform(-0.2, 0.2, 3) if n_stretch else np.zeros(3)
    shape = ModalShape(ModeSet.fourier(5, n_stretch), np.concatenate([a, b[:n_stretch]]))
    th, st = fourier_by_hand(a, b)
    ref = quad_points(
        lambda s: th(s / length), lambda s: st(s / length), np.array([0.5, 1.0]) * length
    )
    errors = []
    for n in (40, 80, 160, 320):
        bb = Backbone.from_modes(shape, length, n)
        errors.append(np.abs(bb.points[[n // 2, n]] - ref).max())
    order = observed_order(errors)
    assert np.all((order > 1.8) & (order < 2.2)), (errors, order)


@pytest.mark.parametrize(
    ("a1", "a2", "length"),
    [(0.0, 0.0, 1.0), (0.7, 0.0, 2.0), (0.0, -1.2, 0.8), (3.0, -1.0, 1.7), (-2.0, 2.5, 4.88)],
)
def test_two_mode_bessel_closed_form(a1, a2, length):
    # θ(σ) = a1 sin 2πσ + a2 (1 − cos 2πσ) = a2 + ρ sin(2πσ − φ) is 1-periodic, so the
    # integrands l sin θ, l cos θ are smooth and periodic on [0, 1]: the trapezoid rule is
    # spectrally (not second-order) accurate; its error is of the size of J_n(ρ) ~ (ρ/2)^n/n!,
    # below rounding at n = 32 for ρ ≲ 4. Hence a 1e-12 tolerance at a modest grid.
    rho = np.hypot(a1, a2)
    bb = Backbone.from_modes(ModalShape(ModeSet.two_mode(), [a1, a2]), length, 32)
    expect = length * np.array([np.sin(a2) * j0(rho), np.cos(a2) * j0(rho)])
    np.testing.assert_allclose(bb.points[-1], expect, rtol=0, atol=1e-12 * length)
    assert abs(bb.theta[-1]) < 1e-12  # θ(1) = a2 (1 − cos 2π) = 0


def test_two_mode_error_is_spectral_not_second_order():
    a1, a2, length = 3.0, -1.0, 1.7
    rho = np.hypot(a1, a2)
    expect = length * np.array([np.sin(a2) * j0(rho), np.cos(a2) * j0(rho)])
    shape = ModalShape(ModeSet.two_mode(), [a1, a2])
    e8 = np.abs(Backbone.from_modes(shape, length, 8).points[-1] - expect).max()
    e16 = np.abs(Backbone.from_modes(shape, length, 16).points[-1] - expect).max()
    assert e8 / max(e16, 1e-300) > 1e3  # far faster than the factor 4 of second order


# -- geometry and conventions -------------------------------------------------------------
def test_tangents_unit_normals_orthogonal_right_hand_and_derivative_of_tangent():
    length, theta, stretch = random_shape_functions(7, extensible=True)
    bb = Backbone.from_shape_functions(theta, length, 64, stretch=stretch)
    u, nrm = bb.tangents, bb.normals
    np.testing.assert_allclose(np.hypot(u[:, 0], u[:, 1]), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.hypot(nrm[:, 0], nrm[:, 1]), 1.0, atol=1e-15)
    np.testing.assert_allclose(np.einsum("ij,ij->i", u, nrm), 0.0, atol=1e-15)
    # right-hand normal: u × n = −1 (n is u turned clockwise by 90°)
    np.testing.assert_allclose(u[:, 0] * nrm[:, 1] - u[:, 1] * nrm[:, 0], -1.0, atol=1e-15)
    np.testing.assert_allclose(u, np.stack([np.sin(bb.theta), np.cos(bb.theta)], -1))
    h = 1e-6
    du = (tangent(bb.theta + h) - tangent(bb.theta - h)) / (2 * h)
    np.testing.assert_allclose(nrm, du, atol=1e-9)
    np.testing.assert_allclose(normal(bb.theta), nrm)


def test_straight_backbone_points_along_plus_y():
    bb = Backbone.straight(2.5, 10)
    np.testing.assert_allclose(bb.points[:, 0], 0.0, atol=0)
    np.testing.assert_allclose(bb.points[:, 1], np.linspace(0, 2.5, 11), atol=1e-15)
    np.testing.assert_allclose(bb.normals, np.tile([1.0, 0.0], (11, 1)), atol=0)
    np.testing.assert_allclose(bb.stretch, 1.0)
    assert bb.end_pose.as_array() == pytest.approx([0.0, 2.5, 0.0], abs=1e-15)
    assert bb.length == 2.5 and bb.n == 10
    np.testing.assert_allclose(bb.segment_lengths, 0.25, atol=1e-15)


@pytest.mark.parametrize("c", [0.3, 1.0, -0.6])
def test_theta_is_clockwise_from_y_axis(c):
    # A constant angle is integrated exactly: the tip is at L (sin c, cos c).
    # θ > 0 turns the curve clockwise from +y, i.e. towards +x.
    bb = Backbone.from_shape_functions(lambda s: c, 2.0, 5)
    np.testing.assert_allclose(bb.points[-1], 2.0 * np.array([np.sin(c), np.cos(c)]), atol=1e-15)
    assert np.sign(bb.points[-1, 0]) == np.sign(c)


def test_constant_curvature_arc_closed_form_and_constant_stretch():
    # θ = κ s, l = λ: x = λ (1 − cos κs)/κ, y = λ sin(κs)/κ. A clockwise arc bends towards +x.
    kappa, lam, length = 1.3, 1.1, 2.0
    bb = Backbone.from_shape_functions(lambda s: kappa * s, length, 2000, stretch=lambda s: lam)
    s = bb.s
    expect = lam * np.stack([(1 - np.cos(kappa * s)) / kappa, np.sin(kappa * s) / kappa], -1)
    np.testing.assert_allclose(bb.points, expect, atol=1e-6)
    assert bb.points[-1, 0] > 0


def test_end_pose_is_last_node():
    length, theta, stretch = random_shape_functions(8, extensible=True)
    bb = Backbone.from_shape_functions(theta, length, 50, stretch=stretch)
    pose = bb.end_pose
    assert (pose.x, pose.y, pose.theta) == (bb.points[-1, 0], bb.points[-1, 1], bb.theta[-1])
    assert pose.theta == pytest.approx(theta(length), abs=1e-15)


def test_at_interpolates_linearly_between_nodes_and_hits_nodes():
    length, theta, stretch = random_shape_functions(9, extensible=True)
    n = 37
    bb = Backbone.from_shape_functions(theta, length, n, stretch=stretch)
    fr = bb.at(bb.s)
    np.testing.assert_array_equal(fr.points, bb.points)
    np.testing.assert_array_equal(fr.theta, bb.theta)
    rng = np.random.default_rng(0)
    q = np.concatenate([[0.0, length], rng.uniform(0, length, 50)])
    fr = bb.at(q)
    h = length / n
    j = np.minimum((q / h).astype(int), n - 1)
    w = (q - bb.s[j]) / h
    expect = (1 - w)[:, None] * bb.points[j] + w[:, None] * bb.points[j + 1]
    np.testing.assert_allclose(fr.points, expect, atol=1e-14)
    np.testing.assert_allclose(fr.theta, (1 - w) * bb.theta[j] + w * bb.theta[j + 1], atol=1e-14)
    np.testing.assert_allclose(fr.tangents, tangent(fr.theta))
    np.testing.assert_allclose(fr.normals, normal(fr.theta))
    assert bb.at(0.5 * length).points.shape == (1, 2)


def test_from_points_round_trip_recovers_stretch_and_angle_to_second_order():
    rng = np.random.default_rng(11)
    a = np.concatenate([rng.uniform(-1.0, 1.0, 5), rng.uniform(-0.15, 0.15, 3)])
    shape = ModalShape(ModeSet.fourier(5, 3), a)
    th, st = fourier_by_hand(a[:5], a[5:])
    length = 1.6
    err_l, err_t = [], []
    for n in (32, 64, 128, 256):
        bb = Backbone.from_modes(shape, length, n)
        rt = Backbone.from_points(bb.points, s=bb.s)
        np.testing.assert_array_equal(rt.points, bb.points)
        np.testing.assert_array_equal(rt.s, bb.s)
        inner = slice(1, n)  # end nodes use one segment only (first order), see from_points
        err_l.append(np.abs(rt.stretch[inner] - st(bb.s[inner] / length)).max())
        err_t.append(np.abs(rt.theta[inner] - th(bb.s[inner] / length)).max())
    for errors in (err_l, err_t):
        order = observed_order(errors)
        assert np.all((order > 1.8) & (order < 2.2)), (errors, order)
    assert err_l[-1] < 5e-3 and err_t[-1] < 5e-3


def test_from_points_default_parameter_is_chord_length():
    pts = np.array([[0.0, 0.0], [0.0, 1.0], [1.0, 2.0], [1.0, 4.0]])
    bb = Backbone.from_points(pts)
    np.testing.assert_allclose(bb.s, [0.0, 1.0, 1.0 + np.sqrt(2.0), 3.0 + np.sqrt(2.0)])
    np.testing.assert_allclose(bb.stretch, 1.0)
    seg = [0.0, np.pi / 4, 0.0]
    np.testing.assert_allclose(bb.theta, [seg[0], np.pi / 8, np.pi / 8, seg[2]])
    np.testing.assert_allclose(bb.segment_lengths, [1.0, np.sqrt(2.0), 2.0])


def test_backbone_arrays_are_read_only_copies():
    s = np.linspace(0, 1, 3)
    bb = Backbone(s, np.zeros((3, 2)), np.zeros(3), np.ones(3))
    s[1] = 7.0
    assert bb.s[1] == 0.5
    with pytest.raises(ValueError):
        bb.points[0, 0] = 1.0
