"""The documented bounds of every number in the wire schema, written out independently of
``console.protocol`` (docs/API.md: coordinates |x| <= 50 m, angles <= 50 rad, jog <= 1 m/s
and 2 rad/s; the planner settings' ranges), and a walker that checks a parsed message
against them. ``BOUNDS`` must name every numeric field of every model (see the fuzz tests),
so a new field without a stated bound fails there."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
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
    ("PlannerSettings", "obstacle_map_decay_s"): (0.0, 60.0, False),
    ("AddCircle", "x"): COORD,
    ("AddCircle", "y"): COORD,
    ("AddCircle", "radius"): POSITIVE_LENGTH,
    ("MoveObstacle", "x"): COORD,
    ("MoveObstacle", "y"): COORD,
    ("RemoveViaPoint", "index"): INDEX,
    ("MoveViaPoint", "index"): INDEX,
    ("Subscribe", "hz"): (0.01, 1000.0, True),
}

#: The same bounds on the domain commands the service receives (console.runtime.commands).
DOMAIN_BOUNDS: dict[tuple[str, str], tuple[float, float, bool]] = {
    ("Pose", "x"): COORD,
    ("Pose", "y"): COORD,
    ("Pose", "theta"): ANGLE,
    ("ChangeSettings", "fsm_push_gain"): (0.0, 100.0, False),
    ("ChangeSettings", "psm_push_rate"): (0.0, 10.0, True),
    ("ChangeSettings", "safety_distance"): (0.0, 3.0, False),
    ("ChangeSettings", "obstacle_map_decay_s"): (0.0, 60.0, False),
    ("Circle", "center"): COORD,
    ("Circle", "radius"): POSITIVE_LENGTH,
    ("ConvexPolygon", "vertices"): COORD,
    ("Wall", "a"): COORD,
    ("Wall", "b"): COORD,
    ("Wall", "thickness"): (0.0, 0.0, True),  # the wire's walls have no thickness
    ("MoveObstacle", "xy"): COORD,
}

#: Domain fields that are not numbers from the wire (filled in by the service's checks).
NOT_FROM_THE_WIRE = {("AddViaPoints", "targets"), ("MoveViaPoint", "target")}


def _fields(model):
    if isinstance(model, BaseModel):
        return list(model)
    return [(f.name, getattr(model, f.name)) for f in dataclasses.fields(model)]


def numbers(model, where: str = ""):
    """Yield ``(model name, field, value, path)`` for every number in ``model`` (a wire
    model or a domain command dataclass), recursively."""
    owner = type(model).__name__
    for name, value in _fields(model):
        if (owner, name) in NOT_FROM_THE_WIRE:
            continue
        path = f"{where}{owner}.{name}"
        if isinstance(value, np.ndarray):
            value = value.ravel().tolist()
        items = value if isinstance(value, list | tuple) else [value]
        for i, item in enumerate(items):
            if isinstance(item, BaseModel) or dataclasses.is_dataclass(item):
                yield from numbers(item, f"{path}[{i}]/")
            elif isinstance(item, int | float) and not isinstance(item, bool):
                yield owner, name, item, path


def assert_in_bounds(model) -> None:
    """Every number of ``model`` is finite and inside its documented bound."""
    for owner, field, value, path in numbers(model):
        bounds = BOUNDS.get((owner, field)) or DOMAIN_BOUNDS.get((owner, field))
        assert bounds is not None, f"{path}: no documented bound"
        low, high, inclusive = bounds
        assert math.isfinite(value), f"{path} = {value!r} is not finite"
        above = value >= low if inclusive else value > low
        assert above and value <= high, f"{path} = {value!r} outside its bound {low}..{high}"
