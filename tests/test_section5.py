"""The paper's §5 experiment, reproduced on the emulated testbed (console/scenarios/section5.toml).

Paper: two obstacles moved to ~10 cm of a straight 30-DOF arm between walls; the arm
deformed locally away from each while the end effector stayed within 1 inch over ~16 ft.
Target here, with sensor noise and servo dynamics: < 1 mm, no contact, legs in strokes.
"""

from __future__ import annotations

import pytest

from console.headless.runner import run_scenario
from console.headless.scenario import SCENARIO_DIR


@pytest.fixture(scope="module")
def summary():
    path = SCENARIO_DIR / "section5.toml"
    return run_scenario(path.read_text(), source=str(path))


def test_end_effector_stays_within_one_millimetre(summary):
    assert summary.max_end_displacement < 1e-3


def test_neither_obstacle_is_touched_and_both_were_close(summary):
    for oid in ("obstacle-1", "obstacle-2"):
        assert 0.0 < summary.min_clearance[oid] < 0.12  # close (~10 cm), never touching


def test_the_arm_deformed_locally_and_stayed_inside_its_strokes(summary):
    assert summary.psm_max_push > 0.02  # it really deformed
    assert summary.max_stroke_usage < 1.0
    assert summary.faults == []
