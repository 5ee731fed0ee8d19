"""Sweep throughput: 1 pool worker against 2, and a local Ray against the pool.

The same tasks (``--runs`` random scenes of three obstacles beside the straight arm,
``--duration`` simulated seconds each, 10 by default) are executed by a pool of one
process, a pool of two and, if Ray is installed, a local Ray with two CPUs, in turn,
``--repeat`` times (interleaved, so the load of a shared machine drifts over all three
alike). Each executor is started and warmed up (one short run per worker) before it is
timed; the time is from the first task submitted to the last row received. Prints the
median throughput (runs per minute) of each and the ratios, measured in this one run.

Targets: 2 workers >= 1.8x the throughput of 1 on a 2-core machine; Ray local within 15 %
of the 2-worker pool. ``python benchmarks/bench_sweep.py [--runs 8] [--repeat 3]``
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _timing import format_ratio, print_table

from console.headless.sweep import plan_sweep
from console.headless.sweep_exec import PoolExecutor, RayExecutor
from console.headless.sweep_spec import parse_sweep

SPEC = """\
[sweep]
name = "bench"
seed = 3
repeats = {runs}
[scene]
obstacles = 3
duration = {duration}
"""


def _tasks(runs: int, duration: float):
    return plan_sweep(parse_sweep(SPEC.format(runs=runs, duration=duration))).tasks


def _timed(executor, tasks) -> float:
    t0 = time.perf_counter()
    rows = list(executor.map(tasks))
    wall = time.perf_counter() - t0
    bad = [r for r in rows if r["status"] != "ok"]
    if bad:
        raise SystemExit(f"a benchmark run failed: {bad[0]['error']}")
    return wall


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=8, help="runs per measurement (default 8)")
    ap.add_argument("--duration", type=float, default=10.0, help="simulated s per run")
    ap.add_argument("--repeat", type=int, default=3, help="measurements per executor")
    ap.add_argument("--no-ray", action="store_true", help="skip Ray even if installed")
    args = ap.parse_args()
    tasks = _tasks(args.runs, args.duration)
    load0 = os.getloadavg()[0]
    warm = _tasks(2, 0.2)
    executors = {"pool, 1 worker": PoolExecutor(1), "pool, 2 workers": PoolExecutor(2)}
    if not args.no_ray and importlib.util.find_spec("ray") is not None:
        executors["Ray local, 2 CPUs"] = RayExecutor(2)
    elif not args.no_ray:
        print("Ray is not installed (pip install 'snakebed[cluster]'): pool only")
    try:
        for ex in executors.values():
            list(ex.map(warm))
        walls: dict[str, list[float]] = {name: [] for name in executors}
        for _ in range(args.repeat):
            for name, ex in executors.items():
                walls[name].append(_timed(ex, tasks))
    finally:
        for ex in executors.values():
            ex.close()
    rate = {n: 60.0 * args.runs / statistics.median(w) for n, w in walls.items()}
    rows = [[n, f"{statistics.median(w):.2f} s", f"{rate[n]:.1f}",
             " ".join(f"{x:.2f}" for x in w)] for n, w in walls.items()]  # fmt: skip
    print_table(
        ["executor", "median wall", "runs/min", "all walls (s)"], rows,
        title=f"{args.runs} runs of {args.duration:g} s simulated, median of {args.repeat}",
    )  # fmt: skip
    print(f"load average (1 min) {load0:.2f} at the start, {os.getloadavg()[0]:.2f} at the end "
          f"on {os.cpu_count()} cores: above ~1 other work shares the cores and the 2-worker "
          "figures are not the pool's")  # fmt: skip
    one, two = rate["pool, 1 worker"], rate["pool, 2 workers"]
    print(f"2 workers / 1 worker throughput: {format_ratio(two / one)} (target >= 1.8x)")
    if "Ray local, 2 CPUs" in rate:
        r = rate["Ray local, 2 CPUs"] / two
        print(f"Ray local / pool (2) throughput: {format_ratio(r)} (target within 15 %: >= 0.85x)")


if __name__ == "__main__":
    main()
