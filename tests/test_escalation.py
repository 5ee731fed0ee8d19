"""PSM → FSM escalation near the stroke limits (paper §3.1, §5; issue: finish what the
paper left in progress).

An arm with short strokes (±4 cm) meets an obstacle at 5 cm: the full PSM push would need
legs beyond their strokes.

* PSM alone (FSM off): PSM does what it can — its push is scaled down until the fitted
  legs fit inside the strokes, so the deformation still holds the end pose — and it flags
  the sensors and bays involved for the FSM.
* With the FSM on and the obstacle map off, the FSM redistributes: it descends the stroke
  cost of the commanded shape (its reference plus the PSM's share) in the null space of
  the end pose and its obstacle points (planner.redistribution), so the bend spreads over
  the whole backbone and the PSM can push half as far again (9.0 vs 5.7 cm) with every
  leg further inside its stroke (usage 0.74 vs 0.79), with no flag needed. The map is off
  there because that is the case where the PSM really must push: no sonar sees the
  obstacle, so only the IR detections (the PSM) move the arm.
* With the FSM and the map on (the defaults), the IR detections become mapped points and
  the whole-arm FSM rows push the arm away before the PSM has to: the FSM does the
  avoidance, and its null-space motion is scaled so that no fitted leg goes beyond the
  usage limit (``SlowPlanner.within_strokes``). Unscaled, the rows asked for legs 3-6x
  beyond their strokes within 0.3 s; the clamped legs bent the realised arm off the
  end-holding curve, the end drifted 0.46 m and the arm ran into the obstacle (a
  ``contact`` fault).
"""

from __future__ import annotations

import multiprocessing
import os
from concurrent.futures import ProcessPoolExecutor

import pytest

from console.headless.runner import run_scenario

SHORT_STROKES = """
[scenario]
name = "escalation"
duration = 30.0
seed = 11

[mechanism]
side_stroke = 0.04
diagonal_stroke = 0.04

[planner]
fsm = false
psm = true

[[obstacles]]
kind = "circle"
id = "obstacle"
center = [0.9, 2.196]
radius = 0.10
[obstacles.motion]
kind = "linear"
velocity = [-0.05, 0.0]
start_time = 1.0
stop_time = 13.0
"""


#: The module's three 30-s runs: PSM alone, FSM without the map, FSM with the map.
RUNS = {
    "whole_arm": SHORT_STROKES.replace("fsm = false", "fsm = true"),
    "summary": SHORT_STROKES,
    "redistributed": SHORT_STROKES.replace("fsm = false", "fsm = true\nobstacle_map = false"),
}


@pytest.fixture(scope="module")
def runs() -> dict:
    """The summaries of :data:`RUNS`, run at once in worker processes (each run keeps one
    core busy; one after another they took the module ~45 s). The runs are the same as in
    this process: virtual clock, seeded noise, single-threaded BLAS (the workers inherit
    ``OPENBLAS_NUM_THREADS``)."""
    workers = max(1, min(len(RUNS), os.cpu_count() or 1))
    spawn = multiprocessing.get_context("spawn")  # no fork of a process with threads
    with ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
        futures = {name: pool.submit(run_scenario, text) for name, text in RUNS.items()}
        return {name: f.result() for name, f in futures.items()}


@pytest.fixture(scope="module")
def summary(runs):
    return runs["summary"]


@pytest.fixture(scope="module")
def redistributed(runs):
    return runs["redistributed"]


@pytest.fixture(scope="module")
def whole_arm(runs):
    return runs["whole_arm"]


def test_escalation_is_flagged(summary):
    assert summary.escalations >= 1


def test_no_leg_is_driven_to_its_stroke_limit(summary):
    # 0.875 = the command range left by the 5 mm margin on a 40 mm half-stroke
    assert summary.max_stroke_usage < 0.875


def test_the_scaled_push_still_clears_the_obstacle_and_holds_the_end(summary):
    assert summary.min_clearance["obstacle"] > 0.0
    assert summary.psm_max_push > 0.02
    # transients from the servo's following error. With the FSM off the arm does not come
    # to rest: at the threshold of the IR that reads the obstacle the push grows and
    # relaxes by ~0.5 mm at ~5 Hz, legs of bay 5 follow it 0.1-0.3 mm behind, and the
    # tip swings ±4-5 mm over 4.88 m (the final pose is a sample of that swing)
    assert summary.max_end_displacement < 0.01
    x, y, _ = summary.final_end_pose
    assert abs(x) < 6e-3 and abs(y - 4.88) < 2e-3


def test_the_fsm_redistributes_so_the_psm_pushes_further_inside_the_strokes(summary, redistributed):
    assert redistributed.psm_max_push > 1.4 * summary.psm_max_push
    assert redistributed.max_stroke_usage < summary.max_stroke_usage
    assert redistributed.max_stroke_usage < 0.8  # usage held near the cost's start (0.5)
    assert redistributed.faults == []


def test_redistributed_arm_clears_the_obstacle_and_holds_the_end(redistributed):
    assert redistributed.min_clearance["obstacle"] > 0.04
    # transients from the servo following the moving shape: below 5 mm over 4.88 m; at
    # rest the tip is back within 0.1 mm
    assert redistributed.max_end_displacement < 5e-3
    x, y, _ = redistributed.final_end_pose
    assert abs(x) < 1e-4 and abs(y - 4.88) < 1e-4


def test_the_whole_arm_fsm_avoids_within_the_strokes_and_holds_the_end(whole_arm):
    # 0.7875 = the fits' usage limit: escalation_usage 0.9 of the 0.875 left by the margin
    assert whole_arm.max_stroke_usage <= 0.9 * (1.0 - 0.005 / 0.04) + 1e-9
    assert whole_arm.faults == [] and whole_arm.contacts == 0
    assert whole_arm.min_clearance["obstacle"] > 0.04
    assert whole_arm.max_end_displacement < 5e-3
    x, y, _ = whole_arm.final_end_pose
    assert abs(x) < 1e-4 and abs(y - 4.88) < 1e-4


def test_a_held_push_reuses_its_deformation_and_changes_nothing(monkeypatch):
    # The PSM's scaled deformation is kept while the pushes and the reference stand
    # still; a run that recomputes it every cycle must give the same cycles, bit for bit,
    # through the saturated (bisection) pushes and the escalation flags. The obstacle comes
    # in 4x faster to 8 cm (the edge of the IR range) and the push grows 10x faster than
    # above: the push saturates within 5 s, then clears the detection and is held.
    from console.runtime.controller import Controller
    from console.runtime.shape_commander import ShapeCommander
    from console.testbed.actuators import LeadScrewAxes

    text = SHORT_STROKES.replace("velocity = [-0.05, 0.0]", "velocity = [-0.2, 0.0]")
    text = text.replace("stop_time = 13.0", "stop_time = 3.85") + (
        '[[events]]\nt = 0.0\ncommand = { type = "planner_settings", psm_push_rate = 0.05 }\n'
    )

    def records(recompute: bool):
        calls = {"asked": 0, "computed": 0, "sent": 0, "unsent": 0}
        keep, scaled = ShapeCommander.deform_within_strokes, ShapeCommander.deform_scaled
        tick, command = Controller.fast_tick, LeadScrewAxes.command

        def sent(self, targets):
            calls["sent"] += 1
            return command(self, targets)

        def ticked(self, t):
            before = calls["sent"]
            tick(self, t)
            # a deformed shape goes out every cycle: the servo's velocity feed-forward is
            # estimated from consecutive commands
            shape = self.shape
            deforming = shape.modified is not shape.reference and not self.holding
            calls["unsent"] += deforming and calls["sent"] == before

        def asked(self, amps):
            calls["asked"] += 1
            self.reuse_deformations = not recompute
            return keep(self, amps)

        def computed(self, planner, amps):
            calls["computed"] += 1
            return scaled(self, planner, amps)

        monkeypatch.setattr(ShapeCommander, "deform_within_strokes", asked)
        monkeypatch.setattr(ShapeCommander, "deform_scaled", computed)
        monkeypatch.setattr(Controller, "fast_tick", ticked)
        monkeypatch.setattr(LeadScrewAxes, "command", sent)
        out = []
        summary = run_scenario(text, duration=8.0, cycle_sink=out.append)
        monkeypatch.undo()
        return out, summary, calls

    kept, kept_summary, kept_calls = records(recompute=False)
    anew, anew_summary, anew_calls = records(recompute=True)
    assert anew_summary.escalations == kept_summary.escalations
    assert kept_summary.escalations > 0  # the saturated path was exercised
    assert anew_calls["computed"] == anew_calls["asked"] > 0
    assert kept_calls["computed"] < kept_calls["asked"] - 100  # the kept result was used
    assert kept_calls["unsent"] == anew_calls["unsent"] == 0
    assert kept == anew
