"""Plots of a sweep's results table: histograms of the minimum clearance and of the
largest end-effector error, and the success rate against each varied parameter."""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt

from console.figures.run_plots import _save
from console.headless.sweep_results import groups


def _floats(rows, key) -> list[float]:
    out = []
    for r in rows:
        try:
            v = float(r[key])
        except ValueError:
            continue
        if math.isfinite(v):
            out.append(v)
    return out


def write_sweep_plots(rows: list[dict[str, str]], varied, out_dir: Path) -> list[Path]:
    """Write clearance.png, end_error.png and success_<key>.png (one per varied key) for
    the rows of :func:`console.headless.sweep_results.read_results`; return the paths."""
    out_dir.mkdir(parents=True, exist_ok=True)
    ok = [r for r in rows if r["status"] == "ok"]
    paths = []
    for key, name, title in (
        ("min_clearance", "clearance.png", "least clearance to the realised truss per run"),
        ("max_end_error", "end_error.png", "largest end-effector error per run"),
    ):
        fig, ax = plt.subplots(figsize=(6, 3.2))
        ax.hist([1e3 * v for v in _floats(ok, key)], bins=30, color="tab:blue")
        if key == "min_clearance":
            ax.axvline(0.0, color="tab:red", lw=1)
        ax.set_xlabel(f"{key} (mm)")
        ax.set_ylabel("runs")
        ax.set_title(f"{title} ({len(ok)} runs)", fontsize=9)
        paths.append(_save(fig, out_dir / name))
    for key in varied:
        labels, rates, counts = [], [], []
        for label, group in groups(rows, key):
            done = [r for r in group if r["status"] == "ok"]
            labels.append(label)
            counts.append(len(group))
            rates.append(sum(r["success"] == "true" for r in done) / len(group) if group else 0)
        fig, ax = plt.subplots(figsize=(max(4.0, 0.9 * len(labels) + 2), 3.2))
        ax.bar(range(len(labels)), rates, color="tab:green")
        ax.set_xticks(range(len(labels)), labels, rotation=30 if len(labels) > 4 else 0,
                      fontsize=8)  # fmt: skip
        for i, n in enumerate(counts):
            ax.text(i, rates[i], f"n={n}", ha="center", va="bottom", fontsize=7)
        ax.set_ylim(0, 1.1)
        ax.set_xlabel(key)
        ax.set_ylabel("success rate")
        ax.set_title("never touched, no fault (failed runs count as failures)", fontsize=9)
        safe = key.replace(".", "_").replace(":", "_")
        paths.append(_save(fig, out_dir / f"success_{safe}.png"))
    return paths
