"""Whole-arm obstacle constraints for the FSM: every backbone point near a mapped obstacle.

The paper's obstacle points (3.3.4) are the sensor stations: a part of the arm between two
stations that no sensor currently reads is free in the null-space response, and the FSM's
answer to one obstacle can swing it into another. Here the obstacle points are *backbone
samples* s_j (J of them, by default every grid node but the base) checked against
*mapped obstacle points* o_m (M, 2) m in the base frame (what the sensors saw, kept by the
obstacle map).

Constraint rows (3.3.4) with a distance instead of a reading. For sample j with position
p_j (m) and point Jacobian J_j = ∂p_j/∂a (2, N) from the analytic modal Jacobians (2.7)
(:mod:`planner.kinematics`), its nearest mapped point o_j, distance d_j = ‖p_j − o_j‖ and
outward unit direction u_j = (p_j − o_j) / d_j:

.. math::

    \\text{row}_j = u_j^T J_j \\ (1 \\times N), \\qquad
    \\dot O_j = g \\max(0, d_s - d_j)

(g = ``push_gain``, d_s = ``safe_distance``, the same law as a sensor's push along its
axis). Every sample with d_j < d_s + ``arm_margin`` contributes a row, the closest
``max_arm_rows`` first; a row in the margin band asks for Ȯ_j = 0 (do not approach). The
rows are stacked under the sensor rows of (3.3.5)-(3.3.6), so the avoidance stays in the
null space of the end task and the end pose keeps its priority.

Clearance guard. The least-squares solve cannot promise that *no* sample approaches a
point, so the cycle's null-space motion v (avoidance K z and the pseudo-spring) is scaled
by the largest α in [0, 1] for which the first-order clearances

.. math:: d_j + u_j^T J_j (δa_{pos} + α v) \\ge b_j, \\qquad b_j = \\min(d_j, d_s)

hold for every sample (δa_pos the end-pose feedback, never scaled): a sample farther than
d_s may not come closer than d_s, one inside may not come closer than it is. The new
shape is then evaluated exactly (distances to every mapped point, not only the nearest);
while some sample breaks its bound by more than ``CLEARANCE_TOL`` the step is halved,
at most ``GUARD_HALVINGS`` times, and otherwise refused (α = 0). The first-order bound
has a slack of ``LINEAR_TOL`` (else a sample sitting on its bound would refuse every step
for a vanishing approach), so a sample inside d_s may creep inward by at most
``CLEARANCE_TOL`` per cycle where the least squares cannot push every row out. The
exact check is skipped when α = 1 and every sample keeps a first-order slack of at least
the largest first-order sample motion ρ of the step (the distance's second-order error
is at most ρ² / d_j < ρ). The end-pose feedback δa_pos is never scaled: it corrects the
previous cycle's second-order end error and may move a sample by as much (sub-millimetre
with the default gains).

Implementations. :func:`arm_rows` and :func:`guard_scale` are the rows and the guard
written plainly on :class:`ArmSamples`; the FSM's whole-arm cycle computes the same from
:class:`ArmKinematics` (the end, the sensor points and the samples from one cumulative
sum) and :func:`guard_scale_fused` (the same decisions, to rounding).

Backbone-motion metric (used by ``FSMConfig.metric = "backbone"``, see
:mod:`planner.fsm`): W = (1/J) Σ_j J_j(0)ᵀ J_j(0) (N x N, m² per unit participation²) on
the straight arm a = 0, so ‖δa‖_W is the RMS displacement (m) of the backbone samples.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from planner._checks import count
from planner.backbone import cumulative_trapezoid
from planner.kinematics import ModalKinematics

CLEARANCE_TOL = 2e-5
"""Slack (m) of the exact clearance check of the guard (first-order steps err at second
order; a step whose exact clearance falls short by more than this is halved)."""

LINEAR_TOL = 1e-5
"""Slack (m) of the first-order bound: a sample may be predicted to approach by this much,
so that a sample sitting on its bound does not refuse every step for a vanishing w_j."""

GUARD_HALVINGS = 4
"""Halvings of a guarded step before its null-space motion is refused."""


class ArmSamples:
    """Backbone samples of one mode set and grid: their kinematics and the motion metric.

    Parameters
    ----------
    kin : ModalKinematics
        The FSM's kinematics (mode set, length, grid); its query points are not used.
    samples : int, optional
        Number J of samples, evenly spaced in (0, L] (s_j = j L / J, j = 1 … J). Default:
        ``kin.n`` (every grid node but the base, which never moves).
    """

    def __init__(self, kin: ModalKinematics, samples: int | None = None):
        if not isinstance(kin, ModalKinematics):
            raise ValueError(f"Expected `kin` to be a ModalKinematics, got {type(kin).__name__}")
        j = kin.n if samples is None else count("samples", samples, 1)
        self.s = kin.length * np.arange(1, j + 1) / j  # (J,) m
        self.kin = ModalKinematics(kin.modes, kin.length, kin.n, self.s)
        self._on_nodes = j == kin.n
        jac0 = self.kin.evaluate(kin.modes.zeros()).point_jacobians.reshape(-1, kin.size)
        w = jac0.T @ jac0 / j  # (N, N): mean over samples of J_jᵀ J_j at a = 0
        self.metric = 0.5 * (w + w.T)
        g = np.linalg.inv(self.metric)
        self.metric_inverse = 0.5 * (g + g.T)  # W⁻¹, (N, N)
        # R⁻¹ with W = Rᵀ R (R = Lᵀ of the Cholesky factor W = L Lᵀ): E R⁻¹ maps rows to
        # the coordinates b = R a in which the W-weighted pseudo-inverses are plain ones
        root = np.linalg.cholesky(self.metric)
        self.metric_root_inverse = np.ascontiguousarray(np.linalg.inv(root).T)  # (N, N)
        self.metric.setflags(write=False)
        self.metric_inverse.setflags(write=False)
        self.metric_root_inverse.setflags(write=False)
        # the fast path on the grid nodes: one cumulative trapezoid of the integrands (2.7)
        self._h = float(kin.s[1] - kin.s[0])
        self._nt, self._nl = kin.modes.n_theta, kin.modes.n_stretch
        self._phi_ext = -1j * self.kin._phi  # (n+1, Nθ): −iθ on the grid is _phi_ext @ a_θ
        self._phi_aug = self.kin._phi_aug  # (n+1, 1+Nθ)
        self._psi = self.kin._psi  # (n+1, Nl)
        self._flip = np.array([-1.0, 1.0])

    def kinematics(self, a: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Sample positions (J, 2) m and point Jacobians ∂p_j/∂a (J, 2, N) at a (N,).

        The integrals (2.3)-(2.4), (2.7) of :mod:`planner.kinematics` with the same
        cumulative trapezoid rule, evaluated for every node at once (one cumulative sum
        instead of a quadrature-weight matrix product per sample); equal to
        ``self.kin.evaluate(a)`` to rounding. Samples off the grid nodes use that.
        """
        if not self._on_nodes:
            ks = self.kin._evaluate(a)
            return ks.points, ks.point_jacobians
        nt, nl = self._nt, self._nl
        e = np.exp(self._phi_ext @ a[:nt])  # e^{−iθ} on the grid (2.5)
        if nl:
            g = np.empty((e.size, 1 + nt + nl), dtype=complex)
            stretch = 1.0 + self._psi @ a[nt:]
            np.multiply((e * stretch)[:, None], self._phi_aug, out=g[:, : 1 + nt])
            np.multiply(e[:, None], self._psi, out=g[:, 1 + nt :])
        else:
            g = e[:, None] * self._phi_aug
        mid = g[1:] + g[:-1]
        mid *= 0.5 * self._h
        r = np.cumsum(mid, axis=0).view(np.float64).reshape(e.size - 1, 1 + nt + nl, 2)
        xy = r[:, 0, ::-1] * self._flip  # (x, y) = (−Im ∫c, Re ∫c)  (2.3)-(2.4)
        if nl:
            jac = np.empty((e.size - 1, 2, nt + nl))
            jac[:, :, :nt] = r[:, 1 : 1 + nt, :].transpose(0, 2, 1)  # ∂/∂a_i = (Re, Im)
            jac[:, 0, nt:] = -r[:, 1 + nt :, 1]  # ∂/∂b_j = (−Im, Re)  (2.7)
            jac[:, 1, nt:] = r[:, 1 + nt :, 0]
        else:
            jac = r[:, 1:, :].transpose(0, 2, 1)
        return xy, jac

    def positions(self, a: np.ndarray) -> np.ndarray:
        """Sample positions (J, 2) m at shape a (N,) without Jacobians (the grid's
        cumulative trapezoid (2.3)-(2.4), linear in between, as the kinematics)."""
        kin = self.kin
        theta, stretch = kin.grid_shape(a)
        f = np.empty((theta.size, 2))
        np.multiply(stretch, np.sin(theta), out=f[:, 0])
        np.multiply(stretch, np.cos(theta), out=f[:, 1])
        xy = cumulative_trapezoid(f, kin.s[1] - kin.s[0])
        if self._on_nodes:
            return xy[1:]
        return np.stack([np.interp(self.s, kin.s, xy[:, 0]), np.interp(self.s, kin.s, xy[:, 1])],
                        axis=-1)  # fmt: skip

    @classmethod
    def of(cls, kin: ModalKinematics) -> ArmSamples:
        """The default samples of ``kin``, built once and kept on it."""
        arm = getattr(kin, "_arm_samples", None)
        if arm is None:
            arm = cls(kin)
            kin._arm_samples = arm
        return arm


def _interpolation_matrix(s_grid: np.ndarray, queries: np.ndarray) -> np.ndarray:
    """Q (k, n+1) with Q @ f = the linear interpolation of node values f at ``queries``."""
    n = s_grid.size - 1
    j = np.clip(np.searchsorted(s_grid, queries, side="right") - 1, 0, n - 1)
    w = (queries - s_grid[j]) / (s_grid[1] - s_grid[0])
    q = np.zeros((queries.size, n + 1))
    rows = np.arange(queries.size)
    q[rows, j] = 1.0 - w
    q[rows, j + 1] += w
    return q


class ArmKinematics:
    """The end, the query (sensor) points of ``kin`` and the samples of ``arm`` in one pass.

    One whole-arm FSM cycle needs the end pose and J_e, the sensor points' Jacobians and
    normals, and every sample's position and Jacobian: all of them are the cumulative
    trapezoid (2.3)-(2.4), (2.7) of one integrand matrix on the grid, read at the end node,
    interpolated linearly at the query points (as :class:`~planner.kinematics.
    ModalKinematics`'s quadrature weights) and read at (or interpolated to) the samples.
    Every column is scaled so that its integral is ∂x + i ∂y (complex): the position
    column i l e^{−iθ}, the θ-mode columns l e^{−iθ} Φ_i, the stretch columns i e^{−iθ} Ψ_j.
    Equal to ``kin._evaluate`` and ``arm.kinematics`` to rounding (~1e-16 relative).

    Parameters
    ----------
    kin : ModalKinematics
        The FSM's kinematics (end and K query points).
    arm : ArmSamples
        The J backbone samples (same mode set and length); evaluated on ``kin``'s grid.
    """

    def __init__(self, kin: ModalKinematics, arm: ArmSamples):
        self.kin, self.arm = kin, arm
        nt, nl = kin.modes.n_theta, kin.modes.n_stretch
        self.nt, self.nl, self.n1, self.k = nt, nl, kin.n + 1, kin.query_s.size
        h2 = 0.5 * float(kin.s[1] - kin.s[0])
        # −iθ on the grid and at the query points: one mat-vec (2.5)
        self._phi_ext = np.ascontiguousarray(-1j * np.vstack([kin._phi, kin._phi_q]))
        self._phi_grid = self._phi_ext[: self.n1]
        basis = np.empty((self.n1, 1 + nt + nl), dtype=complex)
        basis[:, 0] = 1j * h2
        basis[:, 1 : 1 + nt] = h2 * kin._phi
        basis[:, 1 + nt :] = 1j * h2 * kin._psi
        self._basis = basis  # (n+1, 1+N), the half-step h/2 folded in
        self._ih2 = 1j * h2
        self._psi = kin._psi
        self._query = _interpolation_matrix(kin.s, kin.query_s)  # (K, n+1)
        self.end_theta_row = kin._end_theta_row  # ∂θ(L)/∂a, (N,)
        self.on_nodes = arm._on_nodes and arm.kin.n == kin.n  # the samples are nodes 1 … n
        self._samples = None if self.on_nodes else _interpolation_matrix(kin.s, arm.s)

    @classmethod
    def of(cls, kin: ModalKinematics, arm: ArmSamples) -> ArmKinematics:
        """The one-pass kinematics of ``kin`` and ``arm``, built once and kept on ``arm``."""
        fk = getattr(arm, "_arm_kinematics", None)
        if fk is None or fk.kin is not kin:
            fk = cls(kin, arm)
            arm._arm_kinematics = fk
        return fk

    def evaluate(self, a: np.ndarray):
        """The cumulative integrals at a (N,).

        Returns ``(c, e, th)``: c (n+1, 1+N) complex, c[i, 0] = x + i y of node i (m) and
        c[i, 1 + m] = ∂(x + i y)/∂a_m there; e (K,) = e^{−iθ} at the query points (its
        (Re, Im) is the normal (cos θ, −sin θ)); th = θ(L) (rad).
        """
        nt, n1 = self.nt, self.n1
        ex = self._phi_ext @ a[:nt]
        e = np.exp(ex)
        if self.nl:  # l e^{−iθ} for the position and θ columns, e^{−iθ} for the stretch
            el = e[:n1] * (1.0 + self._psi @ a[nt:])
            g = el[:, None] * self._basis
            np.multiply(e[:n1, None], self._basis[:, 1 + nt :], out=g[:, 1 + nt :])
        else:
            g = e[:n1, None] * self._basis
        c = np.empty_like(g)
        c[0] = 0.0
        np.add(g[1:], g[:-1], out=c[1:])
        np.cumsum(c[1:], axis=0, out=c[1:])
        return c, e[n1:], -ex[n1 - 1].imag

    def queries(self, c: np.ndarray) -> np.ndarray:
        """c interpolated at the K query points, (K, 1+N) complex."""
        return (self._query @ c.view(np.float64)).view(complex)

    def samples(self, c: np.ndarray) -> np.ndarray:
        """c at the J samples, (J, 1+N) complex."""
        if self.on_nodes:
            return c[1:]
        return (self._samples @ c.view(np.float64)).view(complex)

    def sample_positions(self, a: np.ndarray) -> np.ndarray:
        """Sample positions x + i y (J,) complex (m) at a (N,), without Jacobians."""
        nt = self.nt
        f = np.exp(self._phi_grid @ a[:nt])
        if self.nl:
            f *= 1.0 + self._psi @ a[nt:]
        f *= self._ih2
        p = f[1:] + f[:-1]
        np.cumsum(p, out=p)
        if self.on_nodes:
            return p
        xy = self._samples[:, 1:] @ p.view(np.float64).reshape(-1, 2)
        return xy.view(complex)[:, 0]


class NearestPoints:
    """The mapped points (M, 2) m, M ≥ 1, prepared for nearest-point searches.

    Candidates are ranked by ‖p − o‖² − ‖p‖² = −2 p · o + ‖o‖² (one matrix product for
    every query point and mapped point); the distance to the nearest is then measured
    exactly as ‖p − o‖ (no cancellation).
    """

    __slots__ = ("_o2", "_pc", "_pt2", "points")

    def __init__(self, points: np.ndarray):
        pts = np.ascontiguousarray(points)
        self.points = pts
        self._pc = pts.view(complex)[:, 0]  # o_m as x + i y, (M,)
        self._pt2 = -2.0 * pts.T  # (2, M)
        self._o2 = np.einsum("ij,ij->i", pts, pts)  # ‖o_m‖², (M,)

    def directions(self, xy: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance d_j (J,) m to the nearest point and conj(u_j) (J,) complex, the conjugate
        unit direction from it to the point (0 on a point: no direction), for the points
        ``xy`` (J, 2) m, the same as ``p`` (J,) complex x + i y."""
        rank = xy @ self._pt2
        rank += self._o2  # ‖p − o‖² − ‖p‖², (J, M)
        diff = p - self._pc[np.argmin(rank, axis=1)]
        dist = np.abs(diff)
        return dist, diff.conj() / np.maximum(dist, 1e-300)

    def distance(self, p: np.ndarray) -> np.ndarray:
        """Distance (c,) m from each of p (c,) complex x + i y to the nearest point."""
        xy = p.view(np.float64).reshape(-1, 2)
        rank = xy @ self._pt2
        rank += self._o2
        return np.abs(p - self._pc[np.argmin(rank, axis=1)])


def guard_scale_fused(
    fk: ArmKinematics,
    jac: np.ndarray,
    u_rows: np.ndarray,
    d: np.ndarray,
    p0: np.ndarray,
    points: NearestPoints,
    a: np.ndarray,
    fixed: np.ndarray,
    free: np.ndarray,
    safe_distance: float,
) -> float:
    """:func:`guard_scale` on the one-pass kinematics (:class:`ArmKinematics`): the same α.

    ``jac`` (J, N) complex: ∂(x + i y)/∂a of the samples; ``u_rows`` (J, N): u_jᵀ J_j of
    every sample; ``d`` (J,) m; ``p0`` (J,) complex sample positions at a; ``points`` the
    mapped points; ``fixed``, ``free`` (N,).
    """
    bound = np.minimum(d, safe_distance)
    proj = u_rows @ np.array((fixed, free)).T  # u_j · motion under fixed and free, (J, 2)
    c = proj[:, 0] + (d - bound + LINEAR_TOL)  # slack after fixed
    w = proj[:, 1]
    alpha = 1.0
    neg = np.flatnonzero(w < 0.0)
    if neg.size:
        lim = np.maximum(c[neg], 0.0) / -w[neg]
        alpha = min(1.0, float(lim.min()))
    if alpha <= 0.0:
        return 0.0
    if alpha == 1.0:
        reach = float(np.abs(jac @ (fixed + free)).max())
        if (c + w - LINEAR_TOL >= reach).all():
            return 1.0  # as guard_scale: the second-order error cannot use the slack up
    floor = bound - CLEARANCE_TOL
    limit = floor + 1e-12  # a margin of 1e-12 m covers the rounding of d_j and the motion
    base = a + fixed
    for _ in range(GUARD_HALVINGS + 1):
        p = fk.sample_positions(base + alpha * free)
        # a sample that moved by δ_j keeps d_j − δ_j ≤ its new distance: if every sample
        # keeps that above its floor, no nearest-point search is needed; else every sample
        # is measured (those that pass the triangle bound pass the exact test: the margin
        # of 1e-12 m is far above the rounding of either)
        if (d - np.abs(p - p0) >= limit).all() or (points.distance(p) >= floor).all():
            return alpha  # exact clearances of the candidate step
        alpha *= 0.5
    return 0.0


def check_obstacle_points(points) -> np.ndarray:
    """Validate mapped obstacle points: shape (M, 2) (M ≥ 0), finite, in m. Returns floats.

    ``None`` is the empty (0, 2) array.
    """
    if points is None:
        return np.zeros((0, 2))
    try:
        p = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(
            f"Expected `obstacle_points` to be numeric with shape (M, 2), got "
            f"{type(points).__name__}"
        ) from exc
    if p.size == 0:
        return np.zeros((0, 2))
    if p.ndim != 2 or p.shape[1] != 2:
        raise ValueError(f"Expected `obstacle_points` to have shape (M, 2) m, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise ValueError("Expected `obstacle_points` to hold only finite values (m)")
    return p


def nearest_points(xy: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance (J,) m and index (J,) of the nearest of ``points`` (M, 2), M ≥ 1, to each
    of ``xy`` (J, 2)."""
    rank = xy @ (-2.0 * points.T)
    rank += (points * points).sum(axis=1)  # ‖p − o‖² − ‖p‖², (J, M), to rank the candidates
    idx = np.argmin(rank, axis=1)
    diff = xy - points[idx]  # exact distance of the nearest (no cancellation)
    return np.sqrt(diff[:, 0] * diff[:, 0] + diff[:, 1] * diff[:, 1]), idx


class ArmRows(NamedTuple):
    """The whole-arm constraint rows of one cycle and what the guard needs.

    Attributes
    ----------
    rows : ndarray, shape (o, N)
        u_jᵀ J_j of the constrained samples, closest first.
    o_dot : list of float
        Ȯ_j = g max(0, d_s − d_j) (m per cycle), length o.
    samples : ndarray, shape (o,)
        Index j of each constrained sample.
    distances : ndarray, shape (J,)
        d_j of every sample to its nearest mapped point (m).
    directions : ndarray, shape (J, 2)
        u_j, the unit direction from that point to the sample.
    points : ndarray, shape (J, 2)
        The sample positions p_j (m) at the cycle's input shape.
    jacobians : ndarray, shape (J, 2, N)
        Their point Jacobians J_j = ∂p_j/∂a (m per unit participation).
    """

    rows: np.ndarray
    o_dot: list
    samples: np.ndarray
    distances: np.ndarray
    directions: np.ndarray
    points: np.ndarray
    jacobians: np.ndarray


def arm_rows(arm: ArmSamples, a: np.ndarray, points: np.ndarray, cfg) -> ArmRows:
    """The rows (3.3.4) of every sample within d_s + margin of a mapped point, at shape a.

    ``points`` (M, 2) m, M ≥ 1; ``cfg`` an :class:`~planner.fsm.FSMConfig`.
    """
    xy, jac = arm.kinematics(a)
    d, idx = nearest_points(xy, points)
    diff = xy - points[idx]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = diff / d[:, None]
    if not d.all():
        u[d == 0.0] = 0.0  # a sample exactly on a point: no direction to push along
    near = np.flatnonzero(d < cfg.safe_distance + cfg.arm_margin)
    if near.size:
        near = near[np.argsort(d[near], kind="stable")[: cfg.max_arm_rows]]
    ju = jac[near]
    rows = ju[:, 0, :] * u[near, 0:1]
    rows += ju[:, 1, :] * u[near, 1:2]  # u_jᵀ J_j, (o, N)
    g, ds = cfg.push_gain, cfg.safe_distance
    o_dot = [g * (ds - x) if x < ds else 0.0 for x in d[near].tolist()]
    return ArmRows(rows, o_dot, near, d, u, xy, jac)


def guard_scale(
    arm: ArmSamples,
    found: ArmRows,
    points: np.ndarray,
    a: np.ndarray,
    fixed: np.ndarray,
    free: np.ndarray,
    safe_distance: float,
) -> float:
    """The largest α in [0, 1] (halved on exact check) with a + fixed + α free keeping every
    sample's clearance bound b_j = min(d_j, d_s) (module doc). ``fixed``, ``free`` (N,).

    The exact check measures only the samples that can break their bound: a sample that
    moved by δ_j keeps d_j − δ_j ≤ its new distance (triangle inequality), so one with
    d_j − δ_j ≥ b_j − ``CLEARANCE_TOL`` passes without a nearest-point search.
    """
    jac = found.jacobians  # (J, 2, N)
    nj = jac.shape[0]
    u = found.directions
    d = found.distances
    bound = np.minimum(d, safe_distance)
    mf, mv = (jac.reshape(2 * nj, -1) @ np.stack((fixed, free), axis=1)).reshape(nj, 2, 2).T
    # mf, mv (2, J): the first-order motion of every sample under fixed and free
    c = d + (u[:, 0] * mf[0] + u[:, 1] * mf[1]) - bound + LINEAR_TOL  # slack after fixed
    w = u[:, 0] * mv[0] + u[:, 1] * mv[1]
    alpha = 1.0
    shrink = w < 0.0
    if shrink.any():
        cs = c[shrink]
        lim = np.where(cs > 0.0, cs, 0.0) / -w[shrink]
        alpha = float(min(1.0, lim.min()))
    if alpha <= 0.0:
        return 0.0
    mx, my = mf[0] + alpha * mv[0], mf[1] + alpha * mv[1]
    reach = math.sqrt(float((mx * mx + my * my).max()))
    if alpha == 1.0 and (c + w - LINEAR_TOL >= reach).all():
        # every sample keeps a first-order slack of the largest sample motion: the
        # second-order error (≤ reach² / d_j, d_j > reach here) cannot use it up
        return 1.0
    floor = bound - CLEARANCE_TOL
    xy0 = found.points
    for _ in range(GUARD_HALVINGS + 1):
        xy = arm.positions(a + fixed + alpha * free)
        step = xy - xy0
        moved = np.sqrt(step[:, 0] * step[:, 0] + step[:, 1] * step[:, 1])
        # a margin of 1e-12 m covers the rounding of d_j and of the motion
        cand = np.flatnonzero(d - moved < floor + 1e-12)
        if not cand.size or (nearest_points(xy[cand], points)[0] >= floor[cand]).all():
            return alpha  # exact clearances of the candidate step
        alpha *= 0.5
    return 0.0


def min_clearance(arm: ArmSamples, a, points) -> float:
    """Smallest distance (m) from any backbone sample at shape a (N,) to ``points`` (M, 2);
    inf with no point."""
    p = check_obstacle_points(points)
    if p.shape[0] == 0:
        return math.inf
    xy = arm.kin.evaluate(a).points
    return float(nearest_points(xy, p)[0].min())
