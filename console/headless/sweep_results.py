"""Results of a sweep: one CSV row per run, appended (and flushed to disk) as each run
finishes, so an interrupted sweep loses no finished run and resumes where it stopped; a
summary table grouped by every varied parameter.

Columns (SI units): ``run``, ``repeat``, ``seed``, ``status`` (``ok``/``failed``),
``error``, one column per varied key (``planner.fsm_modes``, ...), ``success`` (ok, never
touched and no fault), ``never_touched`` (every obstacle's minimum clearance to the
realised truss > 0), ``min_clearance`` (the least of them, m), ``clearance:<id>`` per
obstacle (m), ``max_end_error`` and ``max_end_displacement`` (m), ``max_stroke_usage``
(0 mid-stroke, 1 a limit), ``faults`` (count) and ``fault_names``, ``escalations``,
``psm_active_fraction``, ``psm_max_push`` (m), ``fsm_active_fraction``, ``final_mode``,
``fast_cycles``, ``wall_time`` (s) and ``speed`` (simulated / wall seconds). Floats are
written with full precision (``repr``), so equal runs give equal text.
"""

from __future__ import annotations

import csv
import io
import math
import os
import statistics
from collections.abc import Iterable
from pathlib import Path
from typing import Any

HEAD = ("run", "repeat", "seed", "status", "error")
MEASURES = (
    "success", "never_touched", "min_clearance", "max_end_error", "max_end_displacement",
    "max_stroke_usage", "faults", "fault_names", "escalations", "psm_active_fraction",
    "psm_max_push", "fsm_active_fraction", "final_mode", "fast_cycles",
)  # fmt: skip
#: Columns that depend on the machine, not on the run: left out when tables are compared.
TIMING = ("wall_time", "speed")


def columns(varied: Iterable[str], obstacle_ids: Iterable[str]) -> list[str]:
    """The header of a sweep's table."""
    clear = [f"clearance:{oid}" for oid in obstacle_ids]
    return [*HEAD, *varied, *MEASURES[:3], *clear, *MEASURES[3:], *TIMING]


def cell(v: Any) -> str:
    """The CSV text of a value: full-precision floats, ``true``/``false``, '' for None."""
    if v is None:
        return ""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return repr(v)
    return str(v)


def summary_row(summary) -> dict[str, Any]:
    """The measured columns of a finished run (a :class:`RunSummary`)."""
    clear = summary.min_clearance
    touched = any(c <= 0.0 for c in clear.values())
    return {
        "never_touched": not touched,
        "success": not touched and not summary.faults,
        "min_clearance": min(clear.values(), default=math.inf),
        **{f"clearance:{oid}": c for oid, c in clear.items()},
        "max_end_error": summary.max_end_error,
        "max_end_displacement": summary.max_end_displacement,
        "max_stroke_usage": summary.max_stroke_usage,
        "faults": len(summary.faults),
        "fault_names": "; ".join(summary.faults),
        "escalations": summary.escalations,
        "psm_active_fraction": summary.psm_active_fraction,
        "psm_max_push": summary.psm_max_push,
        "fsm_active_fraction": summary.fsm_active_fraction,
        "final_mode": summary.mode,
        "fast_cycles": summary.fast_cycles,
        "wall_time": summary.wall_time,
        "speed": summary.speed,
    }


class ResultsFile:
    """The CSV table of a sweep, opened for appending.

    An existing file with the same header is kept: its complete rows are the finished runs
    (``done``); a last line cut by an interruption is dropped. A file with another header
    belongs to another sweep and is refused (ValueError).
    """

    def __init__(self, path: Path, header: list[str]):
        self.path, self.header = Path(path), header
        self.done: dict[int, dict[str, str]] = {}
        if self.path.exists() and self.path.stat().st_size > 0:
            self._load()
        else:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.path.write_text(_line(header), encoding="utf-8")
        self._f = open(self.path, "a", encoding="utf-8", newline="")

    def _load(self) -> None:
        raw = self.path.read_bytes()
        if not raw.endswith(b"\n"):  # a row cut by an interruption: drop it
            raw = raw[: raw.rfind(b"\n") + 1] or _line(self.header).encode("utf-8")
            self.path.write_bytes(raw)
        rows = list(csv.reader(io.StringIO(raw.decode("utf-8"))))
        if not rows or rows[0] != self.header:
            raise ValueError(
                f"{self.path} holds the results of another sweep (its columns differ): "
                "use another --out folder, or --fresh to replace it"
            )
        for r in rows[1:]:
            if len(r) == len(self.header):
                row = dict(zip(self.header, r, strict=True))
                self.done.setdefault(int(row["run"]), row)

    def write(self, row: dict[str, Any]) -> None:
        """Append one run's row and push it to disk before returning."""
        text = {k: cell(row.get(k)) for k in self.header}
        self._f.write(_line([text[k] for k in self.header]))
        self._f.flush()
        os.fsync(self._f.fileno())
        self.done[int(row["run"])] = text

    def close(self, *, sort: bool = False) -> None:
        """Close; with ``sort``, rewrite the table in run order (atomically)."""
        self._f.close()
        if sort:
            tmp = self.path.with_suffix(".csv.tmp")
            with open(tmp, "w", encoding="utf-8", newline="") as f:
                f.write(_line(self.header))
                for k in sorted(self.done):
                    f.write(_line([self.done[k][c] for c in self.header]))
            os.replace(tmp, self.path)


def _line(values: list[str]) -> str:
    buf = io.StringIO()
    csv.writer(buf, lineterminator="\n").writerow(values)
    return buf.getvalue()


def read_results(path: str | Path) -> list[dict[str, str]]:
    """The rows of a results table, in run order (cells as text)."""
    with open(path, encoding="utf-8", newline="") as f:
        rows = list(csv.DictReader(f))
    return sorted(rows, key=lambda r: int(r["run"]))


# -- the summary ---------------------------------------------------------------------------
def _f(v: str) -> float:
    try:
        return float(v)
    except ValueError:
        return math.nan


def _group_line(label: str, rows: list[dict[str, str]]) -> str:
    ok = [r for r in rows if r["status"] == "ok"]
    succ = sum(r["success"] == "true" for r in ok)
    clear = [_f(r["min_clearance"]) for r in ok if math.isfinite(_f(r["min_clearance"]))]
    err = [_f(r["max_end_error"]) for r in ok]
    med = lambda xs, scale: f"{statistics.median(xs) * scale:9.1f}" if xs else f"{'-':>9}"  # noqa: E731
    worst = f"{min(clear) * 1e3:9.1f}" if clear else f"{'-':>9}"
    return (
        f"{label:<28} {len(rows):>5} {len(rows) - len(ok):>6} {succ / max(len(ok), 1):>8.0%} "
        f"{med(clear, 1e3)} {worst} {med(err, 1e3)} "
        f"{max(err, default=math.nan) * 1e3:9.2f}"
    )


def summary_text(rows: list[dict[str, str]], varied: Iterable[str]) -> str:
    """A table: runs, failed runs, success rate, median and least minimum clearance (mm),
    median and largest end-effector error (mm), for all runs and per value of every
    varied parameter (continuous draws binned in quartiles)."""
    head = (
        f"{'':<28} {'runs':>5} {'failed':>6} {'success':>8} {'clear mm':>9} {'worst mm':>9} "
        f"{'end err':>9} {'max err':>9}"
    )
    lines = [head, _group_line("all", rows)]
    for key in varied:
        lines.append(key)
        for label, group in groups(rows, key):
            lines.append(_group_line(f"  {label}", group))
    return "\n".join(lines)


def groups(rows: list[dict[str, str]], key: str) -> list[tuple[str, list[dict[str, str]]]]:
    """Rows grouped by the value of ``key``: each distinct value when there are at most
    eight, else four bins of equal count (quartiles) of a numeric key."""
    values = sorted({r[key] for r in rows}, key=lambda v: (_f(v), v))
    if len(values) <= 8 or any(math.isnan(_f(v)) for v in values):
        return [(v, [r for r in rows if r[key] == v]) for v in values]
    xs = sorted(_f(r[key]) for r in rows)
    edges = [xs[0]] + [xs[min(len(xs) - 1, (len(xs) * q) // 4)] for q in (1, 2, 3)] + [xs[-1]]
    out = []
    for i in range(4):
        lo, hi = edges[i], edges[i + 1]
        last = i == 3
        group = [r for r in rows if lo <= _f(r[key]) and (_f(r[key]) < hi or last)]
        out.append((f"[{lo:.4g}, {hi:.4g}{']' if last else ')'}", group))
    return out
