"""Mode-function sets (2.5): the paper's five modes (3.3.9), two-mode and Fourier sets."""

import numpy as np
import pytest

from planner.modes import ModalShape, Mode, ModeSet

SIGMA = np.array([0.0, 0.1, 0.25, 1.0 / 3.0, 0.5, 0.77, 1.0])


def test_paper_five_matches_3_3_9():
    # (3.3.9) with s/L = σ: Φ1 = sin(2πσ)/2π, Φ2 = cos(2πσ)/2π, Φ3 = σ,
    # Φ4 = cos(6πσ)/6π, Φ5 = sin(6πσ)/6π. Reference values typed from the paper.
    p = np.pi
    expect = np.stack(
        [
            np.sin(2 * p * SIGMA) / (2 * p),
            np.cos(2 * p * SIGMA) / (2 * p),
            SIGMA,
            np.cos(6 * p * SIGMA) / (6 * p),
            np.sin(6 * p * SIGMA) / (6 * p),
        ],
        axis=-1,
    )
    ms = ModeSet.paper_five()
    assert (ms.n_theta, ms.n_stretch, ms.size) == (5, 0, 5)
    np.testing.assert_allclose(ms.theta_matrix(SIGMA), expect, atol=1e-15)
    assert ms.stretch_matrix(SIGMA).shape == (SIGMA.size, 0)
    # spot values: at σ = 1/4, Φ1 = 1/2π, Φ2 = 0, Φ3 = 1/4, Φ4 = 0, Φ5 = −1/6π
    row = ms.theta_matrix([0.25])[0]
    np.testing.assert_allclose(row, [1 / (2 * p), 0, 0.25, 0, -1 / (6 * p)], atol=1e-16)


def test_two_mode_set():
    ms = ModeSet.two_mode()
    expect = np.stack([np.sin(2 * np.pi * SIGMA), 1 - np.cos(2 * np.pi * SIGMA)], -1)
    np.testing.assert_allclose(ms.theta_matrix(SIGMA), expect, atol=1e-15)
    assert (ms.n_theta, ms.n_stretch) == (2, 0)


@pytest.mark.parametrize(("n_theta", "n_stretch"), [(1, 0), (2, 0), (3, 1), (5, 3), (8, 6)])
def test_fourier_sizes_and_theta_modes_vanish_at_base(n_theta, n_stretch):
    ms = ModeSet.fourier(n_theta, n_stretch)
    assert (ms.n_theta, ms.n_stretch, ms.size) == (n_theta, n_stretch, n_theta + n_stretch)
    assert ms.theta_matrix(SIGMA).shape == (SIGMA.size, n_theta)
    assert ms.stretch_matrix(SIGMA).shape == (SIGMA.size, n_stretch)
    np.testing.assert_allclose(ms.theta_matrix([0.0]), 0.0, atol=1e-15)
    assert ms.zeros().shape == (n_theta + n_stretch,)
    assert len({m.name for m in ms.theta}) == n_theta  # distinct names within each list
    assert len({m.name for m in ms.stretch}) == n_stretch


def test_fourier_mode_order():
    tp = 2 * np.pi * SIGMA
    th = ModeSet.fourier(5, 0).theta_matrix(SIGMA)
    ex = np.stack([SIGMA, np.sin(tp), 1 - np.cos(tp), np.sin(2 * tp), 1 - np.cos(2 * tp)], -1)
    np.testing.assert_allclose(th, ex, atol=1e-15)
    st = ModeSet.fourier(1, 5).stretch_matrix(SIGMA)
    ex = np.stack([np.ones_like(SIGMA), np.cos(tp), np.sin(tp), np.cos(2 * tp), np.sin(2 * tp)], -1)
    np.testing.assert_allclose(st, ex, atol=1e-15)


def test_fourier_modes_are_linearly_independent():
    sig = np.linspace(0, 1, 201)
    ms = ModeSet.fourier(9, 7)
    assert np.linalg.matrix_rank(ms.theta_matrix(sig)) == 9
    assert np.linalg.matrix_rank(ms.stretch_matrix(sig)) == 7


def test_modal_shape_theta_and_stretch_values():
    a = np.array([0.4, -0.3, 0.2, 0.1, -0.05])
    b = np.array([0.05, -0.02, 0.03])
    shape = ModalShape(ModeSet.fourier(5, 3), np.concatenate([a, b]))
    tp = 2 * np.pi * SIGMA
    theta = (
        a[0] * SIGMA
        + a[1] * np.sin(tp)
        + a[2] * (1 - np.cos(tp))
        + a[3] * np.sin(2 * tp)
        + a[4] * (1 - np.cos(2 * tp))
    )
    stretch = 1 + b[0] + b[1] * np.cos(tp) + b[2] * np.sin(tp)
    np.testing.assert_allclose(shape.theta(SIGMA), theta, atol=1e-15)
    np.testing.assert_allclose(shape.stretch(SIGMA), stretch, atol=1e-15)


def test_modal_shape_inextensible_stretch_is_one_and_a_is_read_only_copy():
    a = np.array([0.1, 0.2, 0.3, 0.4, 0.5])
    shape = ModalShape(ModeSet.paper_five(), a)
    np.testing.assert_array_equal(shape.stretch(SIGMA), 1.0)
    a[0] = 9.0
    assert shape.a[0] == 0.1
    with pytest.raises(ValueError):
        shape.a[0] = 1.0


def test_from_functions_and_constant_modes_broadcast():
    ms = ModeSet.from_functions([lambda s: s**2, lambda s: 2.0], [lambda s: 0.5])
    assert [m.name for m in ms.theta] == ["phi1", "phi2"]
    assert [m.name for m in ms.stretch] == ["psi1"]
    np.testing.assert_allclose(ms.theta_matrix(SIGMA), np.stack([SIGMA**2, 2 + 0 * SIGMA], -1))
    np.testing.assert_allclose(ms.stretch_matrix(SIGMA), 0.5)
    assert Mode("c", lambda s: 3.0)(SIGMA).shape == SIGMA.shape
