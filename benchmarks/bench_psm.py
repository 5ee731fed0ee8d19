"""PSM deformation: closed form (3.4.5)-(3.4.6) vs a dense least-squares solve of (3.4.4).

Run: ``python benchmarks/bench_psm.py``. Targets: deform ≤ 15 µs median at n_d = 100, linear
growth beyond; ≥ 50x faster than the dense lstsq at n_d = 100 and ≥ 5000x at n_d = 1000.

Scenario: a curved reference (two sine modes) of length 4.88 m, 31 sensors evenly spaced on
alternating sides, three of them detecting, triangle LSRF with the default half-width.
The dense baseline is ``scipy.linalg.lstsq`` (driver gelsy: QR with column pivoting, about twice
as fast here as numpy's SVD-based gelsd) on the prebuilt (3.4.3) matrix with δl = 0 plus the
end-orientation rows; assembly is not timed. Both choices favour the baseline. At n_d = 3000
(a 6002 x 6000 system) the solve takes tens of seconds, so it is timed once.
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import time

import numpy as np
import scipy.linalg
from _timing import format_ratio, format_time, median_time, print_table

from planner.backbone import Backbone
from planner.psm import PSMPlanner
from planner.response import ResponseFunction, default_half_width

L = 4.88
SENSORS = np.linspace(0.0, L, 31)
SIDES = np.where(np.arange(31) % 2 == 0, 1.0, -1.0)
AMPS = np.zeros(31)
AMPS[[9, 10, 20]] = [0.08, 0.05, 0.10]
REFERENCE = Backbone.from_shape_functions(
    lambda s: 0.4 * np.sin(np.pi * s / L) + 0.2 * np.sin(3 * np.pi * s / L), L, 100
)
RESPONSE = ResponseFunction.triangle(default_half_width(SENSORS))


def planner(n: int) -> PSMPlanner:
    return PSMPlanner(REFERENCE, SENSORS, SIDES, RESPONSE, n=n)


def dense_system(points: np.ndarray) -> np.ndarray:
    """(3.4.3) with δl = 0: δp_i = Σ_{k≤i} l_k δu_k, plus the rows δu_n = 0; (2n+2, 2n)."""
    v = np.diff(points, axis=0)
    n = v.shape[0]
    lens = np.hypot(v[:, 0], v[:, 1])
    m = np.kron(np.tril(np.ones((n, n))) * lens[None, :], np.eye(2))
    end = np.zeros((2, 2 * n))
    end[:, -2:] = np.eye(2)
    return np.vstack([m, end])


def dense_solve(m: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """Least-squares δu of (3.4.4); QR with pivoting (gelsy), the fastest dense LAPACK driver."""
    return scipy.linalg.lstsq(m, rhs, lapack_driver="gelsy", check_finite=False)[0]


def main() -> None:
    rows = []
    base = None
    for n in (100, 1_000, 10_000, 100_000):
        p = planner(n)
        t = median_time(lambda p=p: p.deform(AMPS))
        base = base or t
        rows.append([n, format_time(t), format_time(t / n), format_ratio(t / base)])
    print_table(
        ["n_d", "deform (median)", "per segment", "vs n_d=100"],
        rows,
        title="PSM deform (closed form, exact-tangent)",
    )

    p100 = planner(100)
    t_bb = median_time(lambda: p100.deform(AMPS).backbone)
    print(f"\n  deform + Backbone build (lazy .backbone) at n_d=100: {format_time(t_bb)}")

    rows = []
    for n, repeat in ((100, 21), (1_000, 3), (3_000, 1)):
        p = planner(n)
        res = p.deform(AMPS)
        m = dense_system(p.reference.points)
        rhs = np.concatenate([res.displacement[1:].ravel(), [0.0, 0.0]])
        t_fast = median_time(lambda p=p: p.deform(AMPS))
        if repeat > 1:
            t_dense = median_time(lambda m=m, rhs=rhs: dense_solve(m, rhs), repeat=repeat, number=1)
            du = dense_solve(m, rhs)
        else:  # one solve of a 6000 x 6000 system takes tens of seconds: time it once
            t0 = time.perf_counter()
            du = dense_solve(m, rhs)
            t_dense = time.perf_counter() - t0
        v = np.diff(p.reference.points, axis=0)
        lens = np.hypot(v[:, 0], v[:, 1])[:, None]
        err = np.abs(lens * (v / lens + du.reshape(n, 2)) - res.segments).max()
        rows.append(
            [
                n,
                format_time(t_fast),
                format_time(t_dense),
                format_ratio(t_dense / t_fast),
                f"{err:.1e}",
                repeat,
            ]
        )
    print()
    print_table(
        ["n_d", "closed form", "dense lstsq (3.4.4)", "ratio", "max |Δ seg| (m)", "dense runs"],
        rows,
        title="Closed form vs dense least squares",
    )


if __name__ == "__main__":
    main()
