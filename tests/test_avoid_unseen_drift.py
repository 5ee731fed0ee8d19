"""An obstacle seen once and then lost is not approached for the FSM's push on another.

Scene 88 of the avoidance benchmark (``benchmarks/bench_avoidance.py``, the paper's
layout, straight arm): obstacle-1 is read by one side sonar only while it approaches, then
slides out of that sonar's cone and stops where no sensor reaches it; obstacle-2 stops
0.11 m from another sonar. With a 0.30 m safety distance that reading kept an FSM push on
for the rest of the run, and with the end pose held the push bulged the arm toward
obstacle-1 at ~3 mm/s: 15.3 mm beyond obstacle-1's stopping gap after 10 s. The testbed's
safety distance (0.10 m, about the IR's reach) leaves a stopped obstacle that far out
alone.
"""

from __future__ import annotations

from console.headless.runner import run_scenario
from console.headless.sweep_scenes import SceneSpec, dump_toml, generate_scene, stopping_gaps

BEYOND_GAP_M = 0.010  # issue target: never more than 10 mm closer than its stopping gap


def _scene(seed: int) -> dict:
    # the avoidance benchmark's scenes (its SceneSpec), straight arm, 10 s after rest
    spec = SceneSpec(obstacles=3, radius=[0.08, 0.15], gap=[0.05, 0.15], bend=0.0,
                     duration=10.0)  # fmt: skip
    data = generate_scene(spec, seed, {})
    data["scenario"].update(name=f"avoid-testbed-0-{seed}", seed=seed)
    return data


def test_a_lost_obstacle_is_not_approached_beyond_its_gap_while_another_is_held_off():
    data = _scene(88)
    gaps = stopping_gaps(data, 0.0)  # the scene's geometry alone
    s = run_scenario(dump_toml(data), source="scene 88")
    assert s.faults == [] and s.contacts == 0
    for oid, gap in gaps.items():
        assert s.min_clearance[oid] > 0.0
        assert gap - s.min_clearance[oid] <= BEYOND_GAP_M, (oid, gap, s.min_clearance[oid])
    assert s.max_end_error < 1e-3  # the end held while the arm avoided
