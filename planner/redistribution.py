"""Stroke-limit redistribution for the FSM: a cost on the legs' stroke usage, descended in
the null space of the end-pose task and of the active obstacle points.

This finishes what the paper leaves in progress (§3.1, §5): when a shape needs legs near
their stroke limits, the FSM spreads the shape over the whole backbone. The cost of a
shape a (N,) is

.. math:: H(a) = \\sum_{legs} \\max(0,\\, u(a) - u_0)^2,

with u the stroke usage the ideal legs of the fitted shape need (``FitResult.demand``:
0 at mid-stroke, 1 at a limit) and u_0 = ``start`` where the cost begins. The controller
passes the PSM's share as a fixed signed offset (``extra``, the usage its local
deformation adds to each leg), so the FSM redistributes for the shape the arm is actually
asked to take ("PSM sends the modification result to FSM", §3.1). One step adds to
the FSM's avoidance offset

.. math:: δd = -k_h\\, P_E\\, ∇H, \\qquad P_E = I - E^T (E E^T + D)^{-1} E,

E = [J_e; J_o] the stacked Jacobian of the FSM cycle (end pose and active obstacle rows)
and D = diag(λ², …, μ², …): zero (exact) on the end rows unless J_e was singular, the
FSM's null-space damping μ² on the obstacle rows. To first order the step moves neither
the end pose nor the obstacle points: it only trades curvature between bays.
"""

from __future__ import annotations

import math

import numpy as np

from planner._checks import finite_array, non_negative, positive
from planner.fitting import FitResult, fit_backbone
from planner.fsm import FSMState, FSMStep
from planner.kinematics import ModalKinematics
from planner.mechanism import VGTSpec


def stroke_cost(demand, start: float) -> float:
    """H = Σ max(0, u − u_0)² over the legs' stroke usage ``demand`` (any shape, ≥ 0).

    Parameters
    ----------
    demand : array_like
        Stroke usage per leg (0 mid-stroke, 1 a limit, > 1 beyond), e.g. (bays, 3).
    start : float
        u_0 in [0, 1): usage where the cost begins.
    """
    return _excess_cost(finite_array("demand", demand, None), _start(start))


def stroke_cost_gradient(
    kin: ModalKinematics,
    a,
    spec: VGTSpec,
    start: float,
    *,
    extra=None,
    fit: FitResult | None = None,
    step: float = 1e-6,
) -> tuple[float, np.ndarray]:
    """H(a) and its gradient ∂H/∂a (N,) by forward differences over the modes.

    Each difference fits the backbone kin.backbone(a + h e_j) to the bays (fitting, §4.1),
    so the gradient costs N + 1 fits; when no leg is above ``start`` H = 0 and the gradient
    is zero without any difference taken.

    Parameters
    ----------
    kin : ModalKinematics
        The FSM's kinematics (its grid gives the backbone fitted to the bays).
    a : array_like, shape (N,)
        Participation factors of the shape.
    spec : VGTSpec
        The mechanism whose strokes define the usage.
    start : float
        u_0 in [0, 1).
    extra : array_like, shape (spec.n_bays, 3), optional
        Signed usage (leg − mid) / half_stroke added to every leg's (the PSM's share).
    fit : FitResult, optional
        The fit of kin.backbone(a) when the caller has it already (saves one fit).
    step : float
        Difference step h (participation-factor units, rad). Default 1e-6.

    Returns
    -------
    (float, ndarray of shape (N,))
        H(a) and ∂H/∂a.
    """
    if not isinstance(kin, ModalKinematics):
        raise ValueError(f"Expected `kin` to be a ModalKinematics, got {type(kin).__name__}")
    if not isinstance(spec, VGTSpec):
        raise ValueError(f"Expected `spec` to be a VGTSpec, got {type(spec).__name__}")
    a = finite_array("a", a, (kin.size,))
    start = _start(start)
    step = positive("step", step)
    extra = (
        np.zeros((spec.n_bays, 3))
        if extra is None
        else finite_array("extra", extra, (spec.n_bays, 3))
    )
    if fit is None:
        fit = fit_backbone(kin.backbone(a), spec)
    elif not isinstance(fit, FitResult):
        raise ValueError(f"Expected `fit` to be a FitResult, got {type(fit).__name__}")
    h0 = _excess_cost(np.abs(signed_demand(fit) + extra), start)
    grad = np.zeros(kin.size)
    if h0 == 0.0:
        return 0.0, grad
    for j in range(kin.size):
        aj = a.copy()
        aj[j] += step
        grad[j] = (_cost(kin, aj, spec, start, extra) - h0) / step
    return h0, grad


def null_space_descent(
    step: FSMStep,
    gradient,
    gain: float,
    *,
    max_step: float = math.inf,
) -> FSMState:
    """The state of an FSM cycle with −k_h P_E ∇H added to its avoidance offset.

    Parameters
    ----------
    step : FSMStep
        The FSM cycle; its ``stacked_jacobian`` E (3 + o, N) and config give P_E.
    gradient : array_like, shape (N,)
        ∇H at the cycle's input shape (e.g. from :func:`stroke_cost_gradient`).
    gain : float
        k_h ≥ 0 (participation-factor units per unit of H, per cycle).
    max_step : float
        Cap on ‖δd‖ per cycle (rad). Default inf.

    Returns
    -------
    FSMState
        The cycle's new state with the offset (and so a) moved by δd; the rest shape and
        its cached pose are unchanged.
    """
    if not isinstance(step, FSMStep):
        raise ValueError(f"Expected `step` to be an FSMStep, got {type(step).__name__}")
    e = step.stacked_jacobian
    g = finite_array("gradient", gradient, (e.shape[1],))
    gain = non_negative("gain", gain)
    if not (isinstance(max_step, int | float) and max_step > 0.0) or math.isnan(max_step):
        raise ValueError(f"Expected `max_step` to be a number > 0 (inf allowed), got {max_step!r}")
    delta = -gain * project_out(e, g, step.config.damping, step.config.singular_damping
                                if step.singular else 0.0)  # fmt: skip
    norm = float(np.linalg.norm(delta))
    if norm > max_step:
        delta *= max_step / norm
    st = step.state
    offset = st.offset + delta
    return st._replace(offset=offset, a=st.a_rest + offset)


def project_out(e: np.ndarray, g: np.ndarray, damping: float, end_damping: float = 0.0):
    """P_E g = g − Eᵀ (E Eᵀ + D)⁻¹ E g, D = diag(λ² (3 end rows), μ² (obstacle rows)).

    Parameters
    ----------
    e : ndarray, shape (3 + o, N)
        Stacked Jacobian: three end-pose rows, then o obstacle rows.
    g : ndarray, shape (N,)
        Vector to project.
    damping : float
        μ (m) on the obstacle rows.
    end_damping : float
        λ on the end rows (0: exact; use the singular damping when J_e is singular).
    """
    gram = e @ e.T
    diag = np.full(e.shape[0], damping**2)
    diag[:3] = end_damping**2
    gram[np.diag_indices_from(gram)] += diag
    return g - e.T @ np.linalg.solve(gram, e @ g)


def signed_demand(fit: FitResult) -> np.ndarray:
    """(legs_ideal − mid) / half_stroke, (n_bays, 3): the signed stroke usage of a fit."""
    return (fit.legs_ideal - fit.spec.leg_mid) / fit.spec.half_stroke


def _cost(kin, a: np.ndarray, spec: VGTSpec, start: float, extra: np.ndarray) -> float:
    return _excess_cost(np.abs(signed_demand(fit_backbone(kin.backbone(a), spec)) + extra), start)


def _excess_cost(u: np.ndarray, start: float) -> float:
    """Σ max(0, u − u_0)² over any array of usages."""
    excess = np.maximum(u - start, 0.0).ravel()
    return float(np.dot(excess, excess))


def _start(start) -> float:
    start = non_negative("start", start)
    if start >= 1.0:
        raise ValueError(f"Expected `start` to lie in [0, 1), got {start!r}")
    return start
