"""Sweep specs: a TOML file naming a base scenario or a scene generator, and what to vary.

A spec is parsed with :mod:`tomllib` and validated with pydantic models that refuse unknown
keys (like :mod:`console.headless.scenario`); every varied key and value is checked
against the scenario schema before any run starts. A bad spec raises :class:`SweepError`
whose message has one line per problem, ``FILE:LINE: key `a.b`: what is wrong``.

Layout (documented in docs/SWEEPS.md)::

    [sweep]
    name = "avoidance"
    base = "section5"        # a shipped scenario or a TOML file (relative to the spec)
    seed = 1                 # seeds every run's seed (one per repeat)
    repeats = 20             # runs per grid point, each with its own seed
    duration = 10.0          # optional: simulated seconds of every run

    [scene]                  # instead of `base`: random scenes (sweep_scenes.SceneSpec)
    obstacles = 3

    [grid]                   # the cartesian product of these lists
    planner.fsm_modes = [5, 9, 13]
    scene.bend = [0.0, 0.25]

    [random]                 # drawn for each repeat from its seed
    sensors.us_accuracy = { uniform = [0.0, 0.05] }
    planner.lsrf = { choice = ["triangle", "cosine"] }
    planner.fsm_stretch_modes = { integers = [0, 2] }  # inclusive
"""

from __future__ import annotations

import itertools
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from console.headless import scenario as sc
from console.headless.sweep_scenes import SceneSpec

#: Scenario tables whose keys a sweep may vary, and the models that validate them.
SCENARIO_TABLES: dict[str, type[BaseModel]] = {
    "planner": sc.Planner,
    "sensors": sc.Sensors,
    "rates": sc.Rates,
    "mechanism": sc.Mechanism,
}
#: Keys of ``[scenario]`` a sweep may vary.
SCENARIO_KEYS = ("seed", "duration")
DRAW_KINDS = ("uniform", "choice", "integers")


class SweepError(ValueError):
    """A sweep spec that cannot be used; one line per problem, ``FILE:LINE: key `k`: why``."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class SweepMeta(_Model):
    name: sc.Ident
    description: str = ""
    base: Annotated[str, Field(min_length=1, max_length=4096)] | None = None
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    repeats: Annotated[int, Field(ge=1, le=1_000_000)] = 1
    duration: sc.PositiveTime | None = None


class SweepModel(_Model):
    sweep: SweepMeta
    scene: SceneSpec | None = None
    grid: dict[str, dict[str, Annotated[list[Any], Field(min_length=1, max_length=10_000)]]] = {}
    random: dict[str, dict[str, dict[str, Any]]] = {}


@dataclass(frozen=True)
class Point:
    """One run to do: its index, repeat, seed and varied values (key -> value)."""

    index: int
    repeat: int
    seed: int
    params: dict[str, Any]


@dataclass(frozen=True)
class SweepSpec:
    """A validated sweep: the model, its source, the base scenario's text (None for
    generated scenes) and the varied keys in table order (grid first, then random)."""

    model: SweepModel
    source: str
    text: str
    base_text: str | None
    base_source: str | None
    grid_keys: tuple[str, ...]
    random_keys: tuple[str, ...]

    @property
    def varied(self) -> tuple[str, ...]:
        return self.grid_keys + self.random_keys

    @property
    def n_runs(self) -> int:
        n = self.model.sweep.repeats
        for values in _flat(self.model.grid).values():
            n *= len(values)
        return n

    def points(self) -> list[Point]:
        """Every run, in index order: grid points (the product of the lists, the last key
        fastest) times repeats (fastest). Repeat r of every grid point has the same seed,
        hence the same random scene and draws: grid points are compared on equal terms."""
        grid = _flat(self.model.grid)
        draws = _flat(self.model.random)
        seeds = np.random.SeedSequence(self.model.sweep.seed).generate_state(
            self.model.sweep.repeats
        )
        out: list[Point] = []
        combos = itertools.product(*grid.values()) if grid else [()]
        for combo in combos:
            fixed = dict(zip(grid, combo, strict=True))
            for r in range(self.model.sweep.repeats):
                seed = int(seeds[r])
                if "scenario.seed" in fixed:
                    seed = int(fixed["scenario.seed"])
                rng = np.random.default_rng([int(seeds[r]), 1])
                drawn = {k: _draw(rng, d) for k, d in draws.items()}
                out.append(Point(len(out), r, seed, {**fixed, **drawn}))
        return out


def _flat(table: dict[str, dict[str, Any]]) -> dict[str, Any]:
    return {f"{sec}.{key}": v for sec, keys in table.items() for key, v in keys.items()}


def _draw(rng: np.random.Generator, draw: dict[str, Any]) -> Any:
    ((kind, arg),) = draw.items()
    if kind == "uniform":
        return float(rng.uniform(float(arg[0]), float(arg[1])))
    if kind == "integers":
        return int(rng.integers(int(arg[0]), int(arg[1]), endpoint=True))
    return arg[int(rng.integers(len(arg)))]


# -- validation -------------------------------------------------------------------------
class _Problems:
    def __init__(self, text: str, source: str):
        self.text, self.source, self.lines = text, source, []

    def add(self, loc: tuple, message: str) -> None:
        line = sc.locate(self.text, loc)
        where = f"{self.source}:{line}" if line else self.source
        key = ".".join(str(p) for p in loc)
        self.lines.append(f"{where}: key `{key}`: {message}")

    def raise_if_any(self) -> None:
        if self.lines:
            raise SweepError("\n".join(self.lines))


def _value_error(model: type[BaseModel], key: str, value: Any) -> str | None:
    """Why ``value`` is not valid for field ``key`` of ``model`` (None when it is)."""
    try:
        model.model_validate({key: value})
    except ValidationError as exc:
        return "; ".join(e["msg"] for e in exc.errors())
    return None


def _check_key(probs: _Problems, loc: tuple, model: SweepModel) -> type[BaseModel] | None:
    """The model that validates the varied key at ``loc`` = (table, section, key)."""
    _, section, key = loc
    if section == "scene":
        if model.scene is None:
            probs.add(loc, "scene keys can be varied only with a [scene] table")
            return None
        target: type[BaseModel] = SceneSpec
    elif section == "scenario":
        if key not in SCENARIO_KEYS:
            probs.add(loc, f"of [scenario] only {', '.join(SCENARIO_KEYS)} can be varied")
            return None
        target = sc.Meta
    elif section in SCENARIO_TABLES:
        target = SCENARIO_TABLES[section]
    else:
        known = ", ".join(["scene", "scenario", *SCENARIO_TABLES])
        probs.add(loc[:2], f"unknown section {section!r}: expected one of {known}")
        return None
    if key not in target.model_fields:
        probs.add(loc, f"unknown key: expected one of {', '.join(target.model_fields)}")
        return None
    return target


def _validate(model: SweepModel, probs: _Problems) -> None:
    for section, keys in model.grid.items():
        for key, values in keys.items():
            loc = ("grid", section, key)
            target = _check_key(probs, loc, model)
            if target is None:
                continue
            for i, value in enumerate(values):
                why = _meta_value(target, key, value)
                if why:
                    probs.add(loc, f"value {i} ({value!r}): {why}")
    for section, keys in model.random.items():
        for key, draw in keys.items():
            loc = ("random", section, key)
            target = _check_key(probs, loc, model)
            if target is None:
                continue
            if len(draw) != 1 or next(iter(draw)) not in DRAW_KINDS:
                probs.add(loc, f"expected one of {{ {' | '.join(DRAW_KINDS)} = [...] }}")
                continue
            ((kind, arg),) = draw.items()
            if not isinstance(arg, list) or not arg:
                probs.add(loc, f"`{kind}` takes a non-empty list")
                continue
            if kind in ("uniform", "integers"):
                num = int if kind == "integers" else (int, float)
                ok = len(arg) == 2 and all(
                    isinstance(v, num) and not isinstance(v, bool) for v in arg
                )
                if not ok or arg[0] > arg[1]:
                    probs.add(loc, f"`{kind}` takes [low, high] numbers with low <= high")
                    continue
            for value in arg:
                why = _meta_value(target, key, value)
                if why:
                    probs.add(loc, f"{kind} value {value!r}: {why}")
    both = set(_flat(model.grid)) & set(_flat(model.random))
    for k in sorted(both):
        probs.add(("random", *k.split(".")), "is also in [grid]: vary a key one way")
    if (model.sweep.base is None) == (model.scene is None):
        probs.add(("sweep",), "expected exactly one of `base` (a scenario) and a [scene] table")


def _meta_value(target: type[BaseModel], key: str, value: Any) -> str | None:
    if target is sc.Meta:  # [scenario] needs its name to validate
        return _meta_field(key, value)
    return _value_error(target, key, value)


def _meta_field(key: str, value: Any) -> str | None:
    try:
        sc.Meta.model_validate({"name": "x", key: value})
    except ValidationError as exc:
        return "; ".join(e["msg"] for e in exc.errors())
    return None


def parse_sweep(text: str, source: str = "<sweep>", *, base_dir: Path | None = None) -> SweepSpec:
    """Parse and validate a sweep spec's TOML text; raise :class:`SweepError` if bad.

    ``base_dir``: where a relative ``base`` file is looked for (the spec's folder).
    """
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SweepError(f"{source}: not valid TOML: {exc}") from None
    probs = _Problems(text, source)
    try:
        model = SweepModel.model_validate(data)
    except ValidationError as exc:
        for err in exc.errors():
            probs.add(tuple(err["loc"]), err["msg"])
        probs.raise_if_any()
        raise AssertionError("unreachable") from None
    _validate(model, probs)
    probs.raise_if_any()
    base_text = base_source = None
    if model.sweep.base is not None:
        base_text, base_source = _read_base(model.sweep.base, base_dir, probs)
        probs.raise_if_any()
    return SweepSpec(
        model, source, text, base_text, base_source,
        tuple(_flat(model.grid)), tuple(_flat(model.random)),
    )  # fmt: skip


def _read_base(base: str, base_dir: Path | None, probs: _Problems) -> tuple[str, str]:
    from console.resources import PackageDataError

    candidate = Path(base)
    if base_dir is not None and not candidate.is_absolute() and (base_dir / candidate).is_file():
        candidate = base_dir / candidate
    try:
        path = sc.resolve_scenario(candidate if candidate.is_file() else base)
        text = path.read_text(encoding="utf-8")
        sc.parse_scenario(text, str(path))
    except (sc.ScenarioError, PackageDataError) as exc:
        probs.add(("sweep", "base"), str(exc).replace("\n", "; "))
        return "", ""
    except OSError as exc:
        probs.add(("sweep", "base"), f"cannot read {base}: {exc.strerror}")
        return "", ""
    return text, str(path)


def load_sweep(path: str | Path) -> SweepSpec:
    """Read and validate a sweep spec file; a bare name is looked up among the shipped
    specs (``console/scenarios/sweeps``)."""
    p = resolve_sweep(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise SweepError(f"{path}: cannot read sweep spec: {exc.strerror}") from None
    return parse_sweep(text, str(p), base_dir=p.parent)


def shipped_sweeps() -> list[str]:
    """Names of the sweep specs shipped in ``console/scenarios/sweeps``."""
    return sorted(p.stem for p in (sc.SCENARIO_DIR / "sweeps").glob("*.toml"))


def resolve_sweep(name_or_path: str | Path) -> Path:
    """The file of a sweep spec given as a path or as a shipped name."""
    p = Path(name_or_path)
    if p.is_file():
        return p
    shipped = sc.SCENARIO_DIR / "sweeps" / f"{p.name}.toml"
    if not p.suffix and p.name == str(name_or_path) and shipped.is_file():
        return shipped
    names = ", ".join(shipped_sweeps()) or "(none shipped)"
    raise SweepError(f"{name_or_path}: no such sweep spec: expected a TOML file or one of {names}")
