"""The scenario of every run of a sweep: a base scenario with the varied keys set, or a
random scene drawn from the run's seed; written as scenario TOML text for
:func:`console.headless.runner.run_scenario`.

A random scene (``[scene]``, :class:`SceneSpec`) puts circular obstacles beside the arm's
rest shape: each comes from one side (``left``/``right`` of the backbone's direction of
travel, the world's -x/+x for the straight arm), aimed at a point at s = position · L
along the arm, and stops with its edge ``gap`` (m) from the arm's surface (plate
half-width from the backbone), having travelled ``approach`` (m) at ``speed`` (m/s) from
``start_time`` (s). The rest shape is straight (``bend = 0``) or bent: a via point at t = 0
moves the end ``bend`` metres sideways (+: right) on the shape of the first Fourier θ mode,
and the obstacles start only after the end-pose target has had time to get there at the
task planner's speeds. The rest shape the obstacles are placed against is the modal IK
(2.8) of that end pose from the straight arm, the solve the controller starts from, so
the gaps hold to within what the controller's path changes of it (a few mm).
"""

from __future__ import annotations

import json
import math
import re
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, field_validator

from console.headless import scenario as sc

Num = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1e3)]
#: A number, or [low, high] to draw uniformly from.
Range = Num | Annotated[list[Num], Field(min_length=2, max_length=2)]


class SceneSpec(BaseModel):
    """A generator of random scenes (units: m, s, m/s; ``position`` a fraction of L)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    obstacles: Annotated[int, Field(ge=0, le=50)] = 3
    radius: Range = [0.05, 0.15]
    sides: Annotated[list[Literal["left", "right"]], Field(min_length=1)] = ["left", "right"]
    position: Range = [0.15, 0.95]
    speed: Range = [0.05, 0.15]
    gap: Range = [0.04, 0.12]
    approach: Range = [0.3, 0.6]
    start_time: Range = [0.5, 2.0]
    bend: Annotated[float, Field(allow_inf_nan=False, ge=-2.0, le=2.0)] = 0.0
    #: Simulated seconds after the rest shape is reached (a bent arm's settle time is added).
    duration: sc.PositiveTime = 10.0

    @field_validator("radius", "speed", "approach")
    @classmethod
    def _positive(cls, v):
        lo = v[0] if isinstance(v, list) else v
        if lo <= 0:
            raise ValueError("expected values > 0")
        return _ordered(v)

    @field_validator("position")
    @classmethod
    def _fraction(cls, v):
        hi = v[1] if isinstance(v, list) else v
        if hi > 1:
            raise ValueError("expected fractions of the arm's length in [0, 1]")
        return _ordered(v)

    @field_validator("gap", "start_time")
    @classmethod
    def _range(cls, v):
        return _ordered(v)


def _ordered(v):
    if isinstance(v, list) and v[0] > v[1]:
        raise ValueError(f"expected [low, high] with low <= high, got {v}")
    return v


def _uniform(rng: np.random.Generator, r) -> float:
    return float(rng.uniform(r[0], r[1])) if isinstance(r, list) else float(r)


# -- rest shapes --------------------------------------------------------------------------
def rest_shape(length: float, bend: float, planner: sc.Planner):
    """(backbone, via pose or None, settle time s): the arm's rest shape for a lateral end
    offset ``bend`` (m; 0 the straight arm), on the planner's Fourier mode set."""
    from console.runtime.controller_config import ControllerConfig
    from planner.ik import solve_ik
    from planner.kinematics import ModalKinematics
    from planner.modes import ModeSet

    base = ControllerConfig.testbed()
    kin = ModalKinematics(
        ModeSet.fourier(planner.fsm_modes, planner.fsm_stretch_modes), length, base.grid
    )
    a0 = np.zeros(kin.size)
    if bend == 0.0:
        return kin.backbone(a0), None, 0.0
    start = kin.end_pose(a0)

    def end_x(c: float) -> float:
        a = a0.copy()
        a[0] = c
        return float(kin.end_pose(a)[0]) - bend

    lo, hi = (0.0, 4.0) if end_x(4.0) * end_x(0.0) < 0 else (-4.0, 0.0)
    for _ in range(60):  # bisection on the first mode's factor
        mid = 0.5 * (lo + hi)
        if end_x(lo) * end_x(mid) <= 0:
            hi = mid
        else:
            lo = mid
    a = a0.copy()
    a[0] = 0.5 * (lo + hi)
    target = kin.end_pose(a)
    sol = solve_ik(kin, target, a0, tolerance=1e-9)
    dist = math.hypot(target[0] - start[0], target[1] - start[1])
    settle = max(dist / base.task_speed, abs(target[2] - start[2]) / base.task_rate) + 1.0
    return kin.backbone(sol.a), [float(v) for v in target], settle


def stopping_gaps(data: dict, bend: float) -> dict[str, float]:
    """Each obstacle's gap (m) at its final position (where its motion stops) to the
    surface of the rest shape for ``bend`` (m): the distance to the nearest of 4,001
    backbone samples, less the obstacle's radius and half the plate width. ``data`` is a
    generated scene (parsed TOML, as :func:`generate_scene` returns)."""
    mech = sc.Mechanism.model_validate(data.get("mechanism", {}))
    planner = sc.Planner.model_validate(data.get("planner", {}))
    length = mech.n_bays * mech.bay_height
    backbone = rest_shape(length, bend, planner)[0]
    pts = backbone.at(np.linspace(0.0, length, 4001)).points  # (4001, 2) m
    gaps = {}
    for ob in data["obstacles"]:
        m = ob["motion"]
        end = np.add(ob["center"], np.multiply(m["velocity"], m["stop_time"] - m["start_time"]))
        gaps[ob["id"]] = (
            float(np.hypot(*(pts - end).T).min()) - ob["radius"] - 0.5 * mech.plate_width
        )
    return gaps


def generate_scene(scene: SceneSpec, seed: int, tables: dict[str, dict]) -> dict:
    """The scenario data (as parsed from TOML; ``[scenario]`` has only the duration, the
    scene's after the settle time of a bent rest shape) of a random scene.

    ``tables``: the run's scenario tables (``planner``, ``mechanism``, ...) the arm and
    its rest shape follow. Deterministic in ``seed``.
    """
    mech = sc.Mechanism.model_validate(tables.get("mechanism", {}))
    planner = sc.Planner.model_validate(tables.get("planner", {}))
    length = mech.n_bays * mech.bay_height
    half_width = 0.5 * mech.plate_width
    backbone, via, settle = rest_shape(length, scene.bend, planner)
    rng = np.random.default_rng([seed, 2])
    obstacles = []
    for i in range(scene.obstacles):
        side = scene.sides[int(rng.integers(len(scene.sides)))]
        s = _uniform(rng, scene.position) * length
        radius = _uniform(rng, scene.radius)
        speed = _uniform(rng, scene.speed)
        gap = _uniform(rng, scene.gap)
        approach = _uniform(rng, scene.approach)
        t0 = _uniform(rng, scene.start_time) + settle
        ds = 1e-3 * length
        ends = backbone.at([max(s - ds, 0.0), min(s + ds, length)]).points
        u = (ends[1] - ends[0]) / np.linalg.norm(ends[1] - ends[0])
        out = np.array([u[1], -u[0]]) * (1.0 if side == "right" else -1.0)
        stop = backbone.at([s]).points[0] + out * (half_width + gap + radius)
        start = stop + out * approach
        obstacles.append({
            "kind": "circle", "id": f"obstacle-{i + 1}", "center": _xy(start),
            "radius": radius,
            "motion": {"kind": "linear", "velocity": _xy(-out * speed), "start_time": t0,
                       "stop_time": t0 + approach / speed},
        })  # fmt: skip
    data: dict[str, Any] = {"scenario": {"duration": scene.duration + settle}}
    data["obstacles"] = obstacles
    if via is not None:
        data["via_points"] = [{"x": via[0], "y": via[1], "theta": via[2]}]
    return data


def _xy(v) -> list[float]:
    return [float(v[0]), float(v[1])]


def run_scenario_data(
    *, name: str, seed: int, params: dict[str, Any], base_text: str | None,
    scene: SceneSpec | None, duration: float | None,
) -> dict:  # fmt: skip
    """The scenario data of one run: the base (or a scene drawn from ``seed``) with
    ``[scenario] seed`` set to the run's seed and the varied keys (``section.key``) set."""
    tables: dict[str, dict] = {}
    scene_over: dict[str, Any] = {}
    for key, value in params.items():
        section, field = key.split(".", 1)
        if section == "scene":
            scene_over[field] = value
        else:
            tables.setdefault(section, {})[field] = value
    if base_text is not None:
        import tomllib

        data = tomllib.loads(base_text)
        meta = dict(data.get("scenario", {}))
    else:
        assert scene is not None
        scene = scene.model_copy(update=scene_over) if scene_over else scene
        scene = SceneSpec.model_validate(scene.model_dump())
        data = generate_scene(scene, seed, tables)
        meta = {"name": name, **data.pop("scenario")}
    meta["seed"] = seed
    if duration is not None:
        meta["duration"] = duration
    meta.update(tables.pop("scenario", {}))
    data["scenario"] = meta
    for section, values in tables.items():
        data[section] = {**data.get(section, {}), **values}
    return data


# -- TOML text -----------------------------------------------------------------------------
_BARE = re.compile(r"^[A-Za-z0-9_-]+$")


def _key(k: str) -> str:
    return k if _BARE.match(k) else json.dumps(k)


def _value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int | np.integer):
        return str(int(v))
    if isinstance(v, float | np.floating):
        if not math.isfinite(v):
            raise ValueError(f"cannot write a non-finite number {v!r} in a scenario")
        return repr(float(v))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{_key(k)} = {_value(x)}" for k, x in v.items()) + " }"
    raise ValueError(f"cannot write {type(v).__name__} {v!r} in a scenario")


def _table_array(v: Any) -> bool:
    return isinstance(v, list) and bool(v) and all(isinstance(x, dict) for x in v)


def dump_toml(data: dict) -> str:
    """TOML text of nested dicts/lists of str, bool, int and finite float (what
    :func:`tomllib.loads` reads back as ``data``)."""
    lines: list[str] = []

    def table(path: list[str], t: dict, header: str | None) -> None:
        if header is not None:
            lines.append(header)
        for k, v in t.items():
            if not isinstance(v, dict) and not _table_array(v):
                lines.append(f"{_key(k)} = {_value(v)}")
        for k, v in t.items():
            sub = [*path, _key(k)]
            if isinstance(v, dict):
                table(sub, v, f"[{'.'.join(sub)}]")
            elif _table_array(v):
                for item in v:
                    table(sub, item, f"[[{'.'.join(sub)}]]")

    table([], data, None)
    return "\n".join(lines) + "\n"
