"""Modal forward kinematics and analytic modal Jacobians (2.6)-(2.7), vectorised.

For a participation vector a = [a_θ, b] (θ modes then stretch modes) the end pose and
the position of any point s_k on the backbone are smooth functions of a. Differentiating
(2.3)-(2.4) under the integral:

.. math::

    \\frac{∂x_1(s)}{∂a_i} = \\int_0^s l \\cos θ\\, Φ_i\\, dσ, \\quad
    \\frac{∂x_2(s)}{∂a_i} = -\\int_0^s l \\sin θ\\, Φ_i\\, dσ, \\quad
    \\frac{∂θ(s)}{∂a_i} = Φ_i(s)

    \\frac{∂x_1(s)}{∂b_j} = \\int_0^s Ψ_j \\sin θ\\, dσ, \\quad
    \\frac{∂x_2(s)}{∂b_j} = \\int_0^s Ψ_j \\cos θ\\, dσ, \\quad
    \\frac{∂θ(s)}{∂b_j} = 0

The integrals use the same cumulative trapezoid rule as :mod:`planner.backbone`, so the
Jacobians are the exact derivatives of the discrete forward kinematics. A point between
grid nodes is the linear interpolation of its two neighbours (as :meth:`Backbone.at`).
Everything for the end point and all query points comes out of one matrix product with a
precomputed quadrature-weight matrix.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from planner._checks import arc_lengths, count, positive
from planner.backbone import Backbone
from planner.modes import ModalShape, ModeSet

WPHI_MAX_ENTRIES = 200_000
"""Largest folded weight-mode matrix (entries) kept for the one-mat-vec fast path."""


class KinematicState(NamedTuple):
    """Kinematics of one modal shape at the end point and at K query points (immutable).

    N is the number of modes, K the number of query points (sensor / obstacle points).

    Attributes
    ----------
    end_pose : ndarray, shape (3,)
        (x(L), y(L), θ(L)) in m, m, rad.
    end_jacobian : ndarray, shape (3, N)
        ∂(x, y, θ)(L) / ∂a, the end-pose modal Jacobian J_e of (2.7).
    points : ndarray, shape (K, 2)
        Positions of the query points (m).
    point_jacobians : ndarray, shape (K, 2, N)
        ∂(x, y)(s_k) / ∂a, the obstacle-point Jacobians J_O of (3.3.4).
    theta : ndarray, shape (K,)
        Tangent angle at the query points (rad).
    normals : ndarray, shape (K, 2)
        Right-hand unit normals n = (cos θ, −sin θ) at the query points.
    theta_jacobians : ndarray, shape (K, N)
        ∂θ(s_k) / ∂a (read-only; the mode values at the query points, zeros for stretch).
    """

    end_pose: np.ndarray
    end_jacobian: np.ndarray
    points: np.ndarray
    point_jacobians: np.ndarray
    theta: np.ndarray
    normals: np.ndarray
    theta_jacobians: np.ndarray

    def normal_jacobians(self) -> np.ndarray:
        """∂n(s_k)/∂a = −u(s_k) ∂θ(s_k)/∂a, shape (K, 2, N), with u = (sin θ, cos θ)."""
        u = np.stack([np.sin(self.theta), np.cos(self.theta)], axis=-1)
        return -u[:, :, None] * self.theta_jacobians[:, None, :]


def _interpolated_trapezoid_weights(s_grid: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Weights W of shape (k, n+1) with W @ f ≈ ∫_0^{s_q} f ds (trapezoid, linear in between).

    Built in O(k n) without forming the (n+1, n+1) cumulative matrix.
    """
    n = s_grid.size - 1
    h = s_grid[1] - s_grid[0]
    j = np.clip(np.searchsorted(s_grid, queries, side="right") - 1, 0, n - 1)  # left node
    w = (queries - s_grid[j]) / h  # fraction into segment j, in [0, 1]
    idx = np.arange(n + 1)
    # Cumulative trapezoid to node j: h/2 f_0 + h f_1 + … + h f_{j-1} + h/2 f_j  (j ≥ 1).
    # Interpolating between node j and j+1 adds w·h/2 (f_j + f_{j+1}).
    W = np.where(idx[None, :] < j[:, None], h, 0.0)
    W[:, 0] = np.where(j > 0, 0.5 * h, 0.0)
    rows = np.arange(queries.size)
    W[rows, j] += np.where(j > 0, 0.5 * h, 0.0) + 0.5 * h * w
    W[rows, j + 1] += 0.5 * h * w
    return W


class ModalKinematics:
    """Fast modal kinematics for one mode set, grid and set of query points.

    Precomputes the mode matrices on the grid and at the query points and the quadrature
    weights, so :meth:`evaluate` is a handful of array operations (O(n (K + 1) N)).

    Parameters
    ----------
    modes : ModeSet
        The mode functions (2.5).
    length : float
        Backbone parameter length L (m).
    n : int
        Number of grid segments; the grid has n + 1 nodes on [0, L].
    query_s : array_like, shape (K,)
        Arc lengths (m) of the points whose positions and Jacobians are wanted
        (sensor locations). May be empty.
    """

    def __init__(self, modes: ModeSet, length: float, n: int = 100, query_s=()):
        if not isinstance(modes, ModeSet):
            raise ValueError(f"Expected `modes` to be a ModeSet, got {type(modes).__name__}")
        self.modes = modes
        self.length = positive("length", length)
        self.n = count("n", n, 1)
        self.query_s = arc_lengths("query_s", query_s, self.length)
        self.s = np.linspace(0.0, self.length, self.n + 1)
        sigma = self.s / self.length
        self._phi = modes.theta_matrix(sigma)  # (n+1, Nθ)
        self._psi = modes.stretch_matrix(sigma)  # (n+1, Nl)
        q_sigma = self.query_s / self.length
        self._phi_q = modes.theta_matrix(q_sigma)[: self.query_s.size]  # (K, Nθ)
        self._phi_aug = np.hstack([np.ones((self.n + 1, 1)), self._phi])  # (n+1, 1+Nθ)
        self._phi_end = modes.theta_matrix([1.0])[0]  # (Nθ,)
        q = np.concatenate([self.query_s, [self.length]])
        self._weights = _interpolated_trapezoid_weights(self.s, q)  # (K+1, n+1)
        self._nt = modes.n_theta
        self._nl = modes.n_stretch
        self._k = self.query_s.size
        # exp(_phi_ext @ a) = e^{−iθ} at the grid, the query points and the end in one
        # mat-vec; at a query point e^{−iθ} = cos θ − i sin θ is the normal (cos θ, −sin θ).
        self._phi_ext = -1j * np.vstack([self._phi, self._phi_q, self._phi_end[None, :]])
        self._flip = np.array([-1.0, 1.0])
        self._end_theta_row = np.concatenate([self._phi_end, np.zeros(self._nl)])
        self._dtheta_q = np.hstack([self._phi_q, np.zeros((self._k, self._nl))])  # (K, N)
        self._dtheta_q.setflags(write=False)
        # Inextensible and small enough: fold the quadrature weights into the mode matrix.
        q1, n1 = self._weights.shape
        if not self._nl and q1 * (1 + self._nt) * n1 <= WPHI_MAX_ENTRIES:
            wphi = self._weights[:, None, :] * self._phi_aug.T[None, :, :]
            self._wphi = np.ascontiguousarray(wphi.reshape(-1, n1), dtype=complex)
        else:
            self._wphi = None

    @property
    def size(self) -> int:
        """Number of modes N."""
        return self.modes.size

    def grid_shape(self, a) -> tuple[np.ndarray, np.ndarray]:
        """θ and l on the grid, each of shape (n+1,), for participation factors a (N,)."""
        a = self.modes.check_factors(a)
        theta = self._phi @ a[: self._nt]
        stretch = 1.0 + self._psi @ a[self._nt :] if self._nl else np.ones_like(theta)
        return theta, stretch

    def backbone(self, a) -> Backbone:
        """The whole backbone curve on the grid for participation factors a (N,)."""
        theta, stretch = self.grid_shape(a)
        return Backbone._integrate(self.s, theta, stretch)

    def evaluate(self, a) -> KinematicState:
        """End pose, query-point positions, normals and all their modal Jacobians at a (N,)."""
        a = self.modes.check_factors(a)
        if self._nl and np.any(self._psi @ a[self._nt :] <= -1.0):
            raise ValueError(
                "Expected `a` to keep the stretch l(s) = 1 + ε(s) > 0 everywhere (2.2)"
            )
        return self._evaluate(a)

    def _evaluate(self, a: np.ndarray) -> KinematicState:
        """:meth:`evaluate` without input checks, for loops that validated ``a`` already.

        With c = l e^{−iθ}: the position integrand l (sin θ, cos θ) is (−Im c, Re c) and the
        θ-mode Jacobian integrand l (cos θ, −sin θ) Φ_i is (Re cΦ_i, Im cΦ_i); the stretch
        integrand Ψ_j (sin θ, cos θ) is (−Im eΨ_j, Re eΨ_j) with e = e^{−iθ}. One complex
        matrix G of shape (n+1, 1+N) and one real matrix product give everything.
        """
        nt, K = self._nt, self._k
        a_t = a[:nt]
        n1 = self.n + 1
        ex = self._phi_ext @ a_t  # −iθ at the grid, the K query points and the end (2.5)
        e_all = np.exp(ex)
        e = e_all[:n1]  # e^{−iθ(s)} on the grid
        if self._nl:
            g = np.empty((n1, 1 + self.size), dtype=complex)
            np.multiply(
                (e * (1.0 + self._psi @ a[nt:]))[:, None], self._phi_aug, out=g[:, : 1 + nt]
            )
            np.multiply(e[:, None], self._psi, out=g[:, 1 + nt :])
            r = (self._weights @ g.view(np.float64)).reshape(K + 1, 1 + self.size, 2)
            jac = np.concatenate(
                [r[:, 1 : 1 + nt, :], np.stack([-r[:, 1 + nt :, 1], r[:, 1 + nt :, 0]], -1)],
                axis=1,
            ).transpose(0, 2, 1)  # (K+1, 2, N): ∂x/∂a_i = Re, ∂y/∂a_i = Im; ∂/∂b_j (2.7)
        elif self._wphi is not None:
            # W Φ_aug folded into one complex matrix: every integral is one mat-vec.
            r = (self._wphi @ e).view(np.float64).reshape(K + 1, 1 + nt, 2)
            jac = r[:, 1:, :].transpose(0, 2, 1)  # (K+1, 2, N): ∂x/∂a_i = Re, ∂y/∂a_i = Im (2.7)
        else:
            g = e[:, None] * self._phi_aug  # (n+1, 1+N) complex
            r = (self._weights @ g.view(np.float64)).reshape(K + 1, 1 + nt, 2)
            jac = r[:, 1:, :].transpose(0, 2, 1)  # (K+1, 2, N): ∂x/∂a_i = Re, ∂y/∂a_i = Im (2.7)
        end_jac = np.empty((3, self.size))
        end_jac[:2] = jac[K]
        end_jac[2] = self._end_theta_row
        xy = r[:, 0, ::-1] * self._flip  # (x, y) = (−Im ∫c, Re ∫c)  (2.3)-(2.4)
        th = ex.imag[n1:]  # −θ at the query points and the end
        xe, ye = xy[K].tolist()
        end_pose = np.array((xe, ye, -th[K]))
        normals = e_all[n1 : n1 + K].view(np.float64).reshape(K, 2)  # n = (cos θ, −sin θ)
        return KinematicState(end_pose, end_jac, xy[:K], jac[:K], -th[:K], normals, self._dtheta_q)

    def end_pose(self, a) -> np.ndarray:
        """End pose (x, y, θ)(L) of shape (3,) only (cheaper than :meth:`evaluate`)."""
        theta, stretch = self.grid_shape(a)
        f = np.stack([stretch * np.sin(theta), stretch * np.cos(theta)], axis=-1)
        xy = self._weights[-1] @ f
        return np.array([xy[0], xy[1], theta[-1]])


def end_pose(shape: ModalShape, length: float, n: int = 100) -> np.ndarray:
    """End pose (x, y, θ)(L), shape (3,), of a modal shape on an n-segment grid."""
    if not isinstance(shape, ModalShape):
        raise ValueError(f"Expected `shape` to be a ModalShape, got {type(shape).__name__}")
    return ModalKinematics(shape.modes, length, n).end_pose(shape.a)
