"""Benchmark: modal inverse kinematics vs damped least squares on a 30-joint chain.

Task: from the straight backbone, reach an end pose to 1e-6 m and 1e-6 rad. Targets are
the end poses of 20 random shapes of ModeSet.paper_five() (|a_k| ≤ 1.5), L = 4.88 m,
n = 100 grid segments. Issue 2's target: modal time ≤ 0.5x the chain's.

Baseline (same run, same targets): a planar chain of 30 revolute joints and 30 links of
length L/30, joint angles q (the first joint at the base), link k pointing along
(sin φ_k, cos φ_k) with φ_k = q_1 + … + q_k (θ clockwise from the y axis, as the
backbone). Its damped least-squares iteration is written straightforwardly in numpy:
geometric Jacobian from cumulative sums, np.linalg.solve on the 3 x 3 (J̃J̃ᵀ + λ²I)
system. To compare models rather than algorithms it uses the same error weighting,
step limits and adaptive damping schedule as planner.ik.solve_ik (with the same
defaults), so the iteration counts are comparable.

Run: ``python benchmarks/bench_ik.py`` (single-threaded BLAS: OPENBLAS_NUM_THREADS=1).
"""

import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

from planner.ik import solve_ik
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.pose import Pose

LENGTH = 4.88  # m
GRID = 100
N_TARGETS = 20
N_JOINTS = 30
TOLERANCE = 1e-6
REPEATS = 15
AMPLITUDE = 1.5
SEED = 2


def _wrap(d):
    return (d + math.pi) % (2.0 * math.pi) - math.pi


def chain_fk(q, link):
    """End pose (x, y, θ) and the (3, 30) geometric Jacobian of the planar chain."""
    phi = np.cumsum(q)
    s, c = np.sin(phi), np.cos(phi)
    pose = np.array([link * s.sum(), link * c.sum(), phi[-1]])
    jac = np.empty((3, q.size))
    jac[0] = link * np.cumsum(c[::-1])[::-1]  # ∂x/∂q_i = Σ_{k≥i} ℓ cos φ_k
    jac[1] = -link * np.cumsum(s[::-1])[::-1]  # ∂y/∂q_i = −Σ_{k≥i} ℓ sin φ_k
    jac[2] = 1.0
    return pose, jac


def chain_dls(
    target,
    q0,
    link,
    length,
    tol=TOLERANCE,
    max_iterations=100,
    damping=1e-2,
    min_damping=1e-6,
    max_damping=1e3,
    increase=10.0,
    decrease=0.3,
    max_step=0.25,
    max_joint_step=0.5,
    angle_scale=1.0 / (2.0 * math.pi),
):
    """Damped least squares on the chain; returns (q, converged, iterations)."""
    w = np.array([1.0, 1.0, angle_scale * length])
    lam = damping * length
    q = q0.copy()
    pose, jac = chain_fk(q, link)
    used = 0
    while True:
        e = target - pose
        e[2] = _wrap(e[2])
        if math.hypot(e[0], e[1]) <= tol and abs(e[2]) <= tol:
            return q, True, used
        if used >= max_iterations:
            return q, False, used
        ew = w * e
        cost = ew @ ew
        norm = math.sqrt(cost)
        ew_step = ew * min(1.0, max_step * length / norm)
        jw = w[:, None] * jac
        jjt = jw @ jw.T
        while True:
            used += 1
            dq = jw.T @ np.linalg.solve(jjt + lam * lam * np.eye(3), ew_step)
            big = np.abs(dq).max()
            if big > max_joint_step:
                dq *= max_joint_step / big
            q_new = q + dq
            pose_new, jac_new = chain_fk(q_new, link)
            e_new = target - pose_new
            e_new[2] = _wrap(e_new[2])
            ew_new = w * e_new
            if ew_new @ ew_new < cost:
                q, pose, jac = q_new, pose_new, jac_new
                lam = max(lam * decrease, min_damping * length)
                break
            lam *= increase
            if lam > max_damping * length or used >= max_iterations:
                return q, False, used


def main():
    modes = ModeSet.paper_five()
    kin = ModalKinematics(modes, LENGTH, GRID)
    rng = np.random.default_rng(SEED)
    targets = [
        kin.end_pose(rng.uniform(-AMPLITUDE, AMPLITUDE, modes.size)) for _ in range(N_TARGETS)
    ]
    link = LENGTH / N_JOINTS
    q0 = np.zeros(N_JOINTS)

    modal_t, modal_it, chain_t, chain_it = [], [], [], []
    ok_modal = ok_chain = 0
    for t in targets:
        pose = Pose.from_array(t)
        res = solve_ik(kin, pose, tolerance=TOLERANCE)
        ok_modal += res.converged
        modal_it.append(res.iterations)
        modal_t.append(
            median_time(lambda pose=pose: solve_ik(kin, pose, tolerance=TOLERANCE), repeat=REPEATS)
        )
        _, ok, it = chain_dls(t, q0, link, LENGTH)
        ok_chain += ok
        chain_it.append(it)
        chain_t.append(median_time(lambda t=t: chain_dls(t, q0, link, LENGTH), repeat=REPEATS))

    m_med, c_med = float(np.median(modal_t)), float(np.median(chain_t))
    m_it, c_it = float(np.median(modal_it)), float(np.median(chain_it))
    print(
        f"IK to {TOLERANCE:g} m / rad from straight: {N_TARGETS} random reachable targets "
        f"(paper_five, |a_k| <= {AMPLITUDE}), n = {GRID}, L = {LENGTH} m, "
        "OPENBLAS_NUM_THREADS=1.\nTimes: median over targets of each target's median time."
    )
    print_table(
        ["solver", "median time", "iterations (median / max)", "converged", "per iteration"],
        [
            [
                "modal, 5 modes (solve_ik)",
                format_time(m_med),
                f"{m_it:g} / {max(modal_it)}",
                f"{ok_modal}/{N_TARGETS}",
                format_time(m_med / m_it),
            ],
            [
                "30-joint chain, numpy DLS",
                format_time(c_med),
                f"{c_it:g} / {max(chain_it)}",
                f"{ok_chain}/{N_TARGETS}",
                format_time(c_med / c_it),
            ],
        ],
    )
    print(f"modal / chain time: {format_ratio(m_med / c_med)}  (issue 2 target: <= 0.5x)")


if __name__ == "__main__":
    main()
