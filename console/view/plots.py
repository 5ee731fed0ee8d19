"""The panel's live plots: controller time on x, a legend that shows the newest values.

Four plots, each a uPlot chart over the last ``window`` snapshots the panel was given:

* end-effector error: |e_xy| (mm) and |e_θ| (mrad) of ``end_target − end_pose``;
* clearance per obstacle (cm), one series per obstacle id, and the safety distance;
* stroke usage per bay: the largest usage of the bay's three legs (0 mid-stroke, 1 at a
  limit), one series per bay of the snapshot's ``stroke_usage`` (whatever the arm has);
* loop lateness: the p99 lateness (ms) of each loop in ``snap.timing``.

The x axis is the snapshot's controller time ``t`` in seconds (uPlot's default time scale
would read it as a 1970 date). uPlot's own legend shows values only under the mouse (and
"--" otherwise), so it is turned off and each plot has an HTML legend underneath with the
newest value of every series. A series set that changes (an obstacle added or removed,
another arm) replaces the chart's series and data in one atomic update.

:class:`LivePlots` is safe to call from several threads: one lock covers the history and
the handles.
"""

from __future__ import annotations

import html
import math
import threading
from collections import deque
from collections.abc import Callable, Sequence
from contextlib import nullcontext
from typing import Any

import numpy as np

from console.runtime.snapshot import Snapshot

#: Series colours (categorical; one per obstacle, bay or loop, cycling).
PALETTE = (
    "#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd",
    "#8c564b", "#e377c2", "#17becf", "#bcbd22", "#7f7f7f",
)  # fmt: skip
LOOPS = ("servo", "fast", "slow")


def legend_html(entries: Sequence[tuple[str, str, str]]) -> str:
    """An inline legend: (label, CSS colour, value text) per series, labels escaped."""
    items = []
    for label, color, value in entries:
        items.append(
            '<span class="snakebed-legend-item" style="white-space:nowrap;margin-right:10px">'
            f'<span style="display:inline-block;width:10px;height:10px;background:{color};'
            f'margin-right:4px;vertical-align:middle"></span>{html.escape(label)} '
            f"<b>{html.escape(value)}</b></span>"
        )
    return f'<div style="font-size:12px;line-height:1.6">{"".join(items)}</div>'


def _fmt(value: float, unit: str, digits: int = 1) -> str:
    return f"{value:.{digits}f} {unit}" if math.isfinite(value) else "—"


class _Plot:
    """One chart, its HTML legend and the history of its series."""

    def __init__(self, gui, title: str, y_label: str, window: int, atomic, *, y_range=None) -> None:
        self.gui, self.title, self.y_label, self.window = gui, title, y_label, window
        self.atomic = atomic
        self.y_range = y_range
        self.keys: tuple[str, ...] = ()
        self.hist: dict[str, deque[float]] = {}
        self.labels: dict[str, str] = {}
        self.colors: dict[str, str] = {}
        self.chart = gui.add_uplot(
            (np.zeros(1), np.zeros(1)), ({"label": "t (s)"}, {"label": ""}),
            **self._options(),
        )  # fmt: skip
        self.legend = gui.add_html(legend_html([]))

    def _options(self) -> dict:
        scales: dict[str, Any] = {"x": {"time": False}}
        if self.y_range is not None:
            scales["y"] = {"range": list(self.y_range), "auto": False}
        return {
            "title": self.title,
            "scales": scales,
            "axes": ({"label": "controller time t (s)"}, {"label": self.y_label}),
            "legend": {"show": False},
            "aspect": 2.0,
        }

    def set_series(self, keys: Sequence[str], labels: dict[str, str], n_t: int) -> None:
        """Make the series ``keys`` (in order); new ones start as NaN over the window."""
        keys = tuple(keys)
        if keys == self.keys:
            return
        self.hist = {
            k: self.hist.get(k) or deque([math.nan] * n_t, maxlen=self.window) for k in keys
        }
        self.keys = keys
        self.labels = {k: labels.get(k, k) for k in keys}
        self.colors = {k: PALETTE[i % len(PALETTE)] for i, k in enumerate(keys)}

    def push(self, values: dict[str, float]) -> None:
        for k in self.keys:
            self.hist[k].append(float(values.get(k, math.nan)))

    def draw(self, t: np.ndarray, fmt: Callable[[str, float], str]) -> None:
        series = (
            {"label": "t (s)"},
            *({"label": self.labels[k], "stroke": self.colors[k], "width": 2} for k in self.keys),
        )
        data = (t, *(np.asarray(self.hist[k], dtype=float) for k in self.keys))
        if not self.keys:
            series, data = (*series, {"label": ""}), (t, np.full(t.shape, np.nan))
        with self.atomic():
            if tuple(self.chart.series) != series:
                self.chart.series = series
            self.chart.data = data
            self.legend.content = legend_html(
                [(self.labels[k], self.colors[k], fmt(k, self.hist[k][-1])) for k in self.keys]
            )


class LivePlots:
    """The plots of one panel (built on ``gui`` inside the caller's folder).

    Parameters
    ----------
    gui : viser GuiApi
        ``client.gui``.
    window : int
        Samples kept per series (> 1).
    atomic : callable, optional
        ``client.atomic``: a series change and its data reach the browser together.
    """

    def __init__(self, gui, window: int = 300, atomic: Callable[[], Any] | None = None):
        if window < 2:
            raise ValueError(f"Expected `window` >= 2, got {window}")
        self.window = int(window)
        self._lock = threading.Lock()
        self._t: deque[float] = deque(maxlen=self.window)
        at = atomic if atomic is not None else nullcontext
        self.error = _Plot(gui, "End-effector error", "mm, mrad", self.window, at)
        self.clearance = _Plot(gui, "Clearance per obstacle", "cm", self.window, at)
        self.usage = _Plot(
            gui, "Stroke usage per bay", "usage (1 = limit)", self.window, at,
            y_range=(0.0, 1.05),
        )  # fmt: skip
        self.lateness = _Plot(gui, "Loop lateness (p99)", "ms", self.window, at)
        self._rates: dict[str, float] = {}
        self.error.set_series(("e_xy", "e_th"), {"e_xy": "|e xy|", "e_th": "|e θ|"}, 0)
        self.lateness.set_series(LOOPS, {k: k for k in LOOPS}, 0)

    def update(self, snap: Snapshot, *, draw: bool = True) -> None:
        """Append the values of ``snap``; redraw the charts when ``draw`` (thread-safe)."""
        err = float(np.hypot(snap.end_error[0], snap.end_error[1]))
        clear = {o.id: 100.0 * float(o.clearance) for o in snap.obstacles}
        clear = {k: (v if math.isfinite(v) else math.nan) for k, v in clear.items()}
        d_safe = snap.settings.get("safety_distance")
        usage = np.asarray(snap.stroke_usage, dtype=float).reshape(-1, 3)
        bays = {f"bay {b}": float(np.max(usage[b])) for b in range(usage.shape[0])}
        late = {lt.name: 1000.0 * lt.lateness_p99 for lt in snap.timing}
        with self._lock:
            n_t = len(self._t)
            keys = tuple(clear) + (("safety",) if d_safe is not None else ())
            self.clearance.set_series(keys, {"safety": "safety distance"}, n_t)
            self.usage.set_series(tuple(bays), {}, n_t)
            self._t.append(float(snap.t))
            self.error.push({"e_xy": 1000.0 * err, "e_th": 1000.0 * abs(float(snap.end_error[2]))})
            if d_safe is not None:
                clear["safety"] = 100.0 * float(d_safe)
            self.clearance.push(clear)
            self.usage.push(bays)
            self.lateness.push(late)
            self._rates = {lt.name: lt.rate_hz for lt in snap.timing}
            if draw and len(self._t) > 1:
                self._draw()

    def _draw(self) -> None:
        t = np.asarray(self._t, dtype=float)
        units = {"e_xy": "mm", "e_th": "mrad"}
        self.error.draw(t, lambda k, v: _fmt(v, units[k], 2))
        self.clearance.draw(t, lambda k, v: _fmt(v, "cm"))
        self.usage.draw(t, lambda k, v: _fmt(v, "", 2).strip())
        rates = self._rates
        self.lateness.draw(t, lambda k, v: f"{_fmt(v, 'ms', 3)} ({rates.get(k, math.nan):.0f} Hz)")
