"""The modal IK keeps the local length l(s) = 1 + ε(s) of (2.2) above ``min_stretch``.

Reference values never come from planner.ik: l(s) is computed here from the documented
Fourier stretch basis of :meth:`ModeSet.fourier` (1, cos 2πσ, sin 2πσ, cos 4πσ, …) on a
dense grid, end poses by Backbone.from_modes (the trapezoid FK of (2.3)-(2.4)). Between the
solver's grid nodes a non-constant stretch mode can dip below its node values by at most
h²/8 max|l''| (linear interpolation error), which the dense check allows for.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.ik import MIN_STRETCH, _end_model, plan_via_points, solve_ik
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec
from planner.modes import ModalShape, ModeSet
from planner.pose import Pose, wrap_angle

L = 1.0
N_GRID = 200
DENSE = np.linspace(0.0, 1.0, 20_001)  # σ = s / L
TOL = 1e-9  # solve_ik's default position / angle tolerance
SLACK = 1e-12  # rounding between the solver's accumulated angles and a fresh FK
REPRO = Pose(0.0131, -0.163, -1.1391)  # converged with l ≡ −0.18 before the floor existed

KIN = {
    "fourier9+1": ModalKinematics(ModeSet.fourier(9, 1), L, N_GRID),
    "fourier7+3": ModalKinematics(ModeSet.fourier(7, 3), L, N_GRID),
}
# A VGT scaled to L = 1 m (10 bays of 0.1 m), only to check that fitting accepts the shapes.
SPEC = VGTSpec.centred(
    n_bays=10,
    plate_width=0.06,
    bay_height=0.1,
    side_stroke=0.02,
    diagonal_stroke=0.02,
    stroke_margin=0.001,
    singular_quality=0.1,
)


def fourier_stretch_terms(n_stretch: int, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The Fourier stretch basis (1, cos 2πσ, sin 2πσ, cos 4πσ, …), (k, n_stretch), and each
    mode's wavenumber 2πk (0 for the constant), (n_stretch,), written out independently."""
    cols, waves = [np.ones_like(sigma)], [0.0]
    k = 1
    while len(cols) < n_stretch:
        w = 2.0 * math.pi * k
        cols.append(np.cos(w * sigma))
        waves.append(w)
        if len(cols) < n_stretch:
            cols.append(np.sin(w * sigma))
            waves.append(w)
        k += 1
    return np.stack(cols[:n_stretch], axis=-1), np.array(waves[:n_stretch])


def dense_min_length(kin: ModalKinematics, a) -> tuple[float, float]:
    """(min of l(σ) on the dense grid, how far below its node values l may dip between
    the solver's nodes: h²/8 · max|l''| with h = 1/n in σ)."""
    b = np.asarray(a)[kin.modes.n_theta :]
    basis, waves = fourier_stretch_terms(b.size, DENSE)
    length = 1.0 + basis @ b
    dip = (1.0 / kin.n) ** 2 / 8.0 * float(np.sum(np.abs(b) * waves**2))
    return float(length.min()), dip


def fk(kin: ModalKinematics, a) -> np.ndarray:
    """Independent end pose (x, y, θ(L)) via Backbone.from_modes, shape (3,)."""
    shape = ModalShape(kin.modes, np.asarray(a))
    return Backbone.from_modes(shape, kin.length, kin.n).end_pose.as_array()


def check_result(kin, target, res, floor):
    """Every returned shape obeys the floor; a converged one also reaches the target."""
    low, dip = dense_min_length(kin, res.a)
    assert low >= floor - dip - SLACK, (low, res.message)
    assert res.min_length >= floor, res.message  # on the solver's own grid, exactly
    assert abs(res.min_length - low) <= dip + SLACK  # and it reports the same l
    fit = fit_backbone(kin.backbone(res.a), SPEC)  # never raises: l > 0 everywhere
    assert np.all(np.isfinite(fit.legs))
    if res.converged:
        assert res.status == "converged"
        achieved = fk(kin, res.a)
        d = achieved - np.asarray(target)
        assert math.hypot(d[0], d[1]) <= TOL + SLACK
        assert abs(float(wrap_angle(d[2]))) <= TOL + SLACK
    else:
        assert res.status != "converged" and res.message.startswith("not converged")


@pytest.mark.parametrize("name", ["fourier9+1", "fourier7+3"])
def test_the_cheap_length_bound_is_a_lower_bound(name):
    # The iteration skips the grid check of a step while this bound vouches for the floor.
    kin = KIN[name]
    model = _end_model(kin)
    rng = np.random.default_rng(4)
    for _ in range(200):
        a = rng.uniform(-1.0, 1.0, kin.size)
        low, dip = dense_min_length(kin, a)
        bound = model.length_bound(a)
        assert bound <= low + dip + SLACK
        if name == "fourier9+1":  # the constant mode alone: the bound is exact
            assert bound == pytest.approx(low, abs=SLACK)


def test_reproduction_obeys_the_floor():
    kin = KIN["fourier9+1"]
    res = solve_ik(kin, REPRO)
    low, _ = dense_min_length(kin, res.a)  # the constant mode: exact on any grid
    assert not res.converged or low >= MIN_STRETCH, (low, res.message)
    check_result(kin, REPRO.as_array(), res, MIN_STRETCH)


def test_reproduction_with_a_higher_floor():
    kin = KIN["fourier9+1"]
    res = solve_ik(kin, REPRO, min_stretch=0.9)
    check_result(kin, REPRO.as_array(), res, 0.9)


def disc_targets(radius: float):
    """Poses with the position uniform in area over a disc of ``radius`` m and any angle."""
    return st.tuples(
        st.floats(0.0, 1.0), st.floats(-math.pi, math.pi), st.floats(-math.pi, math.pi)
    ).map(
        lambda u: np.array(
            [
                radius * math.sqrt(u[0]) * math.cos(u[1]),
                radius * math.sqrt(u[0]) * math.sin(u[1]),
                u[2],
            ]
        )
    )


@settings(max_examples=80)
@given(target=disc_targets(1.2 * L))
def test_disc_targets_never_give_a_shape_below_the_floor(target):
    kin = KIN["fourier9+1"]
    res = solve_ik(kin, Pose.from_array(target))
    check_result(kin, target, res, MIN_STRETCH)


@settings(max_examples=40)
@given(target=disc_targets(1.2 * L), floor=st.sampled_from([0.3, 0.8, 1.0]))
def test_disc_targets_with_other_floors(target, floor):
    kin = KIN["fourier9+1"]
    res = solve_ik(kin, Pose.from_array(target), min_stretch=floor)
    check_result(kin, target, res, floor)


@settings(max_examples=40)
@given(target=disc_targets(1.2 * L))
def test_disc_targets_with_non_constant_stretch_modes(target):
    kin = KIN["fourier7+3"]
    res = solve_ik(kin, Pose.from_array(target))
    check_result(kin, target, res, MIN_STRETCH)


def test_via_path_to_the_reproduction_stays_above_the_floor():
    kin = KIN["fourier9+1"]
    path = plan_via_points(kin, kin.modes.zeros(), [REPRO])
    for row in path.a:
        low, _ = dense_min_length(kin, row)
        assert low >= MIN_STRETCH
    for res in path.via_results:
        check_result(kin, REPRO.as_array(), res, MIN_STRETCH)


def test_a_target_that_needs_a_shorter_backbone_is_refused_at_the_floor():
    # θ = a σ and a constant stretch: θ(L) = 0 forces a = 0, so (0, 0.3 L, 0) needs l ≡ 0.3.
    kin = ModalKinematics(ModeSet.fourier(1, 1), L, N_GRID)
    target = np.array([0.0, 0.3 * L, 0.0])
    res = solve_ik(kin, Pose.from_array(target))
    assert not res.converged
    assert "min_stretch" in res.message
    assert res.min_length == pytest.approx(MIN_STRETCH, abs=1e-6)
    check_result(kin, target, res, MIN_STRETCH)
    below = solve_ik(kin, Pose.from_array(target), min_stretch=0.25)  # a lower floor allows it
    assert below.converged, below.message
    assert dense_min_length(kin, below.a)[0] == pytest.approx(0.3, abs=1e-9)


def test_a_start_below_the_floor_is_not_converged_and_never_lowered():
    kin = KIN["fourier9+1"]
    a0 = np.r_[np.linspace(0.3, -0.2, 9), -0.7]  # l ≡ 0.3
    target = fk(kin, a0)
    res = solve_ik(kin, Pose.from_array(target), a0)
    assert not res.converged and res.status == "below_min_stretch"
    assert "min_stretch" in res.message
    other = solve_ik(kin, Pose(0.2, 0.5, 0.3), a0)
    assert dense_min_length(kin, other.a)[0] >= 0.3 - SLACK
    if other.converged:
        assert dense_min_length(kin, other.a)[0] >= MIN_STRETCH


def test_sets_without_stretch_modes_ignore_the_floor():
    kin = ModalKinematics(ModeSet.paper_five(), 4.88, 100)
    target = Pose.from_array(fk(kin, [0.5, -0.3, 0.8, 0.2, -0.1]))
    ref = solve_ik(kin, target)
    for floor in (0.1, 0.99):
        res = solve_ik(kin, target, min_stretch=floor)
        np.testing.assert_array_equal(res.a, ref.a)
        assert res.converged and res.min_length == 1.0


@pytest.mark.parametrize("value", [0.0, -0.5, 1.5, float("nan"), float("inf"), "half", [0.5]])
def test_bad_min_stretch_names_the_argument(value):
    kin = KIN["fourier9+1"]
    with pytest.raises(ValueError, match="`min_stretch`"):
        solve_ik(kin, REPRO, min_stretch=value)
    with pytest.raises(ValueError, match="`min_stretch`"):
        plan_via_points(kin, kin.modes.zeros(), [REPRO], min_stretch=value)
