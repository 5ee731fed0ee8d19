"""Full shape modification (3.3.1)-(3.3.8) against independent computations.

References: a dense Maciejewski–Klein step written here with np.linalg.pinv and a dense
damped least-squares solve; finite differences of the forward kinematics; singular values
from np.linalg.svd; sensor rays by marching; clearance on a 400-segment backbone.
"""

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from planner.fsm import FSMConfig, FSMState, _fsm_step, fsm_step, push_speed, steps_to_rest
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.paper_cases import (
    Circle,
    clearance,
    fig3_case,
    fig4_case,
    local_ik,
    ray_distances,
    run_fsm_case,
)
from planner.pose import Pose

L = 1.0
SENSORS = [0.25 * L, 0.5 * L, 0.75 * L]
SIDES = np.array([1.0, 1.0, -1.0])
KIN = ModalKinematics(ModeSet.paper_five(), L, 100, SENSORS)
DENSE = ModalKinematics(ModeSet.paper_five(), L, 400)
CASE = fig3_case(L)
TARGET = CASE.target
A_IK = local_ik(KIN, TARGET, np.zeros(5))
NO_READING = np.full(3, math.inf)


def wrap(x):
    return (x + np.pi) % (2 * np.pi) - np.pi


def reference_step(kin, state, target, d, sides, cfg):
    """Dense MK step: pinv for J_e⁺, dense damped least squares for the null-space term."""
    ks = kin.evaluate(state.a)
    je = ks.end_jacobian
    rest = kin.end_pose(state.a_rest)
    e = rest - ks.end_pose
    e[2] = wrap(e[2])
    dx = cfg.end_gain * e
    jp = np.linalg.pinv(je)
    p = np.eye(je.shape[1]) - jp @ je
    act = d < cfg.safe_distance
    speed = cfg.push_gain * np.maximum(cfg.safe_distance - d, 0.0)
    if cfg.axis_only:
        jo = np.einsum("kj,kjn->kn", ks.normals, ks.point_jacobians)[act]
        o_dot = (-sides * speed)[act]
    else:
        jo = ks.point_jacobians[act].reshape(-1, je.shape[1])
        o_dot = ((-sides * speed)[:, None] * ks.normals)[act].ravel()
    big_a = jo @ p
    r = o_dot - jo @ jp @ dx
    n = je.shape[1]
    z = (
        np.linalg.solve(big_a.T @ big_a + cfg.damping**2 * np.eye(n), big_a.T @ r)
        if act.any()
        else np.zeros(n)
    )
    kz = cfg.avoid_gain * z
    if np.linalg.norm(kz) > cfg.max_offset_step:
        kz *= cfg.max_offset_step / np.linalg.norm(kz)
    offset = state.offset - cfg.spring * p @ state.offset + jp @ dx + kz
    return jp @ dx, z, offset, big_a


def run_constant(state, d, cfg, steps, target=TARGET):
    xd = target.as_array()
    errs, steps_out = [], []
    for _ in range(steps):
        s = _fsm_step(KIN, state, xd, d, SIDES, cfg)
        state = s.state
        errs.append(np.linalg.norm(s.end_error))
        steps_out.append(s)
    return state, np.array(errs), steps_out


# -- the step against a dense reference ---------------------------------------------------


@pytest.mark.parametrize("axis_only", [True, False])
def test_step_matches_dense_reference(axis_only):
    rng = np.random.default_rng(3)
    cfg = FSMConfig(axis_only=axis_only)
    for _ in range(10):
        a = rng.normal(size=5)
        state = FSMState.from_parts(a, 0.1 * rng.normal(size=5))
        target = Pose.from_array(KIN.end_pose(a) + 1e-3 * rng.normal(size=3))
        d = rng.uniform(0.0, 0.08, 3)
        d[rng.integers(3)] = math.inf
        sides = rng.choice([-1.0, 1.0], 3)
        step = fsm_step(KIN, state, target, d, sides, cfg)
        u, z, offset, big_a = reference_step(KIN, state, target, d, sides, cfg)
        scale = 1.0 + np.abs(z).max()
        np.testing.assert_allclose(step.positioning, u, atol=1e-11)
        np.testing.assert_allclose(step.avoidance, z, atol=1e-8 * scale)
        np.testing.assert_allclose(step.state.offset, offset, atol=1e-8 * scale)
        # the rest shape is positioned (target = its own end pose ± 1e-3): one IK step
        assert np.abs(step.rest_step).max() > 0.0
        if big_a.shape[0]:
            sv = np.linalg.svd(big_a, compute_uv=False)
            r = min(sv.size, 2)
            # the Gram is a Schur complement: σ² is exact to ~1e-13 absolute (‖J_o‖ ~ 1)
            np.testing.assert_allclose(step.singular_values()[:r] ** 2, sv[:r] ** 2, atol=1e-13)
            if sv[r - 1] > 1e-4:
                assert step.condition() == pytest.approx(sv[0] / sv[r - 1], rel=1e-5)


def test_more_than_three_active_rows_use_the_general_solve():
    # both sides of every sensor point active: o = 6 rows (and 12 without axis_only)
    kin = ModalKinematics(ModeSet.paper_five(), L, 100, np.repeat(SENSORS, 2))
    sides = np.tile([1.0, -1.0], 3)
    d = np.array([0.01, 0.03, 0.02, 0.04, 0.0, 0.045])
    state = FSMState.from_parts(A_IK, 0.05 * np.arange(5))
    for axis_only in (True, False):
        cfg = FSMConfig(axis_only=axis_only)
        step = fsm_step(kin, state, TARGET, d, sides, cfg)
        _, z, offset, _ = reference_step(kin, state, TARGET, d, sides, cfg)
        np.testing.assert_allclose(step.avoidance, z, atol=1e-8 * (1 + np.abs(z).max()))
        np.testing.assert_allclose(step.state.offset, offset, atol=1e-8 * (1 + np.abs(z).max()))
        assert step.gram.shape == ((6, 6) if axis_only else (12, 12))


# -- pseudo-spring, drift and return -------------------------------------------------------


def test_constant_push_end_pose_does_not_drift_over_1000_steps():
    state = FSMState.at_rest(A_IK)
    d = np.array([0.0, 0.02, 0.01])  # held constant whatever the shape does
    state, errs, _ = run_constant(state, d, FSMConfig(), 1000)
    final = TARGET.as_array() - KIN.end_pose(state.a)
    final[2] = wrap(final[2])
    assert np.linalg.norm(final) < 1e-6 * L
    assert errs[100:].max() < 1e-6 * L  # no accumulation once the offset has built up
    assert np.linalg.norm(state.offset) > 1.0  # the push did deform the shape
    np.testing.assert_array_equal(state.a_rest, A_IK)  # positioning only: rest untouched
    # with the offset step capped, the per-cycle second-order error stays below 1e-6 L
    # from the first cycle on (no drift at any time)
    _, errs_c, _ = run_constant(FSMState.at_rest(A_IK), d, FSMConfig(max_offset_step=0.02), 1000)
    assert errs_c.max() < 1e-6 * L


def test_obstacle_removed_returns_to_rest_in_documented_steps():
    assert steps_to_rest(1.0, 0.1) == 132  # as documented in planner.fsm
    cfg = FSMConfig()
    state, _, _ = run_constant(FSMState.at_rest(A_IK), np.array([0.0, 0.02, 0.01]), cfg, 300)
    d0 = float(np.linalg.norm(state.offset))
    n_doc = steps_to_rest(d0, cfg.spring)
    assert n_doc == math.ceil(math.log(1e-6 / d0) / math.log(1 - cfg.spring))
    state, _, steps = run_constant(state, NO_READING, cfg, n_doc + 20)
    norms = np.array([np.linalg.norm(s.state.a - s.state.a_rest) for s in steps])
    first = int(np.argmax(norms <= 1e-6)) + 1
    assert norms.min() <= 1e-6
    assert abs(first - n_doc) <= 3  # curvature adds/removes at most a few cycles
    assert norms[-1] / norms[-2] == pytest.approx(1 - cfg.spring, rel=1e-6)  # geometric tail
    np.testing.assert_array_equal(state.a_rest, A_IK)  # back on the original shape
    np.testing.assert_allclose(state.a, A_IK, atol=1e-6)


def test_constant_push_with_larger_gain_still_settles_with_small_push():
    # a reading near the safety distance: small push, fast spring
    cfg = FSMConfig(push_gain=0.5)
    _, errs, steps = run_constant(
        FSMState.at_rest(A_IK), np.array([0.04, math.inf, 0.045]), cfg, 400
    )
    assert errs[-50:].max() < 1e-9
    assert np.linalg.norm(steps[-1].delta_a) < 1e-8


def test_nothing_in_range_leaves_the_shape_untouched():
    kin0 = ModalKinematics(ModeSet.paper_five(), L, 100, [])  # no obstacle points at all
    cfg = FSMConfig()
    rng = np.random.default_rng(5)
    state = FSMState.from_parts(A_IK + 0.01 * rng.normal(size=5), 0.1 * rng.normal(size=5))
    none = fsm_step(KIN, state, TARGET, NO_READING, SIDES, cfg)
    without = fsm_step(kin0, state, TARGET, [], [], cfg)  # other grid weights: rounding only
    np.testing.assert_allclose(none.state.a, without.state.a, rtol=0, atol=1e-13)
    for d in (np.array([0.05, 0.2, math.inf]), np.array([cfg.safe_distance] * 3)):
        for sides in (SIDES, -SIDES):
            step = fsm_step(KIN, state, TARGET, d, sides, cfg)  # in range, beyond d_s
            np.testing.assert_array_equal(step.state.a, none.state.a)
            np.testing.assert_array_equal(step.avoidance, np.zeros(5))
            assert not step.active.any()
            assert step.gram.shape == (0, 0)  # the documented empty Gram, no reshape error
            assert step.singular_values().shape == (0,)
    # at rest on a positioned shape: exactly nothing moves
    rested = _fsm_step(KIN, FSMState.at_rest(A_IK), TARGET.as_array(), NO_READING, SIDES, cfg)
    step = _fsm_step(KIN, rested.state, TARGET.as_array(), NO_READING, SIDES, cfg)
    assert step.state.rest_pose is not None
    np.testing.assert_array_equal(step.state.a, rested.state.a)
    np.testing.assert_allclose(step.state.a, A_IK, atol=1e-15)
    np.testing.assert_array_equal(step.state.offset, np.zeros(5))


# -- null space ------------------------------------------------------------------------


@given(
    a=arrays(np.float64, 5, elements=st.floats(-2.0, 2.0)),
    d=arrays(np.float64, 3, elements=st.floats(0.0, 0.049)),
    sides=arrays(np.float64, 3, elements=st.sampled_from([-1.0, 1.0])),
)
def test_null_space_step_changes_end_pose_only_to_second_order(a, d, sides):
    a = a + np.array([0.0, 0.0, 0.7, 0.0, 0.0])  # keep away from the straight shape
    ks = KIN.evaluate(a)
    target = Pose.from_array(ks.end_pose)
    state = FSMState(a.copy(), np.zeros(5), a.copy(), ks.end_pose.copy())
    step = fsm_step(KIN, state, target, d, sides, FSMConfig(max_offset_step=math.inf))
    if step.singular:
        return
    z = step.avoidance
    nz = np.linalg.norm(z)
    if nz < 1e-12:
        return
    dirn = z / nz
    # first order: in the null space, to rounding ε |y| ‖J_o‖ cond(J_e J_eᵀ) with
    # |y| ≤ |r| / μ² = 400: ≲ 1e-13 cond, i.e. 4e-10 at a typical cond of 4e3 (the bound
    # is taken at this example's own cond: near-singular shapes round more)
    je = ks.end_jacobian
    cond = np.linalg.cond(je @ je.T)
    assert np.abs(je @ z).max() < max(1e-9, 2.5e-13 * cond) * L
    assert np.abs(ks.end_jacobian @ dirn).max() < 1e-6

    def moved(eps):
        e = KIN.end_pose(a + eps * dirn) - ks.end_pose
        e[2] = wrap(e[2])
        return np.linalg.norm(e)

    e1, e2 = moved(1e-2), moved(5e-3)
    assert e1 < 1e-2 * 1e-2 * 10.0  # O(ε²) with a modest constant (|∂²x/∂a²| ≲ L)
    if e1 > 1e-12:
        assert 0.2 < e2 / e1 < 0.3  # halving ε quarters the change: second order


# -- paper figures -------------------------------------------------------------------


@pytest.mark.parametrize("make", [fig3_case, fig4_case])
def test_paper_cases_clear_every_obstacle_with_end_pose_held(make):
    case = make()
    run = run_fsm_case(case)
    dense = ModalKinematics(case.modes, case.length, 400)
    assert clearance(dense.backbone(run.a_original).points, case.obstacles) <= 0.0
    assert clearance(dense.backbone(run.a_modified).points, case.obstacles) > 0.0
    for ob in case.obstacles:  # the original touches each circle, the modified clears each
        assert clearance(dense.backbone(run.a_original).points, [ob]) <= 0.0
        assert clearance(dense.backbone(run.a_modified).points, [ob]) > 0.0
    assert np.abs(run.end_error).max() < 1e-9 * case.length
    assert run.steps < 3000  # reached steady state


def test_fig4_moves_exactly_one_obstacle():
    moved = [a != b for a, b in zip(fig3_case().obstacles, fig4_case().obstacles, strict=True)]
    assert sum(moved) == 1


def test_paper_case_scales_with_length():
    big = fig3_case(4.88)
    run = run_fsm_case(big)
    dense = ModalKinematics(big.modes, big.length, 400)
    assert clearance(dense.backbone(run.a_modified).points, big.obstacles) > 0.0
    assert clearance(dense.backbone(run.a_original).points, big.obstacles) <= 0.0
    np.testing.assert_allclose(run.a_original, A_IK, atol=1e-9)  # shape is scale-free


def test_figures_are_written(tmp_path: Path):
    from console.figures.fsm_figures import write_fsm_figures

    paths = write_fsm_figures(tmp_path)
    assert [p.name for p in paths] == ["fig3_fsm.png", "fig4_fsm.png"]
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- diagnostics ---------------------------------------------------------------------


def test_achieved_motion_matches_finite_difference_of_kinematics():
    cfg = FSMConfig(push_gain=0.01, max_offset_step=1e-3)
    state = FSMState.from_parts(A_IK, np.array([0.0, 0.0, 0.0, 0.3, -0.2]))
    d = np.array([0.01, 0.03, 0.0])
    step = fsm_step(KIN, state, TARGET, d, SIDES, cfg)
    fd = KIN.evaluate(step.state.a).points - KIN.evaluate(state.a).points
    da = np.linalg.norm(step.delta_a)
    assert da > 1e-5
    np.testing.assert_allclose(step.achieved, fd, atol=10 * da**2)
    # commanded: along −side·n with the documented magnitude
    speed = cfg.push_gain * np.maximum(cfg.safe_distance - d, 0)
    np.testing.assert_allclose(
        step.commanded, (-SIDES * speed)[:, None] * KIN.evaluate(state.a).normals
    )
    np.testing.assert_allclose(push_speed(d, cfg), speed)
    # residual: commanded minus what the MK step moves, along the axis (dense reference)
    ks = KIN.evaluate(state.a)
    moved = np.einsum("kj,kjn,n->k", ks.normals, ks.point_jacobians, step.delta_mk)
    along = np.einsum("kj,kj->k", ks.normals, step.commanded) - moved
    np.testing.assert_allclose(step.residual, along[:, None] * ks.normals, atol=1e-14)
    np.testing.assert_allclose(step.end_error[:2], TARGET.as_array()[:2] - ks.end_pose[:2])
    assert step.active.tolist() == [True, True, True]


def test_straight_arm_avoids_in_the_null_space_of_the_rows_it_has():
    # θ(0) = 0 modes at a = 0: the straight inextensible arm, whose end cannot move axially
    # (the y row of J_e is exactly zero). Avoidance goes on in the null space of the x and
    # θ rows; the reference is the dense step with pinv, which drops the zero row.
    kin = ModalKinematics(ModeSet.fourier(5), L, 100, SENSORS)
    state = FSMState.at_rest(np.zeros(5))
    target = Pose(0.0, L, 0.0)
    d = np.array([math.inf, 0.01, math.inf])
    cfg = FSMConfig()
    step = fsm_step(kin, state, target, d, SIDES, cfg)
    assert step.singular
    _, z, offset, _ = reference_step(kin, state, target, d, SIDES, cfg)
    assert np.linalg.norm(z) > 1e-2
    sv = np.linalg.svd(kin.evaluate(state.a).end_jacobian, compute_uv=False)
    assert sv[2] < 1e-12 < sv[1]  # rank two
    tol = 10 * cfg.singular_damping**2 / sv[1] ** 2 * np.linalg.norm(z)  # O(λ²/σ²)
    np.testing.assert_allclose(step.avoidance, z, atol=tol)
    np.testing.assert_allclose(step.state.offset, offset, atol=tol)
    je = kin.evaluate(state.a).end_jacobian
    assert np.abs(je @ step.avoidance).max() < tol  # x, θ of the end held to first order
    moved = step.normals[1] @ step.point_jacobians[1] @ step.avoidance
    assert moved * -SIDES[1] > 0.0  # the point moves away from what its sensor sees
    # off the straight shape the regular branch resumes
    assert not fsm_step(kin, step.state, target, NO_READING, SIDES, cfg).singular


def test_a_stretch_mode_lets_the_straight_arm_avoid_with_the_end_held():
    kin = ModalKinematics(ModeSet.fourier(5, 1), L, 100, SENSORS)
    state = FSMState.at_rest(np.zeros(6))
    xd = np.array([0.0, L, 0.0])
    d = np.array([math.inf, 0.01, math.inf])
    cfg = FSMConfig()
    errs = []
    for _ in range(300):
        step = _fsm_step(kin, state, xd, d, SIDES, cfg)
        assert not step.singular
        state = step.state
        errs.append(np.abs(step.end_error).max())
    mid = kin.evaluate(state.a).points[1]
    assert mid[0] * -SIDES[1] > 0.01  # bent away from the obstacle by over 1 cm
    assert max(errs[50:]) < 1e-6 * L  # and the end pose held


def test_end_damping_damps_positioning_only():
    state = FSMState.from_parts(A_IK, np.zeros(5))
    target = Pose.from_array(TARGET.as_array() + np.array([0.01, -0.01, 0.02]))
    lam = 0.05
    step = fsm_step(KIN, state, target, NO_READING, SIDES, FSMConfig(end_damping=lam))
    je = KIN.evaluate(A_IK).end_jacobian
    e = target.as_array() - KIN.end_pose(A_IK)
    np.testing.assert_allclose(
        step.rest_step, je.T @ np.linalg.solve(je @ je.T + lam**2 * np.eye(3), e), atol=1e-12
    )


# -- simulated sensor --------------------------------------------------------------


def test_ray_distances_against_marching():
    circles = [Circle(0.0, 1.0, 0.3), Circle(1.0, 0.0, 0.2)]
    origins = np.array([[0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.1, 1.0], [0.1, 1.0], [3.0, 3.0]])
    dirs = np.array([[0, 1.0], [1.0, 0], [-1.0, 0], [1.0, 0], [-1.0, 0], [1.0, 0]])
    got = ray_distances(origins, dirs, circles, max_range=2.0)
    t = np.linspace(0, 2.0, 200001)
    for p, v, g in zip(origins, dirs, got, strict=True):
        pts = p + t[:, None] * v
        inside = np.zeros(t.size, bool)
        for c in circles:
            start_inside = np.hypot(*(p - c.center)) < c.radius
            hit = np.hypot(*(pts - c.center).T) <= c.radius
            if start_inside:  # contact only when looking towards the centre
                hit = np.full(t.size, bool(np.dot(v, c.center - p) > 0))
            inside |= hit
        want = t[np.argmax(inside)] if inside.any() else math.inf
        if math.isinf(want):
            assert math.isinf(g)
        else:
            assert g == pytest.approx(want, abs=2e-5)
    assert got[0] == pytest.approx(0.7) and got[1] == pytest.approx(0.8)
    assert math.isinf(got[3]) and got[4] == 0.0 and math.isinf(got[5])  # inside: facing centre


# -- bad input ------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"distances": [0.1, 0.2]}, "distances"),
        ({"distances": [0.1, math.nan, 0.2]}, "distances"),
        ({"distances": [0.1, -0.01, 0.2]}, "distances"),
        ({"distances": "abc"}, "distances"),
        ({"sides": [1, 0, 1]}, "sides"),
        ({"sides": [1, 1]}, "sides"),
        ({"state": FSMState.at_rest(np.zeros(4))}, "state.a_rest"),
        ({"state": FSMState(np.zeros(5), np.full(5, np.nan), np.zeros(5))}, "state.offset"),
        ({"state": np.zeros(5)}, "state"),
        ({"target": (0.0, 1.0, 0.0)}, "target"),
        ({"kin": "kin"}, "kin"),
        ({"config": {}}, "config"),
    ],
)
def test_bad_input_names_the_argument(kwargs, name):
    args = {
        "kin": KIN,
        "state": FSMState.at_rest(A_IK),
        "target": TARGET,
        "distances": NO_READING,
        "sides": SIDES,
        "config": FSMConfig(),
    }
    args.update(kwargs)
    with pytest.raises(ValueError, match=f"`{name}`"):
        fsm_step(**args)


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("end_gain", 0.0),
        ("end_gain", 1.5),
        ("spring", 0.0),
        ("spring", 2.0),
        ("damping", 0.0),
        ("push_gain", -1.0),
        ("safe_distance", math.nan),
        ("end_damping", -0.1),
        ("max_offset_step", 0.0),
        ("max_offset_step", math.nan),
        ("axis_only", 1),
    ],
)
def test_bad_config_names_the_field(field, value):
    with pytest.raises(ValueError, match=f"`{field}`"):
        FSMConfig(**{field: value})


def test_bad_helpers():
    with pytest.raises(ValueError, match="`spring`"):
        steps_to_rest(1.0, 0.0)
    with pytest.raises(ValueError, match="`a`"):
        FSMState.at_rest([])
    with pytest.raises(ValueError, match="`origins`"):
        ray_distances([[0.0, math.nan]], [[1.0, 0.0]], [Circle(0, 1, 0.1)], 1.0)
    with pytest.raises(ValueError, match="`radius`"):
        Circle(0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="`target`"):
        local_ik(KIN, Pose(5.0, 5.0, 0.0), np.zeros(5), max_iter=20)
