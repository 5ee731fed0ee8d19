"""End-effector pose (x, y, θ) in the paper's planar frame."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner._checks import finite_array


def wrap_angle(angle):
    """Wrap an angle (rad, any shape) to [-π, π)."""
    return (np.asarray(angle) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class Pose:
    """A planar pose: position (m) and backbone tangent angle θ (rad, clockwise from x2).

    ``x`` is the paper's x1 (lateral), ``y`` its x2 (forward from the base).
    """

    x: float
    y: float
    theta: float

    def __post_init__(self):
        finite_array("pose", [self.x, self.y, self.theta], (3,))

    @classmethod
    def from_array(cls, xyt) -> Pose:
        """Build from an array_like of shape (3,): (x m, y m, θ rad)."""
        x, y, t = finite_array("pose", xyt, (3,))
        return cls(float(x), float(y), float(t))

    def as_array(self) -> np.ndarray:
        """Return ``(x, y, θ)`` as an array of shape (3,)."""
        return np.array([self.x, self.y, self.theta])

    def error_to(self, target: Pose) -> np.ndarray:
        """Return ``target − self`` of shape (3,), with the angle difference wrapped to [-π, π)."""
        d = target.as_array() - self.as_array()
        d[2] = wrap_angle(d[2])
        return d
