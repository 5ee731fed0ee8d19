"""Runtime benchmark: wall-clock loop rates and lateness, and virtual-clock speed.

    python benchmarks/bench_runtime.py [--seconds 30]

1. The controller's three loops on the wall clock in their thread (as `python -m console`
   runs them), idle arm, for --seconds: achieved rates and p50/p99/max lateness of each
   loop. The servo loop is configured at 1 kHz, the fast loop at 500 Hz.
2. The §5 scenario on the virtual clock: simulated seconds per wall second.
Baseline in the same run: a bare 1 kHz loop on the same WallClock doing no work, to show
what the OS and the interpreter alone cost in lateness.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_time, print_table

from console.runtime.clock import WallClock
from console.runtime.live import LiveService
from console.runtime.runner import run_scenario
from console.runtime.scenario import SCENARIO_DIR


def bare_loop(seconds: float, period: float = 1e-3) -> np.ndarray:
    clock = WallClock()
    late = []
    k = 0
    t0 = clock.now()
    while clock.now() - t0 < seconds:
        due = t0 + k * period
        clock.sleep_until(due)
        late.append(clock.now() - due)
        k += 1
    return np.array(late)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--scenario-seconds", type=float, default=40.0)
    args = ap.parse_args()

    base = bare_loop(min(args.seconds, 10.0))
    svc = LiveService()
    svc.start()
    time.sleep(args.seconds)
    timings = svc.scheduler.timings()
    svc.stop()
    achieved = base.size / (base.size * 1e-3 + base[-1]) if base.size else 0.0
    rows = [
        ["bare 1 kHz loop (baseline)", "1000 Hz", f"{achieved:.0f} Hz"]
        + [format_time(np.percentile(base, q)) for q in (50, 99, 100)]
        + ["-"]
    ]
    for lt in timings:
        lat = (lt.lateness_p50, lt.lateness_p99, lt.lateness_max)
        rows.append(
            [f"{lt.name} loop", f"{1 / lt.period:.0f} Hz", f"{lt.rate_hz:.0f} Hz"]
            + [format_time(x) for x in lat]
            + [str(lt.overruns)]
        )
    headers = ["loop", "configured", "achieved", "late p50", "late p99", "late max", "overruns"]
    title = f"Wall clock, idle arm, {args.seconds:g} s (loops in one thread)"
    print_table(headers, rows, title=title)

    path = SCENARIO_DIR / "section5.toml"
    s = run_scenario(path.read_text(), source=str(path), duration=args.scenario_seconds)
    print_table(["scenario", "simulated", "wall", "speed (x real time)", "fast cycles/s"],
                [[s.scenario, f"{s.duration:g} s", f"{s.wall_time:.2f} s", f"{s.speed:.2f}x",
                  f"{s.fast_cycles / s.wall_time:.0f}"]],
                title="Virtual clock")  # fmt: skip


if __name__ == "__main__":
    main()
