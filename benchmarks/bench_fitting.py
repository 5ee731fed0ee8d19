"""Fitting a backbone to the 30-DOF VGT arm: planner vs a per-bay loop and least squares.

Run: ``python benchmarks/bench_fitting.py`` (single-threaded BLAS, set below).

Workload: the paper's testbed spec (``VGTSpec.paper()``: 10 bays, L = 4.88 m), a gentle
five-mode Fourier backbone on 200 segments (every leg inside its stroke) and a strongly
curved one (most legs clamped). One fit = frames at the 11 stations → 30 legs → clamp →
forward kinematics of the commands chained → realised frames and end pose. The reports
(stroke usage, clamp mask, bay quality, station errors) are derived lazily by
``FitResult``; the "fit + reports" column times the fit plus reading all of them. A fit
whose realised frames are never read (the fast loop sends only the commands) chains the
bays only when asked: the "commands only" column times that.

Baselines, measured in the same run:

- *loop*: the same algorithm written bay by bay with Python scalars (``math``), the
  obvious implementation without vectorisation (legs and realised frames, no reports);
- *lstsq*: ``scipy.optimize.least_squares`` on the 30 legs (bounded by the command
  range) minimising the station frame errors of the chained forward kinematics, started
  from the nominal legs — the numerical fit one would write without the closed-form IK.

Each baseline is checked against ``fit_backbone`` before it is timed. Target: the fit
≤ 50 µs median. ratio = baseline time / planner time (> 1: planner is faster).
"""

import os
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import math

import numpy as np
from _timing import format_ratio, format_time, median_time, print_table
from scipy.optimize import least_squares

from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.mechanism import VGTSpec, bay_forward, chain_forward, compose_frames
from planner.modes import ModalShape, ModeSet

TARGET_US = 50.0


def loop_fit(backbone, spec):
    """The fit bay by bay with Python scalars; returns (legs (n, 3), frames (n+1, 3))."""
    w = spec.plate_width
    lo, hi = spec.command_min.tolist(), spec.command_max.tolist()
    frames_t = backbone.at(spec.stations)
    pts, ths = frames_t.points.tolist(), frames_t.theta.tolist()
    legs, frames = [], [(pts[0][0], pts[0][1], ths[0])]
    x, y, th = frames[0]
    for i in range(spec.n_bays):
        (x0, y0), (x1, y1), t0, t1 = pts[i], pts[i + 1], ths[i], ths[i + 1]
        # nodes of both plates: p ∓ (w/2) n(θ), n = (cos θ, −sin θ)
        c0, s0, c1, s1 = math.cos(t0), math.sin(t0), math.cos(t1), math.sin(t1)
        bl, br = (x0 - 0.5 * w * c0, y0 + 0.5 * w * s0), (x0 + 0.5 * w * c0, y0 - 0.5 * w * s0)
        tl, tr = (x1 - 0.5 * w * c1, y1 + 0.5 * w * s1), (x1 + 0.5 * w * c1, y1 - 0.5 * w * s1)
        ideal = (
            math.dist(tl, bl),
            math.dist(tr, br),
            math.dist(tr, bl),
        )
        l1, l2, l3 = (min(max(v, a), b) for v, a, b in zip(ideal, lo, hi, strict=True))
        legs.append((l1, l2, l3))
        # forward kinematics in the base plate's axes (base-left at the origin)
        a1 = (l3 * l3 - l2 * l2 + w * w) / (2.0 * w)
        h1 = math.sqrt(max(l3 * l3 - a1 * a1, 0.0))
        d2 = a1 * a1 + h1 * h1
        a2 = (l1 * l1 - w * w + d2) / (2.0 * d2)
        h2 = math.sqrt(max(l1 * l1 / d2 - a2 * a2, 0.0))
        tlx, tly = a1 * a2 - h1 * h2, a1 * h2 + h1 * a2
        vx, vy = a1 - tlx, h1 - tly
        dx, dy, dth = 0.5 * (a1 + tlx) - 0.5 * w, 0.5 * (h1 + tly), math.atan2(-vy, vx)
        c, s = math.cos(th), math.sin(th)
        x, y, th = x + c * dx + s * dy, y - s * dx + c * dy, th + dth
        frames.append((x, y, th))
    return np.array(legs), np.array(frames)


def lstsq_fit(backbone, spec):
    """Legs by bounded least squares on the station frame errors; returns (legs, frames)."""
    frames_t = backbone.at(spec.stations)
    target = np.column_stack([frames_t.points, frames_t.theta])
    base = target[0]

    def residual(x):
        rel = bay_forward(x.reshape(-1, 3), spec).relative
        return (compose_frames(rel, base)[1:] - target[1:]).ravel()

    x0 = np.tile(spec.nominal_legs, spec.n_bays)
    sol = least_squares(
        residual,
        x0,
        bounds=(np.tile(spec.command_min, spec.n_bays), np.tile(spec.command_max, spec.n_bays)),
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    legs = sol.x.reshape(-1, 3)
    return legs, chain_forward(legs, spec, base=base).frames


def reports(fit):
    """Read every lazily derived report of a fit."""
    return (
        fit.clamped,
        fit.usage,
        fit.demand,
        fit.singular,
        fit.realisable,
        fit.position_error,
        fit.angle_error,
    )


def main():
    spec = VGTSpec.paper()
    modes = ModeSet.fourier(5)
    cases = {
        "gentle (no clamp)": np.array([0.12, 0.1, -0.08, 0.05, 0.03]),
        "strong (clamped)": np.array([2.0, 1.5, -1.0, 0.8, 0.5]),
    }
    rows = []
    for name, a in cases.items():
        bb = Backbone.from_modes(ModalShape(modes, a), spec.length, 200)
        fit = fit_backbone(bb, spec)
        legs_loop, frames_loop = loop_fit(bb, spec)
        np.testing.assert_allclose(legs_loop, fit.legs, atol=1e-12)
        np.testing.assert_allclose(frames_loop, fit.frames, atol=1e-12)
        if not fit.any_clamped:  # least squares reaches the exact fit only inside strokes
            _, frames_ls = lstsq_fit(bb, spec)
            np.testing.assert_allclose(frames_ls, fit.frames, atol=1e-8)
        t_fit = median_time(lambda bb=bb: fit_backbone(bb, spec).frames)
        t_cmd = median_time(lambda bb=bb: fit_backbone(bb, spec).legs)
        t_rep = median_time(lambda bb=bb: reports(fit_backbone(bb, spec)))
        t_chain = median_time(lambda fit=fit: chain_forward(fit.legs, spec))
        t_loop = median_time(lambda bb=bb: loop_fit(bb, spec))
        row = [
            name,
            f"{int(fit.clamped.sum())}/30",
            format_time(t_fit),
            format_time(t_cmd),
            format_time(t_rep),
            format_time(t_chain),
            format_time(t_loop),
            format_ratio(t_loop / t_fit),
        ]
        if not fit.any_clamped:
            t_ls = median_time(lambda bb=bb: lstsq_fit(bb, spec), repeat=7)
            row += [format_time(t_ls), format_ratio(t_ls / t_fit)]
        else:
            row += ["-", "-"]
        rows.append(row)
        status = "OK" if t_fit * 1e6 <= TARGET_US else "ABOVE TARGET"
        print(
            f"{name}: fit {t_fit * 1e6:.1f} µs median, with reports {t_rep * 1e6:.1f} µs "
            f"(target ≤ {TARGET_US:g} µs): {status}"
        )
    print()
    print_table(
        [
            "backbone",
            "clamped",
            "fit",
            "commands only",
            "fit + reports",
            "chain FK",
            "loop",
            "loop ratio",
            "lstsq",
            "lstsq ratio",
        ],
        rows,
        title="Fit of 10 bays (curve → 30 legs → realised shape), median per call",
    )


if __name__ == "__main__":
    main()
