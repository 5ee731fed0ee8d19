"""Modal kinematics and analytic Jacobians (2.6)-(2.7) against independent computations.

The reference forward kinematics here is a plain cumulative trapezoid written in the test
(not planner's code path); Jacobians are checked against its central finite differences,
null spaces come from scipy.linalg.null_space and pseudo-inverses from np.linalg.pinv.
"""

import numpy as np
import pytest
import scipy.linalg
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.backbone import Backbone
from planner.kinematics import KinematicState, ModalKinematics, end_pose
from planner.modes import ModalShape, ModeSet

FD_STEP = 1e-6


def reference_fk(modes: ModeSet, a, length: float, n: int, q):
    """End pose (3,), points (K, 2) and exact modal θ (K,) at arc lengths q, independently.

    Trapezoid on n uniform segments, points between nodes linearly interpolated.
    """
    a = np.asarray(a, dtype=float)
    s = np.linspace(0.0, length, n + 1)
    theta = modes.theta_matrix(s / length) @ a[: modes.n_theta]
    ell = 1.0 + modes.stretch_matrix(s / length) @ a[modes.n_theta :]
    f = ell[:, None] * np.stack([np.sin(theta), np.cos(theta)], -1)
    h = length / n
    xy = np.vstack([[0.0, 0.0], np.cumsum(0.5 * h * (f[1:] + f[:-1]), axis=0)])
    pts = np.stack([np.interp(q, s, xy[:, 0]), np.interp(q, s, xy[:, 1])], -1)
    th_q = modes.theta_matrix(np.asarray(q) / length) @ a[: modes.n_theta] if len(q) else q
    return np.array([xy[-1, 0], xy[-1, 1], theta[-1]]), pts, np.asarray(th_q)


def central_difference(fun, a, step=FD_STEP):
    """∂fun/∂a by central differences; fun returns an array of any shape → (*shape, N)."""
    cols = []
    for i in range(a.size):
        e = np.zeros_like(a)
        e[i] = step
        cols.append((fun(a + e) - fun(a - e)) / (2 * step))
    return np.stack(cols, axis=-1)


def random_factors(modes: ModeSet, rng, theta_scale=1.2, stretch_scale=0.12):
    return np.concatenate(
        [
            rng.uniform(-theta_scale, theta_scale, modes.n_theta),
            rng.uniform(-stretch_scale, stretch_scale, modes.n_stretch),
        ]
    )


def query_points(length: float, n: int, rng):
    """s = 0, s = L, a node, the midpoint of a segment, and random arc lengths."""
    h = length / n
    return np.concatenate(
        [[0.0, length, h * (n // 2), h * (n // 3 + 0.5)], rng.uniform(0, length, 4)]
    )


MODE_SETS = {
    "paper_five": ModeSet.paper_five,
    "fourier(5,3)": lambda: ModeSet.fourier(5, 3),
    "fourier(3,1)": lambda: ModeSet.fourier(3, 1),
    "two_mode": ModeSet.two_mode,
}


@pytest.mark.parametrize("n", [1, 7, 64])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("set_name", list(MODE_SETS))
def test_every_jacobian_matches_central_differences(set_name, seed, n):
    rng = np.random.default_rng(seed)
    modes = MODE_SETS[set_name]()
    length = rng.uniform(0.5, 3.0)
    q = query_points(length, n, rng)
    mk = ModalKinematics(modes, length, n, q)
    a = random_factors(modes, rng)
    ks = mk.evaluate(a)
    N, K = modes.size, q.size
    assert ks.end_jacobian.shape == (3, N)
    assert ks.point_jacobians.shape == (K, 2, N)
    assert ks.theta_jacobians.shape == (K, N)
    nj = ks.normal_jacobians()
    assert nj.shape == (K, 2, N)

    tol = 1e-8 * max(length, 1.0)
    fd_end = central_difference(lambda b: reference_fk(modes, b, length, n, q)[0], a)
    np.testing.assert_allclose(ks.end_jacobian, fd_end, rtol=0, atol=tol)
    fd_pts = central_difference(lambda b: reference_fk(modes, b, length, n, q)[1], a)
    np.testing.assert_allclose(ks.point_jacobians, fd_pts, rtol=0, atol=tol)
    fd_th = central_difference(lambda b: reference_fk(modes, b, length, n, q)[2], a)
    np.testing.assert_allclose(ks.theta_jacobians, fd_th, rtol=0, atol=1e-8)

    def normals_of(b):
        th = reference_fk(modes, b, length, n, q)[2]
        return np.stack([np.cos(th), -np.sin(th)], -1)

    np.testing.assert_allclose(nj, central_difference(normals_of, a), rtol=0, atol=1e-8)
    if modes.n_stretch:  # stretch modes do not turn the tangent
        np.testing.assert_array_equal(ks.theta_jacobians[:, modes.n_theta :], 0.0)
        np.testing.assert_array_equal(ks.end_jacobian[2, modes.n_theta :], 0.0)


@pytest.mark.parametrize("set_name", list(MODE_SETS))
def test_state_agrees_with_backbone_and_reference(set_name):
    rng = np.random.default_rng(5)
    modes = MODE_SETS[set_name]()
    length, n = 1.9, 50
    q = query_points(length, n, rng)
    mk = ModalKinematics(modes, length, n, q)
    a = random_factors(modes, rng)
    ks = mk.evaluate(a)
    bb = mk.backbone(a)
    fr = bb.at(q)
    np.testing.assert_allclose(ks.points, fr.points, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ks.end_pose, bb.end_pose.as_array(), rtol=0, atol=1e-13)
    ref_end, ref_pts, ref_th = reference_fk(modes, a, length, n, q)
    np.testing.assert_allclose(ks.end_pose, ref_end, rtol=0, atol=1e-13)
    np.testing.assert_allclose(ks.points, ref_pts, rtol=0, atol=1e-13)
    # θ at the query points is the exact modal value θ(s_k); Backbone.at interpolates the
    # node angles linearly, so the two agree at nodes and to O(h²) in between.
    np.testing.assert_allclose(ks.theta, ref_th, rtol=0, atol=1e-14)
    np.testing.assert_allclose(ks.theta, fr.theta, rtol=0, atol=(length / n) ** 2 * 50)
    np.testing.assert_allclose(ks.normals, np.stack([np.cos(ref_th), -np.sin(ref_th)], -1))
    np.testing.assert_allclose(mk.end_pose(a), ref_end, rtol=0, atol=1e-13)
    np.testing.assert_allclose(end_pose(ModalShape(modes, a), length, n), ref_end, atol=1e-13)
    np.testing.assert_allclose(
        bb.points, Backbone.from_modes(ModalShape(modes, a), length, n).points, atol=1e-14
    )
    theta, stretch = mk.grid_shape(a)
    np.testing.assert_allclose(theta, bb.theta)
    np.testing.assert_allclose(stretch, bb.stretch)
    unchecked = mk._evaluate(np.asarray(a, dtype=float))
    for got, want in zip(unchecked, ks, strict=True):
        np.testing.assert_array_equal(got, want)


def test_empty_query_set():
    mk = ModalKinematics(ModeSet.paper_five(), 1.0, 20)
    ks = mk.evaluate(np.full(5, 0.3))
    assert isinstance(ks, KinematicState)
    assert ks.points.shape == (0, 2) and ks.point_jacobians.shape == (0, 2, 5)
    assert ks.normal_jacobians().shape == (0, 2, 5)
    assert ks.end_jacobian.shape == (3, 5)
    assert mk.size == 5


def test_straight_backbone_jacobian_closed_form():
    # At a = 0 (straight along +y): ∂x/∂a_i = L ∫Φ_i dσ, ∂y/∂a_i = 0 (bending changes the
    # reach only to second order), ∂y/∂b_j = L ∫Ψ_j dσ, ∂x/∂b_j = 0, ∂θ(L)/∂a_i = Φ_i(1).
    # For fourier(5, 3), ∫Φ = (1/2, 0, 1, 0, 1) and ∫Ψ = (1, 0, 0); the trapezoid rule is
    # exact for these (linear and whole-period trigonometric integrands, n > 2).
    length = 2.0
    mk = ModalKinematics(ModeSet.fourier(5, 3), length, 12, [length / 2])
    ks = mk.evaluate(np.zeros(8))
    expect = length * np.array(
        [
            [0.5, 0, 1, 0, 1, 0, 0, 0],
            [0, 0, 0, 0, 0, 1, 0, 0],
            [1 / length, 0, 0, 0, 0, 0, 0, 0],
        ]
    )
    np.testing.assert_allclose(ks.end_jacobian, expect, atol=1e-14)
    np.testing.assert_allclose(ks.end_pose, [0.0, length, 0.0], atol=1e-15)
    # Without stretch modes the straight shape is singular: the y row vanishes.
    ks0 = ModalKinematics(ModeSet.fourier(5), length, 12).evaluate(np.zeros(5))
    np.testing.assert_allclose(ks0.end_jacobian[1], 0.0, atol=1e-15)
    assert np.linalg.matrix_rank(ks0.end_jacobian, tol=1e-10) == 2


# -- property tests ---------------------------------------------------------------------
def factors(modes: ModeSet):
    """Hypothesis strategy for participation vectors with l > 0 (|ε| ≤ 0.6)."""
    return st.builds(
        lambda t, b: np.concatenate([t, b]),
        arrays(float, modes.n_theta, elements=st.floats(-2.0, 2.0)),
        arrays(float, modes.n_stretch, elements=st.floats(-0.2, 0.2)),
    )


PAPER = ModeSet.paper_five()
FOURIER = ModeSet.fourier(5, 3)
L_PROP, N_PROP = 1.3, 80
MK = {
    "paper": ModalKinematics(PAPER, L_PROP, N_PROP),
    "fourier": ModalKinematics(FOURIER, L_PROP, N_PROP),
}


def second_order_bound(modes: ModeSet, a, da, length, n):
    """An upper bound on ½ |δaᵀ H δa| for the end point (H its Hessian in a).

    ∂²x/∂a_i∂a_j = −∫ l u Φ_i Φ_j ds, ∂²x/∂a_i∂b_j = ∫ n Ψ_j Φ_i ds, ∂²x/∂b² = 0, so
    |δaᵀ H δa| ≤ L max(l, 1) (Σ_i |δa_i| max|mode_i|)².
    """
    sig = np.linspace(0, 1, n + 1)
    mx = np.concatenate(
        [np.abs(modes.theta_matrix(sig)).max(0), np.abs(modes.stretch_matrix(sig)).max(0)]
    )
    ell = 1.0 + modes.stretch_matrix(sig) @ a[modes.n_theta :]
    return 0.5 * length * max(ell.max(), 1.0) * (np.abs(da) @ mx) ** 2


@pytest.mark.parametrize("key", ["paper", "fourier"])
def test_null_space_step_changes_end_pose_only_to_second_order(key):
    mk = MK[key]
    modes = mk.modes

    @given(factors(modes), st.integers(0, 2**31 - 1))
    def check(a, seed):
        jac = mk.evaluate(a).end_jacobian
        z = scipy.linalg.null_space(jac)  # independent of the code under test
        assert z.shape[1] >= modes.size - 3
        c = np.random.default_rng(seed).standard_normal(z.shape[1])
        da = z @ (c / np.linalg.norm(c))
        x0 = reference_fk(modes, a, L_PROP, N_PROP, [])[0]

        def change(eps):
            return np.linalg.norm(reference_fk(modes, a + eps * da, L_PROP, N_PROP, [])[0] - x0)

        eps = 1e-3
        d1, d2 = change(eps), change(eps / 2)
        bound = second_order_bound(modes, a, da, L_PROP, N_PROP)
        assert d1 <= 1.05 * bound * eps**2 + 1e-14
        if d1 > 1e-11:  # above rounding: halving the step at least quarters the change
            assert d1 / d2 > 3.5

    check()


@pytest.mark.parametrize("key", ["paper", "fourier"])
def test_end_jacobian_has_full_row_rank_and_right_pseudo_inverse(key):
    mk = MK[key]

    @given(factors(mk.modes))
    def check(a):
        jac = mk.evaluate(a).end_jacobian
        sv = np.linalg.svd(jac, compute_uv=False)
        assume(sv[-1] > 1e-3 * sv[0])  # away from singular shapes (e.g. straight)
        np.testing.assert_allclose(jac @ np.linalg.pinv(jac), np.eye(3), atol=1e-10)

    check()


def test_null_space_step_is_first_order_without_projection():
    # Control for the test above: a generic step changes the end pose to first order.
    a = np.linspace(-0.5, 0.7, 5)
    mk = MK["paper"]
    jac = mk.evaluate(a).end_jacobian
    da = jac[0] / np.linalg.norm(jac[0])
    x0 = reference_fk(PAPER, a, L_PROP, N_PROP, [])[0]
    d1 = np.linalg.norm(reference_fk(PAPER, a + 1e-3 * da, L_PROP, N_PROP, [])[0] - x0)
    d2 = np.linalg.norm(reference_fk(PAPER, a + 5e-4 * da, L_PROP, N_PROP, [])[0] - x0)
    assert d1 / d2 == pytest.approx(2.0, rel=0.01)
