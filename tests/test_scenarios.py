"""Scenario files: every shipped one loads and runs; bad ones are refused with key and line."""

from __future__ import annotations

import pytest

from console.headless.runner import run_scenario
from console.headless.scenario import SCENARIO_DIR, ScenarioError, load_scenario, parse_scenario

SHIPPED = sorted(SCENARIO_DIR.glob("*.toml"))


def test_the_papers_scenarios_are_shipped():
    assert {p.stem for p in SHIPPED} >= {"section5", "fsm_fig3", "fsm_fig4", "psm_fig7"}


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_runs(path):
    load_scenario(path)
    summary = run_scenario(path.read_text(), source=str(path), duration=0.2)
    assert summary.fast_cycles == 101
    assert summary.faults == []


GOOD = """[scenario]
name = "t"

[[obstacles]]
kind = "circle"
id = "a"
center = [0.5, 1.0]
radius = 0.1
"""


@pytest.mark.parametrize(
    ("replace", "line", "key"),
    [
        ("radius = 0.1", 8, "obstacles.0.radius"),
        ("center = [0.5, 1.0]", 7, "obstacles.0.center.1"),
        ('name = "t"', 2, "scenario.name"),
    ],
)
def test_bad_values_are_refused_with_line_and_key(replace, line, key):
    bad = {"radius = 0.1": "radius = -0.1", "center = [0.5, 1.0]": "center = [0.5, nan]",
           'name = "t"': 'name = "has spaces"'}[replace]  # fmt: skip
    with pytest.raises(ScenarioError, match=rf"x\.toml:{line}: key `{key}`"):
        parse_scenario(GOOD.replace(replace, bad), "x.toml")


def test_unknown_key_is_refused():
    with pytest.raises(ScenarioError, match=r"x\.toml:6: key `obstacles.0.colour`"):
        parse_scenario(GOOD.replace('kind = "circle"', 'kind = "circle"\ncolour = "red"'), "x.toml")


def test_invalid_toml_names_the_line():
    with pytest.raises(ScenarioError, match=r"not valid TOML.*line 2"):
        parse_scenario("[scenario]\nname = \n", "x.toml")


def test_a_bad_command_in_an_event_is_refused():
    text = GOOD + '\n[[events]]\nt = 1.0\ncommand = { type = "jog", vx = 50.0 }\n'
    with pytest.raises(ScenarioError, match=r"x\.toml:12: key `events.0.command.jog.vx`"):
        parse_scenario(text, "x.toml")


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(ScenarioError, match="cannot read scenario file"):
        load_scenario(tmp_path / "nope.toml")


def test_observers_see_every_fast_cycle_in_order():
    seen = []
    summary = run_scenario(GOOD, duration=0.1, observers=[lambda f: seen.append((f.cycle, f.t))])
    cycles = [c for c, _ in seen]
    assert len(seen) == summary.fast_cycles
    assert cycles == sorted(cycles) and len(set(cycles)) == len(cycles)
    assert seen[-1][1] == pytest.approx(0.1, abs=2e-3)
