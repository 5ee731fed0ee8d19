"""Fig. 5: a triangle LSRF added to a straight backbone, deforming it away from an obstacle.

The arm is the testbed's ~4.88 m backbone with n_d = 100 PSM segments and sensors every L/10
(about ten discrete points between sensor points, as in the paper); the triangle's half-width
is 1.1 x the sensor spacing. One sensor at L/2 looks along +x at an obstacle 10 cm away and
pushes in proportion to the intrusion into a 25 cm safety distance.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from planner.backbone import Backbone
from planner.psm import PSMPlanner, ultrasonic_amplitude
from planner.response import ResponseFunction, default_half_width

LENGTH = 4.88  # m, the experiment's ~16 ft
N_SEGMENTS = 100
SAFETY_DISTANCE = 0.25  # m
OBSTACLE_RANGE = 0.10  # m, "about 10 cm or 4 in"
OBSTACLE_RADIUS = 0.03  # m, drawing only (marker centre offset)


def fig5_psm(path: Path) -> Path:
    """Draw Fig. 5 (backbone curve, response function, deformed backbone) into ``path``."""
    sensors = np.linspace(0.0, LENGTH, 11)
    k = 5  # the sensor at L/2
    rf = ResponseFunction.triangle(default_half_width(sensors))
    reference = Backbone.straight(LENGTH, N_SEGMENTS)
    planner = PSMPlanner(reference, sensors, np.ones(sensors.size), rf, n=N_SEGMENTS)
    ranges = np.full(sensors.size, np.inf)
    ranges[k] = OBSTACLE_RANGE
    amps = ultrasonic_amplitude(ranges, SAFETY_DISTANCE)
    result = planner.deform(amps)

    s = planner.reference.s
    s_k = sensors[k]
    sensor_pt = planner.reference.points[np.argmin(np.abs(s - s_k))]
    obstacle = sensor_pt + np.array([OBSTACLE_RANGE + OBSTACLE_RADIUS, 0.0])

    fig, (ax_f, ax_b) = plt.subplots(
        1, 2, figsize=(9.0, 7.0), sharey=True, gridspec_kw={"width_ratios": [1, 1.3]}
    )
    ax_f.plot(amps[k] * rf(s - s_k), s, color="tab:orange", lw=2)
    ax_f.fill_betweenx(s, 0.0, amps[k] * rf(s - s_k), color="tab:orange", alpha=0.25)
    ax_f.plot(0.0 * sensors, sensors, "k^", ms=6, label="sensor points")
    ax_f.axhspan(s_k - rf.half_width, s_k + rf.half_width, color="0.9", zorder=0)
    ax_f.set_xlabel("triangle LSRF  A·f(s − s_k)  (m)")
    ax_f.set_ylabel("arc length s (m)  /  x2 (m)")
    ax_f.set_title(f"response, half-width {rf.half_width:.3f} m")
    ax_f.legend(loc="lower right", fontsize=8)

    ref_pts, new_pts = planner.reference.points, result.points
    ax_b.plot(ref_pts[:, 0], ref_pts[:, 1], "k:", lw=1.5, label="backbone curve")
    ax_b.fill_betweenx(new_pts[:, 1], ref_pts[:, 0], new_pts[:, 0], color="tab:orange", alpha=0.25)
    ax_b.plot(new_pts[:, 0], new_pts[:, 1], "-", color="tab:blue", lw=2, label="deformed backbone")
    ax_b.plot(*sensor_pt, "k^", ms=9, label="sensor point")
    moved = new_pts[np.argmin(np.abs(s - s_k))]
    ax_b.plot(*moved, "^", ms=9, mfc="none", mec="k", label="sensor point, deformed")
    ax_b.annotate(
        "",
        xy=sensor_pt + np.array([OBSTACLE_RANGE, 0.0]),
        xytext=sensor_pt,
        arrowprops={"arrowstyle": "->", "color": "0.4"},
    )
    ax_b.plot(*obstacle, "o", color="tab:red", ms=14, label="obstacle")  # round on screen
    ax_b.plot(*new_pts[-1], "ks", ms=6, label="end point (held)")
    ax_b.set_xlim(-0.4, 0.4)
    ax_b.set_xlabel("x1 (m)  (lateral scale exaggerated)")
    ax_b.set_title(f"PSM, n_d = {N_SEGMENTS}, max stretch {result.max_stretch:.3f}")
    ax_b.legend(loc="lower left", fontsize=8)
    fig.suptitle("Fig. 5: backbone curve, response function, and deformed backbone curve")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def write_psm_figures(out_dir: Path) -> list[Path]:
    """Write the PSM figures into ``out_dir`` (created if missing); return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [fig5_psm(out_dir / "fig5_psm.png")]
