"""Wake-up lateness without real-time scheduling: the kernel's timer slack against 1 ns.

    python benchmarks/bench_wakeup.py [--sleeps 2000] [--blocks 6] [--seconds 6] [--rounds 2]

Where ``SCHED_FIFO`` is refused (a container without ``CAP_SYS_NICE``, or a user without
the rtprio limit) the loop thread is a normal thread, and the kernel may wake its sleeps
up to its *timer slack* late (50 µs by default) to group timers. ``RealtimeSettings``
asks for 1 ns there (``timer_slack_ns``), which needs no privilege.

(a) Sleeps: a normal thread sleeps 0.7 ms (the gap before a fast cycle) --sleeps times per
    block, blocks alternating between the kernel's default slack (baseline) and 1 ns;
    printed: the lateness p50 / p90 / p99 over all blocks of each.
(b) The idle control loops in their own process without ``SCHED_FIFO`` or niceness (as in
    such a container), the default slack against 1 ns, alternating (--rounds pairs of
    --seconds each): the fast loop's p50 and p99 lateness (median of 2-s windows) and the
    process's CPU (% of one core). Skipped with --seconds 0.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _timing import format_ratio, format_time, print_table
from bench_idle import measure, pooled

from console.runtime.realtime import RealtimeSettings, set_timer_slack, timer_slack

SLEEP_S = 7e-4
NO_FIFO = dict(priority=None, nice=None)


def quantiles(samples: list[float]) -> tuple[float, float, float]:
    q = statistics.quantiles(samples, n=100, method="inclusive")
    return q[49], q[89], q[98]


def sleeps(slack_ns: int, n: int) -> list[float]:
    """Wake-up lateness (s) of n sleeps of SLEEP_S in a fresh normal thread."""
    out: list[float] = []

    def run():
        set_timer_slack(slack_ns)
        clock = time.perf_counter
        for _ in range(n):
            t0 = clock()
            time.sleep(SLEEP_S)
            out.append(clock() - t0 - SLEEP_S)

    t = threading.Thread(target=run)
    t.start()
    t.join()
    return out[n // 10 :]  # the first tenth dropped (start-up)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--sleeps", type=int, default=2000, help="sleeps per block")
    ap.add_argument("--blocks", type=int, default=6, help="blocks per slack (alternating)")
    ap.add_argument("--seconds", type=float, default=6.0, help="s per control-loop run (0: skip)")
    ap.add_argument("--rounds", type=int, default=2, help="alternating pairs of loop runs")
    args = ap.parse_args()
    default_ns = timer_slack()
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}, "
          f"this thread's timer slack: {default_ns} ns")  # fmt: skip
    got: dict[int, list[float]] = {default_ns: [], 1: []}
    for _ in range(max(args.blocks, 1)):
        for ns in got:
            got[ns] += sleeps(ns, args.sleeps)
    base = quantiles(got[default_ns])
    new = quantiles(got[1])
    print_table(
        ["timer slack", "p50", "p90", "p99"],
        [[f"{default_ns} ns (kernel default)", *map(format_time, base)],
         ["1 ns", *map(format_time, new)],
         ["ratio 1 ns / default", *(format_ratio(b / a) for a, b in zip(base, new))]],
        title=f"(a) lateness of {SLEEP_S * 1e3:g}-ms sleeps in a normal thread, "
        f"{args.blocks} x {args.sleeps} per slack, alternating",
    )  # fmt: skip
    if args.seconds <= 0:
        return
    configs = {
        f"kernel default ({default_ns} ns)": RealtimeSettings(**NO_FIFO, timer_slack_ns=None),
        "1 ns (the default settings)": RealtimeSettings(**NO_FIFO),
    }
    runs: dict[str, list[dict]] = {label: [] for label in configs}
    seconds = max(args.seconds, 5.0)
    for _ in range(max(args.rounds, 1)):
        for label, settings in configs.items():
            runs[label].append(measure(settings, seconds))
    rows = []
    for label, rr in runs.items():
        p50, p99, worst, overruns = pooled(rr, "fast")
        cpu = statistics.median(r["cpu"] for r in rr)
        rows.append([label, format_time(p50), f"{format_time(p99)} ({format_time(worst)})",
                     str(overruns), f"{cpu:.1%}"])  # fmt: skip
    print_table(
        ["loop thread's timer slack", "fast p50", "fast p99 (worst)", "overruns", "CPU"],
        rows,
        title=f"(b) idle control loops without SCHED_FIFO, {args.rounds} x {seconds:g} s each",
    )


if __name__ == "__main__":
    main()
