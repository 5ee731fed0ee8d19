"""Reference: the FSM cycle with whole-arm rows as it was before the fused step.

A verbatim copy of ``planner.fsm._fsm_step`` (and its numpy null-space solve) from before
the whole-arm cycle was fused into one pass (``planner.fsm._fsm_arm_step``): the sensor
points from the quadrature-weight kinematics, the rows and the guard from
:func:`planner.clearance.arm_rows` and :func:`planner.clearance.guard_scale`, the damped
null-space solve in row space (an (o, o) system by ``numpy.linalg.solve``). The tests
compare the fused step with it; ``benchmarks/bench_fsm.py`` times it as the baseline.
"""

from __future__ import annotations

import math

import numpy as np

import planner.clearance as clearance
from planner.clearance import ArmSamples
from planner.fsm import (
    _TWO_PI,
    FSMConfig,
    FSMState,
    FSMStep,
    _feedback,
    _null_space_coefficients,
    _pose_err,
    _positioning_step,
    _solve3_sym,
    _zeros,
)
from planner.kinematics import ModalKinematics

#: The row and guard functions the reference calls (a test may swap in a denser one).
ROWS_AND_GUARD = {"arm_rows": clearance.arm_rows, "guard_scale": clearance.guard_scale}


def reference_fsm_step(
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
    a_rest, offset, a, rest_pose = state[:4]
    n = a.shape[0]
    xd = x_des.tolist()
    ks = None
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
        if not offset.any():
            ks = ks_r  # a == a_rest exactly
    if ks is None:
        ks = kin._evaluate(a)
    je = ks.end_jacobian  # (3, N), J_e of (3.3.3)
    px, py, pt = ks.end_pose.tolist()
    end_error = np.array(
        (xd[0] - px, xd[1] - py, (xd[2] - pt + math.pi) % _TWO_PI - math.pi)
    )  # x_d − x(a), angle wrapped
    dx0, dx1, dx2 = _feedback(  # δx: curve against its rest shape
        (rp[0] - px, rp[1] - py, (rp[2] - pt + math.pi) % _TWO_PI - math.pi), cfg
    )

    d_safe = cfg.safe_distance
    dl = distances.tolist()
    new_held = state.held
    if cfg.hold_release < 1.0:  # held intrusions: max(d_s − d_k, (1 − h) held_k, 0)
        keep = 1.0 - cfg.hold_release
        prev = state.held.tolist() if state.held is not None else [0.0] * len(dl)
        intr = [max(d_safe - di, keep * hi, 0.0) for di, hi in zip(dl, prev, strict=True)]
        act = [i for i, e in enumerate(intr) if e > 0.0]
        new_held = np.array(intr)
    else:
        act = [i for i, di in enumerate(dl) if di < d_safe]
        intr = None
    jo = ks.point_jacobians  # (K, 2, N), J_o of (3.3.4)
    normals = ks.normals
    o = len(act)
    rows = None
    o_dot = []
    if o:
        if o < len(dl):
            jo_a, nrm = jo[act], normals[act]
        else:
            jo_a, nrm = jo, normals
        if cfg.axis_only:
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
    found = None
    if points is not None and points.shape[0]:
        if arm is None:
            arm = ArmSamples.of(kin)
        found = ROWS_AND_GUARD["arm_rows"](arm, a, points, cfg)  # whole-arm rows
        n_arm = found.rows.shape[0]
        if n_arm:
            rows = found.rows if rows is None else np.concatenate((rows, found.rows))
            o_dot = [*o_dot, *found.o_dot]
            o += n_arm
    else:
        n_arm = 0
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
    gm = gram[:3].ravel().tolist() if n_arm else gram.ravel().tolist()
    m00, m01, m02 = gm[0:3]
    m11, m12 = gm[nr + 1 : nr + 3]
    m22 = gm[2 * nr + 2]
    c00 = m11 * m22 - m12 * m12
    c01 = m02 * m12 - m01 * m22
    c02 = m01 * m12 - m02 * m11
    det = m00 * c00 + m01 * c01 + m02 * c02
    singular = det <= cfg.singular_tol * ((m00 + m11 + m22) / 3.0) ** 3
    ksp = cfg.spring
    q0, q1, q2 = gm[nr - 1], gm[2 * nr - 1], gm[3 * nr - 1]  # J_e d, for the spring P d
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
    gram_rows = []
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
    if o:
        inv = (i00, i01, i02, i11, i12, i22)
        if n_arm:
            coef_z, gram_rows, zz = _reference_null_space_np(
                gram, o, inv, (dx0, dx1, dx2), o_dot, mu2
            )
        else:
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
    guard = 1.0
    if found is not None:  # clearance guard: scale the null-space motion (planner.clearance)
        fixed = np.dot(coef_u, h_mat[:-1])  # J_e^+ δx, never scaled
        if rest_step is not None:
            fixed = fixed + rest_step
        free = new_offset - offset - np.dot(coef_u, h_mat[:-1])
        guard_fn = ROWS_AND_GUARD["guard_scale"]
        guard = guard_fn(arm, found, points, a, fixed, free, d_safe)
        if guard < 1.0:
            new_offset = new_offset - (1.0 - guard) * free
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


def _reference_null_space_np(g, o, inv, dx, o_dot, mu2):
    """:func:`_null_space_coefficients` in numpy on the Gram array g (4 + o, 4 + o), for
    the many rows of the whole arm."""
    i00, i01, i02, i11, i12, i22 = inv
    m_inv = np.array(((i00, i01, i02), (i01, i11, i12), (i02, i12, i22)))
    c = g[3 : 3 + o, :3]  # C = J_o J_eᵀ (o, 3)
    w = c @ m_inv  # W = C M⁻¹ (o, 3)
    s_mat = g[3 : 3 + o, 3 : 3 + o] - w @ c.T  # S = R − W Cᵀ
    r = np.asarray(o_dot) - w @ np.asarray(dx)  # (3.3.6) Ȯ − J_o J_e^+ δx
    y = np.linalg.solve(s_mat + mu2 * np.eye(o), r)
    coef = [*(-(w.T @ y)).tolist(), *y.tolist()]
    return coef, s_mat.tolist(), float(y @ s_mat @ y)
