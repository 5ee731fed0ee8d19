"""The documented bounds of every number in the wire schema, written out independently of
``console.protocol`` (docs/API.md: coordinates |x| <= 50 m, angles <= 50 rad, jog <= 1 m/s
and 2 rad/s; the planner settings' ranges), and a walker that checks a parsed message
against them. ``BOUNDS`` must name every numeric field of every model (see the fuzz tests),
so a new field without a stated bound fails there."""

from __future__ import annotations

import math

from pydantic import BaseModel

COORD = (-50.0, 50.0, True)  # (low, high, low inclusive)
ANGLE = (-50.0, 50.0, True)
POSITIVE_LENGTH = (0.0, 50.0, False)
INDEX = (0, 255, True)

#: (model name, field) -> (low, high, low inclusive); high is always inclusive.
BOUNDS: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("ViaPoint", "x"): COORD,
    ("ViaPoint", "y"): COORD,
    ("ViaPoint", "theta"): ANGLE,
    ("Point", "x"): COORD,
    ("Point", "y"): COORD,
    ("Jog", "vx"): (-1.0, 1.0, True),
    ("Jog", "vy"): (-1.0, 1.0, True),
    ("Jog", "omega"): (-2.0, 2.0, True),
    ("PlannerSettings", "fsm_push_gain"): (0.0, 100.0, False),
    ("PlannerSettings", "psm_push_rate"): (0.0, 10.0, True),
    ("PlannerSettings", "safety_distance"): (0.0, 3.0, False),
    ("AddCircle", "x"): COORD,
    ("AddCircle", "y"): COORD,
    ("AddCircle", "radius"): POSITIVE_LENGTH,
    ("MoveObstacle", "x"): COORD,
    ("MoveObstacle", "y"): COORD,
    ("RemoveViaPoint", "index"): INDEX,
    ("MoveViaPoint", "index"): INDEX,
    ("Subscribe", "hz"): (0.01, 1000.0, True),
}


def numbers(model: BaseModel, where: str = ""):
    """Yield ``(model name, field, value, path)`` for every number in ``model``, recursively."""
    for name, value in model:
        path = f"{where}{type(model).__name__}.{name}"
        items = value if isinstance(value, list | tuple) else [value]
        for i, item in enumerate(items):
            if isinstance(item, BaseModel):
                yield from numbers(item, f"{path}[{i}]/")
            elif isinstance(item, int | float) and not isinstance(item, bool):
                yield type(model).__name__, name, item, path


def assert_in_bounds(model: BaseModel) -> None:
    """Every number of ``model`` is finite and inside its documented bound."""
    for owner, field, value, path in numbers(model):
        assert (owner, field) in BOUNDS, f"{path}: no documented bound"
        low, high, inclusive = BOUNDS[(owner, field)]
        assert math.isfinite(value), f"{path} = {value!r} is not finite"
        above = value >= low if inclusive else value > low
        assert above and value <= high, f"{path} = {value!r} outside its bound {low}..{high}"
