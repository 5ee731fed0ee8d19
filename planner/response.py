"""Local sensor response functions (LSRF) for partial shape modification (paper §3.4).

When the sensor at arc length s_k detects an obstacle, the discretised backbone is displaced
around s_k by a unimodal function of the arc-length offset x = s − s_k, centred on the sensor
point and vanishing beyond a half-width w. Every shape here is normalised to f(0) = 1 and
f(x) = 0 for |x| ≥ w; the amplitude (m) is applied by the caller (:mod:`planner.psm`).

.. math::

    f_\\triangle(x) = \\max(0,\\ 1 - |x|/w)                                  \\quad
    \\text{(triangle, the paper's default)}

    f_{\\cos^2}(x) = \\cos^2\\!\\bigl(\\tfrac{π x}{2 w}\\bigr),\\ |x| < w      \\quad
    \\text{(raised cosine: a smooth main lobe)}

    f_G(x) = \\frac{e^{-x^2 / 2σ^2} - e^{-w^2 / 2σ^2}}{1 - e^{-w^2 / 2σ^2}},\\ |x| < w,
    \\ σ = κ w                                                               \\quad
    \\text{(truncated Gaussian lobe)}

Unimodality of the response of two adjacent sensors
---------------------------------------------------
A sequence f_0 … f_m is *unimodal* when there are indices a ≤ b with f non-decreasing on
[0, a], constant (equal to the global maximum) on the plateau [a, b], and non-increasing on
[b, m]: one local maximum, the global one, possibly flat-topped. Samples of a unimodal function
taken at increasing abscissae form a unimodal sequence, so it suffices to look at the
continuous sum g(x) = A_1 f(x) + A_2 f(x − d) of two sensors a distance d apart that push
along the same axis with amplitudes A_1, A_2 ≥ 0:

* triangle: g is piecewise linear — increasing left of the first sensor, linear with slope
  (A_2 − A_1)/w between the sensors and decreasing right of the second — whenever d ≤ w, so it
  is unimodal for *all* amplitudes; equal amplitudes give the flat top 2 − d/w.
  For d > w there is a dip (or a gap at zero) between the sensors: bimodal.
* raised cosine: in the overlap [d − w, w] the sum of two cosines of equal period is one
  sinusoid, whose slope is > 0 at the left end and < 0 at the right end of an interval shorter
  than a period, so it has a single maximum: unimodal for all amplitudes whenever d ≤ w
  (equal amplitudes and d = w give a flat top). For d > w equal amplitudes dip at the midpoint.
* truncated Gaussian: an equal-variance Gaussian pair is unimodal for all weights iff d ≤ 2σ;
  with the support edge as well the condition is d ≤ min(2σ, w). With the default κ = 0.4 this
  is d ≤ 0.8 w, so at the default half-width 1.1 × spacing the Gaussian lobe is **not**
  unimodal for equal amplitudes: it needs w ≥ 1.25 d (or κ ≥ 0.5/1.1 ≈ 0.455).

``ResponseFunction.max_unimodal_spacing`` returns that bound. The statement is about two
sensors pushing along one axis (a straight stretch of backbone, same side). On a curved backbone
the two measurement axes differ and the displacements add as vectors; sensors on opposite
sides push in opposite directions and their responses partly cancel — neither case is covered.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np

from planner._checks import finite_array, positive

Shape = Literal["triangle", "raised_cosine", "gaussian"]
SHAPES: tuple[str, ...] = ("triangle", "raised_cosine", "gaussian")


@dataclass(frozen=True)
class ResponseFunction:
    """A unimodal local sensor response function f(x) with f(0) = 1 and support |x| < w.

    Attributes
    ----------
    shape : {"triangle", "raised_cosine", "gaussian"}
        The lobe shape (see the module docstring).
    half_width : float
        w (m, arc length): the response vanishes for |s − s_k| ≥ w.
    sigma_fraction : float
        κ = σ / w for the truncated Gaussian (dimensionless, > 0); ignored by other shapes.
    """

    shape: Shape
    half_width: float
    sigma_fraction: float = 0.4

    def __post_init__(self):
        if self.shape not in SHAPES:
            raise ValueError(f"Expected `shape` to be one of {SHAPES}, got {self.shape!r}")
        object.__setattr__(self, "half_width", positive("half_width", self.half_width))
        object.__setattr__(self, "sigma_fraction", positive("sigma_fraction", self.sigma_fraction))

    # -- named constructors -------------------------------------------------------------
    @classmethod
    def triangle(cls, half_width: float) -> ResponseFunction:
        """The paper's triangle (cone) LSRF, max(0, 1 − |x|/w)."""
        return cls("triangle", half_width)

    @classmethod
    def raised_cosine(cls, half_width: float) -> ResponseFunction:
        """A smooth (C¹) cos² main lobe, cos²(πx / 2w) on |x| < w."""
        return cls("raised_cosine", half_width)

    @classmethod
    def gaussian(cls, half_width: float, sigma_fraction: float = 0.4) -> ResponseFunction:
        """A Gaussian lobe σ = κw, shifted and rescaled to reach 0 at |x| = w (continuous)."""
        return cls("gaussian", half_width, sigma_fraction)

    # -- evaluation ---------------------------------------------------------------------
    def __call__(self, offset) -> np.ndarray:
        """Response at arc-length offsets from the sensor point.

        Parameters
        ----------
        offset : array_like, shape (*,)
            x = s − s_k (m).

        Returns
        -------
        ndarray, shape (*,)
            f(x) in [0, 1], 1 at x = 0, exactly 0 for |x| ≥ w.
        """
        x = np.abs(finite_array("offset", offset))
        w = self.half_width
        inside = x < w
        if self.shape == "triangle":
            out = 1.0 - x / w
        elif self.shape == "raised_cosine":
            out = np.cos(0.5 * np.pi * x / w) ** 2
        else:
            two_var = 2.0 * (self.sigma_fraction * w) ** 2
            edge = np.exp(-(w * w) / two_var)
            out = (np.exp(-(x * x) / two_var) - edge) / (1.0 - edge)
        return np.where(inside, out, 0.0)

    @property
    def max_unimodal_spacing(self) -> float:
        """Largest sensor spacing d (m) at which any two same-axis responses sum unimodally."""
        if self.shape == "gaussian":
            return min(2.0 * self.sigma_fraction * self.half_width, self.half_width)
        return self.half_width


def adjacent_spacing(sensor_s, sides=None) -> float:
    """Largest gap between adjacent sensor points along the backbone.

    Parameters
    ----------
    sensor_s : array_like, shape (k,)
        Sensor arc lengths (m), any order.
    sides : array_like, shape (k,), optional
        Side of each sensor (±1). When given, gaps are measured between adjacent sensors on
        the same side (the ones that can see one obstacle).

    Returns
    -------
    float
        The largest gap (m) between consecutive distinct positions.
    """
    s = finite_array("sensor_s", sensor_s, (None,))
    groups = [s]
    if sides is not None:
        side = finite_array("sides", sides, (s.size,))
        groups = [s[side == v] for v in np.unique(side)]
    gaps = [np.diff(np.unique(g)) for g in groups]
    gaps = [g for g in gaps if g.size]
    if not gaps:
        raise ValueError(
            "Expected `sensor_s` to hold at least 2 distinct positions (per side when `sides` "
            f"is given), got {s.size} sensor(s)"
        )
    return float(max(g.max() for g in gaps))


def default_half_width(sensor_s, factor: float = 1.1, sides=None) -> float:
    """The paper's default half-width: slightly more than the adjacent-sensor spacing.

    Parameters
    ----------
    sensor_s : array_like, shape (k,)
        Sensor arc lengths (m).
    factor : float
        w / spacing (dimensionless, default 1.1). Values ≥ 1 keep the two-sensor response of
        the triangle and raised cosine unimodal (module docstring).
    sides : array_like, shape (k,), optional
        Sensor sides (±1), see :func:`adjacent_spacing`.

    Returns
    -------
    float
        w = factor × largest adjacent spacing (m).
    """
    return positive("factor", factor) * adjacent_spacing(sensor_s, sides)
