"""E-stop latency: request arrival at the service → hold applied in the control loop.

    python benchmarks/bench_estop.py [--count 100] [--batch 256]

The control loops run in their own process as the server runs them (``ProcessService``
with its real-time settings). Each sample requests an e-stop and times, from the request,
until the control process has applied the hold (the legs commanded to their measured
lengths, then the lane's applied counter written; the requester polls the counter in
shared memory every 50 µs), then re-arms. Two loads:

* idle: nothing else happens;
* batches: another client keeps submitting 256-point via-point batches (each one's
  reachability check is a few hundred IK solves in the control process).

Baseline in the same run: a command sent down the command pipe (the path the e-stop took
before it had a lane of its own; a pause, which changes nothing here), under the same batch
load: it waits for the batch in front of it.

Target: p99 ≤ 2 fast cycles (4 ms), idle and under batches.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _timing import format_ratio, format_time, print_table

from console.runtime import commands as c
from console.runtime.process import ProcessService
from planner.pose import Pose

TARGET_S = 4e-3
POLL_S = 5e-5


def batch(n: int) -> c.AddViaPoints:
    """n reachable via points near the straight arm's tip (replacing the queue)."""
    points = tuple(Pose(0.3 * math.sin(k / 40.0), 4.7, 0.0) for k in range(n))
    return c.AddViaPoints(points=points, replace=True)


def lane_latency(svc: ProcessService) -> float:
    """One e-stop through the lane: seconds from request to the hold applied."""
    lane = svc.lane
    t0 = time.perf_counter()
    seq = lane.request()
    while lane.applied < seq:
        time.sleep(POLL_S)
    return time.perf_counter() - t0


def pipe_latency(svc: ProcessService) -> float:
    """One command down the command pipe, the path the e-stop took before its lane (a
    pause: it waits in the same line and changes nothing here): request to reply."""
    t0 = time.perf_counter()
    svc.submit(c.Pause())
    return time.perf_counter() - t0


def rearm(svc: ProcessService) -> None:
    reply = svc.submit(c.Rearm())
    assert reply.ok, reply.message


def sample(svc, count: int, measure, load: threading.Event | None) -> list[float]:
    out = []
    for _ in range(count):
        out.append(measure(svc))
        rearm(svc)
        time.sleep(0.02 + 0.01 * (len(out) % 3))  # not in step with the batches
    return out


def loader(svc: ProcessService, n: int, stop: threading.Event, done: list) -> None:
    while not stop.is_set():
        reply = svc.submit(batch(n))
        done.append(reply.ok)


def stats(xs: list[float]) -> tuple[float, float, float]:
    xs = sorted(xs)
    p99 = xs[min(len(xs) - 1, math.ceil(0.99 * len(xs)) - 1)]
    return statistics.median(xs), p99, xs[-1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--count", type=int, default=100, help="e-stops per row")
    ap.add_argument("--batch", type=int, default=256, help="via points per batch")
    args = ap.parse_args()
    if args.count < 1 or args.batch < 1:
        ap.error("--count and --batch must be at least 1")
    svc = ProcessService()
    svc.start()
    rows = []
    try:
        time.sleep(1.0)
        idle = sample(svc, args.count, lane_latency, None)
        stop, done = threading.Event(), []
        worker = threading.Thread(target=loader, args=(svc, args.batch, stop, done))
        worker.start()
        time.sleep(0.5)
        try:
            loaded = sample(svc, args.count, lane_latency, stop)
            piped = sample(svc, max(5, args.count // 10), pipe_latency, stop)
        finally:
            stop.set()
            worker.join(60.0)
        named = [("lane, idle", idle), (f"lane, {args.batch}-point batches", loaded),
                 (f"command pipe (baseline), {args.batch}-point batches", piped)]  # fmt: skip
        for name, xs in named:
            p50, p99, worst = stats(xs)
            rows.append([name, len(xs), format_time(p50), format_time(p99), format_time(worst),
                         "yes" if p99 <= TARGET_S else "no"])  # fmt: skip
        print_table(["e-stop path", "n", "p50", "p99", "max", "p99 <= 4 ms"], rows,
                    title="E-stop: request -> hold applied in the control process")  # fmt: skip
        base = stats(piped)[1]
        print(f"batches completed meanwhile: {len(done)} ({sum(done)} accepted)")
        print(f"lane p99 under batches vs the command pipe: "
              f"{format_ratio(base / stats(loaded)[1])} faster")  # fmt: skip
    finally:
        svc.stop()


if __name__ == "__main__":
    main()
