"""Idle cost of the live loops: CPU and lateness, the fixed spin against the adaptive spin.

    python benchmarks/bench_idle.py [--seconds 8] [--rounds 2] [--split-seconds 6]

The control loops are started idle (no clients, the arm at rest) in their own process, as
the server runs them (``ProcessService`` with ``RealtimeSettings``: ``SCHED_FIFO`` if
permitted, garbage collection between cycles, snapshots published at 30 Hz), under

(a) the baseline: the former fixed spin, ``RealtimeSettings(spin_s=FIXED_SPIN_S,
    servo_spin_s=None)``: each wait sleeps until 0.3 ms before the due time and spins the
    rest;
(b) the default: ``RealtimeSettings()``, whose servo-only waits do not spin
    (``servo_spin_s = 0``) and whose other waits' spin adapts to the measured wake-up
    lateness of the loop thread's sleeps (``AdaptiveSpin``: p99 + 20 µs, at most 0.3 ms).

Runs alternate a, b, a, b, … (--rounds pairs of --seconds each, after a 2-s warm-up per
run), so both configurations see the same load on this shared machine. For each
configuration: the control process's CPU time (all its threads, ``/proc/<pid>/stat``
utime + stime) over wall time, as % of one core; the loop statistics sampled every 2 s
(each sample a window of the last 2000 cycles: p50 is the median of the windows' p50, p99
the median of the windows' p99, worst window in brackets). Then where the loop thread's
time goes (--split-seconds per configuration, the loops in a process of the benchmark's
own with the ticks timed): servo, fast and slow ticks, the spin, the rest.

Targets: the default costs <= 25% of one core; its fast-loop p99 lateness <= 1.25x the
baseline's.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import statistics
import sys
import time
from dataclasses import replace

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _timing import format_ratio, format_time, print_table

from console.runtime.clock import DEFAULT_SPIN
from console.runtime.process import ProcessService
from console.runtime.realtime import FIXED_SPIN_S, RealtimeSettings

BASELINE = (
    "baseline: fixed spin 0.3 ms",
    RealtimeSettings(spin_s=FIXED_SPIN_S, servo_spin_s=None),  # every wait spins, as before
)
DEFAULT = ("default: adaptive spin, servo-only waits unspun", RealtimeSettings())
TARGET_CPU = 0.25  # of one core
TARGET_P99_RATIO = 1.25
WARM_UP_S = 2.0
SAMPLE_S = 2.0
TICK = os.sysconf("SC_CLK_TCK")


def cpu_seconds(pid: int | str = "self", tid: int | None = None) -> float:
    """utime + stime (s) of a process (all its threads) or of one of its threads."""
    path = f"/proc/{pid}/stat" if tid is None else f"/proc/{pid}/task/{tid}/stat"
    with open(path) as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / TICK


def thread_cpu(pid: int | str = "self") -> dict[int, float]:
    """utime + stime (s) of each thread of a process, by thread id."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            out[int(tid)] = cpu_seconds(pid, int(tid))
        except FileNotFoundError:  # the thread has just ended
            pass
    return out


def measure(settings: RealtimeSettings, seconds: float) -> dict:
    """One idle run of the control process: CPU share and loop statistics windows."""
    svc = ProcessService(realtime=settings)
    svc.start()
    try:
        status = svc.realtime_status()
        pid = svc._proc.pid  # the control process (not part of the service's interface)
        time.sleep(WARM_UP_S)
        c0, w0 = cpu_seconds(pid), time.perf_counter()
        threads0 = thread_cpu(pid)
        windows: dict[str, list[tuple[float, float, int]]] = {}
        t_end = w0 + seconds
        while time.perf_counter() < t_end:
            time.sleep(min(SAMPLE_S, max(t_end - time.perf_counter(), 0.0)))
            for lt in svc.snapshot().timing:
                windows.setdefault(lt.name, []).append(
                    (lt.lateness_p50, lt.lateness_p99, lt.overruns)
                )
        c1, w1 = cpu_seconds(pid), time.perf_counter()
        threads1 = thread_cpu(pid)
    finally:
        svc.stop()
    wall = w1 - w0
    busiest = max((threads1[t] - threads0.get(t, 0.0)) / wall for t in threads1)
    return {"cpu": (c1 - c0) / wall, "busiest_thread": busiest, "windows": windows,
            "status": status}  # fmt: skip


def _split_child(settings: RealtimeSettings, seconds: float, out) -> None:
    """In a fresh process: the loops on a thread with their ticks timed (exclusive of the
    servo cycles run between a tick's stages); the loop thread's CPU and its parts."""
    from console.runtime.live import LiveService

    svc = LiveService(realtime=settings)
    spent = {loop.name: 0.0 for loop in svc.scheduler.loops}
    inner = [0.0]  # time of the ticks nested in the running one
    clock = time.perf_counter
    for loop in svc.scheduler.loops:

        def timed(t, _tick=loop.tick, _name=loop.name):
            t0, saved = clock(), inner[0]
            inner[0] = 0.0
            try:
                _tick(t)
            finally:
                took = clock() - t0
                spent[_name] += took - inner[0]
                inner[0] = saved + took

        loop.tick = timed
    svc.start()
    time.sleep(WARM_UP_S)
    tid = svc._thread.native_id
    for name in spent:
        spent[name] = 0.0
    spun0, w0 = svc.clock.spun_s, clock()
    loop0, all0 = cpu_seconds("self", tid), cpu_seconds("self")
    time.sleep(seconds)
    spun1, w1 = svc.clock.spun_s, clock()
    loop1, all1 = cpu_seconds("self", tid), cpu_seconds("self")
    spin_now = svc.clock.spin_s
    wake = "/".join(format_time(svc.clock.wake_latency.quantile(q)) for q in (0.5, 0.9, 0.99))
    svc.stop()
    wall = w1 - w0
    out.put({
        "loop thread": (loop1 - loop0) / wall,
        **{f"  {name} ticks": v / wall for name, v in spent.items()},
        "  spin": (spun1 - spun0) / wall,
        "  rest (scheduler, sleeps, idle jobs)": ((loop1 - loop0) - sum(spent.values())
                                                  - (spun1 - spun0)) / wall,
        "other threads (slow planning, …)": ((all1 - all0) - (loop1 - loop0)) / wall,
        "spin in force at the end": format_time(spin_now),
        "sleeps' wake-up lateness p50/p90/p99, last 500": wake,
    })  # fmt: skip


def split(settings: RealtimeSettings, seconds: float) -> dict[str, float]:
    ctx = mp.get_context("spawn")
    out = ctx.Queue()
    proc = ctx.Process(target=_split_child, args=(settings, seconds, out))
    proc.start()
    try:
        return out.get(timeout=seconds + 120.0)
    finally:
        proc.join(timeout=30.0)


def pooled(runs: list[dict], loop: str) -> tuple[float, float, float, int]:
    """Median p50, median p99 and worst p99 of a loop's windows over runs (the first
    window of each run dropped: it may hold the start), and the overruns counted."""
    p50, p99, overruns = [], [], 0
    for run in runs:
        w = run["windows"].get(loop, [])[1:]
        p50 += [x[0] for x in w]
        p99 += [x[1] for x in w]
        if w:
            overruns += w[-1][2] - w[0][2]
    if not p99:
        return float("nan"), float("nan"), float("nan"), 0
    return statistics.median(p50), statistics.median(p99), max(p99), overruns


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=8.0, help="wall seconds per run")
    ap.add_argument("--rounds", type=int, default=2, help="alternating pairs of runs")
    ap.add_argument("--quantile", type=float, default=None,
                    help="try this AdaptiveSpin quantile instead of the default's")  # fmt: skip
    ap.add_argument("--split-seconds", type=float, default=6.0,
                    help="seconds per configuration of the time split (0: skip)")  # fmt: skip
    args = ap.parse_args()
    seconds = max(args.seconds, 2 * SAMPLE_S + 1)
    new = DEFAULT
    if args.quantile is not None:
        rule = replace(DEFAULT_SPIN, quantile=args.quantile)
        new = (f"adaptive spin, p{args.quantile * 100:g}", RealtimeSettings(spin_s=rule))
    configs = dict([BASELINE, new])
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    runs: dict[str, list[dict]] = {label: [] for label in configs}
    for _ in range(max(args.rounds, 1)):
        for label, settings in configs.items():
            runs[label].append(measure(settings, seconds))
    print(f"load average after: {os.getloadavg()[0]:.2f}")

    rows, summary = [], {}
    for label, rr in runs.items():
        cpu = statistics.median(r["cpu"] for r in rr)
        each = " / ".join(f"{r['cpu']:.0%}" for r in rr)
        loop_thread = statistics.median(r["busiest_thread"] for r in rr)
        stats = {loop: pooled(rr, loop) for loop in ("fast", "servo")}
        summary[label] = (cpu, stats)
        row = [label, f"{cpu:.1%} ({each})", f"{loop_thread:.1%}"]
        for loop in ("fast", "servo"):
            p50, p99, worst, overruns = stats[loop]
            row += [format_time(p50), f"{format_time(p99)} ({format_time(worst)})", str(overruns)]
        rows.append(row)
    headers = ["configuration", "CPU, % of a core (each run)", "loop thread",
               "fast p50", "fast p99 (worst)", "fast overruns",
               "servo p50", "servo p99 (worst)", "servo overruns"]  # fmt: skip
    title = (f"Idle control process, {max(args.rounds, 1)} x {seconds:g} s per configuration, "
             "alternating (servo 1 kHz, fast 500 Hz, slow 16 ms)")  # fmt: skip
    print_table(headers, rows, title=title)
    for label, rr in runs.items():
        print(f"{label}: {rr[0]['status']}")
    print()

    (base_cpu, base), (new_cpu, new) = summary.values()
    fast_ratio = new["fast"][1] / base["fast"][1]
    servo_ratio = new["servo"][1] / base["servo"][1]
    print_table(
        ["figure", "default / baseline", "target", "met"],
        [["CPU (% of one core)",
          f"{new_cpu:.1%} / {base_cpu:.1%} = {format_ratio(new_cpu / base_cpu)}",
          f"default <= {TARGET_CPU:.0%}", "yes" if new_cpu <= TARGET_CPU else "no"],
         ["fast-loop p99 lateness", f"{format_time(new['fast'][1])} / "
          f"{format_time(base['fast'][1])} = {format_ratio(fast_ratio)}",
          f"<= {format_ratio(TARGET_P99_RATIO)}",
          "yes" if fast_ratio <= TARGET_P99_RATIO else "no"],
         ["servo p99 lateness", f"{format_time(new['servo'][1])} / "
          f"{format_time(base['servo'][1])} = {format_ratio(servo_ratio)}", "—", "—"]],
        title="Default against baseline",
    )  # fmt: skip

    if args.split_seconds > 0:
        parts = {label: split(settings, args.split_seconds) for label, settings in configs.items()}
        names = list(next(iter(parts.values())))
        rows = []
        for name in names:
            cells = [name]
            for label in configs:
                v = parts[label][name]
                cells.append(v if isinstance(v, str) else f"{v:.1%}")
            rows.append(cells)
        print_table(
            ["where the time goes (% of one core)", *configs],
            rows,
            title=f"Where an idle loop thread's time goes, {args.split_seconds:g} s each "
            "(ticks: wall time inside them, excluding nested servo cycles)",
        )


if __name__ == "__main__":
    main()
