"""The paper's worked examples as data: the FSM example of §3.3 (Figs. 3 and 4).

Five θ modes (3.3.9), inextensible, three sensor points at L/4, L/2, 3L/4. Each sensor point
carries a sensor on both sides (measurement axes +n and −n, n = (cos θ, −sin θ)), so the
FSM sees six obstacle points: query arc lengths (L/4, L/4, L/2, L/2, 3L/4, 3L/4) with sides
(+1, −1, +1, −1, +1, −1). The end pose is specified first; the original curve is the modal
IK solution from the zero shape (3.3.1); FSM (3.3.7)-(3.3.8) then modifies it.

The paper prints no coordinates. The numbers below (for L = 1, scaled linearly with L) were
chosen so that the original curve penetrates each circle by about 0.003 L at a sensor point:

* Fig. 3: circles of radius 0.06 L beside the sensors at L/4 and L/2 on the +n side and
  beside 3L/4 on the −n side.
* Fig. 4: the same, with the third circle moved across the curve to the +n side.

Also here: the simulated sensor (a ray along the measurement axis intersected with the
circles), the clearance of a curve from the circles, a small local damped-least-squares IK
for the original curve and :func:`run_fsm_case`, which runs FSM to steady state.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from planner._checks import count, finite_array, positive
from planner.fsm import FSMConfig, FSMState, _fsm_step
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.pose import Pose, wrap_angle

# Geometry for L = 1 (m); every length scales with L.
_TARGET = (-0.24, 0.945, -0.45)  # end pose (x, y, θ): θ is an angle and does not scale
_RADIUS = 0.06
_CENTERS_FIG3 = ((0.069, 0.2498), (0.034, 0.5132), (-0.1726, 0.6973))
_CENTERS_FIG4 = ((0.069, 0.2498), (0.034, 0.5132), (-0.0723, 0.7515))
_SENSOR_FRACTIONS = (0.25, 0.5, 0.75)


@dataclass(frozen=True)
class Circle:
    """A circular obstacle: centre (x, y) in m and radius in m."""

    x: float
    y: float
    radius: float

    def __post_init__(self):
        finite_array("center", [self.x, self.y], (2,))
        positive("radius", self.radius)

    @property
    def center(self) -> np.ndarray:
        """Centre (x, y), shape (2,) (m)."""
        return np.array([self.x, self.y])


@dataclass(frozen=True)
class FSMCase:
    """One FSM scenario: mechanism, sensors, end-pose target, obstacles and FSM settings.

    Attributes
    ----------
    name : str
        Label used in figure titles.
    length : float
        Backbone length L (m).
    modes : ModeSet
        Mode functions; the paper's five (3.3.9).
    sensor_s : tuple of float
        Arc lengths (m) of the sensor points (L/4, L/2, 3L/4).
    target : Pose
        End-pose target (x m, y m, θ rad).
    obstacles : tuple of Circle
        The circular obstacles.
    config : FSMConfig
        FSM gains for this length.
    max_range : float
        Sensor range (m): readings beyond it are ``inf``.
    """

    name: str
    length: float
    modes: ModeSet
    sensor_s: tuple[float, ...]
    target: Pose
    obstacles: tuple[Circle, ...]
    config: FSMConfig
    max_range: float

    @property
    def obstacle_s(self) -> np.ndarray:
        """Query arc lengths of the obstacle points, shape (2S,): each sensor point twice."""
        return np.repeat(np.asarray(self.sensor_s, dtype=float), 2)

    @property
    def sides(self) -> np.ndarray:
        """Sides of the obstacle points, shape (2S,): (+1, −1) for every sensor point."""
        return np.tile([1.0, -1.0], len(self.sensor_s))

    def kinematics(self, n: int = 100) -> ModalKinematics:
        """Modal kinematics on an n-segment grid with the obstacle points as query points."""
        return ModalKinematics(self.modes, self.length, n, self.obstacle_s)


def paper_fsm_config(length: float = 1.0) -> FSMConfig:
    """FSM settings of the paper cases for backbone length L (m): the defaults scaled to L.

    Safety distance 0.05 L, null-space damping μ = 0.005 L, push gain 0.2 per cycle, spring
    k_s = 0.1, avoidance steps capped at 1 (participation units), axis-only rows.
    """
    return FSMConfig().scaled(length)


def _case(name: str, centers, length: float) -> FSMCase:
    length = positive("length", length)
    x, y, th = _TARGET
    return FSMCase(
        name=name,
        length=length,
        modes=ModeSet.paper_five(),
        sensor_s=tuple(f * length for f in _SENSOR_FRACTIONS),
        target=Pose(x * length, y * length, th),
        obstacles=tuple(Circle(cx * length, cy * length, _RADIUS * length) for cx, cy in centers),
        config=paper_fsm_config(length),
        max_range=0.3 * length,
    )


def fig3_case(length: float = 1.0) -> FSMCase:
    """The Fig. 3 scenario: three circles beside the sensors, alternating sides (+, +, −)."""
    return _case("Fig. 3: FSM, three obstacles", _CENTERS_FIG3, length)


def fig4_case(length: float = 1.0) -> FSMCase:
    """The Fig. 4 scenario: as Fig. 3 with the third circle moved to the +n side."""
    return _case("Fig. 4: FSM, one obstacle moved", _CENTERS_FIG4, length)


def ray_distances(origins, directions, obstacles, max_range: float) -> np.ndarray:
    """Distance along each ray to the nearest circle, the simulated sensor reading.

    Solves |p + t v − c|² = R² for the smallest t ≥ 0 (v a unit vector). A ray starting
    inside a circle reads 0 if it points towards the centre (contact) and sees nothing of that
    circle otherwise. Readings beyond ``max_range`` are ``inf``.

    Parameters
    ----------
    origins : array_like, shape (K, 2)
        Ray start points (m).
    directions : array_like, shape (K, 2)
        Unit ray directions.
    obstacles : sequence of Circle
        The circles.
    max_range : float
        Sensor range (m).

    Returns
    -------
    ndarray, shape (K,)
        Distances (m), ``inf`` where nothing is hit within range.
    """
    p = finite_array("origins", origins, (None, 2))
    v = finite_array("directions", directions, p.shape)
    max_range = positive("max_range", max_range)
    if not obstacles:
        return np.full(p.shape[0], math.inf)
    c = np.array([o.center for o in obstacles])  # (M, 2)
    r = np.array([o.radius for o in obstacles])  # (M,)
    w = p[:, None, :] - c[None, :, :]  # (K, M, 2)
    b = np.einsum("kj,kmj->km", v, w)
    cc = np.einsum("kmj,kmj->km", w, w) - r**2
    disc = b * b - cc
    with np.errstate(invalid="ignore"):
        t = np.where(disc >= 0.0, -b - np.sqrt(np.maximum(disc, 0.0)), math.inf)
    t = np.where(t >= 0.0, t, math.inf)  # circle behind the sensor
    t = np.where(cc <= 0.0, np.where(b < 0.0, 0.0, math.inf), t)  # origin inside the circle
    d = t.min(axis=1)
    return np.where(d <= max_range, d, math.inf)


def clearance(points, obstacles) -> float:
    """Minimum over points (M, 2) and circles of |p − c| − R (m); ≤ 0 means contact."""
    p = finite_array("points", points, (None, 2))
    return min(float((np.hypot(*(p - o.center).T) - o.radius).min()) for o in obstacles)


def local_ik(
    kin: ModalKinematics,
    target: Pose,
    a0,
    *,
    damping: float = 1e-3,
    tol: float = 1e-13,
    max_iter: int = 500,
) -> np.ndarray:
    """Damped-least-squares resolved-rate IK (3.3.1): a with x(a) = target, from a0 (N,).

    Iterates a ← a + Jᵀ (J Jᵀ + λ² I)⁻¹ e with the position rows of J_e and of the error
    e = x_d − x(a) (angle wrapped) divided by L, so the iterates do not depend on the scale,
    until ‖e‖ ≤ ``tol`` (position in units of L) or ``max_iter`` iterations; raises
    ValueError if not converged.
    """
    a = kin.modes.check_factors(a0, "a0")
    positive("damping", damping)
    positive("tol", tol)
    count("max_iter", max_iter, 1)
    xd = target.as_array()
    unit = np.array([1.0 / kin.length, 1.0 / kin.length, 1.0])
    for _ in range(max_iter):
        ks = kin._evaluate(a)
        e = xd - ks.end_pose
        e[2] = wrap_angle(e[2])
        e *= unit
        if np.linalg.norm(e) <= tol:
            return a
        j = ks.end_jacobian * unit[:, None]
        a = a + j.T @ np.linalg.solve(j @ j.T + damping**2 * np.eye(3), e)
    raise ValueError(f"Expected `target` to be reachable from `a0`, residual {np.linalg.norm(e):g}")


class FSMRun(NamedTuple):
    """Result of :func:`run_fsm_case`.

    Attributes
    ----------
    a_original : ndarray, shape (N,)
        IK-only shape (positioning, no avoidance).
    a_modified : ndarray, shape (N,)
        Shape after FSM.
    state : FSMState
        Final FSM state.
    steps : int
        FSM cycles run.
    end_error : ndarray, shape (3,)
        x_d − x(a_modified) (m, m, rad).
    max_end_error : float
        Largest ‖x_d − x(a)‖ seen during the run.
    """

    a_original: np.ndarray
    a_modified: np.ndarray
    state: FSMState
    steps: int
    end_error: np.ndarray
    max_end_error: float


def run_fsm_case(
    case: FSMCase, n: int = 100, *, max_steps: int = 3000, tol: float = 1e-10
) -> FSMRun:
    """Run FSM on a case from its IK solution until ‖δa‖ ≤ ``tol`` or ``max_steps`` cycles.

    Each cycle reads the simulated sensors (:func:`ray_distances` along ±n at the sensor
    points of the current shape) and applies one FSM step.
    """
    n = count("n", n, 1)
    max_steps = count("max_steps", max_steps, 1)
    tol = positive("tol", tol)
    kin = case.kinematics(n)
    a_orig = local_ik(kin, case.target, kin.modes.zeros())
    state = FSMState.at_rest(a_orig)
    sides = case.sides
    xd = case.target.as_array()
    worst = 0.0
    steps = 0
    for steps in range(1, max_steps + 1):  # noqa: B007 (steps is reported)
        ks = kin._evaluate(state.a)
        d = ray_distances(ks.points, sides[:, None] * ks.normals, case.obstacles, case.max_range)
        step = _fsm_step(kin, state, xd, d, sides, case.config)
        state = step.state
        worst = max(worst, float(np.linalg.norm(step.end_error)))
        if np.linalg.norm(step.delta_a) <= tol:
            break
    e = xd - kin.end_pose(state.a)
    e[2] = wrap_angle(e[2])
    return FSMRun(a_orig, state.a, state, steps, e, worst)
