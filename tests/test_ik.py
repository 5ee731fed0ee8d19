"""Resolved-rate modal inverse kinematics (2.6)-(2.8) and via-point paths.

Reference values never come from planner.ik: targets are end poses integrated by
Backbone.from_modes (the trapezoid FK of (2.3)-(2.4)), solutions are checked by the same
independent FK, the end-pose Jacobian against ModalKinematics.evaluate, the closed-form
3 x 3 solve against numpy's dense solve, and unreachable targets against geometry
(|x_ee| ≤ L for an inextensible backbone; θ(L) ≡ 0 for the two-mode set).
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.backbone import Backbone
from planner.ik import IKResult, ViaPath, _end_model, _solve_spd3, plan_via_points, solve_ik
from planner.kinematics import ModalKinematics
from planner.modes import ModalShape, ModeSet
from planner.pose import Pose, wrap_angle

L = 4.88
N_GRID = 100
TOL = 1e-9
SLACK = 1e-12  # rounding between the solver's accumulated angles and a fresh FK

KIN = {
    "paper_five": ModalKinematics(ModeSet.paper_five(), L, N_GRID),
    "fourier7": ModalKinematics(ModeSet.fourier(7), L, N_GRID),
    "fourier4+2": ModalKinematics(ModeSet.fourier(4, 2), L, N_GRID),
    "two_mode": ModalKinematics(ModeSet.two_mode(), L, N_GRID),
}


def fk(kin: ModalKinematics, a) -> np.ndarray:
    """Independent end pose (x, y, θ(L)) via Backbone.from_modes."""
    return Backbone.from_modes(ModalShape(kin.modes, np.asarray(a)), kin.length, kin.n).end_pose


def fk_array(kin, a) -> np.ndarray:
    return fk(kin, a).as_array()


def pose_gap(p, q) -> tuple[float, float]:
    """(position distance m, wrapped angle distance rad) between two (3,) poses."""
    d = np.asarray(q) - np.asarray(p)
    return math.hypot(d[0], d[1]), abs(float(wrap_angle(d[2])))


def factors(size: int, amplitude: float):
    return st.lists(
        st.floats(-amplitude, amplitude, allow_nan=False), min_size=size, max_size=size
    ).map(np.array)


def modal_targets(name: str, amplitude: float, stretch_amplitude: float = 0.0):
    kin = KIN[name]
    nt, nl = kin.modes.n_theta, kin.modes.n_stretch
    return st.tuples(factors(nt, amplitude), factors(nl, stretch_amplitude)).map(
        lambda ab: np.concatenate(ab)
    )


# -- the pieces the solver is built from ----------------------------------------------------


@pytest.mark.parametrize("name", ["paper_five", "fourier7", "fourier4+2"])
def test_end_model_matches_modal_kinematics(name):
    kin = KIN[name]
    rng = np.random.default_rng(3)
    model = _end_model(kin)
    ell = 0.7
    for _ in range(5):
        a = (
            rng.uniform(-1.0, 1.0, kin.size)
            * np.r_[np.ones(kin.modes.n_theta), 0.2 * np.ones(kin.modes.n_stretch)]
        )
        ref = kin.evaluate(a)
        x, y, th, jac = model.evaluate(a, model.angles(a), model.buffer(ell))
        np.testing.assert_allclose([x, y, th], ref.end_pose, rtol=0, atol=1e-13)
        np.testing.assert_allclose([x, y, th], fk_array(kin, a), rtol=0, atol=1e-13)
        # J̃ = diag(1, −1, ℓ_θ) J_e (2.7)
        np.testing.assert_allclose(
            jac, ref.end_jacobian * np.array([1.0, -1.0, ell])[:, None], rtol=0, atol=1e-13
        )


def test_closed_form_spd_solve_matches_dense_solve():
    rng = np.random.default_rng(0)
    for _ in range(200):
        m = rng.normal(size=(3, rng.integers(1, 8)))
        a = m @ m.T + rng.uniform(1e-8, 1.0) * np.eye(3)
        b = rng.normal(size=3)
        y = _solve_spd3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2], *b)
        np.testing.assert_allclose(y, np.linalg.solve(a, b), rtol=1e-7, atol=1e-12)


@pytest.mark.parametrize(
    "matrix",
    [np.diag([1.0, 1.0, -1.0]), np.diag([0.0, 1.0, 1.0]), np.ones((3, 3)), np.full((3, 3), np.nan)],
)
def test_closed_form_spd_solve_rejects_non_positive_definite(matrix):
    a = matrix
    assert _solve_spd3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2], 1.0, 1.0, 1.0) is None


# -- reachable targets ----------------------------------------------------------------------


def check_reached(kin, target, res):
    assert isinstance(res, IKResult)
    assert res.converged, res.message
    assert res.position_error <= TOL and res.angle_error <= TOL
    achieved = fk_array(kin, res.a)  # independent FK of the returned factors
    pos, ang = pose_gap(achieved, target)
    assert pos <= TOL + SLACK and ang <= TOL + SLACK
    np.testing.assert_allclose(res.residual[:2], target[:2] - achieved[:2], rtol=0, atol=SLACK)
    np.testing.assert_allclose(res.end_pose, achieved, rtol=0, atol=SLACK)


@given(a=modal_targets("paper_five", 1.5))
def test_reaches_random_targets_paper_five(a):
    kin = KIN["paper_five"]
    target = fk(kin, a)
    check_reached(kin, target.as_array(), solve_ik(kin, target))


@given(a=modal_targets("fourier7", 1.5))
def test_reaches_random_targets_fourier7(a):
    kin = KIN["fourier7"]
    target = fk(kin, a)
    check_reached(kin, target.as_array(), solve_ik(kin, target))


@settings(max_examples=30)
@given(a=modal_targets("fourier4+2", 1.0, 0.2))
def test_reaches_random_targets_with_stretch_modes(a):
    kin = KIN["fourier4+2"]
    target = fk(kin, a)
    check_reached(kin, target.as_array(), solve_ik(kin, target))


@settings(max_examples=30)
@given(a=modal_targets("paper_five", 1.5), start=modal_targets("paper_five", 1.0))
def test_reaches_targets_from_a_bent_start(a, start):
    kin = KIN["paper_five"]
    target = fk(kin, a)
    check_reached(kin, target.as_array(), solve_ik(kin, target, start))


@pytest.mark.parametrize("name", ["paper_five", "fourier7", "two_mode"])
@pytest.mark.parametrize("y", [L - 1e-3, 0.9 * L, 0.5 * L])
def test_straight_ahead_nearer_than_l_escapes_the_straight_singularity(name, y):
    # Regression: on the straight backbone ∂y/∂a = 0, so J̃ᵀẽ = 0 and no damped step moves;
    # the solver used to stall at a = 0 with the whole gap as residual.
    kin = KIN[name]
    res = solve_ik(kin, Pose(0.0, y, 0.0))
    check_reached(kin, np.array([0.0, y, 0.0]), res)
    assert np.any(res.a != 0.0)


def test_target_angle_is_compared_wrapped():
    kin = KIN["paper_five"]
    a = np.array([0.4, -0.3, 1.2, 0.2, -0.5])
    t = fk_array(kin, a)
    shifted = Pose(t[0], t[1], t[2] + 2.0 * math.pi)
    res = solve_ik(kin, shifted)
    check_reached(kin, t, res)
    assert abs(res.residual[2]) <= TOL


def test_already_at_target_takes_no_step():
    kin = KIN["paper_five"]
    a = np.array([0.4, -0.3, 1.2, 0.2, -0.5])
    res = solve_ik(kin, fk(kin, a), a)
    assert res.converged and res.iterations == 0
    np.testing.assert_array_equal(res.a, a)


def test_result_is_read_only():
    kin = KIN["paper_five"]
    res = solve_ik(kin, fk(kin, [0.1, 0.2, 0.3, 0.0, 0.0]))
    for arr in (res.a, res.residual, res.end_pose):
        with pytest.raises(ValueError):
            arr[0] = 1.0


# -- unreachable targets --------------------------------------------------------------------


def check_clean_failure(kin, target, res):
    assert isinstance(res, IKResult)
    assert res.converged is False
    assert res.message.startswith("not converged")
    for arr in (res.a, res.residual, res.end_pose):
        assert np.all(np.isfinite(arr))
    assert math.isfinite(res.position_error) and math.isfinite(res.angle_error)
    achieved = fk_array(kin, res.a)
    np.testing.assert_allclose(res.end_pose, achieved, rtol=0, atol=1e-12)
    pos, ang = pose_gap(achieved, target)
    assert res.position_error == pytest.approx(pos, abs=1e-12)
    assert res.angle_error == pytest.approx(ang, abs=1e-12)
    assert res.position_error > TOL or res.angle_error > TOL


@settings(max_examples=40)
@given(
    distance=st.floats(1.02 * L, 3.0 * L),
    direction=st.floats(-math.pi, math.pi),
    angle=st.floats(-math.pi, math.pi),
    name=st.sampled_from(["paper_five", "fourier7"]),
)
def test_beyond_the_length_reports_non_convergence(distance, direction, angle, name):
    kin = KIN[name]
    target = np.array([distance * math.sin(direction), distance * math.cos(direction), angle])
    res = solve_ik(kin, target)
    check_clean_failure(kin, target, res)
    # An inextensible backbone of length L keeps its end within L of the base.
    assert res.position_error >= distance - L - 1e-9
    assert "beyond the length" in res.message


def test_straight_ahead_beyond_reach_stalls_at_straight():
    kin = KIN["paper_five"]
    res = solve_ik(kin, Pose(0.0, 1.5 * L, 0.0))
    check_clean_failure(kin, np.array([0.0, 1.5 * L, 0.0]), res)
    assert res.position_error == pytest.approx(0.5 * L, abs=1e-9)
    assert "stalled" in res.message


@settings(max_examples=25)
@given(a=modal_targets("two_mode", 0.8), angle=st.floats(0.05, 3.0), sign=st.sampled_from([-1, 1]))
def test_two_mode_cannot_turn_the_end(a, angle, sign):
    # Φ1(1) = sin 2π = 0 and Φ2(1) = 1 − cos 2π = 0: θ(L) ≡ 0 for the two-mode set.
    kin = KIN["two_mode"]
    xy = fk_array(kin, a)[:2]
    target = np.array([xy[0], xy[1], sign * angle])
    res = solve_ik(kin, target)
    check_clean_failure(kin, target, res)
    assert res.angle_error >= angle - 1e-9


@settings(max_examples=25)
@given(a=modal_targets("two_mode", 0.8))
def test_two_mode_reaches_its_own_positions(a):
    kin = KIN["two_mode"]
    target = fk(kin, a)
    check_reached(kin, target.as_array(), solve_ik(kin, target))


@pytest.mark.parametrize(
    "target", [(0.0, 0.0, 0.0), (0.0, -0.5 * L, math.pi), (1e6, -1e6, 3.0), (L, 0.0, -math.pi)]
)
def test_awkward_targets_never_give_nan(target):
    kin = KIN["fourier7"]
    res = solve_ik(kin, target, max_iterations=30)
    for arr in (res.a, res.residual, res.end_pose):
        assert np.all(np.isfinite(arr))
    assert res.converged == (res.position_error <= TOL and res.angle_error <= TOL)


def test_iteration_cap_is_reported():
    kin = KIN["paper_five"]
    target = fk(kin, [0.5, -0.4, 1.3, 0.3, 0.2])
    res = solve_ik(kin, target, max_iterations=1)
    assert not res.converged and res.iterations == 1
    assert "max_iterations" in res.message


# -- via-point paths ------------------------------------------------------------------------


STEP = 0.05  # m
STEP_ANGLE = 0.04  # rad


def check_path(kin, a0, via, path, step_length, step_angle):
    assert isinstance(path, ViaPath)
    assert path.complete and path.failed_via is None, path.message
    assert path.a.shape == (path.end_poses.shape[0], kin.size)
    np.testing.assert_array_equal(path.a[0], a0)
    assert path.step_converged.all()
    # Every recorded pose is the FK of its participation vector.
    for a, p in zip(path.a, path.end_poses, strict=True):
        np.testing.assert_allclose(p, fk_array(kin, a), rtol=0, atol=1e-12)
    d = np.diff(path.end_poses, axis=0)
    assert np.hypot(d[:, 0], d[:, 1]).max() <= step_length + 2 * TOL + SLACK
    assert np.abs(wrap_angle(d[:, 2])).max() <= step_angle + 2 * TOL + SLACK
    assert path.via_converged.all()
    assert np.all(np.diff(path.via_steps) > 0) and path.via_steps[-1] == len(path.a) - 1
    for j, v in enumerate(via):
        pos, ang = pose_gap(fk_array(kin, path.a[path.via_steps[j]]), v.as_array())
        assert pos <= TOL + SLACK and ang <= TOL + SLACK
        assert path.via_results[j].converged


@settings(max_examples=15)
@given(
    steps=st.lists(modal_targets("paper_five", 0.6), min_size=1, max_size=3),
    name=st.sampled_from(["paper_five", "fourier7"]),
)
def test_via_path_moves_in_bounded_steps_and_reaches_each_via(steps, name):
    kin = KIN[name]
    a0 = kin.modes.zeros()
    # Via points: end poses of a random walk of paper_five shapes (reachable by both sets).
    walk = np.cumsum(np.array(steps), axis=0)
    via = [fk(KIN["paper_five"], a) for a in walk]
    path = plan_via_points(kin, a0, via, step_length=STEP, step_angle=STEP_ANGLE)
    check_path(kin, a0, via, path, STEP, STEP_ANGLE)


def test_via_path_from_a_bent_start_with_defaults():
    kin = KIN["paper_five"]
    a0 = np.array([0.3, -0.2, 0.8, 0.1, 0.0])
    via = [fk(kin, [0.6, 0.1, 1.4, -0.3, 0.4]), fk(kin, [-0.2, 0.5, 0.2, 0.6, -0.5])]
    path = plan_via_points(kin, a0, via)
    check_path(kin, a0, via, path, L / 50, 0.05)


def test_unreachable_middle_via_point_stops_the_path():
    kin = KIN["paper_five"]
    a0 = kin.modes.zeros()
    v0 = fk(kin, [0.3, -0.2, 0.8, 0.1, 0.0])
    v2 = fk(kin, [0.6, 0.1, 1.4, -0.3, 0.4])
    far = Pose(0.5, 1.6 * L, 0.0)
    path = plan_via_points(kin, a0, [v0, far, v2], step_length=0.1)
    assert path.failed_via == 1 and not path.complete
    assert "via point 1" in path.message
    np.testing.assert_array_equal(path.via_converged, [True, False, False])
    assert path.via_steps[0] > 0 and path.via_steps[1] == -1 and path.via_steps[2] == -1
    assert len(path.via_results) == 2 and not path.via_results[1].converged
    assert np.all(np.isfinite(path.a)) and np.all(np.isfinite(path.end_poses))
    pos, ang = pose_gap(fk_array(kin, path.a[path.via_steps[0]]), v0.as_array())
    assert pos <= TOL + SLACK and ang <= TOL + SLACK
    # Every pose stays within L of the base, so at least |far| − L from the far point.
    far_gap = np.hypot(*(path.end_poses[:, :2] - [far.x, far.y]).T)
    assert far_gap.min() >= math.hypot(far.x, far.y) - L - 1e-9


# -- bad inputs -----------------------------------------------------------------------------


GOOD_TARGET = Pose(1.0, 4.0, 0.3)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kin": "not kinematics"}, "kin"),
        ({"kin": ModeSet.paper_five()}, "kin"),
        ({"target": np.array([1.0, np.nan, 0.0])}, "target"),
        ({"target": np.array([1.0, np.inf, 0.0])}, "target"),
        ({"target": [1.0, 2.0]}, "target"),
        ({"target": "pose"}, "target"),
        ({"target": None}, "target"),
        ({"a0": np.zeros(4)}, "a0"),
        ({"a0": np.zeros((5, 1))}, "a0"),
        ({"a0": [0.0, 0.0, np.nan, 0.0, 0.0]}, "a0"),
        ({"a0": "zeros"}, "a0"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"tolerance": -1e-9}, "tolerance"),
        ({"tolerance": float("nan")}, "tolerance"),
        ({"tolerance": "small"}, "tolerance"),
        ({"angle_tolerance": 0.0}, "angle_tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"max_iterations": 2.5}, "max_iterations"),
        ({"max_iterations": True}, "max_iterations"),
        ({"damping": -0.1}, "damping"),
        ({"damping": [0.1]}, "damping"),
        ({"min_damping": 1.0, "damping": 0.1}, "min_damping"),
        ({"max_damping": 0.01, "damping": 0.1}, "max_damping"),
        ({"damping_increase": 1.0}, "damping_increase"),
        ({"damping_decrease": 1.5}, "damping_decrease"),
        ({"max_step": float("inf")}, "max_step"),
        ({"max_angle_step": 0.0}, "max_angle_step"),
        ({"max_stretch_step": -1.0}, "max_stretch_step"),
        ({"angle_scale": 0.0}, "angle_scale"),
    ],
)
def test_solve_ik_bad_input_names_the_argument(kwargs, name):
    args = {"kin": KIN["paper_five"], "target": GOOD_TARGET, **kwargs}
    kin, target = args.pop("kin"), args.pop("target")
    with pytest.raises(ValueError, match=f"`{name}`"):
        solve_ik(kin, target, **args)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"kin": object()}, "kin"),
        ({"a0": np.zeros(3)}, "a0"),
        ({"via": []}, "via"),
        ({"via": GOOD_TARGET}, "via"),
        ({"via": 3.0}, "via"),
        ({"via": [GOOD_TARGET, "next"]}, r"via\[1\]"),
        ({"via": [GOOD_TARGET, [0.0, np.nan, 0.0]]}, r"via\[1\]"),
        ({"step_length": 0.0}, "step_length"),
        ({"step_angle": -0.1}, "step_angle"),
        ({"step_iterations": 0}, "step_iterations"),
        ({"tolerance": 0.0}, "tolerance"),
        ({"max_iterations": 0}, "max_iterations"),
    ],
)
def test_plan_via_points_bad_input_names_the_argument(kwargs, name):
    args = {"kin": KIN["paper_five"], "a0": np.zeros(5), "via": [GOOD_TARGET], **kwargs}
    kin, a0, via = args.pop("kin"), args.pop("a0"), args.pop("via")
    with pytest.raises(ValueError, match=f"`{name}`"):
        plan_via_points(kin, a0, via, **args)
