"""Resolved-rate modal inverse kinematics (2.6)-(2.8) and via-point paths.

The end pose x_ee = (x, y, θ)(L) of a modal backbone is a smooth function of the
participation vector a (2.5). Linearising it gives the modal Jacobian relation

.. math::

    δ\\vec{x}_{ee} = \\mathcal{J}(\\vec a)\\, δ\\vec a \\quad (2.6), \\qquad
    \\mathcal{J}_{ik} = ∂x_i / ∂a_k \\quad (2.7),

and the resolved-rate update δa = J⁻¹(a) δx_ee (2.8), with J⁻¹ a generalised inverse
because J is 3 x N. We use the damped least-squares (Levenberg–Marquardt) inverse

.. math::

    δ\\vec a = \\tilde J^{T} (\\tilde J \\tilde J^{T} + λ^2 I_3)^{-1} \\tilde e, \\qquad
    \\tilde J = W J, \\quad \\tilde e = W e, \\quad W = \\mathrm{diag}(1, 1, ℓ_θ),

where e = target − x_ee(a) (angle wrapped to [−π, π)) and ℓ_θ (``angle_scale``, m/rad)
turns the angle row into a length so the three rows are commensurable. The 3 x 3 system
is symmetric positive definite for λ > 0 and is solved by a Cholesky factorisation
written out in closed form.

The damping λ adapts: a step that lowers the weighted error ‖W e‖ is accepted and λ
shrinks (towards Gauss–Newton, quadratic convergence near the solution); a step that
does not is rejected and λ grows (towards a short gradient step). When λ exceeds its cap
the error has reached a local minimum — for a target outside the set of poses the modes
can express this is the closest pose found — and the solver stops with
``converged=False``. One stationary point is not a minimum and gets its own branch: on
the straight backbone J's y row vanishes, so a target straight ahead and nearer than L
gives J̃ᵀẽ = 0; there the solver tries a small bend in each mode (second order,
y ≈ L − ½∫θ² ds) and continues from the best one if it lowers the error.

Each step is limited twice: ‖W e‖ is clipped to ``max_step`` metres, and δa is scaled
so the rms change of θ(s) along the curve stays below ``max_angle_step`` (and of ε(s)
below ``max_stretch_step``).

With stretch modes the iteration keeps the local length l(s) = 1 + ε(s) of (2.2) at or
above ``min_stretch`` > 0 on every grid node (an iterate with l ≤ 0 would fold the tangent
back on itself: (2.3)-(2.4) still have an end pose, but no backbone does). l is linear in
the stretch factors b, so a step's l on the grid is exact; most steps need not even
evaluate it, as each stretch mode's range on the grid bounds how far a step can lower min l
(exactly, for the constant mode). A step that would go below the floor is cut back to it
(fraction to the boundary) when that keeps at least half of the step, and otherwise
replaced by the damped step of the θ modes alone with b held (the constraint is then
active: the stretch is pressed against the floor). A step never
takes min l below the floor, nor below where it already is, so from a start a0 that obeys
the floor every iterate obeys it. ``converged`` requires min l ≥ ``min_stretch`` besides
the pose tolerances. Sets without stretch modes (l ≡ 1) do not pay for any of this.

Only the end pose and its Jacobian are needed, so this module evaluates them directly
(one matrix product on the grid) instead of :meth:`ModalKinematics.evaluate`. The sums
are the same trapezoid rule as :mod:`planner.backbone`, so the solution reproduces the
target through :meth:`Backbone.from_modes` on the same grid to rounding.
"""

from __future__ import annotations

import functools
import math
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from planner._checks import count, finite_array, positive
from planner.kinematics import ModalKinematics
from planner.pose import Pose

TWO_PI = 2.0 * math.pi

# Defaults that scale with the backbone length L (documented in solve_ik).
ANGLE_SCALE_PER_LENGTH = 1.0 / TWO_PI
"""Default ``angle_scale`` / L: ℓ_θ = L / 2π, the radius of the circle the backbone forms
when bent uniformly to θ(L) = 2π. A constant-curvature bend of the straight backbone that
turns the end by δθ moves the end by about (L/2) δθ, so with ℓ_θ = L/2π a radian weighs
about a third of the tip motion it costs: positioning dominates, but the angle row is
not negligible, and both errors are O(1) in the same units."""
DAMPING_PER_LENGTH = 1e-2
"""Default initial damping λ / L."""
MIN_DAMPING_PER_LENGTH = 1e-6
"""Default floor of λ / L. Near the solution the damped step converges with rate
λ² / (σ_min² + λ²); σ_min of the weighted Jacobian is O(0.1 L) for useful shapes, so a
floor of 1e-6 L keeps the last iterations quadratic while J̃J̃ᵀ + λ²I stays SPD."""
MAX_DAMPING_PER_LENGTH = 1e3
"""Default cap of λ / L; past it a rejected step means no descent is left (stall)."""
MAX_STEP_PER_LENGTH = 0.25
"""Default ``max_step`` / L: the weighted error used in one step is clipped to L/4."""
STEP_LENGTH_PER_LENGTH = 0.02
"""Default via-path ``step_length`` / L."""
MIN_STRETCH = 0.5
"""Default ``min_stretch``: the least local length l(s) = 1 + ε(s) (2.2) an IK shape may have.

(2.2) only needs l > 0; at l → 0 the curve collapses to a point and the stretch columns of
the Jacobian (2.7) lose their meaning, and l < 0 reverses the tangent: the backbone folds
back on itself and (2.3)-(2.4) give an end pose no arm can take. A VGT bay stretches by
moving its side legs: the assumed testbed (:meth:`planner.mechanism.VGTSpec.paper`) shortens
a bay to at most side_min / bay_height = 0.388 / 0.488 ≈ 0.80 of its nominal height
(≈ 0.81 with the stroke margin). The floor 0.5 lies below that, so the IK never excludes a
shape such an arm can realise (its strokes are the fitting's business, which clamps the
legs and reports the demand, :mod:`planner.fitting`), while keeping far from l = 0 and
leaving room for arms whose bays shorten further."""
STRETCH_ACTIVE = 1e-6
"""min l within this of ``min_stretch`` counts as the floor being active (for messages)."""
_FLOOR_GAP = 1e-12
"""Rounding allowance on l (dimensionless): a step cut back to the floor aims this far above
it, and the cheap bound on a step's min l is lowered by it (l is O(1), its rounding ~1e-16)."""
_MIN_CUT = 0.5
"""A step cut back to the floor to less than this fraction of itself is replaced by the
θ-only step (b held): the boundary is (nearly) reached and pushing on it gains nothing."""


@dataclass(frozen=True)
class IKResult:
    """Outcome of :func:`solve_ik`.

    Attributes
    ----------
    a : ndarray, shape (N,)
        Best participation factors found (θ factors first, then stretch), read-only.
    converged : bool
        True when position_error ≤ tolerance (m), angle_error ≤ angle_tolerance (rad) and
        the shape obeys the stretch floor: min_length ≥ min_stretch (2.2).
    residual : ndarray, shape (3,)
        target − achieved end pose: (Δx m, Δy m, Δθ rad), Δθ wrapped to [−π, π); read-only.
    end_pose : ndarray, shape (3,)
        Achieved end pose (x m, y m, θ(L) rad, unwrapped), read-only.
    position_error : float
        ‖(Δx, Δy)‖ (m).
    angle_error : float
        |Δθ| (rad).
    iterations : int
        Number of steps taken: damped Jacobian steps, accepted or rejected, plus any
        second-order escape moves off a saddle such as the straight backbone.
    message : str
        Why the iteration stopped, in words.
    status : str
        Why the iteration stopped, as a code: "converged"; "stalled" (a local minimum of the
        pose error, e.g. outside the reachable poses, or pressed against the stretch floor);
        "max_iterations" (the cap was reached); "below_min_stretch" (the pose is reached but
        min l(s) < min_stretch: only from a start a0 that was already below the floor).

    Properties
    ----------
    min_length : float
        min over the grid nodes of the local length l(s) = 1 + ε(s) (2.2) of the returned
        shape (dimensionless; exactly 1.0 without stretch modes). Computed on access.
    """

    a: np.ndarray
    converged: bool
    residual: np.ndarray
    end_pose: np.ndarray
    position_error: float
    angle_error: float
    iterations: int
    message: str
    status: str
    _psi: np.ndarray | None = field(default=None, repr=False, compare=False)
    """Stretch modes on the grid Ψ (n+1, N_l), for :attr:`min_length`; None if inextensible."""

    @property
    def min_length(self) -> float:
        """min over the grid nodes of l(s) = 1 + ε(s) (2.2) of ``a`` (1.0 if inextensible)."""
        psi = self._psi
        if psi is None or psi.shape[1] == 0:
            return 1.0
        return float((1.0 + psi @ self.a[self.a.size - psi.shape[1] :]).min())


@dataclass(frozen=True)
class ViaPath:
    """Outcome of :func:`plan_via_points`: a resolved-rate path through via points.

    k is the number of recorded steps (the start included), V the number of via points.

    Attributes
    ----------
    a : ndarray, shape (k, N)
        Participation vector at every step; row 0 is the start ``a0``.
    end_poses : ndarray, shape (k, 3)
        End pose (x m, y m, θ(L) rad) reached at every step.
    step_converged : ndarray of bool, shape (k,)
        Whether each step reached its interpolated target to tolerance (row 0: True).
        While all are True, consecutive end poses differ by at most step_length (+ twice
        the tolerance) in position and step_angle (+ twice the angle tolerance) in angle.
    via_steps : ndarray of int, shape (V,)
        Row of ``a`` at which each via point was reached; −1 if it was not.
    via_converged : ndarray of bool, shape (V,)
        Whether each via point was reached to tolerance.
    via_results : tuple of IKResult
        The final solve at each via point attempted (length ≤ V).
    failed_via : int or None
        Index of the first via point that could not be reached (the path stops there),
        or None when every via point was reached.
    message : str
        Summary.
    """

    a: np.ndarray
    end_poses: np.ndarray
    step_converged: np.ndarray
    via_steps: np.ndarray
    via_converged: np.ndarray
    via_results: tuple[IKResult, ...]
    failed_via: int | None
    message: str

    @property
    def complete(self) -> bool:
        """True when every via point was reached."""
        return self.failed_via is None


class _EndModel:
    """End pose (x, y, θ)(L) and its weighted modal Jacobian (2.7) for one ModalKinematics.

    With the end-point trapezoid weights w (n+1,), θ = Φ a_θ and l = 1 + Ψ b on the grid:
    x = Σ w l sin θ, y = Σ w l cos θ (2.3)-(2.4); ∂x/∂a_i = Σ w l cos θ Φ_i,
    ∂y/∂a_i = −Σ w l sin θ Φ_i, ∂x/∂b_j = Σ w Ψ_j sin θ, ∂y/∂b_j = Σ w Ψ_j cos θ,
    ∂θ(L)/∂a_i = Φ_i(1), ∂θ(L)/∂b_j = 0 (2.7).

    :meth:`evaluate` returns the Jacobian as J̃ = diag(1, −1, ℓ_θ) J: the angle row
    weighted by ℓ_θ, the y row negated. Negating a row (and the same component of the
    error) leaves the damped step J̃ᵀ(J̃J̃ᵀ + λ²I)⁻¹ẽ unchanged (an orthogonal change of
    task coordinates) and lets everything come out of one product ``buffer @ B`` with
    B = [wΦ | w | wΨ] of shape (n+1, N+1); buffer rows are cos θ, sin θ and
    (ℓ_θ / w_n) e_n, which picks ℓ_θ Φ(1) out of B's last row.

    The iteration carries the grid angles as ``th2`` = [θ + π/2, θ] of shape (2(n+1),),
    so one ``np.sin`` gives cos θ and sin θ and a step updates them by Φ δa.
    Immutable; the buffer is per solve.
    """

    def __init__(self, kin: ModalKinematics):
        modes = kin.modes
        sigma = kin.s / kin.length  # σ = s/L, last node exactly 1
        h = kin.s[1] - kin.s[0]
        w = np.full(kin.s.size, h)
        w[0] = w[-1] = 0.5 * h  # trapezoid weights of ∫_0^L (2.3)-(2.4)
        phi = modes.theta_matrix(sigma)  # (n+1, Nθ)
        self.nt = modes.n_theta
        self.nl = modes.n_stretch
        self.size = modes.size
        self.length = kin.length
        self.nodes = kin.s.size
        self.w_end = w[-1]
        self.phi2 = np.vstack([phi, phi])  # (2(n+1), Nθ)
        self.offset = np.concatenate([np.full(self.nodes, 0.5 * math.pi), np.zeros(self.nodes)])
        self.psi = modes.stretch_matrix(sigma)  # (n+1, Nl)
        # (index in a, min, max) of each stretch mode over the grid: bounds on a step's min l
        lo, hi = self.psi.min(0).tolist(), self.psi.max(0).tolist()
        self.psi_range = tuple(zip(range(self.nt, self.size), lo, hi, strict=True))
        # rms of each mode over the grid: the shape change per unit factor (for _kick).
        self.mode_rms = np.sqrt(np.mean(np.hstack([phi, self.psi]) ** 2, axis=0))
        self.b = np.hstack([w[:, None] * phi, w[:, None], w[:, None] * self.psi])
        for arr in (self.phi2, self.offset, self.psi, self.b, self.mode_rms):
            arr.setflags(write=False)

    def buffer(self, angle_scale: float) -> np.ndarray:
        """A work buffer of shape (3 or 5, n+1) for :meth:`evaluate` with ℓ_θ = angle_scale."""
        cs = np.zeros((5 if self.nl else 3, self.nodes))
        cs[2, -1] = angle_scale / self.w_end
        return cs

    def angles(self, a: np.ndarray) -> np.ndarray:
        """th2 = [θ + π/2, θ] on the grid, shape (2(n+1),), for a (N,) (2.5)."""
        return self.phi2 @ a[: self.nt] + self.offset

    def evaluate(self, a: np.ndarray, th2: np.ndarray, cs: np.ndarray, lengths=None):
        """(x m, y m, θ(L) rad, J̃ of shape (3, N)) at a (N,) with grid angles th2.

        ``lengths`` is :meth:`lengths` of ``a`` (n+1,) if the caller holds it, else None.
        """
        nt, m = self.nt, self.nodes
        flat = cs.reshape(-1)
        if not self.nl:
            np.sin(th2, out=flat[: 2 * m])  # rows cos θ, sin θ
            r = cs @ self.b  # (3, N+1)
            y, x, _ = r[:, nt].tolist()  # (2.3)-(2.4)
            return x, y, float(th2[-1]), r[:, :nt]  # J̃ (2.7)
        np.sin(th2, out=flat[3 * m :])  # rows 3, 4: cos θ, sin θ
        if lengths is None:
            lengths = 1.0 + self.psi @ a[nt:]  # l (2.2), as :meth:`lengths`
        np.multiply(cs[3:], lengths, out=cs[:2])  # l cos θ, l sin θ (2.2)
        r = cs @ self.b  # (5, N+1)
        jac = np.empty((3, self.size))
        jac[:, :nt] = r[:3, :nt]  # ∂x/∂a_i, −∂y/∂a_i, ℓ_θ ∂θ/∂a_i (2.7)
        jac[0, nt:] = r[4, nt + 1 :]  # ∂x/∂b_j = Σ w Ψ_j sin θ (2.7)
        jac[1, nt:] = -r[3, nt + 1 :]  # −∂y/∂b_j = −Σ w Ψ_j cos θ (2.7)
        jac[2, nt:] = 0.0  # ∂θ(L)/∂b_j = 0
        return float(r[1, nt]), float(r[0, nt]), float(th2[-1]), jac  # (2.3)-(2.4)

    def lengths(self, a: np.ndarray) -> np.ndarray:
        """l = 1 + Ψ b on the grid (2.2), shape (n+1,), for a (N,) with stretch modes.

        The same sum as :meth:`evaluate` uses, so the floor is checked on exactly the
        stretch the end pose was integrated with.
        """
        return 1.0 + self.psi @ a[self.nt :]

    def length_bound(self, a: np.ndarray) -> float:
        """A lower bound on min :meth:`lengths` of a (N,) from the modes' ranges alone:
        1 + Σ_j min(b_j min Ψ_j, b_j max Ψ_j), exact for the constant mode (and at b = 0)."""
        low = 1.0
        for j, lo, hi in self.psi_range:
            b = a.item(j)
            low += b * (lo if b > 0.0 else hi)  # min(b lo, b hi), as lo ≤ hi
        return low

    def pose(self, a: np.ndarray) -> np.ndarray:
        """End pose (x, y, θ(L)) of shape (3,) at a (N,)."""
        x, y, th, _ = self.evaluate(a, self.angles(a), self.buffer(1.0))
        return np.array([x, y, th])


_MODELS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def _end_model(kin: ModalKinematics) -> _EndModel:
    """The (cached, per-instance) end-pose model of ``kin``."""
    model = _MODELS.get(kin)
    if model is None:
        model = _MODELS[kin] = _EndModel(kin)
    return model


def _solve_spd3(a11, a12, a13, a22, a23, a33, b1, b2, b3):
    """Solve the symmetric positive-definite 3 x 3 system A y = b by closed-form Cholesky.

    Returns (y1, y2, y3), or None if A is not numerically positive definite.
    """
    if not a11 > 0.0:
        return None
    l11 = math.sqrt(a11)
    l21 = a12 / l11
    l31 = a13 / l11
    d2 = a22 - l21 * l21
    if not d2 > 0.0:
        return None
    l22 = math.sqrt(d2)
    l32 = (a23 - l31 * l21) / l22
    d3 = a33 - l31 * l31 - l32 * l32
    if not d3 > 0.0:
        return None
    l33 = math.sqrt(d3)
    z1 = b1 / l11  # forward substitution L z = b
    z2 = (b2 - l21 * z1) / l22
    z3 = (b3 - l31 * z1 - l32 * z2) / l33
    y3 = z3 / l33  # back substitution Lᵀ y = z
    y2 = (z2 - l32 * y3) / l22
    y1 = (z1 - l21 * y2 - l31 * y3) / l11
    return y1, y2, y3


@dataclass(frozen=True)
class _Settings:
    """Validated solver parameters in absolute units (see :func:`solve_ik`)."""

    tolerance: float
    angle_tolerance: float
    max_iterations: int
    damping: float
    min_damping: float
    max_damping: float
    damping_increase: float
    damping_decrease: float
    max_step: float
    max_angle_step: float
    max_stretch_step: float
    angle_scale: float
    min_stretch: float


def _settings(*args) -> _Settings:
    """Validated settings; cached per argument tuple (validation costs ~5 µs per solve)."""
    try:
        return _cached_settings(*args)
    except TypeError:  # an unhashable argument: validate uncached (and raise ValueError)
        return _make_settings(*args)


def _make_settings(
    length,
    tolerance,
    angle_tolerance,
    max_iterations,
    damping,
    min_damping,
    max_damping,
    damping_increase,
    damping_decrease,
    max_step,
    max_angle_step,
    max_stretch_step,
    angle_scale,
    min_stretch,
) -> _Settings:
    def opt(name, value, per_length):
        return per_length * length if value is None else positive(name, value)

    tol = positive("tolerance", tolerance)
    ang_tol = tol if angle_tolerance is None else positive("angle_tolerance", angle_tolerance)
    lam = opt("damping", damping, DAMPING_PER_LENGTH)
    lam_min = opt("min_damping", min_damping, MIN_DAMPING_PER_LENGTH)
    lam_max = opt("max_damping", max_damping, MAX_DAMPING_PER_LENGTH)
    if lam_min > lam:
        raise ValueError(f"Expected `min_damping` ≤ damping = {lam:g}, got {lam_min:g}")
    if lam_max < lam:
        raise ValueError(f"Expected `max_damping` ≥ damping = {lam:g}, got {lam_max:g}")
    inc = positive("damping_increase", damping_increase)
    if inc <= 1.0:
        raise ValueError(f"Expected `damping_increase` > 1, got {damping_increase!r}")
    dec = positive("damping_decrease", damping_decrease)
    if dec >= 1.0:
        raise ValueError(f"Expected `damping_decrease` in (0, 1), got {damping_decrease!r}")
    floor = positive("min_stretch", min_stretch)
    if floor > 1.0:
        raise ValueError(
            "Expected `min_stretch` in (0, 1] (the inextensible l = 1 must be allowed), "
            f"got {min_stretch!r}"
        )
    return _Settings(
        tolerance=tol,
        angle_tolerance=ang_tol,
        max_iterations=count("max_iterations", max_iterations, 1),
        damping=lam,
        min_damping=lam_min,
        max_damping=lam_max,
        damping_increase=inc,
        damping_decrease=dec,
        max_step=opt("max_step", max_step, MAX_STEP_PER_LENGTH),
        max_angle_step=positive("max_angle_step", max_angle_step),
        max_stretch_step=positive("max_stretch_step", max_stretch_step),
        angle_scale=opt("angle_scale", angle_scale, ANGLE_SCALE_PER_LENGTH),
        min_stretch=floor,
    )


_cached_settings = functools.lru_cache(maxsize=64, typed=True)(_make_settings)


def _check_kin(kin) -> ModalKinematics:
    if not isinstance(kin, ModalKinematics):
        raise ValueError(f"Expected `kin` to be a ModalKinematics, got {type(kin).__name__}")
    return kin


def _check_pose(name: str, value) -> np.ndarray:
    """A target pose as a finite array (x, y, θ) of shape (3,): a Pose or array_like."""
    if isinstance(value, Pose):
        try:
            xyt = (float(value.x), float(value.y), float(value.theta))
        except (TypeError, ValueError):
            xyt = (value.x, value.y, value.theta)
        else:
            if math.isfinite(xyt[0]) and math.isfinite(xyt[1]) and math.isfinite(xyt[2]):
                return np.array(xyt)  # fast path: a Pose checked itself on construction
        value = np.array(xyt, dtype=object)
    elif isinstance(value, str | bytes):
        raise ValueError(f"Expected `{name}` to be a Pose, got {type(value).__name__}")
    return finite_array(name, value, (3,))


def _wrap(d: float) -> float:
    """Angle difference wrapped to [−π, π)."""
    return (d + math.pi) % TWO_PI - math.pi


def _kick(model: _EndModel, a, th2, cs, target, ell, norm, cost, st: _Settings, floor: float):
    """Escape a stationary point of ‖ẽ‖² that is not a minimum (singular-case branch).

    On the straight backbone J's y row vanishes (∂y/∂a = −Σ w sin θ Φ = 0), so a target
    straight ahead and nearer than L gives J̃ᵀẽ = 0: no damped step moves. To second
    order y ≈ L − ½ ∫ θ² ds, so a bend of rms angle sqrt(2 ‖ẽ‖ / L) closes a gap ‖ẽ‖.
    Try ± each mode alone with that rms shape change (capped at ``max_angle_step`` /
    ``max_stretch_step``; a stretch trial that takes min l below ``floor`` is skipped) and
    return the best trial (a, th2, x, y, θ, J̃) if it lowers the cost, else None (a
    genuine local minimum).
    """
    tx, ty, tt = target
    amp = math.sqrt(2.0 * norm / model.length)
    best, best_cost = None, cost
    for i in range(model.size):
        rms = model.mode_rms[i]
        if not rms > 0.0:
            continue
        cap = st.max_angle_step if i < model.nt else st.max_stretch_step
        step = min(amp, cap) / rms
        for sign in (1.0, -1.0):
            a_new = a.copy()
            a_new[i] += sign * step
            if i >= model.nt and model.lengths(a_new).min() < floor:
                continue  # the stretch floor (2.2)
            th2_new = th2 + sign * step * model.phi2[:, i] if i < model.nt else th2
            x, y, th, jac = model.evaluate(a_new, th2_new, cs)
            f0, f1, f2 = tx - x, ty - y, ell * _wrap(tt - th)
            c = f0 * f0 + f1 * f1 + f2 * f2
            if c < best_cost:
                best, best_cost = (a_new, th2_new, x, y, th, jac), c
    return best


def _floored_step(model: _EndModel, a, da, dth2, floor, jac, lam2, e, cap_th):
    """A step that keeps min l(s) ≥ ``floor`` where the damped step ``da`` would not (2.2).

    At ``a`` every node has l ≥ floor; ``dth2`` = Φ δa twice, ``e`` the (clipped) weighted
    error (3,) the step was solved for. l is linear in b, so the largest fraction t of the
    step that stays above the floor is exact: if t ≥ :data:`_MIN_CUT` the step is cut to t;
    otherwise the damped step of the θ modes alone (the columns of J̃ for b removed, b held,
    l unchanged) is taken, with the same damping λ² and the same θ step cap. Returns
    (a_new, dth2_new, l_new (n+1,), min l_new), or None if the θ-only system is not
    numerically positive definite.
    """
    nt = model.nt
    lengths = model.lengths(a)
    deps = model.psi @ da[nt:]  # δε(s) on the grid
    neg = deps < 0.0
    # (all δε ≥ 0 yet below the floor is rounding at the floor: no cut is left)
    t = float(np.min((lengths[neg] - (floor + _FLOOR_GAP)) / -deps[neg])) if neg.any() else 0.0
    if t >= _MIN_CUT:  # fraction to the boundary
        a_new = a + t * da
        l_new = model.lengths(a_new)
        low = float(l_new.min())
        if low >= floor:
            return a_new, t * dth2, l_new, low
    jt = jac[:, :nt]  # J̃ of the θ modes
    (g00, g01, g02), (_, g11, g12), (_, _, g22) = (jt @ jt.T).tolist()
    sol = _solve_spd3(g00 + lam2, g01, g02, g11 + lam2, g12, g22 + lam2, *e)
    if sol is None:
        return None
    da_t = np.array(sol) @ jt
    dth2 = model.phi2 @ da_t
    ratio = float(dth2 @ dth2) / cap_th
    if ratio > 1.0:  # the same rms cap on δθ(s)
        f = 1.0 / math.sqrt(ratio)
        da_t *= f
        dth2 *= f
    a_new = a.copy()
    a_new[:nt] += da_t
    return a_new, dth2, lengths, float(lengths.min())


def _iterate(model: _EndModel, target: np.ndarray, a: np.ndarray, st: _Settings, iterations):
    """Damped resolved-rate iteration (2.8) from ``a`` towards ``target`` (3,).

    Returns (a, x, y, θ, iterations used, status) with status one of
    "converged", "stalled", "max_iterations", "below_min_stretch" (see :class:`IKResult`).
    With stretch modes no step takes min l(s) below min(min_stretch, its value at ``a``).
    """
    tx, ty, tt = target.tolist()
    ell, tol, ang_tol = st.angle_scale, st.tolerance, st.angle_tolerance
    max_step = st.max_step
    nt, nl, phi2, psi = model.nt, model.nl, model.phi2, model.psi
    # Step caps on the mean-square shape change: Σ δθ² over th2's 2(n+1) entries.
    cap_th = st.max_angle_step**2 * 2 * model.nodes
    cap_eps = st.max_stretch_step**2 * model.nodes
    cs = model.buffer(ell)
    a = a.copy()
    th2 = model.angles(a)
    x, y, th, jac = model.evaluate(a, th2, cs)
    # low: a lower bound on min l(s) over the grid (2.2), exact after every exact check.
    # A step changes l by δε = Σ_j δb_j Ψ_j, so min l falls by at most
    # Σ_j max(−δb_j min Ψ_j, −δb_j max Ψ_j) (exact for the constant mode): min l itself is
    # evaluated only when that bound cannot vouch for the floor.
    low = model.length_bound(a) if nl else 1.0
    psi_range, floor, l_new = model.psi_range, 0.0, None
    lam = st.damping
    used = 0
    while True:
        ex, ey, et = tx - x, ty - y, _wrap(tt - th)  # e = target − x_ee(a)
        if math.hypot(ex, ey) <= tol and abs(et) <= ang_tol:
            if low < st.min_stretch and float(model.lengths(a).min()) < st.min_stretch:
                return a, x, y, th, used, "below_min_stretch"
            return a, x, y, th, used, "converged"
        if used >= iterations:
            return a, x, y, th, used, "max_iterations"
        e0, e1, e2 = ex, -ey, ell * et  # ẽ = diag(1, −1, ℓ_θ) e, matching J̃
        cost = e0 * e0 + e1 * e1 + e2 * e2
        norm = math.sqrt(cost)
        if norm > max_step:  # step limit on the task-space increment δx_ee
            f = max_step / norm
            e0, e1, e2 = f * e0, f * e1, f * e2
        (g00, g01, g02), (_, g11, g12), (_, _, g22) = (jac @ jac.T).tolist()  # J̃ J̃ᵀ
        if nl:
            if low < st.min_stretch:
                low = float(model.lengths(a).min())  # the floor below needs the exact value
            floor = min(st.min_stretch, low)
        while True:
            used += 1
            lam2 = lam * lam
            sol = _solve_spd3(g00 + lam2, g01, g02, g11 + lam2, g12, g22 + lam2, e0, e1, e2)
            if sol is not None:
                # δa = J̃ᵀ(J̃J̃ᵀ + λ²I)⁻¹ẽ: damped least-squares solution of δx_ee = J δa
                # (2.6), J from (2.7): the generalised inverse of (2.8)
                da = np.array(sol) @ jac
                dth2 = phi2 @ da[:nt]  # δθ(s) on the grid (2.5), twice
                ratio = float(dth2 @ dth2) / cap_th
                if nl:
                    deps = psi @ da[nt:]  # δε(s) on the grid
                    ratio = max(ratio, float(deps @ deps) / cap_eps)
                if ratio > 1.0:  # step limit on the rms shape change
                    f = 1.0 / math.sqrt(ratio)
                    da *= f
                    dth2 *= f
                a_new = a + da  # a(t + δt) = a(t) + δa
                if nl:
                    l_new = None
                    low_new = low - _FLOOR_GAP
                    for j, lo, hi in psi_range:
                        db = da.item(j)
                        low_new += db * (lo if db > 0.0 else hi)  # min δε ≥ this (2.2)
                    if low_new < floor:  # the bound cannot vouch for l(s) ≥ the floor (2.2)
                        l_new = model.lengths(a_new)
                        low_new = float(l_new.min())
                        if low_new < floor:
                            step = _floored_step(
                                model, a, da, dth2, floor, jac, lam2, (e0, e1, e2), cap_th
                            )
                            if step is None:
                                sol = None  # no admissible step at this damping: reject
                            else:
                                a_new, dth2, l_new, low_new = step
            if sol is not None:
                th2_new = th2 + dth2
                x_n, y_n, th_n, jac_n = model.evaluate(a_new, th2_new, cs, l_new)
                f0, f1, f2 = tx - x_n, ty - y_n, ell * _wrap(tt - th_n)
                if f0 * f0 + f1 * f1 + f2 * f2 < cost:  # accept, move towards Gauss–Newton
                    a, th2, x, y, th, jac = a_new, th2_new, x_n, y_n, th_n, jac_n
                    if nl:
                        low = low_new
                    lam = max(lam * st.damping_decrease, st.min_damping)
                    break
            lam *= st.damping_increase  # reject (no descent or non-finite), damp harder
            if lam > st.max_damping:
                # No first-order descent is left. At a saddle (the straight backbone with a
                # target straight ahead and nearer than L) a second-order move still helps.
                kick = _kick(model, a, th2, cs, (tx, ty, tt), ell, norm, cost, st, floor)
                if kick is None:
                    return a, x, y, th, used, "stalled"
                a, th2, x, y, th, jac = kick
                low = float(model.lengths(a).min()) if nl else 1.0
                used += 1  # the escape move counts as one step
                lam = st.damping
                break
            if used >= iterations:
                return a, x, y, th, used, "max_iterations"


def _result(model, target, a, x, y, th, used, status, st: _Settings) -> IKResult:
    tx, ty, tt = target.tolist()
    rx, ry, rt = tx - x, ty - y, _wrap(tt - th)
    residual = np.array([rx, ry, rt])
    pos_err = math.hypot(rx, ry)
    ang_err = abs(rt)
    floor = st.min_stretch
    low = 1.0 if status == "converged" or not model.nl else float(model.lengths(a).min())
    if status == "converged":
        msg = f"converged in {used} iterations"
    elif status == "below_min_stretch":
        msg = (
            f"not converged: the pose is reached but the shape's local length min l(s) = "
            f"{low:.4g} is below min_stretch = {floor:g} (2.2); the start a0 was below it"
        )
    else:
        why = (
            "stalled at a local minimum of the pose error"
            if status == "stalled"
            else f"iteration cap max_iterations = {st.max_iterations} reached"
        )
        msg = f"not converged: {why}; position error {pos_err:.3g} m, angle error {ang_err:.3g} rad"
        dist = math.hypot(tx, ty)
        if model.nl == 0 and dist > model.length:
            msg += f" (target {dist:.4g} m from the base, beyond the length L = {model.length:g} m)"
        elif model.nl and low <= floor + STRETCH_ACTIVE:
            msg += (
                f" (with the stretch at its floor: min l(s) = {low:.4g}, min_stretch = "
                f"{floor:g} (2.2); the target likely needs a shorter backbone than allowed)"
            )
        elif status == "stalled":
            msg += " (the target is likely outside the poses these modes can express)"
    for arr in (a, residual):
        arr.setflags(write=False)
    pose = np.array([x, y, th])
    pose.setflags(write=False)
    converged = status == "converged"
    psi = model.psi if model.nl else None  # min_length is computed on access
    return IKResult(a, converged, residual, pose, pos_err, ang_err, used, msg, status, psi)


def solve_ik(
    kin: ModalKinematics,
    target: Pose,
    a0=None,
    *,
    tolerance: float = 1e-9,
    angle_tolerance: float | None = None,
    max_iterations: int = 100,
    damping: float | None = None,
    min_damping: float | None = None,
    max_damping: float | None = None,
    damping_increase: float = 10.0,
    damping_decrease: float = 0.3,
    max_step: float | None = None,
    max_angle_step: float = 0.75,
    max_stretch_step: float = 0.2,
    angle_scale: float | None = None,
    min_stretch: float = MIN_STRETCH,
) -> IKResult:
    """Modal inverse kinematics by damped resolved-rate iteration (2.6)-(2.8).

    Parameters
    ----------
    kin : ModalKinematics
        Mode set, length L and grid (its query points are not used).
    target : Pose or array_like, shape (3,)
        Desired end pose (x m, y m, θ(L) rad).
    a0 : array_like, shape (N,), optional
        Start participation factors; default zeros (the straight backbone for sets whose
        modes vanish at a = 0).
    tolerance : float
        Position tolerance (m) on ‖(Δx, Δy)‖. Default 1e-9.
    angle_tolerance : float, optional
        Angle tolerance (rad) on |Δθ|. Default: the value of ``tolerance``.
    max_iterations : int
        Cap on Jacobian steps (accepted or rejected). Default 100.
    damping : float, optional
        Initial damping λ (m) of the damped least-squares inverse. Default 1e-2 L.
    min_damping, max_damping : float, optional
        Floor and cap of the adaptive λ (m). Defaults 1e-6 L and 1e3 L. Exceeding the cap
        on a rejected step ends the iteration as stalled.
    damping_increase : float
        Factor (> 1) applied to λ after a rejected step. Default 10.
    damping_decrease : float
        Factor in (0, 1) applied to λ after an accepted step. Default 0.3 (0.1 gave the
        same median but long tails near singular shapes, e.g. up to 100 steps for the
        two-mode set near straight, against ≤ 32 with 0.3).
    max_step : float, optional
        Cap (m) on the weighted task error ‖W e‖ used for one step. Default L/4.
    max_angle_step : float
        Cap (rad) on the root-mean-square change of the tangent angle along the backbone
        in one step, sqrt(mean_s δθ(s)²) on the grid; a longer step is scaled down,
        keeping its direction. Default 0.75. Without a cap the minimum-norm steps from the
        straight backbone can swing into large factors of high-frequency modes, where the
        linearisation is poor and the iteration crawls or stalls (seen for
        ModeSet.fourier(7)); on random targets caps of 0.25-1 rad all cured that and
        1.5 rad did not, 0.75 keeping a margin at few iterations. Being a property of the
        curve, the cap does not depend on how the modes are scaled.
    max_stretch_step : float
        The same cap on the rms change of the stretch ε(s) (dimensionless). Default 0.2.
    angle_scale : float, optional
        ℓ_θ (m/rad) weighting the angle row of the error and of the Jacobian. Default
        L/2π (see :data:`ANGLE_SCALE_PER_LENGTH`). It only shapes the path of the
        iteration; convergence is judged on the unweighted errors.
    min_stretch : float
        Floor in (0, 1] on the local length l(s) = 1 + ε(s) of (2.2) at every grid node
        (dimensionless). Default 0.5 (:data:`MIN_STRETCH`: below the ≈ 0.8 the assumed
        VGT bays can shorten to, far from the fold at l = 0). Steps are cut back to the
        floor or, pressed against it, taken with the θ modes alone, so from a start that
        obeys it every iterate does; ``converged`` is False whenever min l < min_stretch.
        Without stretch modes l ≡ 1 and this has no effect.

    Returns
    -------
    IKResult
        ``converged=False`` with the best pose found when the target is not reached
        (unreachable targets stall or hit the cap; no exception is raised); ``status`` and
        ``message`` say why, ``min_length`` is the least l(s) of the returned shape.

    Raises
    ------
    ValueError
        If an argument has the wrong type, shape or range, or is not finite.
    """
    kin = _check_kin(kin)
    model = _end_model(kin)
    tgt = _check_pose("target", target)
    a = kin.modes.zeros() if a0 is None else kin.modes.check_factors(a0, "a0")
    st = _settings(
        kin.length,
        tolerance,
        angle_tolerance,
        max_iterations,
        damping,
        min_damping,
        max_damping,
        damping_increase,
        damping_decrease,
        max_step,
        max_angle_step,
        max_stretch_step,
        angle_scale,
        min_stretch,
    )
    out = _iterate(model, tgt, a, st, st.max_iterations)
    return _result(model, tgt, *out, st)


def plan_via_points(
    kin: ModalKinematics,
    a0,
    via: Sequence[Pose],
    *,
    step_length: float | None = None,
    step_angle: float = 0.05,
    step_iterations: int = 25,
    tolerance: float = 1e-9,
    angle_tolerance: float | None = None,
    max_iterations: int = 100,
    damping: float | None = None,
    min_damping: float | None = None,
    max_damping: float | None = None,
    damping_increase: float = 10.0,
    damping_decrease: float = 0.3,
    max_step: float | None = None,
    max_angle_step: float = 0.75,
    max_stretch_step: float = 0.2,
    angle_scale: float | None = None,
    min_stretch: float = MIN_STRETCH,
) -> ViaPath:
    """Follow a sequence of end poses with interpolated resolved-rate steps (2.8).

    From the current end pose the target moves towards each via point along a straight
    line in position and a linear ramp in the wrapped angle difference, in m equal steps
    with m = max(⌈‖Δp‖ / step_length⌉, ⌈|Δθ| / step_angle⌉, 1). Each intermediate target
    gets up to ``step_iterations`` damped resolved-rate iterations warm-started from the
    previous step; the via point itself (the last step of its segment) is solved to
    ``tolerance`` with up to ``max_iterations``. The path stops at the first via point
    that is not reached; its steps up to the best pose found towards it are kept.

    Parameters
    ----------
    kin : ModalKinematics
        Mode set, length L and grid.
    a0 : array_like, shape (N,)
        Start participation factors.
    via : sequence of Pose (or array_like of shape (3,)), length V ≥ 1
        Via points (x m, y m, θ(L) rad), in order.
    step_length : float, optional
        Largest position change (m) of the target between steps. Default L/50.
    step_angle : float
        Largest angle change (rad) of the target between steps. Default 0.05.
    step_iterations : int
        Iteration cap for each intermediate step. Default 25. Warm-started steps usually
        converge in about 3; the first step off the straight backbone needs more, because
        there the tip cannot move along the backbone axis to first order (J's y row
        vanishes) and the damped iteration has to bend the curve first.
    **solver keywords
        ``tolerance``, ``angle_tolerance``, ``max_iterations``, ``damping``,
        ``min_damping``, ``max_damping``, ``damping_increase``, ``damping_decrease``,
        ``max_step``, ``max_angle_step``, ``max_stretch_step``, ``angle_scale`` and
        ``min_stretch`` are as in :func:`solve_ik`, with the same defaults; the tolerances
        and the stretch floor apply to every step and each step restarts from the initial
        ``damping``.

    Returns
    -------
    ViaPath
        Participation vectors (k, N) and end poses (k, 3) along the path (row 0 is the
        start), the step index at which each via point was reached and which one failed.

    Raises
    ------
    ValueError
        If an argument has the wrong type, shape or range, or is not finite.
    """
    kin = _check_kin(kin)
    model = _end_model(kin)
    a = kin.modes.check_factors(a0, "a0")
    if isinstance(via, Pose | str | bytes) or not isinstance(via, Sequence | np.ndarray):
        raise ValueError(f"Expected `via` to be a sequence of Pose, got {type(via).__name__}")
    if len(via) == 0:
        raise ValueError("Expected `via` to hold at least one pose, got none")
    targets = [_check_pose(f"via[{i}]", p) for i, p in enumerate(via)]
    st = _settings(
        kin.length,
        tolerance,
        angle_tolerance,
        max_iterations,
        damping,
        min_damping,
        max_damping,
        damping_increase,
        damping_decrease,
        max_step,
        max_angle_step,
        max_stretch_step,
        angle_scale,
        min_stretch,
    )
    d_len = STEP_LENGTH_PER_LENGTH * kin.length if step_length is None else step_length
    d_len = positive("step_length", d_len)
    d_ang = positive("step_angle", step_angle)
    n_it = count("step_iterations", step_iterations, 1)

    pose = model.pose(a)
    rows_a, rows_pose, rows_ok = [a.copy()], [pose], [True]
    n_via = len(targets)
    via_steps = np.full(n_via, -1, dtype=int)
    via_ok = np.zeros(n_via, dtype=bool)
    results: list[IKResult] = []
    failed = None
    for j, tgt in enumerate(targets):
        start = pose
        dpos = tgt[:2] - start[:2]
        dang = _wrap(float(tgt[2] - start[2]))
        m = max(math.ceil(math.hypot(*dpos) / d_len), math.ceil(abs(dang) / d_ang), 1)
        for k in range(1, m + 1):
            f = k / m
            step_target = np.array([*(start[:2] + f * dpos), start[2] + f * dang])
            out = _iterate(model, step_target, a, st, st.max_iterations if k == m else n_it)
            a = out[0]
            pose = np.array(out[1:4])
            rows_a.append(a.copy())
            rows_pose.append(pose)
            rows_ok.append(out[5] == "converged")
        res = _result(model, tgt, *out, st)  # the last step's target is the via point
        results.append(res)
        if not res.converged:
            failed = j
            break
        via_ok[j] = True
        via_steps[j] = len(rows_a) - 1
    lag = rows_ok.count(False) - (failed is not None)
    if failed is None:
        msg = f"reached all {n_via} via points in {len(rows_a) - 1} steps"
    else:
        msg = f"stopped at via point {failed}: {results[-1].message}"
    if lag:
        msg += f"; {lag} intermediate steps ended short of tolerance"
    arrays = [np.array(rows_a), np.array(rows_pose), np.array(rows_ok), via_steps, via_ok]
    for arr in arrays:
        arr.setflags(write=False)
    return ViaPath(*arrays, tuple(results), failed, msg)
