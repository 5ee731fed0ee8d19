"""Figs. 6-7: the 30-DOF variable-geometry truss, straight, then locally deformed by PSM.

The backbone is approximated by 100 segments; one side sensor of bay 5 sees an obstacle
10 cm from the arm's surface and a triangle LSRF deforms the backbone away from it (3.4.5)-
(3.4.6); the deformed curve is fitted to the ten bays and the truss drawn from the fitted
legs by forward kinematics. Tip position and orientation are held. Legs are coloured by
stroke usage with the console's colours (:data:`console.view.geometry.USAGE_STOPS`) and a
colour bar says what they mean.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from matplotlib.cm import ScalarMappable
from matplotlib.colors import LinearSegmentedColormap, Normalize

from console.view.geometry import USAGE_STOPS
from planner.backbone import Backbone
from planner.fitting import fit_backbone
from planner.mechanism import VGTSpec
from planner.psm import PSMPlanner
from planner.response import ResponseFunction, default_half_width
from planner.sensors import SensorArray

N_SEGMENTS = 100
PUSH = 0.12  # m, the PSM push at the detecting sensor
OBSTACLE_RADIUS = 0.12  # m
GAP = 0.10  # m, obstacle to the arm's surface ("about 10 cm")


def usage_cmap() -> LinearSegmentedColormap:
    """Stroke usage 0 (mid-stroke) → 1 (at a limit): the console's green → amber → red."""
    stops = [(k / 2, tuple(v / 255 for v in c)) for k, c in enumerate(USAGE_STOPS)]
    return LinearSegmentedColormap.from_list("stroke_usage", stops)


def _draw(ax, fit, reference: Backbone, curve: Backbone, title: str) -> None:
    truss = fit.chain().segments()
    n_plates = fit.frames.shape[0]
    usage = fit.usage.reshape(-1)
    cmap = usage_cmap()
    for seg in truss[:n_plates]:
        ax.plot(seg[:, 0], seg[:, 1], color="0.2", lw=3, solid_capstyle="round")
    for seg, u in zip(truss[n_plates:], usage, strict=True):
        ax.plot(seg[:, 0], seg[:, 1], color=cmap(min(max(u, 0.0), 1.0)), lw=1.6)
    ax.plot(reference.points[:, 0], reference.points[:, 1], ":", color="0.5", lw=1,
            label="reference backbone")  # fmt: skip
    ax.plot(curve.points[:, 0], curve.points[:, 1], "-", color="tab:blue", lw=1,
            label="backbone (100 segments)")  # fmt: skip
    ax.set_aspect("equal")
    ax.set_title(title)
    ax.set_xlabel("x1 (m)")


def write_vgt_figures(out_dir: Path) -> list[Path]:
    """Write fig6_vgt_straight.png and fig7_vgt_deformed.png into ``out_dir``."""
    spec = VGTSpec.paper()
    L = spec.length
    reference = Backbone.straight(L, N_SEGMENTS)
    ir = SensorArray.testbed(L, spec.n_bays).select("ir")
    k = 10  # bay 5, side +1
    rf = ResponseFunction.triangle(default_half_width(ir.s, sides=ir.side))
    planner = PSMPlanner(reference, ir.s, ir.side, rf, n=N_SEGMENTS)
    amps = np.zeros(ir.s.size)
    amps[k] = PUSH
    result = planner.deform(amps)
    straight_fit = fit_backbone(reference, spec)
    bent_fit = fit_backbone(result.backbone, spec)
    sensor = reference.at([ir.s[k]]).points[0]
    obstacle = sensor + np.array([spec.plate_width / 2 + GAP + OBSTACLE_RADIUS, 0.0])

    paths = []
    for name, fit, curve, title in (
        ("fig6_vgt_straight.png", straight_fit, reference, "Fig. 6: original configuration"),
        ("fig7_vgt_deformed.png", bent_fit, result.backbone, "Fig. 7: resulting configuration"),
    ):
        fig, ax = plt.subplots(figsize=(5.4, 8.0))
        _draw(ax, fit, reference, curve, title)
        ax.add_patch(plt.Circle(obstacle, OBSTACLE_RADIUS, color="tab:red", alpha=0.5))
        mount = sensor + np.array([spec.plate_width / 2, 0.0])
        ax.plot(mount[0], mount[1], "k^", ms=7, label="detecting IR sensor")
        end = fit.frames[-1]
        ax.annotate(f"tip ({end[0]:+.4f}, {end[1]:.4f}) m, θ {end[2]:+.1e} rad",
                    (end[0], end[1]), xytext=(-1.2, L + 0.25), fontsize=7)  # fmt: skip
        ax.set_xlim(-1.4, 1.4)
        ax.set_ylim(-0.2, L + 0.5)
        ax.set_ylabel("x2 (m)")
        ax.legend(loc="lower left", fontsize=7)
        bar = fig.colorbar(
            ScalarMappable(Normalize(0.0, 1.0), usage_cmap()), ax=ax, fraction=0.05, pad=0.02
        )
        bar.set_label("leg stroke usage (0 mid-stroke, 1 at a limit)", fontsize=8)
        bar.ax.tick_params(labelsize=7)
        path = out_dir / name
        fig.tight_layout()
        fig.savefig(path, dpi=130)
        plt.close(fig)
        paths.append(path)
    return paths
