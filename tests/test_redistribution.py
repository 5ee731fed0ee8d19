"""Stroke-limit redistribution in the FSM's null space (planner.redistribution).

References: the cost by hand; central differences of the fitting with a larger step; the
null space of E from np.linalg.svd.
"""

import math

import numpy as np
import pytest

from planner.fitting import fit_backbone
from planner.fsm import FSMConfig, FSMState, fsm_step
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec
from planner.modes import ModeSet
from planner.pose import Pose
from planner.redistribution import (
    null_space_descent,
    project_out,
    signed_demand,
    stroke_cost,
    stroke_cost_gradient,
)

SPEC = VGTSpec.paper()
L = SPEC.length
KIN = ModalKinematics(ModeSet.fourier(9, 1), L, 100, [L / 4, L / 2, 3 * L / 4])
SIDES = np.array([1.0, 1.0, -1.0])
BENT = np.array([0.0, 0.25, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])  # peak usage 0.255


def test_cost_counts_only_the_excess_over_start():
    demand = np.array([[0.1, 0.5, 0.9], [1.2, 0.0, 0.3]])
    assert stroke_cost(demand, 0.3) == pytest.approx(0.2**2 + 0.6**2 + 0.9**2)
    assert stroke_cost(demand, 0.95) == pytest.approx(0.25**2)


def test_no_leg_above_start_costs_nothing_and_has_zero_gradient():
    h, g = stroke_cost_gradient(KIN, BENT, SPEC, 0.3)
    assert h == 0.0 and not g.any()


def test_gradient_against_central_differences():
    def cost(a):
        u = np.abs(signed_demand(fit_backbone(KIN.backbone(a), SPEC)))
        return float(np.sum(np.maximum(u - 0.1, 0.0) ** 2))

    h, g = stroke_cost_gradient(KIN, BENT, SPEC, 0.1)
    assert h == pytest.approx(cost(BENT), rel=1e-12)
    eps = 1e-4
    ref = np.array(
        [(cost(BENT + eps * e) - cost(BENT - eps * e)) / (2 * eps) for e in np.eye(KIN.size)]
    )
    np.testing.assert_allclose(g, ref, rtol=1e-3, atol=1e-4 * np.abs(ref).max())


def test_extra_shifts_the_usage_the_cost_sees():
    fit = fit_backbone(KIN.backbone(BENT), SPEC)
    extra = np.zeros((SPEC.n_bays, 3))
    extra[4, 0] = 0.5
    h, _ = stroke_cost_gradient(KIN, BENT, SPEC, 0.3, extra=extra)
    assert h == pytest.approx(stroke_cost(np.abs(signed_demand(fit) + extra), 0.3))
    assert h > 0.0


def test_projection_matches_the_svd_null_space_when_undamped():
    rng = np.random.default_rng(1)
    e = rng.normal(size=(5, 10))
    g = rng.normal(size=10)
    _, _, vt = np.linalg.svd(e)
    null = vt[5:]
    np.testing.assert_allclose(project_out(e, g, 0.0), null.T @ (null @ g), atol=1e-12)


def test_descent_holds_end_and_obstacle_points_to_first_order_and_lowers_the_cost():
    state = FSMState.at_rest(BENT)
    target = Pose.from_array(KIN.end_pose(BENT))
    cfg = FSMConfig(damping=1e-6)
    step = fsm_step(KIN, state, target, [math.inf, 0.02, math.inf], SIDES, cfg)
    h0, g = stroke_cost_gradient(KIN, step.state.a, SPEC, 0.1)
    new = null_space_descent(step, g, 0.005)
    delta = new.offset - step.state.offset
    assert np.linalg.norm(delta) > 1e-3
    e = step.stacked_jacobian  # end rows and the one active obstacle row
    assert e.shape[0] == 4
    assert np.abs(e @ delta).max() < 1e-9 * np.linalg.norm(delta)
    np.testing.assert_array_equal(new.a, new.a_rest + new.offset)
    np.testing.assert_array_equal(new.a_rest, step.state.a_rest)
    h1, _ = stroke_cost_gradient(KIN, new.a, SPEC, 0.1)
    assert h1 < h0
    moved = KIN.end_pose(new.a) - KIN.end_pose(step.state.a)
    assert np.abs(moved).max() < 10 * L * np.linalg.norm(delta) ** 2  # second order only


def test_descent_step_is_capped():
    state = FSMState.at_rest(BENT)
    step = fsm_step(KIN, state, Pose.from_array(KIN.end_pose(BENT)), [math.inf] * 3, SIDES)
    _, g = stroke_cost_gradient(KIN, BENT, SPEC, 0.1)
    new = null_space_descent(step, g, 10.0, max_step=1e-3)
    assert np.linalg.norm(new.offset - step.state.offset) == pytest.approx(1e-3)


def test_descent_on_the_singular_straight_arm_stays_finite():
    kin = ModalKinematics(ModeSet.fourier(5), L, 100, [L / 2])
    step = fsm_step(kin, FSMState.at_rest(np.zeros(5)), Pose(0.0, L, 0.0), [0.01], [1.0])
    assert step.singular
    new = null_space_descent(step, np.ones(5), 0.01)
    assert np.all(np.isfinite(new.a))


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: stroke_cost([[np.nan]], 0.2), "demand"),
        (lambda: stroke_cost([[0.5]], 1.0), "start"),
        (lambda: stroke_cost_gradient(KIN, np.zeros(3), SPEC, 0.2), "a"),
        (lambda: stroke_cost_gradient(KIN, BENT, "spec", 0.2), "spec"),
        (lambda: stroke_cost_gradient(KIN, BENT, SPEC, 0.2, extra=np.zeros(3)), "extra"),
        (lambda: stroke_cost_gradient(KIN, BENT, SPEC, 0.2, step=0.0), "step"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        call()


def test_bad_descent_input_names_the_argument():
    step = fsm_step(KIN, FSMState.at_rest(BENT), Pose(0.0, L, 0.0), [math.inf] * 3, SIDES)
    with pytest.raises(ValueError, match="`gradient`"):
        null_space_descent(step, np.zeros(3), 0.1)
    with pytest.raises(ValueError, match="`gain`"):
        null_space_descent(step, np.zeros(10), -1.0)
    with pytest.raises(ValueError, match="`max_step`"):
        null_space_descent(step, np.zeros(10), 0.1, max_step=math.nan)
    with pytest.raises(ValueError, match="`step`"):
        null_space_descent("step", np.zeros(10), 0.1)


def test_a_supplied_fit_gives_the_same_cost_and_gradient():
    fit = fit_backbone(KIN.backbone(BENT), SPEC)
    assert stroke_cost_gradient(KIN, BENT, SPEC, 0.1, fit=fit)[0] == pytest.approx(
        stroke_cost_gradient(KIN, BENT, SPEC, 0.1)[0], rel=0, abs=0
    )
    np.testing.assert_array_equal(
        stroke_cost_gradient(KIN, BENT, SPEC, 0.1, fit=fit)[1],
        stroke_cost_gradient(KIN, BENT, SPEC, 0.1)[1],
    )
    with pytest.raises(ValueError, match="`fit`"):
        stroke_cost_gradient(KIN, BENT, SPEC, 0.1, fit="fit")
