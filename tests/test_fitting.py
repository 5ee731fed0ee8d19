"""Fitting backbones to the VGT arm, against closed forms and independent geometry.

References: a straight backbone (nominal legs), a circular arc (leg lengths are chords of
concentric circles), a uniformly stretched straight backbone, and frames read off the
backbone with ``Backbone.at`` chained again with 3x3 homogeneous transforms.
"""

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from planner.backbone import Backbone
from planner.fitting import FitResult, fit_backbone
from planner.mechanism import VGTSpec, chain_forward
from planner.modes import ModalShape, ModeSet

SPEC = VGTSpec.paper()
L = SPEC.length
W = SPEC.plate_width
H = SPEC.bay_height
FOURIER = ModeSet.fourier(5)


def arc_backbone(kappa, n=100):
    """Exact circular arc θ = κ s (κ > 0 turns clockwise, towards +x), nodes on the arc."""
    s = np.linspace(0.0, L, n + 1)
    pts = np.column_stack([(1.0 - np.cos(kappa * s)) / kappa, np.sin(kappa * s) / kappa])
    return Backbone.from_points(pts, s=s, theta=kappa * s)


def arc_legs(kappa):
    """Legs of one bay of the arc: chords of radii R ± w/2 over the bay angle φ = |κ| h.

    Turning right (κ > 0) the left nodes lie on the outer circle; turning left the right
    ones do. The diagonal joins an inner node to an outer one either way.
    """
    r, phi = 1.0 / abs(kappa), abs(kappa) * H
    outer, inner = r + 0.5 * W, r - 0.5 * W
    chord_out, chord_in = 2.0 * outer * math.sin(0.5 * phi), 2.0 * inner * math.sin(0.5 * phi)
    diagonal = math.sqrt(outer**2 + inner**2 - 2.0 * outer * inner * math.cos(phi))
    sides = [chord_out, chord_in] if kappa > 0 else [chord_in, chord_out]
    return np.array([*sides, diagonal])


def homogeneous(x, y, theta):
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, x], [-s, c, y], [0.0, 0.0, 1.0]])


def gentle_backbone(a):
    return Backbone.from_modes(ModalShape(FOURIER, np.asarray(a)), L, 200)


def test_straight_backbone_gives_nominal_legs_and_zero_usage():
    fit = fit_backbone(Backbone.straight(L), SPEC)
    assert isinstance(fit, FitResult)
    np.testing.assert_allclose(fit.legs, np.tile(SPEC.nominal_legs, (10, 1)), atol=1e-13)
    np.testing.assert_allclose(fit.usage, 0.0, atol=1e-12)
    assert not fit.any_clamped and fit.clamped_bays.size == 0
    assert fit.max_position_error < 1e-13 and fit.max_angle_error < 1e-13
    assert fit.end_pose.y == pytest.approx(4.88, abs=1e-13)


@pytest.mark.parametrize("kappa", [0.1, 0.3, -0.4])
def test_arc_legs_match_the_closed_form(kappa):
    fit = fit_backbone(arc_backbone(kappa), SPEC)
    np.testing.assert_allclose(fit.legs, np.tile(arc_legs(kappa), (10, 1)), rtol=0, atol=1e-12)
    assert not fit.any_clamped
    assert fit.max_position_error < 1e-12 and fit.max_angle_error < 1e-12
    r = 1.0 / kappa
    end = fit.end_pose
    assert end.x == pytest.approx(r * (1 - math.cos(kappa * L)), abs=1e-12)
    assert end.y == pytest.approx(r * math.sin(kappa * L), abs=1e-12)
    assert end.theta == pytest.approx(kappa * L, abs=1e-12)


def test_fit_is_invariant_to_a_rigid_motion_of_the_curve():
    """An arc moved to start at (0.3, −0.2) and turned by 0.25 rad: same legs, same frames."""
    arc = arc_backbone(0.3)
    c, s_ = math.cos(0.25), math.sin(0.25)
    rot = np.array([[c, s_], [-s_, c]])  # clockwise by 0.25 rad, as θ
    pts = arc.points @ rot.T + [0.3, -0.2]
    moved = Backbone.from_points(pts, s=arc.s, theta=arc.theta + 0.25)
    fit = fit_backbone(moved, SPEC)
    np.testing.assert_allclose(fit.legs, np.tile(arc_legs(0.3), (10, 1)), rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.frames[:, :2], pts[::10], rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.frames[:, 2], arc.theta[::10] + 0.25, rtol=0, atol=1e-12)


def test_stretched_backbone_is_read_at_its_own_parameter():
    """A PSM-style straight backbone stretched by 5 %: bays 5 % taller."""
    s = np.linspace(0.0, L, 101)
    pts = np.column_stack([np.zeros_like(s), 1.05 * s])
    fit = fit_backbone(Backbone.from_points(pts, s=s), SPEC)
    h = 1.05 * H
    np.testing.assert_allclose(fit.legs, np.tile([h, h, math.hypot(W, h)], (10, 1)), atol=1e-13)
    np.testing.assert_allclose(fit.usage[:, 0], 0.05 * H / SPEC.half_stroke[0], atol=1e-12)
    assert fit.end_pose.y == pytest.approx(1.05 * L, abs=1e-12)


@given(st.lists(st.floats(-0.15, 0.15), min_size=5, max_size=5))
def test_fit_then_forward_reproduces_gentle_backbones(a):
    bb = gentle_backbone(a)
    fit = fit_backbone(bb, SPEC)
    assert not fit.any_clamped
    frames = bb.at(SPEC.stations)
    np.testing.assert_allclose(fit.target[:, :2], frames.points, atol=1e-15)
    # chain the commanded legs again, independently: homogeneous transforms
    state = chain_forward(fit.legs, SPEC, base=fit.target[0])
    t = homogeneous(*fit.target[0])
    for i in range(10):
        t = t @ homogeneous(*state.relative[i])
        np.testing.assert_allclose(t[:2, 2], frames.points[i + 1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(state.frames[:, 2], frames.theta, rtol=0, atol=1e-12)
    np.testing.assert_allclose(fit.frames, state.frames, rtol=0, atol=1e-12)
    assert fit.max_position_error < 1e-12 and fit.max_angle_error < 1e-12
    assert np.all(fit.usage < 1.0)


@given(st.lists(st.floats(-6.0, 6.0), min_size=5, max_size=5))
def test_clamping_never_leaves_the_strokes(a):
    fit = fit_backbone(gentle_backbone(a), SPEC)
    lo, hi = SPEC.leg_min + SPEC.stroke_margin, SPEC.leg_max - SPEC.stroke_margin
    assert np.all(np.isfinite(fit.legs)) and np.all(np.isfinite(fit.frames))
    assert np.all(fit.legs >= lo - 1e-15) and np.all(fit.legs <= hi + 1e-15)
    assert np.all(fit.usage <= 1.0)
    outside = (fit.legs_ideal < lo) | (fit.legs_ideal > hi)
    np.testing.assert_array_equal(fit.clamped, outside)
    np.testing.assert_array_equal(fit.legs[~outside], fit.legs_ideal[~outside])
    assert np.all(fit.realisable)  # the paper spec is regular within its strokes
    # the realised frames are the forward kinematics of the commands, wherever clamped
    state = chain_forward(fit.legs, SPEC, base=fit.target[0])
    np.testing.assert_allclose(fit.frames, state.frames, atol=1e-12)


def test_strong_curve_is_clamped_and_reports_its_error():
    fit = fit_backbone(arc_backbone(1.5), SPEC)  # bay angle 0.73 rad: beyond the side stroke
    assert fit.any_clamped
    np.testing.assert_array_equal(fit.clamped_bays, np.arange(10))
    assert np.all(fit.demand[:, :2].max(axis=1) > 1.0)
    hi = SPEC.leg_max - SPEC.stroke_margin
    lo = SPEC.leg_min + SPEC.stroke_margin
    np.testing.assert_allclose(fit.legs[:, 0], hi[0])  # the outer (left) side at its limit
    np.testing.assert_allclose(fit.legs[:, 1], lo[1])  # the inner (right) side at its limit
    assert fit.max_position_error > 0.01
    err = fit.end_error
    assert np.hypot(err[0], err[1]) == pytest.approx(fit.position_error[-1], rel=1e-12)


def test_fixed_base_absorbs_the_backbone_start():
    """With the base fixed at the origin, a backbone that starts rotated is met from plate 1."""
    s = np.linspace(0.0, L, 101)
    theta = 0.1 + 0.0 * s
    pts = np.column_stack([np.sin(0.1) * s, np.cos(0.1) * s])
    fit = fit_backbone(Backbone.from_points(pts, s=s, theta=theta), SPEC, base=(0.0, 0.0, 0.0))
    assert fit.angle_error[0] == pytest.approx(0.1, abs=1e-14)
    np.testing.assert_allclose(fit.position_error[1:], 0.0, atol=1e-12)
    np.testing.assert_allclose(fit.angle_error[1:], 0.0, atol=1e-12)


def test_chain_of_a_fit_draws_the_realised_truss():
    fit = fit_backbone(gentle_backbone([0.1, 0.05, -0.05, 0.02, 0.0]), SPEC)
    seg = fit.chain().segments()
    assert seg.shape == (41, 2, 2)
    lengths = np.linalg.norm(seg[11:, 1] - seg[11:, 0], axis=-1).reshape(10, 3)
    np.testing.assert_allclose(lengths, fit.legs, atol=1e-12)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"backbone": "curve"}, "backbone"),
        ({"backbone": Backbone.straight(4.0)}, "backbone"),
        ({"spec": None}, "spec"),
        ({"base": (0.0, 0.0)}, "base"),
        ({"base": (0.0, np.nan, 0.0)}, "base"),
        ({"length_rtol": -1.0}, "length_rtol"),
    ],
)
def test_bad_input_names_the_argument(kwargs, name):
    args = {"backbone": Backbone.straight(L), "spec": SPEC}
    args.update(kwargs)
    with pytest.raises(ValueError, match=f"`{name}`"):
        fit_backbone(**args)


# -- lazily chained frames ---------------------------------------------------------------
@pytest.mark.parametrize("base", [None, (0.02, -0.01, 0.03)])
def test_fit_frames_on_first_access_equal_the_chain_of_the_commands(base):
    """``relative`` and ``frames`` of a fit are computed when first read: they equal the
    forward kinematics of the clamped commands chained from the base (chain_forward)."""
    fit = fit_backbone(arc_backbone(1.5), SPEC, base=None if base is None else np.array(base))
    assert "frames" not in fit.__dict__  # not computed yet
    start = fit.target[0] if base is None else np.array(base)
    chain = chain_forward(fit.legs, SPEC, base=start)
    assert fit.frames.tobytes() == chain.frames.tobytes()
    assert fit.relative.tobytes() == chain.relative.tobytes()
    assert fit.frames is fit.frames  # cached
    assert not fit.frames.flags.writeable and not fit.relative.flags.writeable
    with pytest.raises(AttributeError, match="no_such_field"):
        fit.no_such_field  # noqa: B018


def test_fit_keeps_its_own_copy_of_the_base():
    base = np.array([0.02, -0.01, 0.03])
    fit = fit_backbone(arc_backbone(1.5), SPEC, base=base)
    base[:] = 9.0  # mutated before the frames are first read
    np.testing.assert_array_equal(fit.frames[0], [0.02, -0.01, 0.03])


def test_fit_result_built_directly_keeps_its_fields():
    fit = fit_backbone(arc_backbone(1.0), SPEC)
    copy = FitResult(fit.spec, fit.target, fit.legs_ideal, fit.legs, fit.relative, fit.frames)
    assert copy.frames is fit.frames and copy.relative is fit.relative
    assert copy.end_pose == fit.end_pose
