"""Plots of a headless run: shape snapshots over time, end-effector error, clearances."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np


def write_run_plots(summary, out_dir: Path) -> list[Path]:
    """Write shapes.png, end_error.png and clearance.png for a :class:`RunSummary`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    s = summary.samples
    t = np.asarray(s["t"])
    paths = []

    fig, ax = plt.subplots(figsize=(5, 8))
    snaps = s["modified"]
    cmap = plt.get_cmap("viridis")
    for i, (ts, modified, reference) in enumerate(snaps):
        c = cmap(i / max(len(snaps) - 1, 1))
        ax.plot(modified[:, 0], modified[:, 1], color=c, lw=1, label=f"t = {ts:.0f} s")
        ax.plot(reference[:, 0], reference[:, 1], ":", color=c, lw=0.6)
    ax.set_aspect("equal")
    ax.set_title(f"{summary.scenario}: backbone over time (dotted: FSM reference)")
    if len(snaps) <= 12:
        ax.legend(fontsize=6)
    paths.append(_save(fig, out_dir / "shapes.png"))

    end = np.asarray(s["end"]).reshape(-1, 3)
    target = np.asarray(s["target"]).reshape(-1, 3)
    fig, ax = plt.subplots(figsize=(7, 3))
    ax.plot(t, 1e3 * np.hypot(end[:, 0] - target[:, 0], end[:, 1] - target[:, 1]))
    ax.set_xlabel("t (s)")
    ax.set_ylabel("|end − target| (mm)")
    ax.set_title("end-effector position error (true legs)")
    paths.append(_save(fig, out_dir / "end_error.png"))

    fig, ax = plt.subplots(figsize=(7, 3))
    for oid in summary.min_clearance:
        ax.plot(t, [1e3 * row.get(oid, np.nan) for row in s["clearance"]], label=oid)
    ax.axhline(0.0, color="k", lw=0.5)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("clearance (mm)")
    ax.legend(fontsize=7)
    ax.set_title("obstacle clearance of the realised truss")
    paths.append(_save(fig, out_dir / "clearance.png"))
    return paths


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
