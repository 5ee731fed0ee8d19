"""Whole-arm FSM constraints (planner.clearance) and the FSM's settling (no limit cycles).

References: finite differences of the backbone integrated by planner.backbone (not the
modal Jacobians under test); distances to mapped points computed here with numpy; the
controller's default FSM settings; seeded random scenes of tests/_fsm_scenes.py.
"""

import dataclasses
import math

import _fsm_reference as fsm_reference
import _fsm_scenes as fs
import numpy as np
import pytest

from console.runtime.controller_config import ControllerConfig
from planner.clearance import (
    CLEARANCE_TOL,
    GUARD_HALVINGS,
    LINEAR_TOL,
    ArmRows,
    ArmSamples,
    arm_rows,
    min_clearance,
)
from planner.fsm import SETTLE_THRESHOLD, FSMConfig, FSMState, fsm_step
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.pose import Pose
from planner.world import Circle, PlacedWorld

ref_step = fsm_reference.reference_fsm_step

TESTBED = next(f.default for f in dataclasses.fields(ControllerConfig) if f.name == "fsm")
#: The testbed's FSM at the 0.30 m safety distance these scenes were built for: their
#: obstacles stop 0.2-0.3 m from the sonars (on the backbone here), so at the testbed's own
#: 0.10 m the FSM would never act on them and the trials would test nothing.
DEFAULT = dataclasses.replace(TESTBED, safe_distance=0.30)
MODAL = dataclasses.replace(DEFAULT, metric="modal", hold_release=1.0)  # the paper's form
KIN9 = fs.kinematics(9)
ARM9 = ArmSamples.of(KIN9)
RING = np.stack([np.cos(t := np.linspace(0, 2 * np.pi, 24, endpoint=False)), np.sin(t)], -1)


def sample_xy(kin, arm, a):
    """Sample positions (J, 2) from the backbone integrated by planner.backbone."""
    return kin.backbone(a).at(arm.s).points


def clearances(kin, arm, a, points):
    xy = sample_xy(kin, arm, a)
    return np.linalg.norm(xy[:, None, :] - points[None, :, :], axis=-1).min(axis=1)


def test_rows_match_finite_differences_of_the_distance():
    rng = np.random.default_rng(3)
    a = rng.normal(0.0, 0.1, KIN9.size)
    xy = sample_xy(KIN9, ARM9, a)
    points = xy[[20, 55, 80]] + rng.normal(0.0, 0.1, (3, 2))  # near three samples
    cfg = dataclasses.replace(DEFAULT, max_arm_rows=200)
    found = arm_rows(ARM9, a, points, cfg)
    assert found.rows.shape[0] > 3
    h = 1e-6
    for r, j in zip(found.rows, found.samples, strict=True):
        fd = np.empty(KIN9.size)
        for i in range(KIN9.size):
            e = np.zeros(KIN9.size)
            e[i] = h
            dp = clearances(KIN9, ARM9, a + e, points)[j]
            dm = clearances(KIN9, ARM9, a - e, points)[j]
            fd[i] = (dp - dm) / (2 * h)
        np.testing.assert_allclose(r, fd, rtol=1e-5, atol=1e-7)  # ∂d_j/∂a = u_jᵀ J_j
    np.testing.assert_allclose(found.distances, clearances(KIN9, ARM9, a, points), atol=1e-12)
    d = found.distances[found.samples]
    assert np.all(np.diff(d) >= 0)  # closest first
    assert np.all(d < cfg.safe_distance + cfg.arm_margin)
    assert np.sum(found.distances < cfg.safe_distance + cfg.arm_margin) == d.size


def test_row_cap_keeps_the_closest():
    a = np.zeros(KIN9.size)
    points = np.array([[0.2, s] for s in np.linspace(0.5, 4.5, 30)])
    cfg = dataclasses.replace(DEFAULT, max_arm_rows=7)
    found = arm_rows(ARM9, a, points, cfg)
    assert found.rows.shape[0] == 7
    assert np.max(found.distances[found.samples]) <= np.sort(found.distances)[6]


def test_backbone_metric_is_the_mean_square_motion_of_the_samples():
    rng = np.random.default_rng(1)
    da = rng.normal(0.0, 1e-4, KIN9.size)
    zero = np.zeros(KIN9.size)
    disp = sample_xy(KIN9, ARM9, da) - sample_xy(KIN9, ARM9, zero)
    ms = np.mean(np.sum(disp**2, axis=1))
    assert da @ ARM9.metric @ da == pytest.approx(ms, rel=1e-3)
    np.testing.assert_allclose(ARM9.metric_inverse @ ARM9.metric, np.eye(KIN9.size), atol=1e-8)


def _between_stations_scene():
    """Obstacle A right of the arm at the last side-sonar station; B left of it at
    s = 4.2 m, between stations, 6 cm from the surface, seen by no sensor."""
    a_circle = Circle("A", (0.15 + 0.05 + 0.1, float(fs.S[-1])), 0.1)
    b_circle = Circle("B", (-(0.15 + 0.06 + 0.1), 4.2), 0.1)
    pts_a = np.array(a_circle.center) + 0.1 * RING
    pts_b = np.array(b_circle.center) + 0.1 * RING
    return PlacedWorld.of(a_circle, b_circle), pts_a, pts_b


def _run_fixed(kin, cfg, world, points, cycles, a0=None):
    a0 = np.zeros(kin.size) if a0 is None else a0
    target = Pose(*kin.end_pose(a0))
    state = FSMState.at_rest(a0)
    steps = []
    for _ in range(cycles):
        d = fs.readings(kin, state.a, world)
        step = fsm_step(kin, state, target, d, fs.SIDES, cfg, obstacle_points=points)
        steps.append(step)
        state = step.state
    return steps


def test_an_obstacle_between_stations_is_no_longer_swung_into():
    world, pts_a, pts_b = _between_stations_scene()
    arm = ArmSamples.of(KIN9)
    assert np.isinf(
        fs.readings(KIN9, np.zeros(KIN9.size), PlacedWorld.of(world.obstacles[1]))
    ).all()
    old = _run_fixed(KIN9, MODAL, world, None, 200)
    old_min = min(clearances(KIN9, arm, s.state.a, pts_b).min() for s in old)
    assert old_min - 0.15 < -0.1  # the sensor-point FSM swings the arm 10+ cm into B
    new = _run_fixed(KIN9, DEFAULT, world, np.vstack([pts_a, pts_b]), 200)
    start = clearances(KIN9, arm, np.zeros(KIN9.size), pts_b).min()
    new_min = min(clearances(KIN9, arm, s.state.a, pts_b).min() for s in new)
    assert new_min >= start - CLEARANCE_TOL  # B's gap (6 cm) is never reduced
    assert max(np.hypot(*s.end_error[:2]) for s in new[10:]) < 1e-6 * fs.L  # end held
    assert any(s.arm_rows for s in new)


@pytest.mark.parametrize("n_modes", [5, 9])
def test_no_sample_comes_closer_than_the_safety_distance(n_modes):
    kin = fs.kinematics(n_modes)
    arm = ArmSamples.of(kin)
    ds = DEFAULT.safe_distance
    guarded = 0
    for seed in range(4):
        sc = fs.scene(seed, kin)
        points = fs.surface_points(sc)
        world = fs.world_at(sc, fs.APPROACH)
        target = Pose(*kin.end_pose(sc.a0))
        state = FSMState.at_rest(sc.a0)
        before = first = clearances(kin, arm, state.a, points)
        lowest = before.copy()
        for _ in range(40):
            d = fs.readings(kin, state.a, world)
            step = fsm_step(kin, state, target, d, fs.SIDES, DEFAULT, obstacle_points=points)
            after = clearances(kin, arm, step.state.a, points)
            # the end-pose feedback is never scaled: allow the sample motion it causes
            xy = sample_xy(kin, arm, state.a)
            moved = np.linalg.norm(sample_xy(kin, arm, state.a + step.positioning) - xy, axis=1)
            bound = np.minimum(before, ds) - CLEARANCE_TOL - moved - 1e-9
            assert np.all(after >= bound), (seed, (bound - after).max())
            guarded += step.guard < 1.0
            lowest = np.minimum(lowest, after)
            before, state = after, step.state
        far = first >= ds  # started farther than d_s: never closer than d_s (within 1 mm)
        assert np.all(lowest[far] >= ds - 1e-3), (seed, ds - lowest[far].min())
        assert np.hypot(*step.end_error[:2]) < 1e-5 * fs.L
    assert guarded > 0  # the guard did act in these scenes


def test_guard_refuses_null_space_motion_into_a_point_but_keeps_positioning():
    # the arm bent away from A; A gone, the spring returns it: a mapped point sits in its way
    world, _, _ = _between_stations_scene()
    bent = _run_fixed(KIN9, DEFAULT, PlacedWorld.of(world.obstacles[0]), None, 150)[-1].state
    rest = bent.a_rest
    xy_bent, xy_rest = sample_xy(KIN9, ARM9, bent.a), sample_xy(KIN9, ARM9, rest)
    j = int(np.argmax(np.linalg.norm(xy_bent - xy_rest, axis=1)))
    assert np.linalg.norm(xy_bent[j] - xy_rest[j]) > 0.05
    point = xy_bent[j] + 0.31 * (xy_rest[j] - xy_bent[j]) / np.linalg.norm(xy_rest[j] - xy_bent[j])
    target = Pose(*KIN9.end_pose(rest))
    state, free_state = bent._replace(held=None), bent._replace(held=None)
    nothing = np.full(10, np.inf)
    d0 = clearances(KIN9, ARM9, state.a, point[None])
    guarded = 0
    for _ in range(150):
        step = fsm_step(
            KIN9, state, target, nothing, fs.SIDES, DEFAULT, obstacle_points=point[None]
        )
        d1 = clearances(KIN9, ARM9, step.state.a, point[None])
        assert np.all(d1 >= np.minimum(d0, DEFAULT.safe_distance) - CLEARANCE_TOL - 1e-6)
        guarded += step.guard < 1.0
        state, d0 = step.state, d1
        free_state = fsm_step(KIN9, free_state, target, nothing, fs.SIDES, DEFAULT).state
    assert guarded > 0
    free_min = clearances(KIN9, ARM9, free_state.a, point[None]).min()
    assert free_min < DEFAULT.safe_distance - 0.05  # unguarded, the spring runs through it
    assert np.hypot(*(KIN9.end_pose(state.a) - target.as_array())[:2]) < 1e-6 * fs.L


def test_none_or_empty_points_are_the_sensor_point_fsm_bit_for_bit():
    world, _, _ = _between_stations_scene()
    for cfg in (DEFAULT, MODAL):
        ref = _run_fixed(KIN9, cfg, world, None, 30)
        empty = _run_fixed(KIN9, cfg, world, np.zeros((0, 2)), 30)
        for r, e in zip(ref, empty, strict=True):
            np.testing.assert_array_equal(r.state.a, e.state.a)
            assert e.arm_rows == 0 and e.guard == 1.0


def test_arm_rows_keep_the_end_pose_to_first_order():
    sc = fs.scene(2, KIN9)
    points = fs.surface_points(sc)
    world = fs.world_at(sc, fs.APPROACH)
    state = FSMState.at_rest(sc.a0)
    target = Pose(*KIN9.end_pose(sc.a0))
    for _ in range(20):
        d = fs.readings(KIN9, state.a, world)
        step = fsm_step(KIN9, state, target, d, fs.SIDES, DEFAULT, obstacle_points=points)
        je = KIN9.evaluate(step.previous_a).end_jacobian
        kz = step.avoidance
        assert np.abs(je @ kz).max() <= 1e-9 * max(1.0, np.abs(kz).max())
        state = step.state


def _settle_trials(n_modes, cfg, seeds):
    kin = fs.kinematics(n_modes)
    window = fs.APPROACH + round(2.0 * fs.SLOW_HZ)  # 2 s of slow cycles after the stop
    out = []
    for seed in seeds:
        t = fs.run(seed, kin, cfg, window + 10)
        out.append((seed, t.delta_a[window:].max(), t.end_error[window:].max()))
    return out


#: Seeds per mode count: the first ones, and at 9 modes four where the sensor-point modal
#: form (the default before) chatters above the threshold (of the first 100).
SETTLE_SEEDS = {5: range(12), 9: [*range(8), 39, 64, 75, 81]}


@pytest.mark.parametrize("n_modes", [5, 9])
def test_default_fsm_settles_within_two_seconds_on_random_scenes(n_modes):
    for seed, da, err in _settle_trials(n_modes, DEFAULT, SETTLE_SEEDS[n_modes]):
        assert da < SETTLE_THRESHOLD, (seed, da)
        assert err < 1e-5 * fs.L, (seed, err)


def test_the_modal_form_does_not_settle_on_the_same_scenes():
    # the defect the default removes: the same scenes, the paper's modal form
    trials = _settle_trials(5, MODAL, range(12))
    assert sum(da >= SETTLE_THRESHOLD for _, da, _ in trials) >= 3


def test_held_intrusion_fades_geometrically():
    a = np.zeros(KIN9.size)
    target = Pose(*KIN9.end_pose(a))
    d = np.full(10, np.inf)
    d[4] = 0.2
    state = FSMState.at_rest(a)
    state = fsm_step(KIN9, state, target, d, fs.SIDES, DEFAULT).state
    e0 = DEFAULT.safe_distance - 0.2
    assert state.held[4] == pytest.approx(e0)
    for t in range(1, 5):
        step = fsm_step(KIN9, state, target, np.full(10, np.inf), fs.SIDES, DEFAULT)
        state = step.state
        assert state.held[4] == pytest.approx(e0 * (1 - DEFAULT.hold_release) ** t)
        assert step.active[4] and np.count_nonzero(step.active) == 1


@pytest.mark.parametrize(
    ("points", "match"),
    [
        (np.zeros((3, 3)), r"shape \(M, 2\)"),
        (np.zeros(4), r"shape \(M, 2\)"),
        (np.array([[0.0, math.nan]]), "finite"),
        (np.array([[0.0, math.inf]]), "finite"),
        ([["a", "b"]], "numeric"),
    ],
)
def test_bad_obstacle_points_are_refused(points, match):
    a = np.zeros(KIN9.size)
    with pytest.raises(ValueError, match=f"`obstacle_points`.*{match}|{match}.*"):
        fsm_step(KIN9, FSMState.at_rest(a), Pose(*KIN9.end_pose(a)), np.full(10, np.inf),
                 fs.SIDES, DEFAULT, obstacle_points=points)  # fmt: skip


def test_bad_arm_state_and_config_are_refused():
    a = np.zeros(KIN9.size)
    target = Pose(*KIN9.end_pose(a))
    d = np.full(10, np.inf)
    other = ArmSamples(fs.kinematics(5))
    with pytest.raises(ValueError, match="`arm` to sample the same mode set"):
        fsm_step(KIN9, FSMState.at_rest(a), target, d, fs.SIDES, DEFAULT, arm=other)
    with pytest.raises(ValueError, match="`arm` to be an ArmSamples"):
        fsm_step(KIN9, FSMState.at_rest(a), target, d, fs.SIDES, DEFAULT, arm="x")
    bad = FSMState.at_rest(a)._replace(held=np.full(9, 0.1))
    with pytest.raises(ValueError, match=r"`state.held` to have shape \(10,\)"):
        fsm_step(KIN9, bad, target, d, fs.SIDES, DEFAULT)
    with pytest.raises(ValueError, match=r"`state\.held` to be >= 0"):
        fsm_step(KIN9, bad._replace(held=np.full(10, -0.1)), target, d, fs.SIDES, DEFAULT)
    with pytest.raises(ValueError, match="`metric` in"):
        FSMConfig(metric="euclid")
    with pytest.raises(ValueError, match="`max_arm_rows` to be an integer >= 0"):
        FSMConfig(max_arm_rows=-1)
    with pytest.raises(ValueError, match="`hold_release`"):
        FSMConfig(hold_release=0.0)
    with pytest.raises(ValueError, match="`samples`"):
        ArmSamples(KIN9, 0)
    assert min_clearance(ARM9, a, None) == math.inf
    assert ModeSet.fourier(9, 1).size == KIN9.size


# --- reference: the whole-arm rows and guard as first written (dense, every sample) ------


def _ref_nearest(xy, points):
    d = np.linalg.norm(xy[:, None, :] - points[None, :, :], axis=-1)  # (J, M)
    idx = np.argmin(d, axis=1)
    return d[np.arange(xy.shape[0]), idx], idx


def _ref_arm_rows(arm, a, points, cfg):
    ks = arm.kin.evaluate(a)  # quadrature-weight kinematics of every sample
    d, idx = _ref_nearest(ks.points, points)
    diff = ks.points - points[idx]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = diff / d[:, None]
    u[~np.isfinite(u)] = 0.0
    near = np.flatnonzero(d < cfg.safe_distance + cfg.arm_margin)
    near = near[np.argsort(d[near], kind="stable")[: cfg.max_arm_rows]]
    rows = np.einsum("jk,jkn->jn", u[near], ks.point_jacobians[near])
    g, ds = cfg.push_gain, cfg.safe_distance
    o_dot = [g * (ds - x) if x < ds else 0.0 for x in d[near].tolist()]
    return ArmRows(rows, o_dot, near, d, u, ks.points, ks.point_jacobians)


def _ref_guard(arm, found, points, a, fixed, free, safe_distance):
    jac, u, d = found.jacobians, found.directions, found.distances
    bound = np.minimum(d, safe_distance)
    c = d + np.einsum("jk,jk->j", u, jac @ fixed) - bound + LINEAR_TOL
    w = np.einsum("jk,jk->j", u, jac @ free)
    alpha = 1.0
    shrink = w < 0.0
    if shrink.any():
        alpha = float(min(1.0, (np.maximum(c[shrink], 0.0) / -w[shrink]).min()))
    if alpha <= 0.0:
        return 0.0
    move = jac @ (fixed + alpha * free)
    reach = float(np.sqrt(np.einsum("jk,jk->j", move, move).max()))
    if alpha == 1.0 and np.all(c + w - LINEAR_TOL >= reach):
        return 1.0
    for _ in range(GUARD_HALVINGS + 1):
        xy = sample_xy(KIN_OF[id(arm)], arm, a + fixed + alpha * free)
        if np.all(_ref_nearest(xy, points)[0] >= bound - CLEARANCE_TOL):
            return alpha
        alpha *= 0.5
    return 0.0


KIN_OF = {}


def _reference(kin, state, target, d, points, cfg=DEFAULT):
    """The whole-arm cycle as it was before the fused step (tests/_fsm_reference.py)."""
    st = FSMState(state.a_rest, state.offset, state.a_rest + state.offset, state.rest_pose,
                  state.held)  # fmt: skip
    return ref_step(kin, st, target.as_array(), d, fs.SIDES, cfg, points, ArmSamples.of(kin))


@pytest.mark.parametrize("n_modes", [5, 9])
def test_fast_rows_and_guard_match_the_dense_reference(n_modes, monkeypatch):
    # seeded random scenes, 30 cycles each, every cycle from the same input state: the
    # reference cycle with planner.clearance's rows and guard against the same cycle with
    # the dense ones below: the same rows, active samples and guard decisions, the same
    # step to rounding
    kin = fs.kinematics(n_modes)
    arm = ArmSamples.of(kin)
    KIN_OF[id(arm)] = kin
    fast = dict(fsm_reference.ROWS_AND_GUARD)
    dense = {"arm_rows": _ref_arm_rows, "guard_scale": _ref_guard}
    guarded = rows_seen = 0
    for seed in range(6):
        sc = fs.scene(seed, kin)
        points = fs.surface_points(sc)
        world = fs.world_at(sc, fs.APPROACH)
        target = Pose(*kin.end_pose(sc.a0))
        state = FSMState.at_rest(sc.a0)
        for _ in range(30):
            d = fs.readings(kin, state.a, world)
            steps = []
            for fns in (fast, dense):
                monkeypatch.setattr(fsm_reference, "ROWS_AND_GUARD", fns)
                steps.append(_reference(kin, state, target, d, points))
            new, ref = steps
            assert new.arm_rows == ref.arm_rows
            found_new = fast["arm_rows"](arm, state.a, points, DEFAULT)
            found_ref = _ref_arm_rows(arm, state.a, points, DEFAULT)
            np.testing.assert_array_equal(found_new.samples, found_ref.samples)  # active set
            assert (new.guard == 1.0) == (ref.guard == 1.0)  # guard decisions
            assert (new.guard == 0.0) == (ref.guard == 0.0)
            assert new.guard == pytest.approx(ref.guard, rel=1e-9, abs=0.0)
            # 1e-9 of the step: the cumulative-sum kinematics round differently from the
            # quadrature weights (~1e-15 m), amplified by the damped solve and the guard's
            # slack c / −w up to ~1e-10 here (short of 1e-12: open); above the rounding of a (1e-15)
            tol = 1e-9 * np.abs(ref.delta_a).max() + 1e-15
            np.testing.assert_allclose(new.delta_a, ref.delta_a, rtol=0, atol=tol)
            e_ref = ref.stacked_jacobian
            np.testing.assert_allclose(
                new.stacked_jacobian, e_ref, rtol=0, atol=1e-12 * np.abs(e_ref).max()
            )
            guarded += ref.guard < 1.0
            rows_seen += ref.arm_rows > 0
            state = ref.state
    assert guarded > 0 and rows_seen > 0  # both paths were exercised


#: Cycles of each scene compared below: the approach (rows appear as the circles come
#: within d_s + margin) and the stop (the guard holds the arm off them).
FUSED_CYCLES = (0, 10, 20, 25, 30, 31, 32, 35, 40, 50)


@pytest.mark.parametrize("n_modes", [5, 9])
def test_fused_step_matches_the_reference_step(n_modes):
    # 50 seeded random scenes per mode count, each cycle from the same input state: the
    # fused cycle (one cumulative sum, N x N solve in b = R a) against the reference copy
    # of the row-space cycle: the same rows in the same order, the same guard decisions,
    # δa within 1e-9 relative (measured: up to 2e-10 at α = 1, where the two solves of a
    # system of condition ~500 differ), the same diagnostics to rounding
    kin = fs.kinematics(n_modes)
    guarded = halved = rows_seen = 0
    worst = 0.0
    for seed in range(50):
        sc = fs.scene(seed, kin)
        points = fs.surface_points(sc)
        target = Pose(*kin.end_pose(sc.a0))
        state = FSMState.at_rest(sc.a0)
        for cycle in range(max(FUSED_CYCLES) + 1):
            d = fs.readings(kin, state.a, fs.world_at(sc, cycle))
            pts = points if cycle >= fs.APPROACH // 2 else points + 0.15  # mapped early
            ref = _reference(kin, state, target, d, pts)
            if cycle in FUSED_CYCLES:
                new = fsm_step(kin, state, target, d, fs.SIDES, DEFAULT, obstacle_points=pts)
                where = (n_modes, seed, cycle)
                assert new.arm_rows == ref.arm_rows, where
                e_ref = ref.stacked_jacobian
                np.testing.assert_allclose(  # the same rows, in the same order
                    new.stacked_jacobian, e_ref, rtol=0, atol=1e-12 * np.abs(e_ref).max()
                )
                assert (new.guard == 1.0) == (ref.guard == 1.0), where  # guard decisions
                assert (new.guard == 0.0) == (ref.guard == 0.0), where
                # α = c_j / −w_j of the binding sample: both terms are projections that
                # cancel (measured: up to 1.1e-9 relative apart)
                assert new.guard == pytest.approx(ref.guard, rel=1e-8, abs=0.0), where
                # δa = fixed + α free (fixed: rest step and positioning, never scaled). α of
                # a guarded step is c_j / −w_j of the binding sample, a ratio of projections
                # that both forms round differently (agreeing to 1e-8 above): compare δa at
                # the same α, and with α = 1 directly
                fixed = ref.rest_step + ref.positioning
                want = ref.delta_a
                if 0.0 < ref.guard < 1.0:
                    want = fixed + (new.guard / ref.guard) * (ref.delta_a - fixed)
                scale = np.abs(want).max()
                err = np.abs(new.delta_a - want).max()
                worst = max(worst, err / scale if scale else 0.0)
                # 1e-14: the end pose's rounding (~1e-16 L) fed back through J_e^+
                assert err <= 1e-9 * scale + 1e-14, (where, err, scale)
                for name in ("positioning", "avoidance"):
                    got, want = getattr(new, name), getattr(ref, name)
                    tol = 1e-9 * max(np.abs(want).max(), scale) + 1e-14
                    np.testing.assert_allclose(got, want, rtol=0, atol=tol, err_msg=name)
                gram_tol = 1e-11 * (np.abs(ref.gram).max(initial=0.0) + 1.0)
                np.testing.assert_allclose(new.gram, ref.gram, rtol=0, atol=gram_tol)
                assert new.singular == ref.singular
                np.testing.assert_array_equal(new.state.held, ref.state.held)
                guarded += ref.guard < 1.0
                halved += 0.0 < ref.guard < 1.0
                rows_seen += ref.arm_rows > 0
            state = ref.state
    assert guarded > 0 and halved > 0 and rows_seen > 100  # rows and guard exercised
    assert worst > 0.0  # the forms do round differently (this is no self-comparison)


def test_fast_sample_kinematics_match_the_quadrature_weights():
    rng = np.random.default_rng(7)
    for n_modes in (5, 9):
        kin = fs.kinematics(n_modes)
        arm = ArmSamples.of(kin)
        a = rng.normal(0.0, 0.2, kin.size)
        xy, jac = arm.kinematics(a)
        ks = arm.kin.evaluate(a)
        np.testing.assert_allclose(xy, sample_xy(kin, arm, a), rtol=0, atol=1e-13)
        np.testing.assert_allclose(jac, ks.point_jacobians, rtol=0, atol=1e-13)


@pytest.mark.parametrize("cfg", [DEFAULT, MODAL], ids=["backbone", "modal"])
def test_fused_step_matches_the_reference_when_the_end_jacobian_is_singular(cfg):
    # the straight inextensible arm at full reach: J_e J_eᵀ singular, M + λ² I in the
    # projector, which is then no projector; the step cap must measure yᵀ S y as the
    # row-space form does (‖R z‖² differs from it there)
    kin = ModalKinematics(ModeSet.paper_five(), fs.L, 100, fs.S)
    a = np.zeros(kin.size)
    target = Pose(*kin.end_pose(a))
    pts = np.stack([np.full(20, 0.25), np.linspace(1.0, 4.5, 20)], axis=-1)
    d = np.full(10, np.inf)
    d[3] = 0.2
    state = FSMState.at_rest(a)
    singular = 0
    for _ in range(3):
        new = fsm_step(kin, state, target, d, fs.SIDES, cfg, obstacle_points=pts)
        ref = _reference(kin, state, target, d, pts, cfg)
        assert new.singular == ref.singular
        singular += ref.singular
        scale = np.abs(ref.delta_a).max()
        # measured ≤ 3e-8: near the singular arm cond(M) amplifies the rounding of both forms
        assert np.abs(new.delta_a - ref.delta_a).max() <= 1e-7 * scale
        state = ref.state
    assert singular > 0
