"""Benchmark: one full-shape-modification cycle vs a Maciejewski–Klein step on a 30-joint chain.

Modal FSM (planner.fsm): ModeSet.paper_five(), L = 4.88 m, n = 100 grid segments, three
sensor points at L/4, L/2, 3L/4, all three active (readings inside the safety distance),
steady state (rest shape positioned, non-zero avoidance offset). One cycle = kinematics of
the end point and the three points, end-pose feedback, damped null-space term, pseudo-spring.
Issue 2's targets: ≤ 30 µs median, and ≥ 3x faster than the baseline.

Baseline (same run): the planar chain of 30 revolute joints and 30 links of length L/30,
link k along (sin φ_k, cos φ_k), φ_k = q_1 + … + q_k, obstacle points at the joints nearest
L/4, L/2, 3L/4. The step is what a user would write in numpy: positions by cumulative sums,
geometric Jacobians of the end (3 x 30) and of the three points (2 x 30 each), J_e⁺ by
np.linalg.pinv, P = I − J_e⁺ J_e, the null-space term by np.linalg.pinv of J_o P (6 x 30,
the paper's 2 x 3 stacking), q ← q + J_e⁺ δx + [J_o P]⁺ (Ȯ − J_o J_e⁺ δx).

Whole-arm row (issue 14): the controller's FSM (``ModeSet.fourier(9, 1)``, L = 4.88 m, the
ten side sonars as sensor points, backbone metric) on a straight arm with 50 mapped
obstacle points 0.2 m beside it, so that 50 backbone samples get a row (the cap); one
cycle adds the samples' kinematics, the nearest-point search, the 50 rows and the
clearance guard (its exact check). Baselines in the same run: the previous whole-arm
step (``tests/_fsm_reference.py``: quadrature-weight kinematics, the rows and guard of
``planner.clearance``, an o x o ``numpy.linalg.solve``) on the same input, and the
sensor-point step (the same kinematics and settings, three sonars reading, no mapped
points). Target: ≤ 100 µs median.

Run: ``python benchmarks/bench_fsm.py`` (single-threaded BLAS: OPENBLAS_NUM_THREADS=1).
"""

import dataclasses
import math
import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests"))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table

from planner.clearance import ArmSamples
from planner.fsm import FSMConfig, FSMState, _fsm_step, fsm_step
from planner.kinematics import ModalKinematics
from planner.modes import ModeSet
from planner.paper_cases import fig3_case, local_ik

LENGTH = 4.88  # m
GRID = 100
N_JOINTS = 30
REPEAT = 31


def chain_mk_step(q, x_des, distances, sides, idx, link, cfg):
    """One Maciejewski–Klein step on the revolute chain (straightforward numpy)."""
    phi = np.cumsum(q)
    u = np.stack([np.sin(phi), np.cos(phi)], axis=-1) * link
    pts = np.vstack([np.zeros(2), np.cumsum(u, axis=0)])  # joints 0..30, (31, 2)
    x = np.array([pts[-1, 0], pts[-1, 1], phi[-1]])

    def point_jac(m):
        d = pts[m] - pts[:m]  # from each joint before the point
        j = np.zeros((2, q.size))
        j[0, :m] = d[:, 1]
        j[1, :m] = -d[:, 0]
        return j

    je = np.vstack([point_jac(N_JOINTS), np.ones((1, q.size))])
    jo = np.vstack([point_jac(m) for m in idx])  # (6, 30)
    ph = phi[np.asarray(idx) - 1]
    normals = np.stack([np.cos(ph), -np.sin(ph)], axis=-1)
    speed = cfg.push_gain * np.maximum(cfg.safe_distance - distances, 0.0)
    o_dot = ((-sides * speed)[:, None] * normals).ravel()
    dx = x_des - x
    dx[2] = (dx[2] + math.pi) % (2 * math.pi) - math.pi
    jp = np.linalg.pinv(je)
    p = np.eye(q.size) - jp @ je
    z = np.linalg.pinv(jo @ p) @ (o_dot - jo @ jp @ dx)
    return q + jp @ dx + z


def main():
    case = fig3_case(LENGTH)
    modes = ModeSet.paper_five()
    kin = ModalKinematics(modes, LENGTH, GRID, list(case.sensor_s))
    cfg = FSMConfig().scaled(LENGTH)
    sides = np.array([1.0, 1.0, -1.0])
    d = np.array([0.2, 0.1, 0.05]) * cfg.safe_distance  # all three active
    a_ik = local_ik(kin, case.target, modes.zeros())
    xd = case.target.as_array()
    state = FSMState.at_rest(a_ik)
    for _ in range(5):  # a steady-state cycle: rest pose cached, offset non-zero
        state = _fsm_step(kin, state, xd, d, sides, cfg).state
    step = _fsm_step(kin, state, xd, d, sides, cfg)
    assert state.rest_pose is not None and step.active.all() and np.any(state.offset)

    t_kin = median_time(lambda: kin._evaluate(state.a), repeat=REPEAT)
    t_fsm = median_time(lambda: _fsm_step(kin, state, xd, d, sides, cfg), repeat=REPEAT)
    t_pub = median_time(lambda: fsm_step(kin, state, case.target, d, sides, cfg), repeat=REPEAT)

    link = LENGTH / N_JOINTS
    idx = [round(N_JOINTS * f) for f in (0.25, 0.5, 0.75)]  # joints nearest L/4, L/2, 3L/4
    q = np.full(N_JOINTS, 0.02)
    q_next = chain_mk_step(q, xd, d, sides, idx, link, cfg)
    assert np.all(np.isfinite(q_next))
    t_chain = median_time(lambda: chain_mk_step(q, xd, d, sides, idx, link, cfg), repeat=REPEAT)

    t_arm, t_ref, t_sensor, n_rows = whole_arm_times()
    arm_label = f"whole-arm FSM step ({n_rows} obstacle constraints)"

    rows = [
        ["modal kinematics alone (end + 3 points)", format_time(t_kin), ""],
        ["FSM cycle, unchecked (_fsm_step)", format_time(t_fsm), format_ratio(t_chain / t_fsm)],
        ["FSM cycle, public (fsm_step, checks)", format_time(t_pub), format_ratio(t_chain / t_pub)],
        ["30-joint chain MK step (pinv)", format_time(t_chain), "1x"],
    ]
    print_table(
        ["step (paper_five, 3 active points, n = 100)", "median", "speed-up vs chain"],
        rows,
        title="FSM cycle benchmark (OPENBLAS_NUM_THREADS=1)",
    )
    print(
        f"FSM cycle / kinematics alone: {t_fsm / t_kin:.2f} (load-independent view of the "
        f"algebra's cost: {format_time(t_fsm - t_kin)} on top of the kinematics)"
    )
    print_table(
        ["step (fourier(9, 1), L = 4.88 m, 10 sonars)", "median", "vs sensor-point step",
         "speed-up vs previous"],
        [
            ["sensor-point FSM step (3 active sonars)", format_time(t_sensor), "1x", ""],
            [f"previous {arm_label}", format_time(t_ref), format_ratio(t_ref / t_sensor), "1x"],
            [arm_label, format_time(t_arm), format_ratio(t_arm / t_sensor),
             format_ratio(t_ref / t_arm)],
        ],
        title="Whole-arm FSM step (issue 14)",
    )  # fmt: skip
    print(f"target whole-arm step ≤ 100 µs: {'met' if t_arm <= 100e-6 else 'NOT met'} "
          f"({format_time(t_arm)}; {t_ref / t_arm:.2f}x the previous step)")  # fmt: skip
    ok_abs = t_fsm <= 30e-6
    ok_rel = t_chain / t_fsm >= 3.0
    print(f"target ≤ 30 µs: {'met' if ok_abs else 'NOT met'} ({format_time(t_fsm)})")
    print(f"target ≥ 3x vs chain: {'met' if ok_rel else 'NOT met'} ({t_chain / t_fsm:.2f}x)")


def whole_arm_times():
    """(whole-arm step, previous whole-arm step, sensor-point step, rows): medians (s) of
    the unchecked steps."""
    from _fsm_reference import reference_fsm_step

    from console.runtime.controller_config import ControllerConfig
    from planner.sensors import SensorArray

    us = SensorArray.testbed(LENGTH).select("us")
    side = [i for i, sp in enumerate(us.specs) if sp.side != "front"]
    kin = ModalKinematics(ModeSet.fourier(9, 1), LENGTH, GRID, us.s[side])
    sides = us.side[side]
    cfg = next(f.default for f in dataclasses.fields(ControllerConfig) if f.name == "fsm")
    # the testbed's FSM at the safety distance this scene was built for (0.30 m, the default
    # before 0.10 m): three sonars and all 50 map points inside it
    cfg = dataclasses.replace(cfg, safe_distance=0.30)
    arm = ArmSamples.of(kin)
    a = np.zeros(kin.size)
    xd = kin.end_pose(a)
    d = np.full(len(side), np.inf)
    d[[2, 4, 7]] = [0.2, 0.25, 0.22]  # three sonars read inside the safety distance
    pts = np.stack([np.full(50, 0.2), np.linspace(1.0, 4.5, 50)], axis=-1)  # (50, 2) m
    state = FSMState.at_rest(a)
    for _ in range(5):  # steady: rest pose cached, offset non-zero
        state = _fsm_step(kin, state, xd, d, sides, cfg, pts, arm).state
    step = _fsm_step(kin, state, xd, d, sides, cfg, pts, arm)
    ref = reference_fsm_step(kin, state, xd, d, sides, cfg, pts, arm)
    assert step.arm_rows == ref.arm_rows == 50, step.arm_rows
    assert np.allclose(step.delta_a, ref.delta_a, rtol=0, atol=1e-9 * np.abs(ref.delta_a).max())
    t_arm = median_time(lambda: _fsm_step(kin, state, xd, d, sides, cfg, pts, arm), repeat=REPEAT)
    t_ref = median_time(
        lambda: reference_fsm_step(kin, state, xd, d, sides, cfg, pts, arm), repeat=REPEAT
    )
    t_sensor = median_time(lambda: _fsm_step(kin, state, xd, d, sides, cfg), repeat=REPEAT)
    return t_arm, t_ref, t_sensor, step.arm_rows


if __name__ == "__main__":
    main()
