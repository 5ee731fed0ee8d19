"""Figs. 3 and 4 of the paper: full shape modification around three circular obstacles.

Each figure shows the original curve from end-point positioning alone (dotted), the curve
after FSM (solid), the sensor points (triangles), the obstacles (circles) and the end-pose
target, on equal axes. The scenarios are :func:`planner.paper_cases.fig3_case` and
:func:`planner.paper_cases.fig4_case`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np

from planner.kinematics import ModalKinematics
from planner.paper_cases import FSMCase, clearance, fig3_case, fig4_case, run_fsm_case

DENSE_N = 400
"""Grid segments used to draw the curves and measure clearance."""


def plot_fsm_case(case: FSMCase, path: Path) -> Path:
    """Run FSM on ``case`` and write the figure to ``path`` (PNG); return ``path``."""
    run = run_fsm_case(case)
    dense = ModalKinematics(case.modes, case.length, DENSE_N, np.asarray(case.sensor_s))
    fig, ax = plt.subplots(figsize=(8.5, 6.5), dpi=120)
    for o in case.obstacles:
        ax.add_patch(plt.Circle((o.x, o.y), o.radius, fill=False, color="tab:red", lw=1.5))
    ax.plot([], [], color="tab:red", lw=1.5, label="obstacles")
    for a, style, label in (
        (run.a_original, ":", "original (positioning only)"),
        (run.a_modified, "-", "modified (FSM)"),
    ):
        pts = dense.backbone(a).points
        clr = clearance(pts, case.obstacles)
        ax.plot(
            pts[:, 0], pts[:, 1], style, color="k", lw=1.6, label=f"{label}, clearance {clr:+.3f} m"
        )
        sp = dense.evaluate(a).points
        ax.plot(sp[:, 0], sp[:, 1], "^", color="tab:blue", ms=7, ls="none")
    ax.plot([], [], "^", color="tab:blue", ls="none", label="sensor points")
    t = case.target
    ax.plot([t.x], [t.y], "s", color="tab:green", ms=6, label="end-pose target")
    ax.plot(0.0, 0.0, "ko", ms=5)
    ax.set_aspect("equal")
    ax.set_xlabel("x1 (m)")
    ax.set_ylabel("x2 (m)")
    ax.set_title(
        f"{case.name}\n{run.steps} FSM cycles, end error {np.abs(run.end_error).max():.1e}"
    )
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def write_fsm_figures(out_dir: Path) -> list[Path]:
    """Write fig3_fsm.png and fig4_fsm.png into ``out_dir``; return their paths."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    return [
        plot_fsm_case(fig3_case(), out_dir / "fig3_fsm.png"),
        plot_fsm_case(fig4_case(), out_dir / "fig4_fsm.png"),
    ]
