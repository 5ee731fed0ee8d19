"""Shared timing helpers for the benchmark scripts (standard library only).

Use from a script in this folder (scripts run directly, so put the folder on sys.path
first, before importing numpy with OPENBLAS_NUM_THREADS=1)::

    import os, sys
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    os.environ["OPENBLAS_NUM_THREADS"] = "1"
    from _timing import format_time, median_time, print_table

    t = median_time(lambda: work(x))          # seconds per call (median)
    print_table(["n", "time"], [[100, format_time(t)]], title="My benchmark")

API
---
median_time(fn, *, repeat=21, number=None, min_run=0.02) -> float
    Median wall-clock seconds per call of ``fn()``.
format_time(seconds) -> str
    "12.3 µs", "4.56 ms", "1.23 s".
format_ratio(value) -> str
    "3.2x".
print_table(headers, rows, *, title=None) -> None
    A plain-text table with right-aligned columns.
"""

from __future__ import annotations

import statistics
import timeit
from collections.abc import Callable, Sequence

__all__ = ["format_ratio", "format_time", "median_time", "print_table"]


def median_time(
    fn: Callable[[], object],
    *,
    repeat: int = 21,
    number: int | None = None,
    min_run: float = 0.02,
) -> float:
    """Median wall-clock time of one call of ``fn()``, in seconds.

    Parameters
    ----------
    fn : callable
        Called with no arguments; its result is discarded.
    repeat : int
        Number of timed runs; the median over runs is returned (robust to noise).
    number : int, optional
        Calls per run. Default: the smallest power of ten whose run lasts at least
        ``min_run`` seconds (as ``timeit``'s autorange), so fast calls are not dominated
        by timer resolution.
    min_run : float
        Minimum duration (s) of one run when ``number`` is chosen automatically.
    """
    timer = timeit.Timer(fn)
    fn()  # warm-up: caches, lazy imports, first-call allocations
    if number is None:
        number = 1
        while timer.timeit(number) < min_run:
            number *= 10
    runs = timer.repeat(repeat=repeat, number=number)
    return statistics.median(runs) / number


def format_time(seconds: float) -> str:
    """Human-readable duration: ns, µs, ms or s with three significant digits."""
    for unit, scale in (("s", 1.0), ("ms", 1e-3), ("µs", 1e-6)):
        if seconds >= scale:
            return f"{seconds / scale:.3g} {unit}"
    return f"{seconds / 1e-9:.3g} ns"


def format_ratio(value: float) -> str:
    """A speed ratio such as ``3.2x``."""
    return f"{value:.3g}x"


def print_table(headers: Sequence[str], rows: Sequence[Sequence[object]], *, title=None) -> None:
    """Print rows under headers as a plain-text table (columns right-aligned)."""
    cells = [[str(h) for h in headers], *[[str(c) for c in row] for row in rows]]
    widths = [max(len(r[i]) for r in cells) for i in range(len(headers))]
    line = "  ".join("-" * w for w in widths)
    if title:
        print(title)
    print("  ".join(c.rjust(w) for c, w in zip(cells[0], widths, strict=True)))
    print(line)
    for row in cells[1:]:
        print("  ".join(c.rjust(w) for c, w in zip(row, widths, strict=True)))
    print()
