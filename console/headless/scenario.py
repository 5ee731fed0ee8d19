"""Scenario files: TOML descriptions of a run (world, via points, rates, seed, duration).

A scenario is parsed with :mod:`tomllib` and validated with pydantic models that refuse
unknown keys, non-finite numbers and out-of-range values. A bad file raises
:class:`ScenarioError` whose message names the file, the line and the key. Timed operator
commands (``[[events]]``) use the same wire schema as the API (:mod:`console.protocol`),
so a scenario is also a recorded session's input. The format is documented in
``docs/SCENARIOS.md``.
"""

from __future__ import annotations

import difflib
import re
import tomllib
from importlib.resources import files
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from console.protocol import Command, ObstacleMapDecay, SafetyDistance, ViaPoint
from console.resources import PackageDataError, package_dir
from planner.world import (
    Circle,
    ConvexPolygon,
    Linear,
    MovingObstacle,
    Periodic,
    Static,
    Wall,
    Waypoints,
    World,
)


def _shipped_dir() -> Path:
    try:
        return package_dir("scenarios")
    except PackageDataError:  # reported where it is used (scenario_names, load_scenario)
        return Path(str(files("console"))) / "scenarios"


#: The scenarios shipped inside the package (``console/scenarios``).
SCENARIO_DIR = _shipped_dir()

Finite = Annotated[float, Field(allow_inf_nan=False, ge=-1e3, le=1e3)]
PositiveTime = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1e5)]
Time = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1e5)]
Vec2 = Annotated[list[Finite], Field(min_length=2, max_length=2)]
Ident = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]


class ScenarioError(ValueError):
    """A scenario file that cannot be used; the message says where and why (one line per
    error found, each ``FILE:LINE: key `a.b`: what is wrong``)."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Meta(_Model):
    name: Ident
    description: str = ""
    duration: PositiveTime = 10.0
    seed: Annotated[int, Field(ge=0, le=2**32 - 1)] = 0
    #: A via point or event command the controller refuses ends a headless run with an
    #: error, unless the scenario expects refusals (it tests them).
    allow_refused: bool = False


class Mechanism(_Model):
    """Overrides of the assumed VGT dimensions (planner.mechanism.VGTSpec.paper())."""

    n_bays: Annotated[int, Field(ge=1, le=100)] = 10
    plate_width: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.30
    bay_height: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.488
    side_stroke: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.10
    diagonal_stroke: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=5.0)] = 0.10
    stroke_margin: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.005


Station = Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1e3)]


class Skin(_Model):
    """The ``skin`` layout's parameters (``planner.sensors.skin_layout``)."""

    #: IR stations per side, evenly along the arm (when `right` / `left` are not given).
    per_side: Annotated[int, Field(ge=1, le=1024)] = 150
    #: Explicit IR stations (m) on side +1 (right) and side −1 (left); give both or neither.
    right: Annotated[list[Station], Field(max_length=2048)] | None = None
    left: Annotated[list[Station], Field(max_length=2048)] | None = None
    #: Keep the paper's 11 sonars beside the skin.
    sonars: bool = True


class Sensors(_Model):
    #: The sensor layout: "testbed" (the paper's 20 IR + 11 US) or "skin" (dense IR).
    layout: Literal["testbed", "skin"] = "testbed"
    #: Sensor buses (256 addresses each); default the fewest that hold the layout.
    buses: Annotated[int, Field(ge=1, le=8)] | None = None
    skin: Skin | None = None
    extra_ir: bool = False
    ir_threshold: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=1.0)] = 0.1016
    #: Ultrasonic 1-sigma relative range error (the paper's 2 %).
    us_accuracy: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.02
    #: IR probabilities of a reading with nothing in range / of missing an obstacle in range.
    ir_false_positive: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.0
    ir_false_negative: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=1.0)] = 0.0


class Rates(_Model):
    servo_hz: Annotated[float, Field(allow_inf_nan=False, ge=10.0, le=10000.0)] = 1000.0
    fast_hz: Annotated[float, Field(allow_inf_nan=False, ge=10.0, le=5000.0)] = 500.0
    sonar_interval_ms: Annotated[float, Field(allow_inf_nan=False, ge=1.0, le=1000.0)] = 16.0


class Planner(_Model):
    fsm: bool = True
    psm: bool = True
    lsrf: Literal["triangle", "cosine"] = "triangle"
    fsm_modes: Annotated[int, Field(ge=3, le=40)] = 9
    fsm_stretch_modes: Annotated[int, Field(ge=0, le=20)] = 1
    safety_distance: SafetyDistance = 0.10  # the testbed's; the planner settings' range
    #: FSM push gain g (1/cycle); None keeps the testbed's (ControllerConfig.testbed()).
    push_gain: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=10.0)] | None = None
    #: The short-term obstacle map (ControllerConfig.obstacle_map) and its decay time (s).
    obstacle_map: bool = True
    obstacle_map_decay_s: ObstacleMapDecay = 2.0  # the planner settings' range


class StaticMotion(_Model):
    kind: Literal["static"]
    offset: Vec2 = [0.0, 0.0]


class LinearMotion(_Model):
    kind: Literal["linear"]
    start: Vec2 = [0.0, 0.0]
    velocity: Vec2
    start_time: Time = 0.0
    stop_time: Time | None = None


class WaypointMotion(_Model):
    kind: Literal["waypoints"]
    times: Annotated[list[Time], Field(min_length=1, max_length=1000)]
    positions: Annotated[list[Vec2], Field(min_length=1, max_length=1000)]


class PeriodicMotion(_Model):
    kind: Literal["periodic"]
    center: Vec2 = [0.0, 0.0]
    amplitude: Vec2
    period: PositiveTime
    phase: Vec2 = [0.0, 0.0]


Motion = Annotated[
    StaticMotion | LinearMotion | WaypointMotion | PeriodicMotion, Field(discriminator="kind")
]


class CircleObstacle(_Model):
    kind: Literal["circle"]
    id: Ident
    center: Vec2
    radius: Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=100.0)]
    motion: Motion | None = None


class PolygonObstacle(_Model):
    kind: Literal["polygon"]
    id: Ident
    vertices: Annotated[list[Vec2], Field(min_length=3, max_length=64)]
    motion: Motion | None = None


class WallObstacle(_Model):
    kind: Literal["wall"]
    id: Ident
    a: Vec2
    b: Vec2
    thickness: Annotated[float, Field(allow_inf_nan=False, ge=0.0, le=10.0)] = 0.0
    motion: Motion | None = None


Obstacle = Annotated[CircleObstacle | PolygonObstacle | WallObstacle, Field(discriminator="kind")]


class Event(_Model):
    """An operator command issued at time ``t`` (s), in the API's wire schema."""

    t: Time
    command: Command


class ScenarioModel(_Model):
    scenario: Meta
    mechanism: Mechanism = Mechanism()
    sensors: Sensors = Sensors()
    rates: Rates = Rates()
    planner: Planner = Planner()
    obstacles: Annotated[list[Obstacle], Field(max_length=1000)] = []
    via_points: Annotated[list[ViaPoint], Field(max_length=256)] = []
    events: Annotated[list[Event], Field(max_length=100000)] = []


def _motion(m: Motion | None):
    if m is None or isinstance(m, StaticMotion):
        return Static(m.offset if m is not None else (0.0, 0.0))
    if isinstance(m, LinearMotion):
        return Linear(m.start, m.velocity, m.start_time, m.stop_time)
    if isinstance(m, WaypointMotion):
        return Waypoints(m.times, m.positions)
    return Periodic(m.center, m.amplitude, m.period, m.phase)


def _shape(o: Obstacle):
    if isinstance(o, CircleObstacle):
        return Circle(o.id, o.center, o.radius)
    if isinstance(o, PolygonObstacle):
        return ConvexPolygon(o.id, o.vertices)
    return Wall(o.id, o.a, o.b, o.thickness)


def build_world(model: ScenarioModel) -> World:
    """The planner's :class:`World` for a validated scenario."""
    return World(tuple(MovingObstacle(_shape(o), _motion(o.motion)) for o in model.obstacles))


# -- locating errors in the source ----------------------------------------------------------
_HEADER = re.compile(r"^\s*(\[\[?)\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-.\"']+)\s*=")


def _line_paths(text: str) -> list[tuple[int, tuple]]:
    """(line number, key path) for every table header and key line of a TOML text."""
    out: list[tuple[int, tuple]] = []
    counters: dict[tuple, int] = {}
    current: tuple = ()
    for lineno, raw in enumerate(text.splitlines(), start=1):
        m = _HEADER.match(raw)
        if m:
            parts = tuple(p.strip().strip("\"'") for p in m.group(2).split("."))
            path: tuple = ()
            for i, part in enumerate(parts):
                path = (*path, part)
                key = parts[: i + 1]
                if m.group(1) == "[[" and i == len(parts) - 1:
                    counters[key] = counters.get(key, -1) + 1
                    path = (*path, counters[key])
                elif key in counters:
                    path = (*path, counters[key])
            current = path
            out.append((lineno, current))
            continue
        m = _KEY.match(raw)
        if m:
            keys = tuple(k.strip().strip("\"'") for k in m.group(1).split("."))
            out.append((lineno, (*current, *keys)))
    return out


def locate(text: str, loc: tuple) -> int | None:
    """The line that best matches a pydantic error location (longest matching key path)."""
    loc = tuple(x for x in loc if not (isinstance(x, str) and x in _UNION_TAGS))
    best, best_len = None, -1
    for lineno, path in _line_paths(text):
        n = 0
        while n < min(len(path), len(loc)) and path[n] == loc[n]:
            n += 1
        if n == len(path) and n > best_len:
            best, best_len = lineno, n
    return best


_UNION_TAGS = {
    "circle",
    "polygon",
    "wall",
    "static",
    "linear",
    "waypoints",
    "periodic",
}


def parse_scenario(text: str, source: str = "<scenario>") -> ScenarioModel:
    """Parse and validate a scenario's TOML text; raise :class:`ScenarioError` if bad."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f"{source}: not valid TOML: {exc}") from None
    try:
        model = ScenarioModel.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors():
            loc = tuple(err["loc"])
            key = ".".join(str(p) for p in loc if not (isinstance(p, str) and p in _UNION_TAGS))
            line = locate(text, loc)
            where = f"{source}:{line}" if line else source
            lines.append(f"{where}: key `{key}`: {err['msg']}")
        raise ScenarioError("\n".join(lines)) from None
    try:
        build_world(model)
    except ValueError as exc:
        raise ScenarioError(f"{source}: obstacles: {exc}") from None
    _check_sensors(model, text, source)
    return model


def sensor_layout(model: ScenarioModel, length: float):
    """The scenario's sensor layout (a SensorSpec tuple) on an arm of ``length`` (m), its
    bus configuration checked (``console.testbed.modules.bus_layout``).

    Raises
    ------
    SensorLayoutError
        Naming the key and the reason: skin parameters on the testbed layout, one side's
        stations without the other's, stations off the arm, overlapping sensors, more
        sensors than the buses address.
    """
    from console.testbed.modules import bus_layout
    from planner.sensors import SensorArray, SensorSpec, check_overlap, skin_layout, testbed_layout

    s = model.sensors
    n_bays = model.mechanism.n_bays
    if s.layout == "testbed":
        if s.skin is not None:
            why = 'only the "skin" layout takes skin parameters: set layout = "skin"'
            raise SensorLayoutError("sensors.skin", why + " or remove [sensors.skin]")
        specs = testbed_layout(length, n_bays, s.extra_ir)
        where = "sensors.layout"
    else:
        skin = s.skin or Skin()
        if s.extra_ir:
            raise SensorLayoutError("sensors.extra_ir", "the extra IR belong to the testbed "
                                    'layout; the "skin" layout has its own')  # fmt: skip
        if (skin.right is None) != (skin.left is None):
            key = "sensors.skin.left" if skin.left is None else "sensors.skin.right"
            raise SensorLayoutError(key, "give the stations of both sides (right and left), "
                                    "or neither (per_side evenly spaced)")  # fmt: skip
        for side, sign in (("right", 1), ("left", -1)):
            stations = getattr(skin, side) or ()
            off = [x for x in stations if x > length]
            if off:
                raise SensorLayoutError(
                    f"sensors.skin.{side}", f"stations {off} m lie beyond the end of the "
                    f"arm: expected each in [0, L] = [0, {length:g}] m")  # fmt: skip
            try:  # overlap on one side: name that side's key
                check_overlap([SensorSpec.infrared(i, x, sign) for i, x in enumerate(stations)])
            except ValueError as exc:
                raise SensorLayoutError(f"sensors.skin.{side}", str(exc)) from None
        where = "sensors.skin.per_side" if skin.right is None else "sensors.skin.right"
        try:
            specs = skin_layout(length, n_bays, skin.per_side, right=skin.right,
                                left=skin.left, sonars=skin.sonars)  # fmt: skip
        except ValueError as exc:  # evenly spaced stations too close together
            raise SensorLayoutError(where, str(exc)) from None
    try:
        bus_layout(SensorArray(specs), s.buses)
    except ValueError as exc:
        raise SensorLayoutError("sensors.buses" if s.buses is not None else where,
                                str(exc)) from None  # fmt: skip
    return specs


class SensorLayoutError(ValueError):
    """A sensor layout a scenario cannot have: ``key`` (dotted) and ``reason``."""

    def __init__(self, key: str, reason: str):
        super().__init__(f"key `{key}`: {reason}")
        self.key, self.reason = key, reason


def _check_sensors(model: ScenarioModel, text: str, source: str) -> None:
    m = model.mechanism
    try:
        sensor_layout(model, m.n_bays * m.bay_height)
    except SensorLayoutError as exc:
        loc = tuple(exc.key.split("."))
        line = locate(text, loc)
        where = f"{source}:{line}" if line else source
        raise ScenarioError(f"{where}: key `{exc.key}`: {exc.reason}") from None


def scenario_names(directory: Path = SCENARIO_DIR) -> list[str]:
    """Names of the scenario files (``NAME.toml``) in ``directory``, sorted.

    Raises
    ------
    PackageDataError
        ``directory`` is the shipped folder and the install lost it.
    """
    if Path(directory) == SCENARIO_DIR and not SCENARIO_DIR.is_dir():
        package_dir("scenarios")  # raises, saying how to repair the install
    return sorted(p.stem for p in Path(directory).glob("*.toml"))


def resolve_scenario(name_or_path: str | Path) -> Path:
    """The file of a scenario given as a path or as a name shipped in ``console/scenarios``.

    Raises
    ------
    ScenarioError
        Neither a file nor a shipped name; the message lists the shipped names and the
        closest matches.
    PackageDataError
        The shipped folder is missing from the install.
    """
    p = Path(name_or_path)
    if p.is_file():
        return p
    if not p.suffix and p.name == str(name_or_path):
        shipped = SCENARIO_DIR / f"{p.name}.toml"
        if shipped.is_file():
            return shipped
        known = scenario_names()
        close = difflib.get_close_matches(p.name, known, n=3, cutoff=0.5)
        hint = f" (did you mean {' or '.join(close)}?)" if close else ""
        raise ScenarioError(
            f"unknown scenario {p.name!r}{hint}: expected a TOML file or one of "
            f"{', '.join(known) or '(none shipped)'}"
        )
    raise ScenarioError(f"{name_or_path}: cannot read scenario file: no such file")


def load_scenario(path: str | Path) -> ScenarioModel:
    """Read and validate a scenario file; a bare name is looked up in ``console/scenarios``."""
    p = resolve_scenario(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read scenario file: {exc.strerror}") from None
    return parse_scenario(text, str(p))
