"""Sweeps: spec validation (key and line), scenes placed as specified, deterministic
tables, pool == serial (== Ray), resume without loss or repetition, failed runs as rows."""

from __future__ import annotations

import importlib.util
import math
import os
import tomllib
from pathlib import Path

import numpy as np
import pytest

from console.__main__ import main
from console.headless.scenario import parse_scenario
from console.headless.sweep import plan_sweep, run_sweep
from console.headless.sweep_exec import PoolExecutor, SerialExecutor
from console.headless.sweep_results import TIMING, read_results
from console.headless.sweep_scenes import SceneSpec, dump_toml, generate_scene
from console.headless.sweep_spec import SweepError, load_sweep, parse_sweep, shipped_sweeps

# Three repeats of a two-point grid: 6 runs of half a simulated second, one obstacle each
# that reaches the arm within that time.
TINY = """\
[sweep]
name = "tiny"
seed = 11
repeats = 3

[scene]
obstacles = 1
duration = 0.5
start_time = 0.0
speed = 0.4
approach = 0.15
gap = [0.02, 0.06]

[grid]
planner.fsm_modes = [5, 9]

[random]
sensors.us_accuracy = { uniform = [0.0, 0.04] }
"""


def _plan(text: str = TINY, tmp: Path | None = None):
    return plan_sweep(parse_sweep(text, "tiny.toml", base_dir=tmp))


def _table(path: Path) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in TIMING} for r in read_results(path)]


@pytest.fixture(scope="module")
def serial_table(tmp_path_factory) -> list[dict[str, str]]:
    out = tmp_path_factory.mktemp("serial")
    outcome = run_sweep(_plan(), out, SerialExecutor())
    assert (outcome.total, outcome.ran, outcome.failed) == (6, 6, 0)
    return _table(outcome.results)


# -- the spec --------------------------------------------------------------------------
def test_bad_spec_names_each_key_and_its_line():
    text = TINY.replace("repeats = 3", "repeats = 0").replace(
        "[scene]", "[scene]\nwobble = 1"
    )  # line 4: repeats; line 7: wobble
    with pytest.raises(SweepError) as err:
        parse_sweep(text, "s.toml")
    lines = str(err.value).splitlines()
    assert any(ln.startswith("s.toml:4: key `sweep.repeats`") for ln in lines), lines
    assert any(ln.startswith("s.toml:7: key `scene.wobble`") for ln in lines), lines


def test_bad_varied_keys_and_values_are_refused_with_their_lines():
    text = TINY.replace(
        "planner.fsm_modes = [5, 9]", "planner.fsm_modes = [5, 99]\nplanner.gain = [1]"
    )
    text = text.replace("uniform = [0.0, 0.04]", "uniform = [0.04, 0.0]")
    with pytest.raises(SweepError) as err:
        parse_sweep(text, "s.toml")
    msg = str(err.value)
    assert "s.toml:15: key `grid.planner.fsm_modes`: value 1 (99)" in msg
    assert "s.toml:16: key `grid.planner.gain`: unknown key" in msg
    assert "s.toml:19: key `random.sensors.us_accuracy`" in msg and "low <= high" in msg


def test_base_and_scene_are_exclusive_and_the_base_must_exist():
    with pytest.raises(SweepError, match=r"s.toml:1: key `sweep`: expected exactly one"):
        parse_sweep('[sweep]\nname = "x"\n', "s.toml")
    with pytest.raises(SweepError, match=r"s.toml:3: key `sweep.base`: unknown scenario"):
        parse_sweep('[sweep]\nname = "x"\nbase = "sektion5"\n', "s.toml")


def test_a_malformed_spec_is_refused_before_any_run(tmp_path, capsys):
    spec = tmp_path / "bad.toml"
    spec.write_text(TINY.replace("fsm_modes = [5, 9]", "fsm_modes = [5, 2]"))
    assert main(["sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "o")]) == 2
    assert "bad.toml:15: key `grid.planner.fsm_modes`" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_repeats_share_seeds_across_grid_points():
    points = parse_sweep(TINY, "t").points()
    assert [p.params["planner.fsm_modes"] for p in points] == [5, 5, 5, 9, 9, 9]
    assert [p.seed for p in points[:3]] == [p.seed for p in points[3:]]
    assert len({p.seed for p in points[:3]}) == 3
    u = [p.params["sensors.us_accuracy"] for p in points]
    assert u[:3] == u[3:] and all(0.0 <= v <= 0.04 for v in u)


# -- scenes -----------------------------------------------------------------------------
def test_random_scene_stops_each_obstacle_at_its_gap_from_the_straight_arm():
    # The straight arm is the segment x = 0, 0 <= y <= 4.88 m, plates 0.30 m wide: an
    # obstacle's edge stops |x| - r - 0.15 from the surface, having moved horizontally.
    scene = SceneSpec(obstacles=20, gap=[0.03, 0.07], position=[0.2, 0.8])
    data = generate_scene(scene, seed=5, tables={})
    sides = set()
    for o in data["obstacles"]:
        m = o["motion"]
        travel = m["stop_time"] - m["start_time"]
        stop = np.array(o["center"]) + travel * np.array(m["velocity"])
        gap = abs(stop[0]) - o["radius"] - 0.15
        assert 0.03 - 1e-9 <= gap <= 0.07 + 1e-9
        assert 0.2 * 4.88 - 1e-6 <= stop[1] <= 0.8 * 4.88 + 1e-6
        assert abs(m["velocity"][1]) < 1e-12 and np.sign(m["velocity"][0]) == -np.sign(stop[0])
        sides.add(np.sign(stop[0]))
    assert sides == {-1.0, 1.0}
    assert "via_points" not in data


def test_bent_scene_has_its_via_point_and_starts_after_the_settle_time():
    data = generate_scene(SceneSpec(bend=0.25, start_time=0.0), seed=1, tables={})
    (via,) = data["via_points"]
    assert via["x"] == pytest.approx(0.25, abs=1e-9)
    # The end moves ~0.25 m at the task speed, 0.05 m/s: at least 5 s before obstacles come.
    assert all(o["motion"]["start_time"] >= 5.0 for o in data["obstacles"])
    assert data["scenario"]["duration"] >= 10.0 + 5.0


def test_scenario_text_round_trips():
    data = {"scenario": {"name": "a", "seed": 3, "duration": 0.1 + 0.2},
            "obstacles": [{"kind": "circle", "id": "o", "center": [1e-7, -2.5], "radius": 0.1,
                           "motion": {"kind": "static", "offset": [0.0, 0.0]}}],
            "events": [{"t": 1.0, "command": {"type": "estop"}}]}  # fmt: skip
    text = dump_toml(data)
    assert tomllib.loads(text) == data
    parse_scenario(text)


# -- execution and results ------------------------------------------------------------------
def test_same_spec_twice_gives_the_same_table(tmp_path, serial_table):
    again = run_sweep(_plan(), tmp_path, SerialExecutor())
    assert _table(again.results) == serial_table
    assert [int(r["run"]) for r in serial_table] == list(range(6))
    assert all(
        r["status"] == "ok" and r["never_touched"] in ("true", "false") for r in serial_table
    )
    # The draws reach the runs: different accuracy, different sonar noise, different rows.
    assert serial_table[0]["max_end_error"] != serial_table[1]["max_end_error"]


def test_pool_gives_the_serial_table(tmp_path, serial_table):
    pool = PoolExecutor(2)
    try:
        outcome = run_sweep(_plan(), tmp_path, pool)
    finally:
        pool.close()
    assert _table(outcome.results) == serial_table


class _Interrupted:
    """Runs ``stop_after`` tasks, then raises KeyboardInterrupt (Ctrl-C); counts runs."""

    def __init__(self, stop_after: int | None = None):
        self.stop_after, self.ran = stop_after, []

    def map(self, tasks):
        for t in tasks:
            if self.stop_after is not None and len(self.ran) == self.stop_after:
                raise KeyboardInterrupt
            self.ran.append(t.index)
            yield SerialExecutor().map([t]).__next__()


def test_an_interrupted_sweep_resumes_losing_and_repeating_nothing(tmp_path, serial_table):
    first = _Interrupted(stop_after=4)
    outcome = run_sweep(_plan(), tmp_path, first)
    assert outcome.interrupted and outcome.ran == 4
    assert [int(r["run"]) for r in read_results(outcome.results)] == first.ran
    # A kill in the middle of writing a row leaves a cut line: it is not a finished run.
    with open(outcome.results, "a") as f:
        f.write("4,1,123,ok,,9,0.01,tr")
    second = _Interrupted()
    outcome = run_sweep(_plan(), tmp_path, second)
    assert (outcome.resumed, outcome.ran) == (4, 2)
    assert sorted(first.ran + second.ran) == list(range(6))
    assert _table(outcome.results) == serial_table


def test_results_of_another_sweep_are_not_resumed(tmp_path):
    run_sweep(_plan(TINY.replace("repeats = 3", "repeats = 1")), tmp_path, SerialExecutor())
    with pytest.raises(SweepError, match="another sweep"):
        run_sweep(_plan(), tmp_path, _Interrupted(stop_after=0))
    outcome = run_sweep(_plan(), tmp_path, _Interrupted(stop_after=1), fresh=True)
    assert outcome.resumed == 0


def test_a_crashing_run_is_a_failed_row_and_the_sweep_goes_on(tmp_path):
    # A via point 9 m away from the 4.88 m arm's base is valid on paper (the schema) and
    # refused by the controller when the run issues it: that run raises.
    base = tmp_path / "base.toml"
    base.write_text('[scenario]\nname = "b"\nduration = 0.2\n[[via_points]]\nx = 0.0\ny = 4.0\n')
    spec = '[sweep]\nname = "crash"\nbase = "base.toml"\n[grid]\nplanner.fsm_modes = [5, 9]\n'
    plan = _plan(spec, tmp_path)
    plan.tasks[1] = type(plan.tasks[1])(
        **{**plan.tasks[1].__dict__, "text": plan.tasks[1].text.replace("y = 4.0", "y = 9.0")}
    )
    outcome = run_sweep(plan, tmp_path / "out", SerialExecutor())
    rows = read_results(outcome.results)
    assert [r["status"] for r in rows] == ["ok", "failed"]
    assert rows[1]["error"].startswith("ScenarioError:") and "refused" in rows[1]["error"]
    assert rows[1]["max_end_error"] == "" and outcome.failed == 1


def test_cli_sweep_prints_the_summary_and_plots(tmp_path, capsys):
    pytest.importorskip("matplotlib")
    spec = tmp_path / "tiny.toml"
    spec.write_text(TINY.replace("repeats = 3", "repeats = 1"))
    args = ["sweep", str(spec), "--workers", "1", "--out", str(tmp_path / "o")]
    assert main([*args, "--plot", str(tmp_path / "p")]) == 0
    out = capsys.readouterr().out
    assert "planner.fsm_modes" in out and "success" in out
    names = sorted(p.name for p in (tmp_path / "p").iterdir())
    assert names == ["clearance.png", "end_error.png", "success_planner_fsm_modes.png",
                     "success_sensors_us_accuracy.png"]  # fmt: skip
    assert main(args) == 0  # everything is done: resumed, nothing run
    assert "resumed: 2 runs" in capsys.readouterr().out


def test_shipped_specs_are_valid():
    assert {"avoidance", "gains"} <= set(shipped_sweeps())
    for name in shipped_sweeps():
        spec = load_sweep(name)
        assert spec.n_runs == len(spec.points()) >= 50


# -- Ray ----------------------------------------------------------------------------------
def test_ray_gives_the_pool_table(tmp_path, serial_table):
    if importlib.util.find_spec("ray") is None:
        if os.environ.get("CI") == "true":
            pytest.fail("ray is missing in CI: the test extra installs it (snakebed[cluster])")
        pytest.skip("ray is not installed (pip install 'snakebed[cluster]')")
    from console.headless.sweep_exec import RayExecutor

    ex = RayExecutor(2)
    try:
        outcome = run_sweep(_plan(), tmp_path, ex)
    finally:
        ex.close()
    assert _table(outcome.results) == serial_table
    assert not math.isnan(float(read_results(outcome.results)[0]["wall_time"]))


# -- the scenario keys a sweep varies beyond the planner switches -------------------------
def test_noise_and_gain_keys_reach_the_controller_and_defaults_change_nothing():
    from console.headless.scenario_build import controller_config
    from console.runtime.controller_config import ControllerConfig

    base = '[scenario]\nname = "k"\n'
    default = controller_config(parse_scenario(base))
    testbed = ControllerConfig.testbed()
    assert default.fsm.push_gain == testbed.fsm.push_gain
    assert [s.accuracy for s in default.sensors.specs if s.kind == "us"] == [0.02] * 11
    text = base + (
        "[planner]\npush_gain = 0.2\n[sensors]\nus_accuracy = 0.05\n"
        "ir_false_positive = 0.01\nir_false_negative = 0.2\nir_threshold = 0.08\n"
    )
    cfg = controller_config(parse_scenario(text))
    assert cfg.fsm.push_gain == 0.2 and cfg.fsm.safe_distance == default.fsm.safe_distance
    us = [s for s in cfg.sensors.specs if s.kind == "us"]
    ir = [s for s in cfg.sensors.specs if s.kind == "ir"]
    assert len(us) == 11 and all(s.accuracy == 0.05 for s in us)
    assert len(ir) == 20 and all(
        (s.false_positive, s.false_negative, s.max_range) == (0.01, 0.2, 0.08) for s in ir
    )
    assert [s.id for s in cfg.sensors.specs] == [s.id for s in default.sensors.specs]


def test_a_table_cut_inside_its_header_starts_afresh(tmp_path):
    from console.headless.sweep_results import ResultsFile

    path = tmp_path / "results.csv"
    path.write_text("run,rep")  # killed while the header was written: no run finished
    table = ResultsFile(path, ["run", "repeat"])
    assert table.done == {}
    table.write({"run": 0, "repeat": 1})
    table.close()
    assert path.read_text() == "run,repeat\n0,1\n"
