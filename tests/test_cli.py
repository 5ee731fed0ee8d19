"""The command line: every setting a flag and a variable, one-line refusals, the headless
runner's errors and progress, the entry point and the extras."""

from __future__ import annotations

import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from console.__main__ import build_parser, main, version
from console.headless.runner import progress_line, run_scenario
from console.headless.scenario import ScenarioError, parse_scenario
from console.settings import (
    ConsoleSettings,
    SettingsError,
    env_name,
    flag_name,
    settings_from_args,
    settings_table,
)

ROOT = Path(__file__).resolve().parents[1]
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())


def _help() -> str:
    return build_parser("snakebed").format_help()


def test_every_setting_is_a_flag_listed_with_its_variable_in_help():
    text = " ".join(_help().split())  # argparse wraps lines
    for name in ConsoleSettings.model_fields:
        assert flag_name(name) in text, name
        assert env_name(name) in text, name


def test_the_settings_document_is_the_generated_table():
    doc = (ROOT / "docs" / "SETTINGS.md").read_text()
    assert settings_table() in doc
    for name in ConsoleSettings.model_fields:  # and each setting is there, by both names
        assert f"`{env_name(name)}`" in doc and f"`{flag_name(name)}" in doc


def test_a_flag_wins_over_the_environment_which_wins_over_the_default(monkeypatch):
    monkeypatch.setenv("CONSOLE_PORT", "9100")
    monkeypatch.setenv("CONSOLE_STREAM_COALESCE_S", "0.02")
    args = build_parser().parse_args(
        ["--port", "9200", "--no-view-enabled", "--allowed-origins", "https://a.example",
         "--allowed-origins", "https://b.example", "--rate-limit-clients", "7"]
    )  # fmt: skip
    s = settings_from_args(args)
    assert s.port == 9200 and s.stream_coalesce_s == 0.02 and s.view_enabled is False
    assert s.allowed_origins == ["https://a.example", "https://b.example"]
    assert s.rate_limit_clients == 7 and s.line_port == 8001


def test_refused_values_name_the_flag_and_the_variable():
    args = build_parser().parse_args(["--port", "70000", "--stream-stall-s", "nan"])
    with pytest.raises(SettingsError) as e:
        settings_from_args(args)
    lines = str(e.value).splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("--port (CONSOLE_PORT): ")
    assert lines[1].startswith("--stream-stall-s (CONSOLE_STREAM_STALL_S): ")


def test_a_wrong_flag_is_one_line_saying_where_to_look(capsys):
    with pytest.raises(SystemExit) as e:
        build_parser("snakebed").parse_args(["--prot=8000"])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--prot" in err and "snakebed --help" in err


def test_version_is_the_packages():
    assert version() == PYPROJECT["project"]["version"]
    with pytest.raises(SystemExit) as e:
        build_parser("snakebed").parse_args(["--version"])
    assert e.value.code == 0


def test_the_snakebed_command_is_the_same_entry_point():
    assert PYPROJECT["project"]["scripts"] == {"snakebed": "console.__main__:main"}


def test_a_misspelled_scenario_lists_the_known_ones(capsys):
    assert main(["run", "sectoin5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert "did you mean section5?" in err and "fsm_fig3, fsm_fig4, psm_fig7, section5" in err


BAD = """[scenario]
name = "two errors"

[[obstacles]]
kind = "circle"
id = "a"
center = [0.5, 1.0]
radius = -0.1
"""


def test_every_error_of_a_scenario_file_is_shown_with_its_line():
    with pytest.raises(ScenarioError) as e:
        parse_scenario(BAD, "x.toml")
    lines = str(e.value).splitlines()
    assert len(lines) == 2
    assert lines[0].startswith("x.toml:2: key `scenario.name`")
    assert lines[1].startswith("x.toml:8: key `obstacles.0.radius`")


REFUSED = """[scenario]
name = "refused"
duration = 0.2
{allow}
[[via_points]]
x = 9.0
y = 1.0
"""


def test_a_refused_via_point_ends_the_run_with_the_reason(tmp_path, capsys):
    with pytest.raises(ScenarioError, match=r"r\.toml: the controller refused the via_points"):
        run_scenario(REFUSED.format(allow=""), source="r.toml")
    path = tmp_path / "r.toml"
    path.write_text(REFUSED.format(allow=""))
    assert main(["run", str(path)]) == 2
    err = capsys.readouterr().err
    assert "refused" in err and "via point 0" in err and "allow_refused" in err


def test_a_scenario_may_allow_refusals():
    summary = run_scenario(REFUSED.format(allow="allow_refused = true"), source="r.toml")
    assert summary.fast_cycles == 101


def test_progress_tells_the_rate_and_the_time_left():
    line = progress_line(10.0, 40.0, 2.5)  # 4x real time: 30 s simulated left take 7.5 s
    assert "10.00 / 40 s" in line and "4.0x real time" in line and "7.5 s left" in line


def test_a_run_reports_progress_through_the_callback():
    calls = []
    run_scenario(REFUSED.format(allow="allow_refused = true").replace("0.2", "1.2"),
                 progress=lambda t, t_end, wall: calls.append((t, t_end)))  # fmt: skip
    assert [t for t, _ in calls] == [0.5, 1.0, 1.2] and {e for _, e in calls} == {1.2}


def test_a_missing_extra_is_one_line_naming_it(tmp_path):
    code = (
        "import sys; sys.modules['matplotlib'] = None\n"  # as if matplotlib were not installed
        "from console.__main__ import main\n"
        f"sys.exit(main(['figures', '--out', {str(tmp_path)!r}]))\n"
    )
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1
    assert "snakebed[plots]" in out.stderr and "matplotlib" in out.stderr
    assert not list(tmp_path.iterdir())
