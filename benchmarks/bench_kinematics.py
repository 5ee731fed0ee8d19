"""Forward kinematics and modal Jacobians: planner vs straightforward baselines.

Run: ``python benchmarks/bench_kinematics.py`` (single-threaded BLAS, set below).

Measured at n = 100, 1k, 10k, 100k grid segments, the paper's five modes (3.3.9),
L = 4.88 m, sensor points at L/4, L/2, 3L/4:

- FK: the whole backbone via ``ModalKinematics.backbone(a)``, against
  ``scipy.integrate.cumulative_trapezoid`` of l (sin θ, cos θ).
- Jacobians: end pose + 3 sensor points with their Jacobians via
  ``ModalKinematics._evaluate(a)``, against (i) ``cumulative_trapezoid`` per mode column of
  the (2.7) integrands with ``np.interp`` at the sensors, and (ii) central finite
  differences of the FK (2N backbone evaluations).

Each baseline is checked to agree with planner before it is timed. Medians of repeated
runs; ratio = baseline time / planner time (> 1: planner is faster).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table
from scipy.integrate import cumulative_trapezoid

from planner.kinematics import ModalKinematics
from planner.modes import ModeSet

LENGTH = 4.88  # m, the paper's experiment (~16 ft)
GRIDS = (100, 1_000, 10_000, 100_000)
FD_STEP = 1e-6


def baseline_fk(modes, a, s, length):
    """Backbone points (n+1, 2) by scipy's cumulative trapezoid (2.3)-(2.4)."""
    theta = modes.theta_matrix(s / length) @ a
    x = cumulative_trapezoid(np.sin(theta), s, initial=0.0)
    y = cumulative_trapezoid(np.cos(theta), s, initial=0.0)
    return np.stack([x, y], axis=-1), theta


def baseline_jacobians(modes, a, s, length, query_s):
    """End pose (3,), J_e (3, N), sensor points (K, 2) and J_O (K, 2, N), mode by mode."""
    phi = modes.theta_matrix(s / length)
    pts, theta = baseline_fk(modes, a, s, length)
    c, sn = np.cos(theta), np.sin(theta)
    n_modes = phi.shape[1]
    jac_pts = np.empty((query_s.size, 2, n_modes))
    end_jac = np.empty((3, n_modes))
    for i in range(n_modes):  # (2.7): ∂x/∂a_i = ∫ cos θ Φ_i, ∂y/∂a_i = −∫ sin θ Φ_i
        dx = cumulative_trapezoid(c * phi[:, i], s, initial=0.0)
        dy = cumulative_trapezoid(-sn * phi[:, i], s, initial=0.0)
        jac_pts[:, 0, i] = np.interp(query_s, s, dx)
        jac_pts[:, 1, i] = np.interp(query_s, s, dy)
        end_jac[:, i] = dx[-1], dy[-1], phi[-1, i]
    q_pts = np.stack([np.interp(query_s, s, pts[:, 0]), np.interp(query_s, s, pts[:, 1])], -1)
    end_pose = np.array([pts[-1, 0], pts[-1, 1], theta[-1]])
    return end_pose, end_jac, q_pts, jac_pts


def fd_jacobians(mk, a, query_s):
    """J_e (3, N) and J_O (K, 2, N) by central differences of the backbone FK."""
    n_modes = a.size
    end_jac = np.empty((3, n_modes))
    jac_pts = np.empty((query_s.size, 2, n_modes))
    for i in range(n_modes):
        e = np.zeros(n_modes)
        e[i] = FD_STEP
        bp, bm = mk.backbone(a + e), mk.backbone(a - e)
        end_jac[:, i] = (bp.end_pose.as_array() - bm.end_pose.as_array()) / (2 * FD_STEP)
        jac_pts[:, :, i] = (bp.at(query_s).points - bm.at(query_s).points) / (2 * FD_STEP)
    return end_jac, jac_pts


def main() -> None:
    modes = ModeSet.paper_five()
    query_s = np.array([0.25, 0.5, 0.75]) * LENGTH
    a = np.array([0.9, -0.4, 1.3, 0.6, -0.8])
    rows_fk, rows_jac = [], []
    for n in GRIDS:
        mk = ModalKinematics(modes, LENGTH, n, query_s)
        s = mk.s

        # agreement first: the baselines compute the same quantities
        ks = mk._evaluate(a)
        ref = baseline_jacobians(modes, a, s, LENGTH, query_s)
        np.testing.assert_allclose(
            mk.backbone(a).points, baseline_fk(modes, a, s, LENGTH)[0], atol=1e-12
        )
        for got, want in zip(
            (ks.end_pose, ks.end_jacobian, ks.points, ks.point_jacobians), ref, strict=True
        ):
            np.testing.assert_allclose(got, want, atol=1e-11)
        fd_end, fd_pts = fd_jacobians(mk, a, query_s)
        np.testing.assert_allclose(fd_end, ks.end_jacobian, atol=1e-6)
        np.testing.assert_allclose(fd_pts, ks.point_jacobians, atol=1e-6)

        repeat = 21 if n <= 10_000 else 9
        t_fk = median_time(lambda mk=mk: mk.backbone(a), repeat=repeat)
        t_fk0 = median_time(lambda s=s: baseline_fk(modes, a, s, LENGTH), repeat=repeat)
        t_jac = median_time(lambda mk=mk: mk._evaluate(a), repeat=repeat)
        t_ct = median_time(
            lambda s=s: baseline_jacobians(modes, a, s, LENGTH, query_s), repeat=repeat
        )
        t_fd = median_time(lambda mk=mk: fd_jacobians(mk, a, query_s), repeat=repeat)
        rows_fk.append(
            [f"{n:,}", format_time(t_fk), format_time(t_fk0), format_ratio(t_fk0 / t_fk)]
        )
        rows_jac.append(
            [
                f"{n:,}",
                format_time(t_jac),
                format_time(t_ct),
                format_ratio(t_ct / t_jac),
                format_time(t_fd),
                format_ratio(t_fd / t_jac),
            ]
        )

    print("OPENBLAS_NUM_THREADS=1; paper_five (N = 5), L = 4.88 m, sensors at L/4, L/2, 3L/4")
    print(f"numpy {np.__version__}; medians of repeated runs; ratio = baseline / planner\n")
    print_table(
        ["n", "backbone(a)", "scipy cumtrapz", "ratio"],
        rows_fk,
        title="Forward kinematics (whole backbone, n+1 nodes)",
    )
    print_table(
        ["n", "_evaluate(a)", "cumtrapz/mode", "ratio", "central FD", "ratio"],
        rows_jac,
        title="End pose + 3 sensor points with Jacobians J_e (3x5), J_O (3x2x5)",
    )


if __name__ == "__main__":
    main()
