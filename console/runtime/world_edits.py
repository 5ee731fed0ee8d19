"""Edits of the emulated world that operators make: add, move (drag), remove obstacles."""

from __future__ import annotations

import numpy as np

from planner.world import Circle, ConvexPolygon, World


def reference_point(shape) -> np.ndarray:
    """The point an operator drags: circle centre, polygon vertex mean, wall midpoint (2,)."""
    if isinstance(shape, Circle):
        return np.asarray(shape.center, dtype=float)
    if isinstance(shape, ConvexPolygon):
        return np.asarray(shape.vertices, dtype=float).mean(axis=0)
    return 0.5 * (np.asarray(shape.a, dtype=float) + np.asarray(shape.b, dtype=float))


def move_obstacle_to(world: World, obstacle_id: str, xy) -> World:
    """The world with ``obstacle_id`` held (static) with its reference point at ``xy`` (m)."""
    home = world.obstacles[world.index(obstacle_id)].shape
    return world.with_moved(obstacle_id, np.asarray(xy, dtype=float) - reference_point(home))


def fresh_id(ids) -> str:
    """The first ``obstacle-k`` (k = 1, 2, ...) not among ``ids``."""
    k = 1
    while f"obstacle-{k}" in ids:
        k += 1
    return f"obstacle-{k}"
