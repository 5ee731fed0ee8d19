"""Bad input at the planning core's public boundary raises ValueError naming the argument."""

import numpy as np
import pytest

from planner import _checks
from planner.backbone import Backbone
from planner.kinematics import ModalKinematics, end_pose
from planner.modes import ModalShape, Mode, ModeSet
from planner.pose import Pose

NAN, INF = float("nan"), float("inf")
BAD_LENGTHS = [0.0, -1.0, NAN, INF, "abc", None, True]
BAD_COUNTS = [0, -3, 2.5, True, "10", None]


def zero(s):
    return np.zeros_like(s)


@pytest.mark.parametrize("length", BAD_LENGTHS)
def test_non_positive_or_non_numeric_length(length):
    shape = ModalShape(ModeSet.paper_five(), np.zeros(5))
    for call in (
        lambda: Backbone.from_shape_functions(zero, length),
        lambda: Backbone.from_modes(shape, length),
        lambda: Backbone.straight(length),
        lambda: ModalKinematics(ModeSet.paper_five(), length),
        lambda: end_pose(shape, length),
    ):
        with pytest.raises(ValueError, match=r"`length`"):
            call()


@pytest.mark.parametrize("n", BAD_COUNTS)
def test_grid_size_below_one_or_not_an_integer(n):
    shape = ModalShape(ModeSet.paper_five(), np.zeros(5))
    for call in (
        lambda: Backbone.from_shape_functions(zero, 1.0, n),
        lambda: Backbone.from_modes(shape, 1.0, n),
        lambda: Backbone.straight(1.0, n),
        lambda: ModalKinematics(ModeSet.paper_five(), 1.0, n),
    ):
        with pytest.raises(ValueError, match=r"`n` to be an integer >= 1"):
            call()


# -- shape functions -----------------------------------------------------------------------
@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"theta": lambda s: np.zeros(3)}, "theta"),
        ({"theta": lambda s: np.zeros((s.size, 2))}, "theta"),
        ({"theta": lambda s: s * NAN}, "theta"),
        ({"theta": lambda s: np.where(s > 0.5, INF, 0.0)}, "theta"),
        ({"theta": 0.3}, "theta"),
        ({"theta": lambda s: ["a"] * s.size}, "theta"),
        ({"stretch": lambda s: 0.0 * s}, "stretch"),
        ({"stretch": lambda s: 1.0 - 2.0 * s}, "stretch"),
        ({"stretch": lambda s: s * NAN}, "stretch"),
        ({"stretch": lambda s: np.ones(2)}, "stretch"),
        ({"stretch": 1.0}, "stretch"),
    ],
)
def test_bad_shape_functions(kwargs, name):
    args = {"theta": zero, "length": 1.0, "n": 10, **kwargs}
    with pytest.raises(ValueError, match=rf"`{name}"):
        Backbone.from_shape_functions(**args)


def test_from_modes_rejects_non_shape_and_non_positive_stretch():
    with pytest.raises(ValueError, match=r"`shape` to be a ModalShape"):
        Backbone.from_modes(np.zeros(5), 1.0)
    with pytest.raises(ValueError, match=r"`shape` to be a ModalShape"):
        end_pose([0.0] * 5, 1.0)
    squashed = ModalShape(ModeSet.fourier(2, 1), [0.0, 0.0, -1.0])  # l ≡ 0
    with pytest.raises(ValueError, match=r"`stretch`.*> 0"):
        Backbone.from_modes(squashed, 1.0)
    mk = ModalKinematics(ModeSet.fourier(2, 2), 1.0, 20)
    with pytest.raises(ValueError, match=r"`stretch`.*> 0"):
        mk.backbone([0.0, 0.0, 0.0, 1.5])  # l = 1 + 1.5 cos 2πσ < 0 near σ = 1/2


# -- points and grids ----------------------------------------------------------------------
GOOD_PTS = np.array([[0.0, 0.0], [0.0, 1.0], [0.5, 2.0]])


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"points": [0.0, 1.0, 2.0]}, r"`points` to have shape \(\*, 2\), got \(3,\)"),
        ({"points": np.zeros((3, 3))}, r"`points` to have shape \(\*, 2\), got \(3, 3\)"),
        ({"points": [[0.0, 0.0]]}, r"`points` to hold at least 2 nodes"),
        ({"points": [[0.0, 0.0], [NAN, 1.0]]}, r"`points` to be finite"),
        ({"points": [[0.0, 0.0], [0.0, 1.0], [0.0, 1.0]]}, r"`points` to be distinct"),
        ({"s": [0.0, 1.0]}, r"`s` to have shape \(3,\), got \(2,\)"),
        ({"s": [0.0, 1.0, 1.0]}, r"`s` to be strictly increasing"),
        ({"s": [0.0, 2.0, 1.0]}, r"`s` to be strictly increasing"),
        ({"s": [0.0, 1.0, INF]}, r"`s` to be finite"),
        ({"theta": [0.0, 0.1]}, r"`theta` to have shape \(3,\)"),
        ({"theta": [0.0, NAN, 0.1]}, r"`theta` to be finite"),
    ],
)
def test_from_points_bad_input(kwargs, match):
    args = {"points": GOOD_PTS, **kwargs}
    with pytest.raises(ValueError, match=match):
        Backbone.from_points(**args)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("s", [0.0], r"`s` to hold at least 2 nodes"),
        ("s", [0.0, 0.0, 1.0], r"`s` to be strictly increasing"),
        ("s", [[0.0, 0.5, 1.0]], r"`s` to have shape \(\*,\)"),
        ("points", np.zeros((2, 2)), r"`points` to have shape \(3, 2\), got \(2, 2\)"),
        ("theta", np.zeros(4), r"`theta` to have shape \(3,\), got \(4,\)"),
        ("theta", [0.0, INF, 0.0], r"`theta` to be finite"),
        ("stretch", [1.0, 0.0, 1.0], r"`stretch`.*> 0"),
        ("stretch", [1.0, -1.0, 1.0], r"`stretch`.*> 0"),
        ("stretch", [1.0, NAN, 1.0], r"`stretch` to be finite"),
    ],
)
def test_backbone_constructor_bad_fields(field, value, match):
    fields = {
        "s": np.linspace(0, 1, 3),
        "points": np.zeros((3, 2)),
        "theta": np.zeros(3),
        "stretch": np.ones(3),
    }
    fields[field] = value
    with pytest.raises(ValueError, match=match):
        Backbone(**fields)


@pytest.mark.parametrize(
    ("s", "match"),
    [
        (-0.1, r"`s` to lie in \[0, L\]"),
        (2.0 + 1e-6, r"`s` to lie in \[0, L\]"),
        ([0.5, 3.0], r"`s` to lie in \[0, L\]"),
        (NAN, r"`s` to be finite"),
        ([[0.5]], r"`s` to have shape \(k,\)"),
        ("x", r"`s` to be numeric"),
    ],
)
def test_backbone_at_outside_or_bad(s, match):
    with pytest.raises(ValueError, match=match):
        Backbone.straight(2.0, 10).at(s)


def test_backbone_at_accepts_the_closed_interval():
    fr = Backbone.straight(2.0, 10).at([0.0, 2.0])
    np.testing.assert_allclose(fr.points, [[0.0, 0.0], [0.0, 2.0]])


# -- modes -------------------------------------------------------------------------------
def test_mode_set_construction_errors():
    with pytest.raises(ValueError, match=r"`theta` modes to hold at least one mode"):
        ModeSet(())
    with pytest.raises(ValueError, match=r"`theta` modes to hold at least one mode"):
        ModeSet.from_functions([], [lambda s: s])
    with pytest.raises(ValueError, match=r"every mode to be a Mode, got function"):
        ModeSet((lambda s: s,))
    with pytest.raises(ValueError, match=r"`n_theta` to be an integer >= 1"):
        ModeSet.fourier(0)
    with pytest.raises(ValueError, match=r"`n_theta` to be an integer >= 1"):
        ModeSet.fourier(3.0)
    with pytest.raises(ValueError, match=r"`n_stretch` to be an integer >= 0"):
        ModeSet.fourier(3, -1)


def test_mode_evaluation_errors():
    ms = ModeSet.fourier(3, 2)
    with pytest.raises(ValueError, match=r"`sigma` to be finite"):
        ms.theta_matrix([0.0, NAN])
    with pytest.raises(ValueError, match=r"`sigma` to be finite"):
        ms.stretch_matrix([INF])
    with pytest.raises(ValueError, match=r"`sigma` to have shape \(k,\), got \(1, 2\)"):
        ms.theta_matrix([[0.1, 0.2]])
    bad = ModeSet.from_functions([lambda s: np.zeros(3)])
    with pytest.raises(ValueError, match=r"mode `phi1` to return shape \(5,\), got \(3,\)"):
        bad.theta_matrix(np.linspace(0, 1, 5))
    with pytest.raises(ValueError, match=r"mode `m`"):
        Mode("m", lambda s: np.zeros((2, 2)))(np.zeros(2))


@pytest.mark.parametrize(
    ("a", "match"),
    [
        (np.zeros(4), r"`a` to have shape \(5,\), got \(4,\)"),
        (np.zeros((5, 1)), r"`a` to have shape \(5,\), got \(5, 1\)"),
        (0.0, r"`a` to have shape \(5,\), got \(\)"),
        ([0.0, 0.0, NAN, 0.0, 0.0], r"`a` to be finite"),
        ([0.0, 0.0, 0.0, INF, 0.0], r"`a` to be finite"),
        (["a"] * 5, r"`a` to be numeric"),
    ],
)
def test_bad_participation_factors(a, match):
    ms = ModeSet.paper_five()
    with pytest.raises(ValueError, match=match):
        ModalShape(ms, a)
    mk = ModalKinematics(ms, 1.0, 10, [0.5])
    for call in (mk.evaluate, mk.end_pose, mk.grid_shape, mk.backbone):
        with pytest.raises(ValueError, match=match):
            call(a)


def test_modal_shape_needs_a_mode_set():
    with pytest.raises(ValueError, match=r"`modes` to be a ModeSet, got str"):
        ModalShape("paper", np.zeros(5))


# -- modal kinematics ---------------------------------------------------------------------
@pytest.mark.parametrize(
    ("query_s", "match"),
    [
        ([-0.01], r"`query_s` to lie in \[0, L\] = \[0, 2\] m"),
        ([1.0, 2.01], r"`query_s` to lie in \[0, L\]"),
        ([NAN], r"`query_s` to be finite"),
        ([[0.5]], r"`query_s` to have shape \(k,\)"),
        ("x", r"`query_s` to be numeric"),
    ],
)
def test_modal_kinematics_bad_query_points(query_s, match):
    with pytest.raises(ValueError, match=match):
        ModalKinematics(ModeSet.paper_five(), 2.0, 10, query_s)


def test_modal_kinematics_needs_a_mode_set():
    with pytest.raises(ValueError, match=r"`modes` to be a ModeSet, got list"):
        ModalKinematics([Mode("x", lambda s: s)], 1.0)


# -- pose and checks -----------------------------------------------------------------------
def test_pose_rejects_non_finite_and_wrong_shape():
    with pytest.raises(ValueError, match=r"`pose` to be finite"):
        Pose(NAN, 0.0, 0.0)
    with pytest.raises(ValueError, match=r"`pose` to have shape \(3,\), got \(2,\)"):
        Pose.from_array([1.0, 2.0])
    with pytest.raises(ValueError, match=r"`pose` to be finite"):
        Pose.from_array([1.0, 2.0, INF])


def test_check_helpers_state_expected_and_received():
    with pytest.raises(ValueError, match=r"Expected `w` to have shape \(2, \*\), got \(3, 2\)"):
        _checks.finite_array("w", np.zeros((3, 2)), (2, None))
    with pytest.raises(ValueError, match=r"Expected `g` to be a finite number > 0, got -2"):
        _checks.positive("g", -2)
    with pytest.raises(ValueError, match=r"Expected `d` to be a finite number >= 0, got -1e-09"):
        _checks.non_negative("d", -1e-9)
    with pytest.raises(ValueError, match=r"Expected `d` to be a number >= 0, got False"):
        _checks.non_negative("d", False)
    with pytest.raises(ValueError, match=r"Expected `k` to be an integer >= 2, got 1"):
        _checks.count("k", 1, 2)
    assert _checks.non_negative("d", 0) == 0.0
    assert _checks.count("k", np.int64(3), 2) == 3
