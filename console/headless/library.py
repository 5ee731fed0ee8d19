"""The scenarios a live service may load by name: ``NAME.toml`` files in one folder."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from console.headless.scenario import SCENARIO_DIR, ScenarioError, load_scenario, scenario_names
from console.headless.scenario_build import controller_config
from console.runtime.controller_config import ControllerConfig


@dataclass(frozen=True)
class ScenarioLibrary:
    """Scenario files in ``directory`` (default the shipped ones); picklable, so a control
    process can be handed one."""

    directory: Path = SCENARIO_DIR

    def names(self) -> list[str]:
        return scenario_names(self.directory)

    def config(self, name: str) -> ControllerConfig:
        """The controller configuration of scenario ``name`` (ScenarioError saying why not)."""
        path = Path(self.directory) / f"{name}.toml"
        if not path.is_file():
            raise ScenarioError(f"no scenario {name!r}; known: {self.names()}")
        return controller_config(load_scenario(path))
