"""Full shape modification (FSM), paper §3.3, (3.3.1)-(3.3.8), with a pseudo-spring.

One cycle moves the modal participation factors a (N,) so that the end effector goes to
(or stays at) a target pose while obstacle points — the query (sensor) points s_k of a
:class:`~planner.kinematics.ModalKinematics` — move away from what their sensors see.

Maciejewski–Klein form (the printed (3.3.5)-(3.3.6) read with pseudo-inverses, see the
architecture's math notes):

.. math::

    δa = J_e^+ δx + [J_o (I - J_e^+ J_e)]^+_μ\\,(\\dot O - J_o J_e^+ δx)

* J_e^+ = J_e^T (J_e J_e^T)^{-1} with a closed-form 3x3 inverse (3.3.2); positioning may be
  damped (``end_damping``) but the null-space projector P = I − J_e^+ J_e always uses the
  exact inverse, so the avoidance term moves in the null space of the end task (first order).
* The null-space term is a *damped* pseudo-inverse. With A = J_o P over the active rows,

  .. math:: z = A^T (A A^T + μ^2 I)^{-1} (\\dot O - J_o J_e^+ δx),

  the minimiser of ‖A z − r‖² + μ²‖z‖². With five modes the null space is two-dimensional
  while three sensors ask for o ≥ 3 motions, so A A^T is singular and μ > 0 is required:
  avoidance holds in the least-squares sense the paper describes (§3.3.9).

Obstacle-point velocity (3.3.4): the sensor on side σ_k = ±1 looks along σ_k n_k, with
n = (cos θ, −sin θ) the right-hand normal, and measures d_k (m, ``inf`` = nothing seen).
The point is pushed away along the measurement axis,

.. math:: \\dot O_k = -σ_k n_k\\, g \\max(0, d_s - d_k)

(g = ``push_gain`` per cycle, d_s = ``safe_distance``). Only points with d_k < d_s are
*active*; inactive points contribute no rows, so with nothing in range the avoidance term is
exactly zero. ``axis_only=True`` (default) stacks one row per point, the component along n_k
(o = K); ``axis_only=False`` stacks the 2-D velocity of each point (o = 2K, the paper's
2 x 3 = 6), which also asks for zero tangential motion. On the paper cases
(:mod:`planner.paper_cases`, default gains) axis-only rows clear the obstacles slightly
better (Fig. 3: 0.0148 L vs 0.0147 L; Fig. 4: 0.0130 L vs 0.0128 L): they leave the
tangential motion free and cost a 3x3 instead of a 6x6 solve, hence the default.

Pseudo-spring (3.3.7)-(3.3.8), read as in the math notes. The state holds a rest shape
a_rest and an avoidance offset d, with a = a_rest + d:

.. math::

    a_{rest} \\leftarrow a_{rest} + J_e^+(a_{rest})\\, k_e (x_d - x(a_{rest}))
    \\qquad (3.3.7)

    d \\leftarrow d - k_s P d + J_e^+ δx + K z, \\quad δx = k_e (x(a_{rest}) - x(a))
    \\qquad (3.3.8)

with J_e, P, z evaluated at a. The rest shape integrates positioning only: it is the modal
IK of the target, one resolved-rate step per cycle, and once x(a_rest) is within
``rest_tol`` of the target its end pose is cached in the state and the rest shape is neither
evaluated nor changed again until the target moves. The offset carries the avoidance: the
avoidance term enters through K, the spring pulls it back within the null space (P d), and
the end-pose error of the curve against its rest shape is fed back every cycle (J_e^+ δx),
so the null-space motion cannot drift the end pose. With a constant push the offset
settles where K z = k_s P d with δx = 0 (end pose held exactly). When the obstacles go
(z = 0), to first order d ← (1 − k_s) P d: the row-space part is removed in one cycle and
the rest decays geometrically, so the curve is back on its rest shape — the original one,
since a_rest has not moved — to 1e-6 after about ⌈ln(1e-6 / ‖d‖) / ln(1 − k_s)⌉ cycles
(:func:`steps_to_rest`; 132 cycles from ‖d‖ = 1 at the default k_s = 0.1; curvature adds
at most a few cycles, see the tests).

Singular end Jacobian (e.g. the straight inextensible backbone at full reach, which cannot
move axially): when det(J_e J_e^T) ≤ ``singular_tol`` · (tr(J_e J_e^T)/3)³ the exact inverse
is undefined. Positioning and the projector then both use the damped inverse
M_λ⁻¹ = (J_e J_e^T + λ² I)⁻¹ with λ = ``singular_damping`` (``FSMStep.singular`` is True):
P_λ = I − J_eᵀ M_λ⁻¹ J_e is the projector onto the null space of the rows J_e does have
(to O(λ²/σ²) on its non-zero singular values σ), so avoidance goes on in that null space
and the spring still releases the offset through it. Avoidance from the straight arm does
cost reach at second order, which no shape of the same length can give back: a set with
a stretch mode (``ModeSet.fourier(n, 1)``) has full rank there and holds the end exactly.

Step metric (``metric``). The damped solve above measures z in participation factors,
μ in m. On a long arm one unit of participation moves the backbone by metres while a
sensor point in the null space may move by millimetres: along such a weak direction
(σ ≈ μ) the solve returns ‖z‖ ≈ |r| / (2μ), a step at the cap ``max_offset_step`` that
swings the unwatched arm and moves the end at second order far beyond the linearisation.
``metric="backbone"`` measures a step by the motion it causes instead: with W the mean of
J_jᵀ J_j over backbone samples on the straight arm (:class:`planner.clearance.ArmSamples`),
‖δa‖_W is the RMS displacement (m) of the backbone, and every pseudo-inverse above is the
W-weighted one (the unweighted formulas in b = R a, W = Rᵀ R):

.. math::

    J_e^{+W} = W^{-1} J_e^T (J_e W^{-1} J_e^T)^{-1}, \\qquad
    P_W = I - J_e^{+W} J_e, \\qquad
    z = W^{-1} A^T (A W^{-1} A^T + ν^2 I)^{-1} r

(ν = ``motion_damping``, dimensionless: metres of RMS arm motion against metres of push
left undone). P_W is still a projector onto the null space of J_e, so the end task keeps
its priority; the pseudo-spring releases P_W d. The Gram algebra is unchanged with
[E W⁻¹; dᵀ] and [E; (W d)ᵀ] for [E; dᵀ] on either side.

Held intrusions (``hold_release`` = h < 1). A beam cone reports nothing once the obstacle
slides past its edge, however near it is: the push switches off, the spring moves the
point back, the cone sees the obstacle again, and the FSM alternates every cycle (a relay
limit cycle whose amplitude is one step). Holding e_k(t) = max(d_s − d_k, (1 − h) e_k(t−1),
0) (state ``held``) makes the push fade over about 1/h cycles instead.

Limit cycles and the settle threshold. With the paper's modal form on the testbed arm
(ControllerConfig's gains, L = 4.88 m, ``ModeSet.fourier(5, 1)`` or ``(9, 1)``), seeded
random three-obstacle scenes (``tests/_fsm_scenes.py``) end in both cycles above: the
relay at a cone edge, with steps up to the cap (‖δa‖ ≈ 1 every cycle, the end up to
0.27 L off while it lasts). The controller's default therefore uses the backbone metric and
a hold of h = 0.1. The FSM counts as *settled* when ‖δa‖ (2-norm, participation units)
per slow cycle is below ``SETTLE_THRESHOLD`` = 1e-3; on 100 seeded scenes at 5 and 9
modes the default settles below 2.5e-4 within 2 s (125 slow cycles) of the obstacles
stopping, the end within 1e-7 L of its target, where the modal form leaves 39 of 100
(5 modes) and 8 of 100 (9 modes) above the threshold.

Whole-arm rows (``obstacle_points``): backbone samples near mapped obstacle points add
rows of the form (3.3.4) under the sensor rows, and a clearance guard scales the cycle's
null-space motion so that no sample comes closer to a mapped point than the safety
distance (:mod:`planner.clearance`). That cycle runs in one pass (``_fsm_arm_step``): the
end, the sensor points and the samples come from one cumulative sum
(:class:`planner.clearance.ArmKinematics`), and with o ≫ N rows the damped solve is the
N x N system of the push-through identity in b = R a (one LAPACK call) instead of the
o x o one. It rounds differently from the row-space form: on the tests' seeded scenes
(which compare it with a copy of that form) δa agrees to 2e-10 relative with the whole
step kept and the guard's α to 1.1e-9 (a ratio of two cancelling projections), and to
~3e-8 next to a singular J_e; the closed loop amplifies such differences (a one-ulp
change of the offset per cycle moves §5's end displacement by ~0.01 mm).

Precision: the small algebra uses the Gram matrix of E = [J_e; J_o] and a Schur complement
(see :func:`_fsm_step`); z agrees with a dense pseudo-inverse evaluation to ~1e-9 relative,
and J_e z is zero to rounding ε |y| ‖J_o‖ cond(J_e J_eᵀ) (y = (S + μ² I)⁻¹ r, so
|y| ≤ |r| / μ²): below 1e-9 L per cycle with the defaults, removed by the end-pose feedback
the next cycle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from types import MappingProxyType
from typing import NamedTuple

import numpy as np
from scipy.linalg.lapack import dgesv as _dgesv

from planner._checks import finite_array, non_negative, positive
from planner.bounds import Bounds
from planner.clearance import (
    ArmKinematics,
    ArmSamples,
    NearestPoints,
    check_obstacle_points,
    guard_scale_fused,
)
from planner.kinematics import ModalKinematics
from planner.pose import Pose

_TWO_PI = 2.0 * math.pi


_UNIT = Bounds(0.0, 1.0, low_inclusive=False, high_inclusive=True)

#: The valid range of every numeric field of :class:`FSMConfig` (field name -> Bounds),
#: checked by its ``__post_init__``. Read-only; import it to expose a field elsewhere with
#: the same range (the console's wire schema and panel do).
FSM_BOUNDS: MappingProxyType[str, Bounds] = MappingProxyType(
    {
        "end_gain": _UNIT,
        "end_damping": Bounds.non_negative(),
        "push_gain": Bounds.positive(),
        "safe_distance": Bounds.positive(),
        "damping": Bounds.positive(),
        "avoid_gain": Bounds.positive(),
        "spring": _UNIT,
        "max_position_step": Bounds.positive(allow_inf=True),
        "max_angle_step": Bounds.positive(allow_inf=True),
        "max_offset_step": Bounds.positive(allow_inf=True),
        "singular_tol": Bounds.non_negative(),
        "singular_damping": Bounds.positive(),
        "rest_tol": Bounds.positive(),
        "motion_damping": Bounds.positive(),
        "hold_release": _UNIT,
        "arm_margin": Bounds.non_negative(),
    }
)

SETTLE_THRESHOLD = 1e-3
"""‖δa‖ per slow cycle (participation units) below which the FSM counts as settled (module
doc, "Limit cycles and the settle threshold")."""

METRICS = ("modal", "backbone")
"""The step metrics of :attr:`FSMConfig.metric`."""


@dataclass(frozen=True)
class FSMConfig:
    """Gains, damping, safety distance, spring and caps of one FSM cycle.

    The valid range of each numeric field is :data:`FSM_BOUNDS` (checked on construction).

    Attributes
    ----------
    end_gain : float
        k_e in (0, 1]: fraction of the end-pose errors (rest shape to target, curve to rest
        shape) fed back per cycle. Default 1.
    end_damping : float
        λ_e ≥ 0 (task units: m for position rows, rad for the angle row) damping the
        positioning inverse J_e^T (J_e J_e^T + λ_e² I)^{-1}. Default 0 (exact).
    push_gain : float
        g > 0 (1/cycle): obstacle-point speed per metre of intrusion into the safety zone.
        Default 0.2 (K g / k_s = 2: an achievable push settles a point about 2/3 of the way
        out of the safety zone; much larger per-cycle pushes against a reading stuck at 0
        end in a limit cycle on the paper's modes, see the tests).
    safe_distance : float
        d_s > 0 (m): readings below it make a point active. Default 0.05.
    damping : float
        μ > 0 (m): damping of the null-space pseudo-inverse. Default 0.005 (the paper's modes
        move a sensor point only ~0.005-0.02 m per unit participation factor in the null
        space, so μ must be of that order or below).
    avoid_gain : float
        K > 0 (dimensionless, scalar pseudo-spring constant of (3.3.8)). Default 1.
    spring : float
        k_s in (0, 1]: fraction of the avoidance offset released per cycle. Default 0.1.
    max_position_step : float
        Cap (m) on ‖δx[:2]‖ per cycle; δx is scaled down as a whole. Default inf.
    max_angle_step : float
        Cap (rad) on |δx[2]| per cycle; δx is scaled down as a whole. Default inf.
    max_offset_step : float
        Cap on ‖K z‖ (participation-factor units, rad) per cycle. Default 1.
    axis_only : bool
        True: one row per obstacle point (motion along the measurement axis, o = K).
        False: the 2-D point velocity (o = 2K). Default True (clears more, see module doc).
    singular_tol : float
        Relative determinant of J_e J_e^T below which J_e counts as singular. Default 1e-10.
    singular_damping : float
        λ (task units) damping positioning and the projector in the singular branch.
        Default 1e-3.
    rest_tol : float
        ‖x_d − x(a_rest)‖ (task units) below which the rest shape counts as positioned and
        is no longer evaluated each cycle. Default 1e-12.
    metric : str
        How a step's size is measured in the damped solves. ``"modal"`` (default, the
        paper's form): ‖z‖ in participation units, damped by ``damping`` (m).
        ``"backbone"``: ‖z‖_W, the RMS motion (m) of the backbone samples
        (:class:`planner.clearance.ArmSamples`), damped by ``motion_damping``; positioning,
        projector and pseudo-spring then use the W-weighted pseudo-inverse (module doc,
        "Step metric"), and ``max_offset_step`` caps ‖K z‖_W in m.
    motion_damping : float
        ν > 0 (dimensionless): damping of the null-space solve with ``metric="backbone"``,
        metres of RMS backbone motion traded against metres of obstacle-point push.
        Default 0.3.
    hold_release : float
        h in (0, 1]: an obstacle point's intrusion max(0, d_s − d_k) is held from cycle to
        cycle and released by this fraction per cycle, so a reading that vanishes (the
        obstacle slid out of the beam cone, not free space) fades instead of switching the
        push off. 1 (default): no hold.
    arm_margin : float
        m ≥ 0: backbone samples within d_s + m of a mapped obstacle point contribute a row
        (those beyond d_s with zero push). Default 0.05.
    max_arm_rows : int
        Cap on the whole-arm rows per cycle (closest samples first). Default 50.
    """

    end_gain: float = 1.0
    end_damping: float = 0.0
    push_gain: float = 0.2
    safe_distance: float = 0.05
    damping: float = 0.005
    avoid_gain: float = 1.0
    spring: float = 0.1
    max_position_step: float = math.inf
    max_angle_step: float = math.inf
    max_offset_step: float = 1.0
    axis_only: bool = True
    singular_tol: float = 1e-10
    singular_damping: float = 1e-3
    rest_tol: float = 1e-12
    metric: str = "modal"
    motion_damping: float = 0.3
    hold_release: float = 1.0
    arm_margin: float = 0.05
    max_arm_rows: int = 50

    def __post_init__(self):
        for name, bounds in FSM_BOUNDS.items():
            bounds.check(name, getattr(self, name))
        if not isinstance(self.axis_only, bool):
            raise ValueError(f"Expected `axis_only` to be a bool, got {self.axis_only!r}")
        if self.metric not in METRICS:
            raise ValueError(f"Expected `metric` in {METRICS}, got {self.metric!r}")
        m = self.max_arm_rows
        if isinstance(m, bool) or not isinstance(m, int | np.integer) or m < 0:
            raise ValueError(f"Expected `max_arm_rows` to be an integer >= 0, got {m!r}")

    def scaled(self, length: float) -> FSMConfig:
        """This config with every metre-valued field multiplied by ``length`` (m per unit L).

        Scales ``safe_distance``, ``damping``, ``max_position_step``, ``rest_tol`` and
        ``arm_margin``; the push gain is per metre of intrusion, so ``push_gain`` is
        unchanged (and ``motion_damping`` is dimensionless).
        """
        length = positive("length", length)
        return FSMConfig(
            **{
                **self.__dict__,
                "safe_distance": self.safe_distance * length,
                "damping": self.damping * length,
                "max_position_step": self.max_position_step * length,
                "rest_tol": self.rest_tol * length,
                "arm_margin": self.arm_margin * length,
            }
        )


class FSMState(NamedTuple):
    """FSM state: rest shape, avoidance offset, the shape a = a_rest + offset.

    Attributes
    ----------
    a_rest : ndarray, shape (N,)
        Rest shape: integrates positioning steps only (3.3.7).
    offset : ndarray, shape (N,)
        Avoidance offset d held by the pseudo-spring (3.3.8).
    a : ndarray, shape (N,)
        Participation factors of the commanded shape, a_rest + offset.
    rest_pose : ndarray, shape (3,), or None
        Cached x(a_rest) (m, m, rad) once the rest shape is positioned; None while unknown.
    held : ndarray, shape (K,), or None
        Held intrusion of each obstacle point (m, ``FSMConfig.hold_release``); None: none.
    """

    a_rest: np.ndarray
    offset: np.ndarray
    a: np.ndarray
    rest_pose: np.ndarray | None = None
    held: np.ndarray | None = None

    @classmethod
    def at_rest(cls, a) -> FSMState:
        """State resting on shape ``a`` (N,) with zero avoidance offset."""
        a = finite_array("a", a, (None,)).copy()
        if a.size == 0:
            raise ValueError(f"Expected `a` to have shape (N,) with N ≥ 1, got {a.shape}")
        return cls(a, np.zeros_like(a), a.copy())

    @classmethod
    def from_parts(cls, a_rest, offset) -> FSMState:
        """State from a rest shape (N,) and an offset (N,); a = a_rest + offset."""
        a_rest = finite_array("a_rest", a_rest, (None,)).copy()
        offset = finite_array("offset", offset, a_rest.shape).copy()
        return cls(a_rest, offset, a_rest + offset)


class FSMStep(NamedTuple):
    """Result of one FSM cycle: the new state and diagnostics.

    K is the number of obstacle points, N the number of modes. Derived diagnostics are
    properties computed on access, so a cycle in a loop pays only for what it uses.

    Attributes
    ----------
    state : FSMState
        The state after the cycle.
    previous_a : ndarray, shape (N,)
        The shape a(t) the cycle started from.
    end_error : ndarray, shape (3,)
        x_d − x(a(t)) (m, m, rad, angle wrapped) measured at the *input* shape this cycle.
    rest_step : ndarray, shape (N,)
        The positioning step added to the rest shape (3.3.7); zeros once it is positioned.
    coefficients : tuple of two sequences of float
        Coefficients c_u, c_z (each of length 3 + o; arrays with whole-arm rows, c_z then
        computed on first use: ``np.asarray`` it) with J_e^+ δx = Eᵀ c_u and K z = Eᵀ c_z
        (uncapped), E = ``stacked_jacobian``; see :attr:`positioning`, :attr:`avoidance`.
    stacked_jacobian : ndarray, shape (3 + o, N)
        E = [J_e; rows of the active obstacle points] at the input shape.
    distances : ndarray, shape (K,)
        The readings used (m, ``inf`` = nothing in range).
    sides : ndarray, shape (K,)
        Sensor sides (±1).
    point_jacobians : ndarray, shape (K, 2, N)
        J_o at the input shape.
    normals : ndarray, shape (K, 2)
        Measurement-axis normals n_k at the input shape.
    gram_rows : list of list of float, or ndarray of shape (o, o)
        A A^T (o x o) of the null-space term A = J_o (I − J_e^+ J_e) over the rows of the
        active points only (o = number of active points, or twice that without
        ``axis_only``, plus the whole-arm rows: then an array computed on first use,
        ``np.asarray`` it); empty when nothing was active. See :attr:`gram`.
    singular : bool
        True when J_e J_e^T was singular and the damped inverse stood in for M⁻¹.
    config : FSMConfig
        The settings of the cycle.
    arm_rows : int
        Number of whole-arm rows (mapped obstacle points, :mod:`planner.clearance`) at the
        end of ``stacked_jacobian``. 0 without obstacle points.
    metric_inverse : ndarray, shape (N, N), or None
        W⁻¹ of ``metric="backbone"`` (J_e^+ δx = W⁻¹ Eᵀ c_u); None for the modal metric.
    guard : float
        α of the clearance guard, the fraction of the null-space motion kept (1: all).
    """

    state: FSMState
    previous_a: np.ndarray
    end_error: np.ndarray
    rest_step: np.ndarray
    coefficients: tuple
    stacked_jacobian: np.ndarray
    distances: np.ndarray
    sides: np.ndarray
    point_jacobians: np.ndarray
    normals: np.ndarray
    gram_rows: list
    singular: bool
    config: FSMConfig
    arm_rows: int = 0
    metric_inverse: np.ndarray | None = None
    guard: float = 1.0

    @property
    def intrusion(self) -> np.ndarray:
        """max(0, d_s − d_k) (m), or the held intrusion with a hold, shape (K,)."""
        if self.state.held is not None:
            return self.state.held
        return np.maximum(self.config.safe_distance - self.distances, 0.0)

    @property
    def active(self) -> np.ndarray:
        """Points pushed this cycle (reading below the safety distance, or held), (K,)."""
        if self.state.held is not None:
            return self.state.held > 0.0
        return self.distances < self.config.safe_distance

    @property
    def commanded(self) -> np.ndarray:
        """Commanded obstacle-point velocities Ȯ_k (m per cycle), shape (K, 2) (3.3.4)."""
        speed = self.config.push_gain * self.intrusion
        return (-self.sides * speed)[:, None] * self.normals

    @property
    def delta_a(self) -> np.ndarray:
        """The total step a(t+1) − a(t), shape (N,): positioning, K z and the spring."""
        return self.state.a - self.previous_a

    @property
    def positioning(self) -> np.ndarray:
        """J_e^+ δx (N,): end-pose feedback of the curve against its rest shape (offset)."""
        return self._rows_to_factors(self.coefficients[0])

    @property
    def avoidance(self) -> np.ndarray:
        """K z (N,): the damped null-space term of (3.3.6) times K, before cap and guard."""
        return self._rows_to_factors(self.coefficients[1])

    def _rows_to_factors(self, coef) -> np.ndarray:
        v = np.dot(np.asarray(coef), self.stacked_jacobian)  # Eᵀ c
        return v if self.metric_inverse is None else self.metric_inverse @ v

    @property
    def gram(self) -> np.ndarray:
        """A A^T over the active rows, shape (o, o); (0, 0) when nothing was active."""
        o = len(self.gram_rows)
        if o == 0:
            return np.zeros((0, 0))
        return np.array(self.gram_rows, dtype=float).reshape(o, o)

    @property
    def delta_mk(self) -> np.ndarray:
        """The Maciejewski–Klein step J_e^+ δx + K z of (3.3.6), shape (N,)."""
        return self.positioning + self.avoidance

    @property
    def achieved(self) -> np.ndarray:
        """First-order obstacle-point motion J_o δa of the whole step, shape (K, 2) (m)."""
        return self.point_jacobians @ self.delta_a

    @property
    def residual(self) -> np.ndarray:
        """Least-squares residual Ȯ − J_o δa_MK of the Maciejewski–Klein step, (K, 2) (m).

        With ``axis_only`` only the component along n_k was asked for, so the residual is
        that component times n_k; tangential motion is free. Zero rows for inactive points.
        """
        moved = self.point_jacobians @ self.delta_mk  # (K, 2)
        cmd = self.commanded
        act = self.active
        if self.config.axis_only:
            along = np.einsum("kj,kj->k", self.normals, cmd - moved)
            return (along * act)[:, None] * self.normals
        return (cmd - moved) * act[:, None]

    def singular_values(self) -> np.ndarray:
        """Singular values of A over the active rows, descending, shape (o,).

        A = J_o (I − J_e^+ J_e) has rank ≤ N − 3, so at most N − 3 of them are nonzero.
        """
        if len(self.gram_rows) == 0:
            return np.zeros(0)
        ev = np.linalg.eigvalsh(self.gram)
        return np.sqrt(np.clip(ev, 0.0, None))[::-1]

    def condition(self) -> float:
        """σ_max / σ_min of A over its structurally nonzero singular values (≤ N − 3 of them).

        ``inf`` when that σ_min is 0; ``nan`` when nothing was active.
        """
        sv = self.singular_values()
        r = min(sv.size, self.previous_a.size - 3)
        if r <= 0:
            return math.nan
        return math.inf if sv[r - 1] == 0.0 else float(sv[0] / sv[r - 1])


def steps_to_rest(offset_norm: float, spring: float, tol: float = 1e-6) -> int:
    """Cycles until ‖d‖ = (1 − k_s)^t ‖d(0)‖ falls to ``tol`` with no obstacle active.

    Parameters
    ----------
    offset_norm : float
        ‖d(0)‖, the avoidance offset when the obstacles leave.
    spring : float
        k_s in (0, 1].
    tol : float
        Target ‖d(t)‖. Default 1e-6.
    """
    offset_norm = non_negative("offset_norm", offset_norm)
    spring = positive("spring", spring)
    tol = positive("tol", tol)
    if offset_norm <= tol:
        return 0
    if spring >= 1.0:
        return 1
    return math.ceil(math.log(tol / offset_norm) / math.log1p(-spring))


def push_speed(distances, config: FSMConfig) -> np.ndarray:
    """Obstacle-point speed g · max(0, d_s − d) (m per cycle) for distances (K,) (m)."""
    d = _check_distances(distances, None)
    return config.push_gain * np.maximum(config.safe_distance - d, 0.0)


def fsm_step(
    kin: ModalKinematics,
    state: FSMState,
    target: Pose,
    distances,
    sides,
    config: FSMConfig = FSMConfig(),
    *,
    obstacle_points=None,
    arm: ArmSamples | None = None,
) -> FSMStep:
    """One FSM cycle (3.3.2)-(3.3.8) with input checks.

    Parameters
    ----------
    kin : ModalKinematics
        Kinematics whose query points are the obstacle (sensor) points, K = kin.query_s.size.
    state : FSMState
        Current state; arrays of shape (N,), N = kin.size. ``state.a`` is recomputed as
        a_rest + offset. A ``rest_pose`` must be x(a_rest) (it is trusted, not re-checked).
    target : Pose
        Desired end pose (x m, y m, θ rad).
    distances : array_like, shape (K,)
        Readings d_k ≥ 0 (m) along each measurement axis; ``inf`` = nothing in range.
    sides : array_like, shape (K,)
        +1 if sensor k looks along +n_k, −1 along −n_k. A point seen from both sides is two
        query points at the same s with sides +1 and −1.
    config : FSMConfig
        Gains, damping and caps.
    obstacle_points : array_like, shape (M, 2), optional
        Mapped obstacle points (m, base frame): every backbone sample near one gets a row
        and the clearance guard (:mod:`planner.clearance`). None or empty: none (the cycle
        is then exactly the sensor-point FSM).
    arm : ArmSamples, optional
        The backbone samples (default ``ArmSamples.of(kin)``, built once per ``kin``).

    Returns
    -------
    FSMStep
        New state and diagnostics.
    """
    if not isinstance(kin, ModalKinematics):
        raise ValueError(f"Expected `kin` to be a ModalKinematics, got {type(kin).__name__}")
    if not isinstance(state, FSMState):
        raise ValueError(f"Expected `state` to be an FSMState, got {type(state).__name__}")
    if not isinstance(target, Pose):
        raise ValueError(f"Expected `target` to be a Pose, got {type(target).__name__}")
    if not isinstance(config, FSMConfig):
        raise ValueError(f"Expected `config` to be an FSMConfig, got {type(config).__name__}")
    n = kin.size
    a_rest = finite_array("state.a_rest", state.a_rest, (n,))
    offset = finite_array("state.offset", state.offset, (n,))
    rest_pose = state.rest_pose
    if rest_pose is not None:
        rest_pose = finite_array("state.rest_pose", rest_pose, (3,)).copy()
    k = kin.query_s.size
    d = _check_distances(distances, k).copy()
    sd = check_sides(sides, k)
    held = state.held
    if held is not None:
        held = finite_array("state.held", held, (k,)).copy()
        if np.any(held < 0.0):
            raise ValueError(f"Expected `state.held` to be >= 0 m, got min {held.min():g}")
    points = check_obstacle_points(obstacle_points)
    if arm is not None and not isinstance(arm, ArmSamples):
        raise ValueError(f"Expected `arm` to be an ArmSamples, got {type(arm).__name__}")
    if arm is not None and (arm.kin.modes is not kin.modes or arm.kin.length != kin.length):
        raise ValueError("Expected `arm` to sample the same mode set and length as `kin`")
    st = FSMState(a_rest.copy(), offset.copy(), a_rest + offset, rest_pose, held)
    return _fsm_step(kin, st, target.as_array(), d, sd, config, points, arm)


def check_sides(sides, k: int) -> np.ndarray:
    """Validate sensor sides: shape (k,), every entry +1 or −1. Returns a float array."""
    s = finite_array("sides", sides, (k,))
    if not np.all(np.abs(s) == 1.0):
        raise ValueError(f"Expected `sides` to hold only +1 or -1, got {s.tolist()}")
    return s


def _check_distances(distances, k: int | None) -> np.ndarray:
    try:
        d = np.asarray(distances, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"Expected `distances` to be numeric, got {type(distances).__name__}"
        ) from exc
    if d.ndim != 1 or (k is not None and d.shape[0] != k):
        want = "(K,)" if k is None else f"({k},)"
        raise ValueError(f"Expected `distances` to have shape {want}, got {d.shape}")
    if np.any(np.isnan(d)):
        raise ValueError("Expected `distances` to hold no NaN (use inf for no reading)")
    if np.any(d < 0.0):
        raise ValueError(f"Expected `distances` to be >= 0 m, got min {d.min():g}")
    return d


def _fsm_step(
    kin: ModalKinematics,
    state: FSMState,
    x_des: np.ndarray,
    distances: np.ndarray,
    sides: np.ndarray,
    cfg: FSMConfig,
    points: np.ndarray | None = None,
    arm: ArmSamples | None = None,
) -> FSMStep:
    """:func:`fsm_step` without input checks (validated arrays, x_des (3,) as an array;
    ``points`` (M, 2) or None).

    Small-matrix algebra runs on Python floats through the Gram matrix of the stacked
    Jacobian E = [J_e; J_o] (one matrix product). With M = J_e J_eᵀ, C = J_o J_eᵀ,
    R = J_o J_oᵀ and W = C M⁻¹ = J_o J_e^+:

        A Aᵀ = R − W Cᵀ   (Schur complement),   r = Ȯ − W δx,
        J_e^+ v = J_eᵀ M⁻¹ v,   z = Aᵀ y = J_oᵀ y − J_eᵀ Wᵀ y,

    so the whole offset update of (3.3.8) is Eᵀ times one coefficient vector (one more
    matrix product); J_e^+ δx and K z are kept as coefficients for the diagnostics.
    """
    if points is not None and points.shape[0]:
        return _fsm_arm_step(kin, state, x_des, distances, sides, cfg, points, arm)
    a_rest, offset, a, rest_pose = state[:4]
    n = a.shape[0]
    xd = x_des.tolist()
    rp, new_rest_pose, rest_step, ks = _rest_update(kin, a_rest, rest_pose, xd, cfg)
    if ks is None or offset.any():
        ks = kin._evaluate(a)  # (the rest shape's kinematics serve when a == a_rest exactly)
    je = ks.end_jacobian  # (3, N), J_e of (3.3.3)
    px, py, pt = ks.end_pose.tolist()
    end_error = np.array(
        (xd[0] - px, xd[1] - py, (xd[2] - pt + math.pi) % _TWO_PI - math.pi)
    )  # x_d − x(a), angle wrapped
    dx0, dx1, dx2 = _feedback(  # δx: curve against its rest shape
        (rp[0] - px, rp[1] - py, (rp[2] - pt + math.pi) % _TWO_PI - math.pi), cfg
    )

    jo = ks.point_jacobians  # (K, 2, N), J_o of (3.3.4)
    normals = ks.normals
    rows, o_dot, o, new_held = _sensor_terms(jo, normals, distances, sides, state.held, cfg)
    if o:
        e_ext = np.concatenate((je, rows, offset[None, :]))  # [J_e; J_o; dᵀ], (4 + o, N)
    else:
        e_ext = np.concatenate((je, offset[None, :]))
    e_mat = e_ext[:-1]  # E = [J_e; J_o], (3 + o, N)
    nr = 4 + o  # row stride of the Gram below (its last row/column holds E d)
    if cfg.metric == "backbone":  # b = R a with W = RᵀR: every product below in b-space
        if arm is None:
            arm = ArmSamples.of(kin)
        g_inv = arm.metric_inverse  # W⁻¹
        e_w = e_ext.copy()
        e_w[-1] = arm.metric @ offset  # [E; (W d)ᵀ]
        h_mat = np.dot(e_w, g_inv)  # [E W⁻¹; dᵀ]
        gram = np.dot(h_mat, e_w.T)  # E W⁻¹ Eᵀ blocks and E d
        mu2 = cfg.motion_damping**2
    else:
        g_inv = None
        h_mat = e_ext
        gram = np.dot(e_ext, e_ext.T)  # Gram of [E; dᵀ]: M, C, R blocks and E d
        mu2 = cfg.damping**2
    gm = gram.ravel().tolist()
    m00, m01, m02 = gm[0:3]
    m11, m12 = gm[nr + 1 : nr + 3]
    m22 = gm[2 * nr + 2]
    ksp = cfg.spring
    q = (gm[nr - 1], gm[2 * nr - 1], gm[3 * nr - 1])  # J_e d, for the spring P d
    singular, inv, (w0, w1, w2), (p0, p1, p2) = _end_inverse(
        m00, m01, m02, m11, m12, m22, (dx0, dx1, dx2), q, cfg
    )
    gram_rows = []
    if o:
        coef_z, gram_rows, zz = _null_space_coefficients(
            gm, nr, o, inv, (dx0, dx1, dx2), o_dot, mu2
        )
        kk = cfg.avoid_gain
        scale_z = (
            kk
            if kk * math.sqrt(max(zz, 0.0)) <= cfg.max_offset_step
            else (cfg.max_offset_step / math.sqrt(zz))
        )
    else:
        coef_z = [0.0, 0.0, 0.0]
        scale_z = 0.0
    # d ← (1 − k_s) d + k_s (I − P) d + J_e^+ δx + K z  (3.3.8), as one combination of E's rows
    if o:
        sz = scale_z
        z0, z1, z2 = coef_z[:3]
        total = [w0 + ksp * p0 + sz * z0, w1 + ksp * p1 + sz * z1, w2 + ksp * p2 + sz * z2]
        total += [sz * c for c in coef_z[3:]]
        coef_u = [w0, w1, w2, *([0.0] * o)]
        kk = cfg.avoid_gain
        coef_kz = [kk * c for c in coef_z] if kk != 1.0 else coef_z  # K z, uncapped
    else:
        total = [w0 + ksp * p0, w1 + ksp * p1, w2 + ksp * p2]
        coef_u = [w0, w1, w2]
        coef_kz = [0.0, 0.0, 0.0]
    # the Gram's extra row is d itself: one product gives (1 − k_s) d + Eᵀ total
    # (with the backbone metric, (1 − k_s) d + W⁻¹ Eᵀ total)
    new_offset = np.dot([*total, 1.0 - ksp], h_mat)
    new_rest = a_rest if rest_step is None else a_rest + rest_step  # (3.3.7)
    return FSMStep(
        FSMState(new_rest, new_offset, new_rest + new_offset, new_rest_pose, new_held),
        a,
        end_error,
        _zeros(n) if rest_step is None else rest_step,
        (coef_u, coef_kz),
        e_mat,
        distances,
        sides,
        jo,
        normals,
        gram_rows,
        singular,
        cfg,
        0,
        g_inv,
    )


def _fsm_arm_step(kin, state, x_des, distances, sides, cfg, points, arm) -> FSMStep:
    """:func:`_fsm_step` with whole-arm rows: one pass, the null-space solve in mode space.

    The kinematics of the end, the sensor points and the samples come from one cumulative
    sum (:class:`planner.clearance.ArmKinematics`). In b = R a (W = Rᵀ R with the backbone
    metric, R = I with the modal one) the W-weighted pseudo-inverses are plain ones: with
    Ẽ = E R⁻¹ = [J̃_e; B̃] (B̃ the o rows of the sensor and sample points), M = J̃_e J̃_eᵀ and
    P̃ = I − J̃_eᵀ M⁻¹ J̃_e (M + λ² I in the singular case, as :func:`_fsm_step`),

        A W⁻¹ Aᵀ = B̃ P̃ B̃ᵀ,   r = Ȯ − B̃ J̃_eᵀ M⁻¹ δx,
        R z = P̃ B̃ᵀ (B̃ P̃ B̃ᵀ + ν² I)⁻¹ r = (P̃ B̃ᵀ B̃ + ν² I)⁻¹ P̃ B̃ᵀ r   (push-through),

    an N x N system (one LAPACK call) instead of the o x o one; ‖z‖_W = ‖R z‖. The
    coefficients of the diagnostics follow from y = (S + ν² I)⁻¹ r = (r − B̃ R z) / ν².
    """
    a_rest, offset, a, rest_pose = state[:4]
    n = a.shape[0]
    xd = x_des.tolist()
    if arm is None:
        arm = ArmSamples.of(kin)
    fk = ArmKinematics.of(kin, arm)
    rp, new_rest_pose, rest_step, _ = _rest_update(kin, a_rest, rest_pose, xd, cfg)
    c, e_q, pt = fk.evaluate(a)
    pe = complex(c[-1, 0])  # the end node's x + i y
    px, py = pe.real, pe.imag
    end_error = np.array(
        (xd[0] - px, xd[1] - py, (xd[2] - pt + math.pi) % _TWO_PI - math.pi)
    )  # x_d − x(a), angle wrapped
    dx = _feedback(  # δx: curve against its rest shape
        (rp[0] - px, rp[1] - py, (rp[2] - pt + math.pi) % _TWO_PI - math.pi), cfg
    )
    k = fk.k
    cq = fk.queries(c)  # (K, 1+N)
    jo = cq.view(np.float64).reshape(k, 1 + n, 2)[:, 1:, :].transpose(0, 2, 1)
    normals = e_q.view(np.float64).reshape(k, 2)  # n = (cos θ, −sin θ)

    def axis_rows(act):  # n_kᵀ J_o,k = Re(conj(e^{−iθ_k}) ∂(x + i y)/∂a)
        return (e_q.conj()[:, None] * cq[:, 1:]).real[act]

    rows_s, o_dot_s, o_s, new_held = _sensor_terms(
        jo, normals, distances, sides, state.held, cfg, axis_rows
    )

    # whole-arm rows (planner.clearance): every sample near a mapped point
    cs = fk.samples(c)  # (J, 1+N)
    ps = cs[:, 0]  # sample positions x + i y
    xy = c.view(np.float64)[1:, :2] if fk.on_nodes else cs.view(np.float64)[:, :2]
    near_pts = NearestPoints(points)
    dist, uc = near_pts.directions(xy, ps)  # d_j (J,), conj(u_j) (J,)
    jac = cs[:, 1:]  # (J, N) complex sample Jacobians
    u_rows = (uc[:, None] * jac).real  # u_jᵀ J_j of every sample, (J, N)
    near = np.flatnonzero(dist < cfg.safe_distance + cfg.arm_margin)
    if near.size:
        d_near = dist[near]
        order = np.argsort(d_near, kind="stable")[: cfg.max_arm_rows]
        near = near[order]
        d_near = d_near[order]
    n_arm = near.size
    o = o_s + n_arm
    e_mat = np.empty((3 + o, n))  # E = [J_e; sensor rows; sample rows]
    e_mat[:2] = c.view(np.float64)[-1, 2:].reshape(n, 2).T  # J_e of (3.3.3): x, y rows
    e_mat[2] = fk.end_theta_row
    je = e_mat[:3]
    if o_s:
        e_mat[3 : 3 + o_s] = rows_s
    if n_arm:
        np.take(u_rows, near, axis=0, out=e_mat[3 + o_s :])
    ksp = cfg.spring
    if cfg.metric == "backbone":
        g_inv = arm.metric_inverse
        rinv = arm.metric_root_inverse
        et = e_mat @ rinv  # Ẽ = E R⁻¹
        nu2 = cfg.motion_damping**2
    else:
        g_inv = rinv = None
        et = e_mat
        nu2 = cfg.damping**2
    jt = et[:3]
    g3 = et @ jt.T  # (3 + o, 3): M on top, C = B̃ J̃_eᵀ below
    m = g3[:3].ravel().tolist()
    q = (je @ offset).tolist()  # J_e d
    singular, inv, w, pw = _end_inverse(m[0], m[1], m[2], m[4], m[5], m[8], dx, q, cfg)
    i00, i01, i02, i11, i12, i22 = inv
    minv = np.array(((i00, i01, i02), (i01, i11, i12), (i02, i12, i22)))
    dx0, dx1, dx2 = dx
    mdx = (  # M⁻¹ δx (the projector's inverse, also when positioning is damped)
        i00 * dx0 + i01 * dx1 + i02 * dx2,
        i01 * dx0 + i11 * dx1 + i12 * dx2,
        i02 * dx0 + i12 * dx1 + i22 * dx2,
    )
    # J̃_eᵀ [w, k_s p, M⁻¹ δx]: positioning, the spring's (I − P) d and W δx, in b-space
    vb = jt.T @ np.array(((w[0], ksp * pw[0], mdx[0]), (w[1], ksp * pw[1], mdx[1]),
                          (w[2], ksp * pw[2], mdx[2])))  # fmt: skip
    coef_u = np.zeros(3 + o)
    coef_u[:3] = w
    if o:
        bt = et[3:]  # B̃ (o, N)
        o_dot = np.empty(o)
        o_dot[:o_s] = o_dot_s
        if n_arm:
            np.subtract(cfg.safe_distance, d_near, out=o_dot[o_s:])
            np.maximum(o_dot[o_s:], 0.0, out=o_dot[o_s:])
            o_dot[o_s:] *= cfg.push_gain
        r = o_dot - bt @ vb[:, 2]  # (3.3.6) Ȯ − J_o J_e^+ δx
        proj = _eye(n) - (jt.T @ minv) @ jt  # P̃
        lhs = proj @ (bt.T @ bt)
        lhs.reshape(-1)[:: n + 1] += nu2
        zb = _solve(lhs, proj @ (bt.T @ r))
        bz = bt @ zb  # B̃ R z = S y
        y = (r - bz) / nu2  # (S + ν² I)⁻¹ r
        # the step cap measures yᵀ S y as the row-space form: ‖z‖²_W = ‖R z‖², also
        # (M + λ² I in P̃) when singular, where S = B̃ P̃ B̃ᵀ and R z = P̃ B̃ᵀ y
        zz = float(y @ bz)
        kk = cfg.avoid_gain
        sz = (
            kk
            if kk * math.sqrt(max(zz, 0.0)) <= cfg.max_offset_step
            else (cfg.max_offset_step / math.sqrt(zz))
        )
        coef_kz = _Deferred(_avoidance_coefficients, minv, g3, y, kk)  # K z = W⁻¹ Eᵀ c_z
        gram_rows = _Deferred(_projected_gram, bt, proj)  # S = A W⁻¹ Aᵀ (o, o)
        spring_z = vb[:, 1] + sz * zb
    else:
        coef_kz = np.zeros(3)
        gram_rows = []
        spring_z = vb[:, 1]
    if rinv is None:
        pos, free = vb[:, 0].copy(), spring_z
    else:
        pos, free = rinv @ vb[:, 0], rinv @ spring_z  # J_e^+ δx; k_s (I − P) d + K z
    free -= ksp * offset  # the null-space motion: −k_s P d + K z  (3.3.8)
    fixed = pos if rest_step is None else pos + rest_step  # never scaled
    guard = guard_scale_fused(
        fk, jac, u_rows, dist, ps, near_pts, a, fixed, free, cfg.safe_distance
    )
    new_offset = offset + pos
    new_offset += free if guard == 1.0 else guard * free
    new_rest = a_rest if rest_step is None else a_rest + rest_step  # (3.3.7)
    return FSMStep(
        FSMState(new_rest, new_offset, new_rest + new_offset, new_rest_pose, new_held),
        a,
        end_error,
        _zeros(n) if rest_step is None else rest_step,
        (coef_u, coef_kz),
        e_mat,
        distances,
        sides,
        jo,
        normals,
        gram_rows,
        singular,
        cfg,
        n_arm,
        g_inv,
        guard,
    )


def _avoidance_coefficients(minv, g3, y, kk):
    """c_z (3 + o,) with K z = W⁻¹ Eᵀ c_z (uncapped): −K M⁻¹ Cᵀ y on the end rows, K y."""
    coef = np.empty(3 + y.size)
    coef[:3] = minv @ (g3[3:].T @ y)
    coef[:3] *= -kk
    coef[3:] = kk * y
    return coef


def _projected_gram(bt, proj):
    """S = B̃ P̃ B̃ᵀ (o, o), the Gram A W⁻¹ Aᵀ of the null-space rows."""
    return (bt @ proj) @ bt.T


class _Deferred:
    """An array diagnostic of :class:`FSMStep` computed on first use (``np.asarray`` it;
    ``len`` is its length), so that a cycle in a loop does not pay for it."""

    __slots__ = ("_args", "_fn", "_value")

    def __init__(self, fn, *args):
        self._fn, self._args, self._value = fn, args, None

    def value(self) -> np.ndarray:
        if self._value is None:
            self._value = self._fn(*self._args)
            self._value.setflags(write=False)
            self._fn = self._args = None
        return self._value

    def __array__(self, dtype=None, copy=None):
        v = self.value()
        return v if dtype is None else v.astype(dtype, copy=False)

    def __len__(self) -> int:
        return len(self.value())

    def __getitem__(self, item):
        return self.value()[item]


def _constant(make, n: int) -> np.ndarray:
    """A read-only ``make(n)`` (``np.eye``: (n, n); ``np.zeros``: (n,)), built once per size
    and shared."""
    key = (make, n)
    c = _CONSTANTS.get(key)
    if c is None:
        c = make(n)
        c.setflags(write=False)
        _CONSTANTS[key] = c
    return c


_CONSTANTS: dict[tuple, np.ndarray] = {}


def _eye(n: int) -> np.ndarray:
    """A read-only identity of size n (shared)."""
    return _constant(np.eye, n)


def _zeros(n: int) -> np.ndarray:
    """A read-only zero vector of length n (shared)."""
    return _constant(np.zeros, n)


def _solve(lhs: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """x (N,) with lhs x = rhs, lhs (N, N): LU with partial pivoting (LAPACK dgesv, without
    the finite checks of numpy's and scipy's wrappers; overwrites both arguments).

    The whole-arm system P̃ B̃ᵀ B̃ + ν² I has every eigenvalue ≥ ν² > 0 (P̃ B̃ᵀ B̃ shares its
    non-zero ones with B̃ P̃ B̃ᵀ ⪰ 0), so it is never singular.
    """
    return _dgesv(lhs, rhs, overwrite_a=1, overwrite_b=1)[2]


def _end_inverse(m00, m01, m02, m11, m12, m22, dx, q, cfg):
    """M⁻¹ of the end task (3.3.2) by cofactors, damped when singular (module doc).

    M = J_e J_eᵀ (or J_e W⁻¹ J_eᵀ) by its upper triangle; dx = δx, q = J_e d (3 each).
    Returns ``(singular, inv, w, p)``: inv = (i00, i01, i02, i11, i12, i22) of M⁻¹ (or
    (M + λ² I)⁻¹ when singular), w the positioning coefficients (M + λ_e² I)⁻¹ δx, p = M⁻¹ q.
    """
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    singular = det <= cfg.singular_tol * ((m00 + m11 + m22) / 3.0) ** 3
    dx0, dx1, dx2 = dx
    q0, q1, q2 = q
    if singular:  # damped inverse for positioning and projector alike (module doc)
        lam2 = max(cfg.end_damping, cfg.singular_damping) ** 2
        m00, m11, m22 = m00 + lam2, m11 + lam2, m22 + lam2
        c00 = m11 * m22 - m12 * m12
        c01 = m02 * m12 - m01 * m22
        c02 = m01 * m12 - m02 * m11
        det = m00 * c00 + m01 * c01 + m02 * c02
        damped_positioning = False  # M⁻¹ below is already the damped inverse
    else:
        lam2 = cfg.end_damping**2
        damped_positioning = lam2 > 0.0
    if damped_positioning:  # damped positioning inverse (J_e J_eᵀ + λ² I)⁻¹ δx
        w0, w1, w2 = _solve3_sym(m00 + lam2, m01, m02, m11 + lam2, m12, m22 + lam2, dx0, dx1, dx2)
    inv_det = 1.0 / det  # M⁻¹ by cofactors (symmetric); (M + λ² I)⁻¹ when singular
    i00, i01, i02 = c00 * inv_det, c01 * inv_det, c02 * inv_det
    i11 = (m00 * m22 - m02 * m02) * inv_det
    i12 = (m01 * m02 - m00 * m12) * inv_det
    i22 = (m00 * m11 - m01 * m01) * inv_det
    if not damped_positioning:  # M⁻¹ δx
        w0 = i00 * dx0 + i01 * dx1 + i02 * dx2
        w1 = i01 * dx0 + i11 * dx1 + i12 * dx2
        w2 = i02 * dx0 + i12 * dx1 + i22 * dx2
    p0 = i00 * q0 + i01 * q1 + i02 * q2  # M⁻¹ J_e d: J_e^+ J_e d = (I − P) d
    p1 = i01 * q0 + i11 * q1 + i12 * q2
    p2 = i02 * q0 + i12 * q1 + i22 * q2
    return singular, (i00, i01, i02, i11, i12, i22), (w0, w1, w2), (p0, p1, p2)


def _sensor_terms(jo, normals, distances, sides, held, cfg, axis_rows=None):
    """Rows and pushes (3.3.4) of the active sensor points: ``(rows, o_dot, o, new_held)``.

    ``jo`` (K, 2, N), ``normals`` (K, 2), ``distances``, ``sides`` (K,), ``held`` (K,) or
    None. ``rows`` (o, N) or None, ``o_dot`` a list of o floats (m per cycle).
    ``axis_rows``: optional function of the active indices giving their axis-only rows
    n_kᵀ J_o,k (o, N) (default: from ``jo`` and ``normals``).
    """
    d_safe = cfg.safe_distance
    dl = distances.tolist()
    new_held = held
    if cfg.hold_release < 1.0:  # held intrusions: max(d_s − d_k, (1 − h) held_k, 0)
        keep = 1.0 - cfg.hold_release
        prev = held.tolist() if held is not None else [0.0] * len(dl)
        intr = [max(d_safe - di, keep * hi, 0.0) for di, hi in zip(dl, prev, strict=True)]
        act = [i for i, e in enumerate(intr) if e > 0.0]
        new_held = np.array(intr)
    else:
        act = [i for i, di in enumerate(dl) if di < d_safe]
        intr = None
    o = len(act)
    rows = None
    o_dot = []
    if o:
        if cfg.axis_only and axis_rows is not None:
            rows = axis_rows(act)
        elif o < len(dl):
            jo_a, nrm = jo[act], normals[act]
        else:
            jo_a, nrm = jo, normals
        if cfg.axis_only:
            if axis_rows is None:
                rows = np.matmul(nrm[:, None, :], jo_a)[:, 0, :]  # n_kᵀ J_o,k, (o, N)
            g = cfg.push_gain
            sl = sides.tolist()
            if intr is None:
                o_dot = [-sl[i] * g * (d_safe - dl[i]) for i in act]  # (3.3.4) Ȯ along n_k
            else:
                o_dot = [-sl[i] * g * intr[i] for i in act]
        else:
            rows = jo_a.reshape(2 * o, -1)  # (2o, N)
            depth = d_safe - distances[act] if intr is None else new_held[act]
            sp = cfg.push_gain * depth * -sides[act]
            o_dot = (sp[:, None] * nrm).ravel().tolist()  # (3.3.4) Ȯ_k = −σ_k n_k g(d_s − d_k)
            o = 2 * o
    return rows, o_dot, o, new_held


def _rest_update(kin, a_rest, rest_pose, xd, cfg):
    """The rest shape's pose and step (3.3.7): ``(rp, new_rest_pose, rest_step, ks_r)``.

    ``rp`` x(a_rest) as a list (the cached pose while it is on the target ``xd``);
    ``rest_step`` (N,) or None once positioned; ``ks_r`` the kinematics at a_rest when
    they were evaluated this cycle, else None.
    """
    ks_r = None
    rest_step = None
    new_rest_pose = rest_pose
    if rest_pose is not None:  # is the cached rest pose still on the target?
        rp = rest_pose.tolist()
        e0, e1 = xd[0] - rp[0], xd[1] - rp[1]
        e2 = (xd[2] - rp[2] + math.pi) % _TWO_PI - math.pi
        stale = e0 * e0 + e1 * e1 + e2 * e2 > cfg.rest_tol * cfg.rest_tol
    if rest_pose is None or stale:
        ks_r = kin._evaluate(a_rest)
        rp = ks_r.end_pose.tolist()  # x(a_rest)
        err_r = _pose_err(xd, rp)
        if math.sqrt(err_r[0] ** 2 + err_r[1] ** 2 + err_r[2] ** 2) <= cfg.rest_tol:
            new_rest_pose = ks_r.end_pose
        else:
            new_rest_pose = None
            rest_step = _positioning_step(ks_r.end_jacobian, _feedback(err_r, cfg), cfg)  # (3.3.7)
    return rp, new_rest_pose, rest_step, ks_r


def _null_space_coefficients(gm, nr, o, inv, dx, o_dot, mu2):
    """Damped null-space term from the Gram of E: coefficients c (3 + o) with z = Eᵀ c.

    W = C M⁻¹ = J_o J_e^+ (o, 3); S = A Aᵀ = R − W Cᵀ (Schur complement); r = Ȯ − W δx;
    y = (S + μ² I)⁻¹ r; z = Aᵀ y = J_oᵀ y − J_eᵀ Wᵀ y  (3.3.5)-(3.3.6). Also returns S as
    rows and ‖z‖² ≈ yᵀ S y (for the step cap).
    """
    i00, i01, i02, i11, i12, i22 = inv
    dx0, dx1, dx2 = dx
    if o == 3:  # unrolled: the paper's three sensors, axis-only
        b = nr
        ca0, ca1, ca2 = gm[3 * b : 3 * b + 3]
        cb0, cb1, cb2 = gm[4 * b : 4 * b + 3]
        cc0, cc1, cc2 = gm[5 * b : 5 * b + 3]
        wa0 = ca0 * i00 + ca1 * i01 + ca2 * i02
        wa1 = ca0 * i01 + ca1 * i11 + ca2 * i12
        wa2 = ca0 * i02 + ca1 * i12 + ca2 * i22
        wb0 = cb0 * i00 + cb1 * i01 + cb2 * i02
        wb1 = cb0 * i01 + cb1 * i11 + cb2 * i12
        wb2 = cb0 * i02 + cb1 * i12 + cb2 * i22
        wc0 = cc0 * i00 + cc1 * i01 + cc2 * i02
        wc1 = cc0 * i01 + cc1 * i11 + cc2 * i12
        wc2 = cc0 * i02 + cc1 * i12 + cc2 * i22
        s00 = gm[3 * b + 3] - (wa0 * ca0 + wa1 * ca1 + wa2 * ca2)
        s01 = gm[3 * b + 4] - (wa0 * cb0 + wa1 * cb1 + wa2 * cb2)
        s02 = gm[3 * b + 5] - (wa0 * cc0 + wa1 * cc1 + wa2 * cc2)
        s11 = gm[4 * b + 4] - (wb0 * cb0 + wb1 * cb1 + wb2 * cb2)
        s12 = gm[4 * b + 5] - (wb0 * cc0 + wb1 * cc1 + wb2 * cc2)
        s22 = gm[5 * b + 5] - (wc0 * cc0 + wc1 * cc1 + wc2 * cc2)
        r0 = o_dot[0] - (wa0 * dx0 + wa1 * dx1 + wa2 * dx2)  # (3.3.6) Ȯ − J_o J_e^+ δx
        r1 = o_dot[1] - (wb0 * dx0 + wb1 * dx1 + wb2 * dx2)
        r2 = o_dot[2] - (wc0 * dx0 + wc1 * dx1 + wc2 * dx2)
        y0, y1, y2 = _solve3_sym(s00 + mu2, s01, s02, s11 + mu2, s12, s22 + mu2, r0, r1, r2)
        coef = [
            -(y0 * wa0 + y1 * wb0 + y2 * wc0),
            -(y0 * wa1 + y1 * wb1 + y2 * wc1),
            -(y0 * wa2 + y1 * wb2 + y2 * wc2),
            y0,
            y1,
            y2,
        ]
        zz = (
            y0 * (s00 * y0 + 2.0 * (s01 * y1 + s02 * y2))
            + y1 * (s11 * y1 + 2.0 * s12 * y2)
            + s22 * y2 * y2
        )
        return coef, [[s00, s01, s02], [s01, s11, s12], [s02, s12, s22]], zz
    wr = []
    for i in range(o):
        c0, c1, c2 = gm[(3 + i) * nr : (3 + i) * nr + 3]
        wr.append(
            (
                c0 * i00 + c1 * i01 + c2 * i02,
                c0 * i01 + c1 * i11 + c2 * i12,
                c0 * i02 + c1 * i12 + c2 * i22,
            )
        )
    s_mat = []
    for i, (v0, v1, v2) in enumerate(wr):
        base = (3 + i) * nr
        s_mat.append(
            [
                gm[base + 3 + j] - (v0 * gm[3 + j] + v1 * gm[nr + 3 + j] + v2 * gm[2 * nr + 3 + j])
                for j in range(o)
            ]
        )
    r = [o_dot[i] - (v[0] * dx0 + v[1] * dx1 + v[2] * dx2) for i, v in enumerate(wr)]
    if o == 1:
        y = [r[0] / (s_mat[0][0] + mu2)]
    else:
        y = np.linalg.solve(np.array(s_mat) + mu2 * np.eye(o), np.array(r)).tolist()
    coef = [-sum(y[i] * wr[i][c] for i in range(o)) for c in range(3)] + list(y)
    zz = sum(y[i] * s_mat[i][j] * y[j] for i in range(o) for j in range(o))
    return coef, s_mat, zz


def _pose_err(target: list[float], pose: list[float]) -> list[float]:
    """target − pose for (x, y, θ) lists, angle wrapped to [−π, π)."""
    return [
        target[0] - pose[0],
        target[1] - pose[1],
        (target[2] - pose[2] + math.pi) % _TWO_PI - math.pi,
    ]


def _feedback(err: list[float], cfg: FSMConfig) -> tuple[float, float, float]:
    """k_e · err, scaled down as a whole to respect the position and angle step caps."""
    scale = cfg.end_gain
    dpos = math.hypot(err[0], err[1]) * scale
    if dpos > cfg.max_position_step:
        scale *= cfg.max_position_step / dpos
    if abs(err[2]) * scale > cfg.max_angle_step:
        scale = cfg.max_angle_step / abs(err[2])
    return err[0] * scale, err[1] * scale, err[2] * scale


def _positioning_step(je: np.ndarray, dx, cfg: FSMConfig) -> np.ndarray:
    """J_e^+ δx (N,) with the closed-form 3x3 inverse; damped if configured or singular."""
    m = np.dot(je, je.T).ravel().tolist()
    m00, m01, m02, _, m11, m12, _, _, m22 = m
    det = (
        m00 * (m11 * m22 - m12 * m12)
        - m01 * (m01 * m22 - m12 * m02)
        + m02 * (m01 * m12 - m11 * m02)
    )
    lam = cfg.end_damping
    if det <= cfg.singular_tol * ((m00 + m11 + m22) / 3.0) ** 3:
        lam = max(lam, cfg.singular_damping)
    lam2 = lam * lam
    w = _solve3_sym(m00 + lam2, m01, m02, m11 + lam2, m12, m22 + lam2, *dx)
    return np.dot(np.array(w), je)


def _solve3_sym(s00, s01, s02, s11, s12, s22, r0, r1, r2):
    """Solve a symmetric 3x3 system by cofactors (Python floats)."""
    c00 = s11 * s22 - s12 * s12
    c01 = s02 * s12 - s01 * s22
    c02 = s01 * s12 - s02 * s11
    inv_det = 1.0 / (s00 * c00 + s01 * c01 + s02 * c02)
    c11 = s00 * s22 - s02 * s02
    c12 = s01 * s02 - s00 * s12
    c22 = s00 * s11 - s01 * s01
    return (
        (c00 * r0 + c01 * r1 + c02 * r2) * inv_det,
        (c01 * r0 + c11 * r1 + c12 * r2) * inv_det,
        (c02 * r0 + c12 * r1 + c22 * r2) * inv_det,
    )
