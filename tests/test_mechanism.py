"""VGT bay and chain kinematics against independent geometry.

References are computed here, independently of planner.mechanism: plate nodes from the
frame convention written out with explicit n/u vectors, node distances, 3x3 homogeneous
transforms for chaining, and closed-form leg lengths of a sheared (parallelogram) bay.
"""

import math

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from planner.backbone import Backbone
from planner.mechanism import (
    LEG_NAMES,
    BaySingularity,
    VGTSpec,
    bay_forward,
    bay_inverse,
    chain_forward,
    clamp_legs,
    compose_frames,
    plate_nodes,
    relative_frames,
    stroke_usage,
    truss_segments,
)

SPEC = VGTSpec.paper()
W = SPEC.plate_width
H = SPEC.bay_height


# -- independent geometry -------------------------------------------------------------------
def frame_nodes(x, y, theta, w):
    """Left and right plate nodes of a frame: p ∓ (w/2) n, n = (cos θ, −sin θ)."""
    p = np.array([x, y])
    n = np.array([math.cos(theta), -math.sin(theta)])
    return p - 0.5 * w * n, p + 0.5 * w * n


def reference_legs(rel, w):
    """Leg lengths of a relative frame: distances between base and top nodes."""
    bl, br = frame_nodes(0.0, 0.0, 0.0, w)
    tl, tr = frame_nodes(*rel, w)
    return np.array([np.linalg.norm(tl - bl), np.linalg.norm(tr - br), np.linalg.norm(tr - bl)])


def homogeneous(x, y, theta):
    """3x3 transform mapping local (a, b, 1) to world: columns n(θ), u(θ), p."""
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, x], [-s, c, y], [0.0, 0.0, 1.0]])


def within_strokes(legs, spec=SPEC):
    legs = np.asarray(legs)
    return bool(np.all(legs >= spec.leg_min) and np.all(legs <= spec.leg_max))


frames_st = st.tuples(
    st.floats(-0.12, 0.12), st.floats(0.36, 0.62), st.floats(-0.6, 0.6)
)  # (dx, dy, dθ) around the nominal bay
legs_st = st.tuples(
    st.floats(SPEC.side_min, SPEC.side_max),
    st.floats(SPEC.side_min, SPEC.side_max),
    st.floats(SPEC.diagonal_min, SPEC.diagonal_max),
)


# -- the spec ------------------------------------------------------------------------------
def test_paper_spec_dimensions():
    assert SPEC.n_bays == 10  # paper §4.1
    assert SPEC.length == pytest.approx(4.88)  # ~16 ft
    assert SPEC.length == pytest.approx(16 * 0.3048, rel=1e-3)
    np.testing.assert_allclose(SPEC.stations, np.arange(11) * 0.488, atol=1e-15)
    np.testing.assert_allclose(SPEC.nominal_legs, [H, H, math.hypot(W, H)])
    np.testing.assert_allclose(SPEC.leg_mid, SPEC.nominal_legs, atol=1e-15)
    assert SPEC.regular_within_strokes
    assert LEG_NAMES == ("left", "right", "diagonal")


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"plate_width": -0.3}, "plate_width"),
        ({"plate_width": 0.0}, "plate_width"),
        ({"side_min": 0.6}, "side_min"),
        ({"side_max": 0.388}, "side_min"),
        ({"diagonal_min": 0.7}, "diagonal_min"),
        ({"side_min": -0.1}, "side_min"),
        ({"stroke_margin": -0.001}, "stroke_margin"),
        ({"stroke_margin": 0.1}, "stroke_margin"),
        ({"singular_quality": 1.5}, "singular_quality"),
        ({"singular_quality": 0.0}, "singular_quality"),
        ({"n_bays": 0}, "n_bays"),
        ({"n_bays": 2.5}, "n_bays"),
        ({"diagonal_max": 0.55}, "diagonal"),  # nominal diagonal outside the stroke
        ({"plate_width": float("nan")}, "plate_width"),
    ],
)
def test_spec_validation_names_the_field(change, field):
    fields = {f: getattr(SPEC, f) for f in SPEC.__dataclass_fields__}
    fields.update(change)
    with pytest.raises(ValueError, match=field):
        VGTSpec(**fields)


def test_centred_constructor_rejects_negative_width():
    with pytest.raises(ValueError, match="plate_width"):
        VGTSpec.centred(
            n_bays=10,
            plate_width=-0.3,
            bay_height=0.488,
            side_stroke=0.1,
            diagonal_stroke=0.1,
            stroke_margin=0.005,
            singular_quality=0.1,
        )


def test_regular_within_strokes_detects_a_spec_with_flat_corners():
    wide = VGTSpec.centred(
        n_bays=10,
        plate_width=0.3,
        bay_height=0.488,
        side_stroke=0.2,
        diagonal_stroke=0.2,
        stroke_margin=0.005,
        singular_quality=0.1,
    )
    assert not wide.regular_within_strokes
    # the corner that breaks it: shortest left leg, longest diagonal (triangle 2)
    legs = [wide.side_min, wide.nominal_legs[1], wide.diagonal_max]
    assert legs[2] > legs[0] + wide.plate_width
    assert not bay_forward(legs, wide).realisable


# -- one bay --------------------------------------------------------------------------------
def test_nominal_bay_is_a_rectangle():
    out = bay_forward(SPEC.nominal_legs, SPEC)
    np.testing.assert_allclose(out.relative, [0.0, H, 0.0], atol=1e-15)
    assert not out.singular and out.realisable
    np.testing.assert_allclose(bay_inverse([0.0, H, 0.0], SPEC), SPEC.nominal_legs, atol=1e-15)


def test_sheared_bay_closed_form():
    """A parallelogram bay (top shifted by dx, not rotated): legs in closed form."""
    dx, dy = 0.07, 0.45
    legs = [math.hypot(dx, dy), math.hypot(dx, dy), math.hypot(W + dx, dy)]
    np.testing.assert_allclose(bay_inverse([dx, dy, 0.0], SPEC), legs, rtol=1e-15)
    np.testing.assert_allclose(bay_forward(legs, SPEC).relative, [dx, dy, 0.0], atol=1e-14)


def test_rotated_bay_convention():
    """Shortening the right leg turns the top plate clockwise (θ > 0, towards +x)."""
    legs = SPEC.nominal_legs - [0.0, 0.05, 0.0]
    rel = bay_forward(legs, SPEC).relative
    assert rel[2] > 0.0
    assert rel[0] > 0.0  # the top plate centre moves to the right of the base centre


@given(frames_st)
def test_inverse_equals_independent_node_distances(rel):
    np.testing.assert_allclose(bay_inverse(rel, SPEC), reference_legs(rel, W), rtol=1e-14)


@given(legs_st)
def test_forward_nodes_reproduce_the_legs(legs):
    """FK frame → nodes (independent) → distances equal the legs; ordinary assembly mode."""
    out = bay_forward(legs, SPEC)
    assert out.realisable
    np.testing.assert_allclose(reference_legs(out.relative, W), legs, rtol=0, atol=1e-12)
    bl, _ = frame_nodes(0.0, 0.0, 0.0, W)
    tl, tr = frame_nodes(*out.relative, W)
    assert tr[1] > 0.0  # top-right above the base plate
    d, q = tr - bl, tl - bl
    assert d[0] * q[1] - d[1] * q[0] > 0.0  # top-left on the left of the diagonal


@given(frames_st)
def test_round_trip_frame_legs_frame(rel):
    legs = reference_legs(rel, W)
    assume(within_strokes(legs))
    out = bay_forward(bay_inverse(rel, SPEC), SPEC)
    np.testing.assert_allclose(out.relative, rel, rtol=0, atol=1e-12)


@given(legs_st)
def test_round_trip_legs_frame_legs(legs):
    rel = bay_forward(legs, SPEC).relative
    np.testing.assert_allclose(bay_inverse(rel, SPEC), legs, rtol=0, atol=1e-12)


def test_forward_is_vectorised_over_bays():
    rng = np.random.default_rng(3)
    legs = rng.uniform(SPEC.leg_min, SPEC.leg_max, (50, 3))
    batch = bay_forward(legs, SPEC)
    assert batch.relative.shape == (50, 3) and batch.quality.shape == (50,)
    for i in (0, 17, 49):
        np.testing.assert_array_equal(batch.relative[i], bay_forward(legs[i], SPEC).relative)
    np.testing.assert_allclose(bay_inverse(batch.relative, SPEC), legs, atol=1e-12)


def test_quality_of_the_nominal_bay():
    """q = 4√3 A / (a² + b² + c²) of the triangle (w, h, sqrt(w² + h²))."""
    a2 = W**2 + H**2
    expected = 4 * math.sqrt(3) * (0.5 * W * H) / (W**2 + H**2 + a2)
    assert float(bay_forward(SPEC.nominal_legs, SPEC).quality) == pytest.approx(expected, 1e-14)


def heron_quality(a, b, c):
    """4√3 A / (a² + b² + c²) with A from Heron's formula (0 if no triangle)."""
    p = 0.5 * (a + b + c)
    area2 = p * (p - a) * (p - b) * (p - c)
    return 4 * math.sqrt(3) * math.sqrt(max(area2, 0.0)) / (a * a + b * b + c * c)


@given(legs_st)
def test_quality_is_the_worse_of_the_two_triangles(legs):
    l1, l2, l3 = legs
    expected = min(heron_quality(W, l2, l3), heron_quality(l3, l1, W))
    assert float(bay_forward(legs, SPEC).quality) == pytest.approx(expected, rel=1e-9, abs=1e-12)


# -- singular cases ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("legs", "realisable"),
    [
        ([H, 0.4, 0.4 + W], True),  # triangle 1 flat: l3 = l2 + w (top-right on the base line)
        ([0.35, H, 0.35 + W], True),  # triangle 2 flat: l3 = l1 + w (top plate on the diagonal)
        ([H, 0.4, 0.4 + W + 0.05], False),  # triangle inequality violated in triangle 1
        ([0.3, H, 0.3 + W + 0.05], False),  # ... in triangle 2
        ([H, H, 0.01], False),  # diagonal far too short
        ([2.0, H, 0.5], False),  # left leg far too long
    ],
)
def test_flattened_or_unrealisable_bay_is_reported_never_nan(legs, realisable):
    out = bay_forward(legs, SPEC)
    assert np.all(np.isfinite(out.relative))
    assert out.singular
    assert float(out.quality) == pytest.approx(0.0, abs=1e-6)
    if not realisable:
        assert not out.realisable
    with pytest.raises(BaySingularity) as info:
        bay_forward(np.array([SPEC.nominal_legs, legs]), SPEC, strict=True)
    assert info.value.bays == (1,)
    assert isinstance(info.value, ValueError)


def test_near_flat_bay_below_threshold_is_singular_above_is_not():
    # triangle 1 sides (w, l2, l3) with l3 = l2 + w − δ: quality grows with δ
    qualities = []
    for delta in (1e-6, 1e-4, 1e-2, 5e-2):
        out = bay_forward([H, 0.4, 0.4 + W - delta], SPEC)
        qualities.append(float(out.quality))
        assert bool(out.singular) == (qualities[-1] < SPEC.singular_quality)
    assert qualities == sorted(qualities)
    assert qualities[0] < SPEC.singular_quality < qualities[-1]


@given(st.lists(st.floats(1e-3, 3.0), min_size=3, max_size=3))
def test_forward_of_any_positive_legs_is_finite(legs):
    out = bay_forward(legs, SPEC)
    assert np.all(np.isfinite(out.relative)) and np.isfinite(out.quality)
    assert 0.0 <= float(out.quality) <= 1.0 + 1e-12
    if not out.realisable:
        assert out.singular


def test_chain_strict_reports_the_singular_bay_index():
    legs = np.tile(SPEC.nominal_legs, (10, 1))
    legs[6] = [H, 0.4, 0.4 + W + 0.05]
    state = chain_forward(legs, SPEC)
    assert np.all(np.isfinite(state.frames))
    np.testing.assert_array_equal(np.flatnonzero(state.singular), [6])
    assert not state.realisable[6]
    with pytest.raises(BaySingularity, match="6"):
        chain_forward(legs, SPEC, strict=True)


# -- the chain ---------------------------------------------------------------------------------
def test_straight_chain():
    state = chain_forward(np.tile(SPEC.nominal_legs, (10, 1)), SPEC)
    expected = np.zeros((11, 3))
    expected[:, 1] = SPEC.stations
    np.testing.assert_allclose(state.frames, expected, atol=1e-14)
    end = state.end_pose
    assert (end.x, end.y, end.theta) == pytest.approx((0.0, 4.88, 0.0), abs=1e-14)
    np.testing.assert_allclose(state.usage, 0.0, atol=1e-12)


def test_chain_against_homogeneous_transforms():
    rng = np.random.default_rng(11)
    legs = rng.uniform(SPEC.command_min, SPEC.command_max, (10, 3))
    base = (0.2, -0.1, 0.3)
    state = chain_forward(legs, SPEC, base=base)
    t = homogeneous(*base)
    frames = [np.array(base)]
    theta = base[2]
    for i in range(10):
        rel = state.relative[i]
        np.testing.assert_allclose(reference_legs(rel, W), legs[i], atol=1e-12)
        t = t @ homogeneous(*rel)
        theta += rel[2]
        frames.append(np.array([t[0, 2], t[1, 2], theta]))
        assert t[0, 0] == pytest.approx(math.cos(theta), abs=1e-12)
    np.testing.assert_allclose(state.frames, np.array(frames), atol=1e-12)


def test_nodes_segments_and_backbone_of_a_chain():
    rng = np.random.default_rng(5)
    legs = rng.uniform(SPEC.command_min, SPEC.command_max, (10, 3))
    state = chain_forward(legs, SPEC)
    nodes = state.nodes
    assert nodes.shape == (11, 2, 2)
    for j in (0, 4, 10):
        left, right = frame_nodes(*state.frames[j], W)
        np.testing.assert_allclose(nodes[j], [left, right], atol=1e-14)
    seg = state.segments()
    assert seg.shape == (10 * 3 + 11, 2, 2)
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=-1)
    np.testing.assert_allclose(length[:11], W, atol=1e-12)  # plates
    np.testing.assert_allclose(length[11:].reshape(10, 3), legs, atol=1e-12)  # legs
    np.testing.assert_array_equal(seg, truss_segments(state.frames, SPEC))
    np.testing.assert_array_equal(nodes, plate_nodes(state.frames, SPEC))
    bb = state.backbone()
    np.testing.assert_allclose(bb.points, state.frames[:, :2])
    np.testing.assert_allclose(bb.theta, state.frames[:, 2])
    np.testing.assert_allclose(bb.s, SPEC.stations)


def test_compose_and_relative_frames_are_inverse():
    rng = np.random.default_rng(2)
    rel = np.column_stack(
        [rng.normal(0, 0.05, 10), rng.uniform(0.4, 0.6, 10), rng.normal(0, 0.3, 10)]
    )
    frames = compose_frames(rel, base=(1.0, 2.0, -0.4))
    np.testing.assert_allclose(frames[0], [1.0, 2.0, -0.4])
    np.testing.assert_allclose(relative_frames(frames), rel, atol=1e-13)
    # transposed (non-contiguous) input is accepted
    np.testing.assert_allclose(relative_frames(np.asfortranarray(frames)), rel, atol=1e-13)


def test_stroke_usage_and_clamp():
    mid, half = SPEC.leg_mid, SPEC.half_stroke
    legs = np.array([mid, mid + half, mid - 0.5 * half, mid + 2.0 * half])
    np.testing.assert_allclose(stroke_usage(legs, SPEC), [[0] * 3, [1] * 3, [0.5] * 3, [2] * 3])
    out, moved = clamp_legs(legs, SPEC)
    np.testing.assert_array_equal(moved, [[False] * 3, [True] * 3, [False] * 3, [True] * 3])
    np.testing.assert_allclose(out[1], SPEC.leg_max - SPEC.stroke_margin)
    np.testing.assert_allclose(out[3], SPEC.leg_max - SPEC.stroke_margin)


# -- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("call", "name"),
    [
        (lambda: bay_forward([0.4, 0.4], SPEC), "legs"),
        (lambda: bay_forward(np.ones((4, 2)), SPEC), "legs"),
        (lambda: bay_forward([0.4, np.nan, 0.5], SPEC), "legs"),
        (lambda: bay_forward([0.4, np.inf, 0.5], SPEC), "legs"),
        (lambda: bay_forward([0.4, -0.4, 0.5], SPEC), "legs"),
        (lambda: bay_forward([0.4, 0.4, 0.5], "paper"), "spec"),
        (lambda: bay_inverse([0.0, 0.4], SPEC), "relative"),
        (lambda: bay_inverse([0.0, np.nan, 0.0], SPEC), "relative"),
        (lambda: chain_forward(np.ones((9, 3)) * 0.5, SPEC), "legs"),
        (lambda: chain_forward(np.ones((10, 3)) * 0.5, SPEC, base=(0, 0)), "base"),
        (lambda: chain_forward(np.full((10, 3), np.nan), SPEC), "legs"),
        (lambda: compose_frames(np.ones((3, 2))), "relative"),
        (lambda: relative_frames(np.ones((1, 3))), "frames"),
        (lambda: plate_nodes(np.ones((3, 4)), SPEC), "frames"),
        (lambda: stroke_usage([[0.4, 0.4]], SPEC), "legs"),
        (lambda: clamp_legs([0.4, 0.4, "x"], SPEC), "legs"),
    ],
)
def test_bad_input_names_the_argument(call, name):
    with pytest.raises(ValueError, match=f"`{name}`|{name}"):
        call()


# -- the unchecked fast path of chain_forward --------------------------------------------
def test_chain_forward_fast_path_equals_the_checked_path():
    """An owned float64 (n, 3) array takes the fast path; a list and a Fortran-ordered or
    float32 array go through the checked conversion: the same chain bit for bit."""
    rng = np.random.default_rng(3)
    legs = SPEC.nominal_legs + rng.uniform(-0.05, 0.05, (SPEC.n_bays, 3))
    fast = chain_forward(legs, SPEC)
    for other in (legs.tolist(), np.asfortranarray(legs)):
        slow = chain_forward(other, SPEC, base=[0.0, 0.0, 0.0])
        assert slow.frames.tobytes() == fast.frames.tobytes()
        assert slow.relative.tobytes() == fast.relative.tobytes()
    assert not np.shares_memory(fast.legs, legs)  # the state owns a copy
    assert not fast.legs.flags.writeable and not fast.frames.flags.writeable
    bb = fast.backbone()
    ref = Backbone.from_points(fast.frames[:, :2], s=SPEC.stations, theta=fast.frames[:, 2])
    assert bb.points.tobytes() == ref.points.tobytes()
    np.testing.assert_allclose(bb.stretch, ref.stretch, rtol=1e-15)  # lazily computed


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 0.0, -0.3])
def test_chain_forward_fast_path_rejects_bad_legs(bad):
    legs = np.tile(SPEC.nominal_legs, (SPEC.n_bays, 1))
    legs[4, 2] = bad
    with pytest.raises(ValueError, match="`legs`"):
        chain_forward(legs, SPEC)
    with pytest.raises(ValueError, match="`legs`"):
        chain_forward(legs.astype(np.float32), SPEC)
