"""Plots of a headless run: shape snapshots over time, end-effector error, clearances."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.cm
import matplotlib.colors
import matplotlib.patches
import matplotlib.pyplot as plt
import numpy as np


def write_run_plots(summary, out_dir: Path) -> list[Path]:
    """Write shapes.png, end_error.png and clearance.png for a :class:`RunSummary`."""
    out_dir.mkdir(parents=True, exist_ok=True)
    s = summary.samples
    t = np.asarray(s["t"])
    paths = []

    paths.append(_shapes(summary, out_dir / "shapes.png"))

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


def _shapes(summary, path: Path) -> Path:
    """The backbone over time, coloured by time (colour bar), with the obstacles and walls
    where they stood at the last snapshot. Left: the plane at equal scale, framed on the
    arm and what is near it. Right: the lateral deviation x (mm) against the forward
    distance y (m), where deformations of a few cm on a 4.9 m arm can be seen."""
    s = summary.samples
    snaps = s["modified"]
    world = s.get("obstacles") or []
    shapes = world[-1][1] if world else ()
    fig, (plane, lateral) = plt.subplots(1, 2, figsize=(10, 7), width_ratios=(1, 1.6))
    cmap = plt.get_cmap("viridis")
    times = [ts for ts, _, _ in snaps] or [0.0]
    norm = matplotlib.colors.Normalize(min(times), max(max(times), min(times) + 1e-9))
    for ts, modified, reference in snaps:
        c = cmap(norm(ts))
        plane.plot(modified[:, 0], modified[:, 1], color=c, lw=1.0)
        lateral.plot(1e3 * modified[:, 0], modified[:, 1], color=c, lw=1.0)
        lateral.plot(1e3 * reference[:, 0], reference[:, 1], ":", color=c, lw=0.6)
    for shape in shapes:
        _draw_shape(plane, shape, 1.0)
        _draw_shape(lateral, shape, 1e3)
    pts = np.concatenate([m for _, m, _ in snaps]) if snaps else np.zeros((1, 2))
    reach = [float(np.abs(pts[:, 0]).max())] + [_extent(shape) for shape in shapes]
    half = min(3.0, max(0.5, 1.1 * max(reach)))  # the arm and what stands near it
    plane.set_xlim(-half, half)
    plane.set_ylim(-0.1, float(pts[:, 1].max()) + 0.3)
    plane.set_aspect("equal")
    plane.set_xlabel("x, lateral (m)")
    plane.set_ylabel("y, forward from the base (m)")
    plane.set_title("the plane, equal scale")
    span = max(20.0, 1.3e3 * float(np.abs(pts[:, 0]).max()))
    lateral.set_xlim(-span, span)
    lateral.set_ylim(plane.get_ylim())
    lateral.set_xlabel("x, lateral deviation (mm)")
    lateral.set_ylabel("y, forward (m)")
    lateral.set_title("lateral deviation (dotted: FSM reference)")
    bar = fig.colorbar(matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap), ax=lateral)
    bar.set_label("t (s)")
    title = f"{summary.scenario}: backbone over time"
    fig.suptitle(f"{title}; obstacles at t = {world[-1][0]:.1f} s" if world else title)
    return _save(fig, path)


def _extent(shape) -> float:
    """The largest |x| (m) of an obstacle's outline."""
    from planner.world import Circle, ConvexPolygon

    if isinstance(shape, Circle):
        return abs(float(shape.center[0])) + float(shape.radius)
    if isinstance(shape, ConvexPolygon):
        return float(np.abs(np.asarray(shape.vertices, dtype=float)[:, 0]).max())
    return max(abs(float(shape.a[0])), abs(float(shape.b[0])))


def _draw_shape(ax, shape, x_scale: float) -> None:
    """An obstacle (circle, convex polygon or wall) in grey; x scaled by ``x_scale``."""
    from planner.world import Circle, ConvexPolygon

    style = {"facecolor": "0.75", "edgecolor": "0.35", "lw": 0.8, "zorder": 0}
    if isinstance(shape, Circle):
        cx, cy = np.asarray(shape.center, dtype=float)
        ax.add_patch(matplotlib.patches.Ellipse((x_scale * cx, cy), 2 * x_scale * shape.radius,
                                                2 * shape.radius, **style))  # fmt: skip
        return
    if isinstance(shape, ConvexPolygon):
        v = np.asarray(shape.vertices, dtype=float)
    else:  # a wall: its segment, widened to its thickness
        a, b = np.asarray(shape.a, dtype=float), np.asarray(shape.b, dtype=float)
        d = b - a
        n = np.array([-d[1], d[0]]) / max(float(np.hypot(*d)), 1e-12)
        h = 0.5 * max(float(shape.thickness), 0.01) * n
        v = np.array([a + h, b + h, b - h, a - h])
    ax.add_patch(matplotlib.patches.Polygon(np.c_[x_scale * v[:, 0], v[:, 1]], **style))


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
