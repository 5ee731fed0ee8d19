"""Partial shape modification (3.4.1)-(3.4.6): closed form vs dense solve, end constraints,
stretch, amplitude models and input checks."""

import dataclasses

import numpy as np
import pytest

from planner.backbone import Backbone
from planner.psm import (
    IRPushModel,
    PSMPlanner,
    PSMState,
    end_taper,
    ultrasonic_amplitude,
    update_ir_push,
)
from planner.response import ResponseFunction, default_half_width

L = 4.88
SENSORS = np.linspace(0.0, L, 31)
W_DEFAULT = default_half_width(SENSORS)


# -- independent reference computations --------------------------------------------------
def lobe(shape, x, w, kappa=0.4):
    x = np.abs(x)
    if shape == "triangle":
        out = 1.0 - x / w
    elif shape == "raised_cosine":
        out = 0.5 * (1.0 + np.cos(np.pi * x / w))
    else:
        e = np.exp(-0.5 / kappa**2)
        out = (np.exp(-0.5 * (x / (kappa * w)) ** 2) - e) / (1.0 - e)
    return np.where(x < w, out, 0.0)


def taper(s, hold, base_hold, t_len):
    n = s.size - 1
    i0 = 1 if base_hold == "pose" else 0
    i1 = n - 1 if hold == "pose" else n
    out = np.ones_like(s)
    for i, si in enumerate(s):
        if i <= i0 or i >= i1:
            out[i] = 0.0
        elif t_len > 0:
            t = min(1.0, (si - s[i0]) / t_len, (s[i1] - si) / t_len)
            out[i] = 3 * t**2 - 2 * t**3
    return out


def expected_displacement(ref, s, sensor_s, side, amps, shape, w, hold, base_hold, t_len):
    th_k = np.interp(sensor_s, ref.s, ref.theta)
    dp = np.zeros((s.size, 2))
    for sk, sd, a, th in zip(sensor_s, side, amps, th_k, strict=True):
        normal = np.array([np.cos(th), -np.sin(th)])
        dp += -sd * a * lobe(shape, s - sk, w)[:, None] * normal[None, :]
    return dp * taper(s, hold, base_hold, t_len)[:, None]


def resample(ref, n):
    s = np.linspace(0.0, ref.length, n + 1)
    pts = np.stack([np.interp(s, ref.s, ref.points[:, k]) for k in (0, 1)], axis=1)
    return s, pts, np.interp(s, ref.s, ref.theta)


def dense_solve_344(points, dp, hold):
    """lstsq of (3.4.3) with δl = 0 and the end rows: δp_i = Σ_{k≤i} l_k δu_k.

    Unknowns δu_1 … δu_n (x, y interleaved); l_k and u_k are the reference segment lengths and
    unit tangents. With ``hold="pose"`` the row δu_n = 0 is appended (the paper's δu(s_n) = 0).
    Returns the deformed segment vectors l_k (u_k + δu_k), shape (n, 2).
    """
    v = np.diff(points, axis=0)
    n = v.shape[0]
    lens = np.hypot(v[:, 0], v[:, 1])
    m = np.kron(np.tril(np.ones((n, n))) * lens[None, :], np.eye(2))
    rhs = dp[1:].ravel()
    if hold == "pose":
        end_row = np.zeros((2, 2 * n))
        end_row[:, -2:] = np.eye(2)
        m = np.vstack([m, end_row])
        rhs = np.concatenate([rhs, [0.0, 0.0]])
    du = np.linalg.lstsq(m, rhs, rcond=None)[0].reshape(n, 2)
    return lens[:, None] * (v / lens[:, None] + du)


def random_reference(rng, n_ref):
    c = rng.normal(0.0, 0.4, 3)
    phase = rng.uniform(0, 2 * np.pi, 3)
    b = rng.uniform(-0.1, 0.1)
    return Backbone.from_shape_functions(
        lambda s: sum(c[j] * np.sin((j + 1) * np.pi * s / L + phase[j]) for j in range(3)),
        L,
        n_ref,
        stretch=lambda s: 1.0 + b * np.sin(np.pi * s / L),
    )


def angle(v):
    return np.arctan2(v[..., 0], v[..., 1])


# -- closed form vs the dense solve ------------------------------------------------------
@pytest.mark.parametrize("seed", range(12))
def test_closed_form_matches_dense_lstsq(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.choice([3, 7, 40, 100, 173, 300]))
    ref = random_reference(rng, int(rng.integers(20, 250)))
    k = int(rng.integers(1, 8))
    sensor_s = np.sort(rng.uniform(0.0, L, k))
    side = rng.choice([-1.0, 1.0], k)
    amps = rng.uniform(0.0, 0.15, k) * (rng.uniform(size=k) < 0.7)
    shape = str(rng.choice(["triangle", "raised_cosine", "gaussian"]))
    w = rng.uniform(0.2, 1.0)
    hold = str(rng.choice(["position", "pose"]))
    base_hold = str(rng.choice(["position", "pose"]))
    t_len = float(rng.choice([0.0, rng.uniform(0.05, 1.0)]))

    planner = PSMPlanner(
        ref,
        sensor_s,
        side,
        ResponseFunction(shape, w),
        n=n,
        hold=hold,
        base_hold=base_hold,
        taper_length=t_len,
    )
    result = planner.deform(amps)

    s, pts, _ = resample(ref, n)
    np.testing.assert_allclose(result.reference.points, pts, rtol=0, atol=1e-14 * L)
    dp = expected_displacement(ref, s, sensor_s, side, amps, shape, w, hold, base_hold, t_len)
    np.testing.assert_allclose(result.displacement, dp, rtol=0, atol=1e-14)

    seg = dense_solve_344(pts, dp, hold)
    np.testing.assert_allclose(result.segments, seg, rtol=0, atol=1e-12)
    new_pts = pts[0] + np.concatenate([[[0.0, 0.0]], np.cumsum(seg, axis=0)])
    np.testing.assert_allclose(result.points, new_pts, rtol=0, atol=1e-12)


# -- end constraints ---------------------------------------------------------------------
@pytest.mark.parametrize("n", [100, 1000, 100_000])
@pytest.mark.parametrize("t_len", [None, 0.0])
def test_end_point_and_tangent_held_exactly(n, t_len):
    rng = np.random.default_rng(n)
    ref = random_reference(rng, 200)
    side = rng.choice([-1.0, 1.0], SENSORS.size)
    amps = rng.uniform(0.02, 0.1, SENSORS.size)  # every sensor, the tip ones included
    rf = ResponseFunction.triangle(W_DEFAULT)
    result = PSMPlanner(ref, SENSORS, side, rf, n=n, taper_length=t_len).deform(amps)

    assert np.abs(result.displacement).max() > 0.01
    end_ref = ref.points[-1]
    assert np.abs(result.points[-1] - end_ref).max() <= 1e-12 * L
    assert np.abs(result.points[0] - ref.points[0]).max() == 0.0
    _, pts, _ = resample(ref, n)
    last_ref, last_new = pts[-1] - pts[-2], result.points[-1] - result.points[-2]
    assert abs(angle(last_new) - angle(last_ref)) <= 1e-12
    bb = result.backbone
    assert abs(bb.theta[-1] - ref.theta[-1]) <= 1e-12
    assert np.abs(bb.points[-1] - end_ref).max() <= 1e-12 * L


def test_position_hold_frees_the_end_tangent():
    ref = Backbone.straight(L, 50)
    rf = ResponseFunction.triangle(0.5)
    amps = np.array([0.1])
    pose = PSMPlanner(ref, [L - 0.2], [1.0], rf, n=100, hold="pose", taper_length=0.0)
    pos = PSMPlanner(ref, [L - 0.2], [1.0], rf, n=100, hold="position", taper_length=0.0)
    r_pose, r_pos = pose.deform(amps), pos.deform(amps)
    np.testing.assert_array_equal(r_pos.displacement[-1], 0.0)
    assert np.all(r_pose.displacement[-2:] == 0.0)
    assert r_pos.displacement[-2, 0] < -1e-3  # the node before the tip moves ...
    assert abs(r_pos.backbone.theta[-1]) > 1e-3  # ... so the end tangent turns
    assert r_pose.backbone.theta[-1] == 0.0


def test_base_pose_hold_keeps_first_segment():
    ref = Backbone.straight(L, 50)
    rf = ResponseFunction.triangle(0.5)
    for base_hold, held in (("position", 1), ("pose", 2)):
        r = PSMPlanner(ref, [0.1], [1.0], rf, base_hold=base_hold, taper_length=0.0).deform([0.1])
        assert np.all(r.displacement[:held] == 0.0)
        assert r.displacement[held, 0] < -1e-3


def test_taper_softens_a_response_overlapping_the_tip():
    """Paper zeroing leaves a step of δp at the held nodes; the taper spreads it out."""
    ref = Backbone.straight(L, 100)
    rf = ResponseFunction.triangle(W_DEFAULT)
    args = (ref, [L - 0.1], [1.0], rf)
    step = PSMPlanner(*args, taper_length=0.0).deform([0.1])
    smooth = PSMPlanner(*args).deform([0.1])
    h = L / 100
    jump = np.abs(step.displacement[-3, 0])  # last free node next to the held pair
    assert step.max_stretch == pytest.approx(np.hypot(h, jump) / h, rel=1e-12)
    assert step.max_stretch > 1.5
    assert smooth.max_stretch < np.hypot(1.0, 0.1 / W_DEFAULT)  # a free triangle's flank
    assert np.all(smooth.displacement[-2:] == 0.0)


def test_taper_formula_and_paper_zeroing():
    s = np.linspace(0.0, 1.0, 11)
    tau = end_taper(s, hold="pose", base_hold="position", taper_length=0.25)
    np.testing.assert_allclose(tau, taper(s, "pose", "position", 0.25), rtol=0, atol=1e-15)
    assert tau[0] == 0.0 and tau[-1] == 0.0 and tau[-2] == 0.0
    zero = end_taper(s, hold="position", base_hold="position", taper_length=0.0)
    np.testing.assert_array_equal(zero, [0.0] + [1.0] * 9 + [0.0])


# -- no detection, stretch, direction, adjacent sensors -----------------------------------
def test_no_detection_leaves_backbone_bit_identical():
    ref = random_reference(np.random.default_rng(3), 120)
    planner = PSMPlanner(ref, SENSORS, np.ones(SENSORS.size), ResponseFunction.triangle(0.3))
    r = planner.deform(np.zeros(SENSORS.size))
    assert r.points.tobytes() == planner.reference.points.tobytes()
    assert r.backbone.theta.tobytes() == planner.reference.theta.tobytes()
    assert not r.active.any()
    assert np.all(r.displacement == 0.0)
    np.testing.assert_allclose(r.segment_stretch, 1.0, rtol=0, atol=1e-15)


def test_stretch_equals_chord_length_ratios():
    ref = random_reference(np.random.default_rng(5), 150)
    rng = np.random.default_rng(6)
    amps = rng.uniform(0.0, 0.12, SENSORS.size)
    side = rng.choice([-1.0, 1.0], SENSORS.size)
    r = PSMPlanner(ref, SENSORS, side, ResponseFunction.raised_cosine(W_DEFAULT), n=300).deform(
        amps
    )
    _, pts, _ = resample(ref, 300)
    ratio = np.linalg.norm(np.diff(r.points, axis=0), axis=1) / np.linalg.norm(
        np.diff(pts, axis=0), axis=1
    )
    np.testing.assert_allclose(r.segment_stretch, ratio, rtol=1e-12)
    chord_ref = np.hypot(*np.diff(pts, axis=0).T)
    np.testing.assert_allclose(r.backbone.segment_lengths / chord_ref, ratio, rtol=1e-12)
    assert r.max_stretch == pytest.approx(ratio.max(), rel=1e-12)
    assert r.min_stretch == pytest.approx(ratio.min(), rel=1e-12)
    lo, hi = 0.99, 1.01
    np.testing.assert_array_equal(
        r.segments_outside(lo, hi), np.flatnonzero((ratio < lo) | (ratio > hi))
    )


def test_push_points_away_from_the_obstacle():
    """Straight backbone along +y; a side +1 sensor looks along +x at an obstacle there."""
    ref = Backbone.straight(L, 100)
    obstacle = np.array([0.10, L / 2])
    planner = PSMPlanner(ref, [L / 2], [1.0], ResponseFunction.triangle(0.5))
    r = planner.deform([0.08])
    i = 50
    assert r.displacement[i, 0] == pytest.approx(-0.08)
    assert r.displacement[i, 1] == 0.0
    gap = np.linalg.norm(r.points[i] - obstacle) - np.linalg.norm(
        planner.reference.points[i] - obstacle
    )
    assert gap == pytest.approx(0.08)
    gap_before = np.linalg.norm(planner.reference.points - obstacle, axis=1).min()
    gap_after = np.linalg.norm(r.points - obstacle, axis=1).min()
    assert gap_after > gap_before + 0.07
    assert r.active.tolist() == [True]


@pytest.mark.parametrize("make", [ResponseFunction.triangle, ResponseFunction.raised_cosine])
@pytest.mark.parametrize("ranges", [(0.05, 0.05), (0.04, 0.09), (0.12, 0.02)])
def test_adjacent_sensors_on_one_obstacle_give_unimodal_push(make, ranges):
    ref = Backbone.straight(L, 100)
    sensor_s = SENSORS[14:16]  # adjacent, 0.163 m apart, ~3 PSM segments
    amps = ultrasonic_amplitude(np.array(ranges), safety_distance=0.15, gain=1.0)
    r = PSMPlanner(ref, sensor_s, [1.0, 1.0], make(default_half_width(SENSORS))).deform(amps)
    push = -r.displacement[:, 0]
    assert push.min() >= 0.0
    d = np.diff(push)
    signs = np.sign(np.where(np.abs(d) <= 1e-12 * push.max(), 0.0, d))
    signs = signs[signs != 0]
    assert not np.any((signs[:-1] < 0) & (signs[1:] > 0))


def test_result_is_frozen_and_read_only():
    r = PSMPlanner(Backbone.straight(1.0), [0.5], [1.0], ResponseFunction.triangle(0.2)).deform(
        [0.05]
    )
    with pytest.raises(dataclasses.FrozenInstanceError):
        r.points = None
    with pytest.raises(ValueError):
        r.points[0, 0] = 1.0


# -- amplitude models --------------------------------------------------------------------
def test_ir_push_grows_caps_and_relaxes_linearly():
    model = IRPushModel(growth_rate=0.2, cap=0.1, relax_rate=0.05)
    state, dt = PSMState.zeros(2), 0.01
    detected = np.array([True, False])
    history = []
    for _ in range(100):  # 1 s detecting
        state = update_ir_push(state, detected, dt, model)
        history.append(state.amplitudes[0])
    t = dt * np.arange(1, 101)
    np.testing.assert_allclose(history, np.minimum(0.1, 0.2 * t), rtol=0, atol=1e-12)
    assert state.amplitudes[1] == 0.0
    before = state
    cleared = np.array([False, False])
    state = update_ir_push(state, cleared, 0.5, model)
    assert state.amplitudes[0] == pytest.approx(0.1 - 0.05 * 0.5)
    assert before.amplitudes[0] == pytest.approx(0.1)  # pure: the input state is unchanged
    state = update_ir_push(state, cleared, 10.0, model)
    assert state.amplitudes[0] == 0.0


def test_ir_push_with_zero_growth_holds_while_detecting_and_still_relaxes():
    # growth_rate = 0 is "no growth": A ← min(cap, A + 0·dt) = A while detecting, so a push
    # is held where it is and none starts; a cleared detection relaxes as usual.
    model = IRPushModel(growth_rate=0.0, cap=0.1, relax_rate=0.05)
    state = PSMState(np.array([0.03, 0.0]))
    for _ in range(50):
        state = update_ir_push(state, np.array([True, True]), 0.01, model)
    assert state.amplitudes.tolist() == [0.03, 0.0]
    state = update_ir_push(state, np.array([False, True]), 0.2, model)
    assert state.amplitudes[0] == pytest.approx(0.03 - 0.05 * 0.2)
    assert state.amplitudes[1] == 0.0


def test_ir_push_exponential_relaxation():
    model = IRPushModel.exponential(time_constant=0.3, cap=0.1)
    state = PSMState(np.array([0.1]))
    for _ in range(20):
        state = update_ir_push(state, np.array([False]), 0.01, model)
    assert state.amplitudes[0] == pytest.approx(0.1 * np.exp(-0.2 / 0.3), rel=1e-12)
    state = update_ir_push(state, np.array([False]), 3.0, model)  # below release_below → 0
    assert state.amplitudes[0] == 0.0


def test_ultrasonic_amplitude_proportional_to_intrusion():
    d = np.array([0.30, 0.15, 0.10, 0.0, np.inf])
    a = ultrasonic_amplitude(d, safety_distance=0.15, gain=2.0)
    np.testing.assert_allclose(a, [0.0, 0.0, 0.10, 0.30, 0.0], rtol=0, atol=1e-15)
    capped = ultrasonic_amplitude(d, safety_distance=0.15, gain=2.0, cap=0.2)
    np.testing.assert_allclose(capped, [0.0, 0.0, 0.10, 0.20, 0.0], rtol=0, atol=1e-15)


# -- bad input ---------------------------------------------------------------------------
def _planner(**kw):
    args = {
        "reference": Backbone.straight(1.0, 20),
        "sensor_s": [0.5],
        "sensor_side": [1.0],
        "response": ResponseFunction.triangle(0.2),
    }
    args.update(kw)
    return PSMPlanner(**args)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: _planner(reference=np.zeros((3, 2))), "reference"),
        (lambda: _planner(response="triangle"), "response"),
        (lambda: _planner(sensor_s=[1.5]), "sensor_s"),
        (lambda: _planner(sensor_s=[-0.1]), "sensor_s"),
        (lambda: _planner(sensor_s=[np.nan]), "sensor_s"),
        (lambda: _planner(sensor_s=[]), "sensor_s"),
        (lambda: _planner(sensor_side=[0.5]), "sensor_side"),
        (lambda: _planner(sensor_side=[1.0, 1.0]), "sensor_side"),
        (lambda: _planner(n=2), "n"),
        (lambda: _planner(n=10.0), "n"),
        (lambda: _planner(hold="tip"), "hold"),
        (lambda: _planner(base_hold="free"), "base_hold"),
        (lambda: _planner(taper_length=-0.1), "taper_length"),
        (lambda: _planner().deform([0.1, 0.2]), "amplitudes"),
        (lambda: _planner().deform([[0.1]]), "amplitudes"),
        (lambda: _planner().deform([np.nan]), "amplitudes"),
        (lambda: _planner().deform([np.inf]), "amplitudes"),
        (lambda: _planner().deform([-0.1]), "amplitudes"),
        (lambda: _planner().deform(["x"]), "amplitudes"),
        (lambda: _planner().deform([0.1]).segments_outside(1.1, 0.9), "min_stretch"),
        (lambda: PSMState(np.array([-1.0])), "amplitudes"),
        (lambda: IRPushModel(growth_rate=-0.1), "growth_rate"),
        (lambda: IRPushModel(relax_rate=None), "relax_rate"),
        (lambda: IRPushModel.exponential(time_constant=-1.0), "relax_time_constant"),
        (lambda: update_ir_push(PSMState.zeros(1), np.array([True]), -0.1), "dt"),
        (lambda: update_ir_push(PSMState.zeros(2), np.array([True]), 0.1), "detected"),
        (lambda: update_ir_push(PSMState.zeros(1), np.array([1.0]), 0.1), "detected"),
        (lambda: update_ir_push(np.zeros(1), np.array([True]), 0.1), "state"),
        (lambda: ultrasonic_amplitude([np.nan], 0.1), "distance"),
        (lambda: ultrasonic_amplitude([-0.1], 0.1), "distance"),
        (lambda: ultrasonic_amplitude([0.1], 0.0), "safety_distance"),
        (lambda: ultrasonic_amplitude([0.1], 0.2, gain=-1.0), "gain"),
    ],
)
def test_bad_input_names_argument(call, name):
    with pytest.raises(ValueError, match=f"`{name}`"):
        call()


# -- figure ------------------------------------------------------------------------------
def test_fig5_is_written(tmp_path):
    from console.figures.psm_figures import write_psm_figures

    paths = write_psm_figures(tmp_path)
    assert [p.name for p in paths] == ["fig5_psm.png"]
    assert paths[0].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_held_ir_push_is_kept_while_the_others_relax_or_grow():
    from planner.psm import IRPushModel, PSMState, update_ir_push

    model = IRPushModel(growth_rate=0.2, cap=0.1, relax_rate=0.1)
    state = PSMState(np.array([0.05, 0.05, 0.05]))
    detected = np.array([True, False, False])
    held = np.array([False, True, False])
    new = update_ir_push(state, detected, 0.1, model, held).amplitudes
    np.testing.assert_allclose(new, [0.07, 0.05, 0.04])  # grow 0.2·0.1, keep, relax 0.1·0.1
    with pytest.raises(ValueError, match="held"):
        update_ir_push(state, detected, 0.1, model, np.array([1, 0, 0]))


# -- fast internal paths -----------------------------------------------------------------
def test_planners_of_different_references_share_nothing_but_the_static_weights():
    """The response weights depend on the sensors and the grid only (memoised); the
    directions and the resampled reference follow each reference."""
    rng = np.random.default_rng(11)
    rf = ResponseFunction.triangle(W_DEFAULT)
    side = np.where(np.arange(31) % 2 == 0, 1.0, -1.0)
    for _ in range(3):
        ref = random_reference(rng, 80)
        p = PSMPlanner(ref, SENSORS, side, rf, n=60)
        s, pts, th = resample(ref, 60)
        np.testing.assert_allclose(p.reference.points, pts, rtol=0, atol=1e-15)
        np.testing.assert_allclose(p.reference.theta, th, rtol=0, atol=1e-15)
        want_w = lobe("triangle", s[:, None] - SENSORS[None, :], W_DEFAULT)
        want_w *= taper(s, "pose", "position", W_DEFAULT)[:, None]
        np.testing.assert_allclose(p.weights, want_w, rtol=0, atol=1e-12)
        th_k = np.interp(SENSORS, ref.s, ref.theta)
        want_d = -side[:, None] * np.column_stack([np.cos(th_k), -np.sin(th_k)])
        np.testing.assert_allclose(p.directions, want_d, rtol=0, atol=1e-15)
        for arr in (p.reference.s, p.reference.points, p.reference.theta, p.reference.stretch):
            assert not arr.flags.writeable


def test_reference_with_negative_start_is_still_rejected():
    s = np.linspace(-0.5, 1.0, 21)
    ref = Backbone(s, np.column_stack([np.zeros(21), s]), np.zeros(21), np.ones(21))
    with pytest.raises(ValueError, match="`s`"):
        PSMPlanner(ref, [0.5], [1.0], ResponseFunction.triangle(0.2))


def test_result_built_directly_derives_the_same_shape_as_the_planner_result():
    p = _planner()
    r = p.deform([0.07])
    fields = {f.name: getattr(r, f.name) for f in dataclasses.fields(r)}
    direct = type(r)(**fields)
    assert direct.segment_rotation.tobytes() == r.segment_rotation.tobytes()
    assert direct.theta.tobytes() == r.theta.tobytes()
    ref = Backbone.from_points(r.points, s=r.reference.s, theta=r.theta)
    for bb in (direct.backbone, r.backbone):
        assert bb.points.tobytes() == ref.points.tobytes()
        np.testing.assert_allclose(bb.stretch, ref.stretch, rtol=1e-15)


@pytest.mark.parametrize("dt", [0.01, np.float64(0.01), 1, 0.0])
def test_ir_push_result_is_a_valid_read_only_state(dt):
    model = IRPushModel(growth_rate=0.2, cap=0.1, relax_rate=0.05)
    state = PSMState(np.array([0.0, 0.02, 0.1, 0.03]))
    out = update_ir_push(state, np.array([True, True, False, False]), dt, model)
    a, g, r = state.amplitudes, 0.2 * float(dt), 0.05 * float(dt)
    want = [min(0.1, a[0] + g), min(0.1, a[1] + g), max(0.0, a[2] - r), max(0.0, a[3] - r)]
    want = [0.0 if (i >= 2 and w < 1e-4) else w for i, w in enumerate(want)]
    np.testing.assert_allclose(out.amplitudes, want, rtol=0, atol=1e-15)
    assert isinstance(out, PSMState) and not out.amplitudes.flags.writeable


def test_ir_push_with_a_model_subclass_is_checked():
    class Wild(IRPushModel):
        pass

    out = update_ir_push(PSMState.zeros(1), np.array([True]), 0.01, Wild())
    assert out.amplitudes[0] == pytest.approx(0.002)
