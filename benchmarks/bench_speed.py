"""§5 on the virtual clock: this checkout against a baseline checkout, in the same run.

    python benchmarks/bench_speed.py [--seconds 10] [--rounds 3] [--baseline PATH | --rev REV]

The §5 scenario (console/scenarios/section5.toml) runs for --seconds simulated seconds in a
fresh Python process per run, alternately on the baseline checkout and on this one (base,
this, base, this, … --rounds pairs), so both see the same load on a shared machine. The
baseline is the checkout at PATH, or else ``git worktree add`` of REV (default ``main``) in
a temporary folder, removed afterwards.

Each run reports the wall time of the run alone (imports and set-up excluded) and its CPU
time (``time.process_time``: the process's own user + system time, less sensitive than the
wall time to other work on the machine), per 2 ms fast cycle. Printed: the median of each,
per checkout, every run's figure, and the ratio baseline / this (speed-up). The two
checkouts' run summaries (wall time left out) must be equal: the check that the faster
code computes the same run; a difference is printed and the script exits with status 1.

Target (issue #18 item 5): this checkout >= 1.5x faster than the baseline, the main of
the issue's filing: ``--rev 88f1a2a --changed-behaviour`` (that code had no obstacle map,
so its §5 run differs from today's by design; each checkout must still repeat its own).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from _timing import format_ratio, format_time, print_table

ROOT = Path(__file__).resolve().parent.parent
TARGET = 1.5

CHILD = r"""
import json, sys, time
try:
    from console.headless.runner import run_scenario
    from console.headless.scenario import SCENARIO_DIR
except ImportError:  # a checkout from before console.headless (e.g. the issue's baseline)
    from console.runtime.runner import run_scenario
    from console.runtime.scenario import SCENARIO_DIR
path = SCENARIO_DIR / "section5.toml"
text = path.read_text()
c0 = time.process_time()
s = run_scenario(text, source="section5.toml", duration=float(sys.argv[1]))
cpu = time.process_time() - c0
d = s.as_dict(); d.pop("wall_time"); d.pop("speed")
print(json.dumps({"wall": s.wall_time, "cpu": cpu, "cycles": s.fast_cycles, "summary": d}))
"""


def run_once(checkout: Path, seconds: float) -> dict:
    """One §5 run in a fresh process on ``checkout``: wall and CPU time (s), cycles, summary."""
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", PYTHONPATH=str(checkout))
    out = subprocess.run(
        [sys.executable, "-c", CHILD, repr(seconds)],
        cwd=checkout, env=env, capture_output=True, text=True, check=False,
    )  # fmt: skip
    if out.returncode != 0:
        raise RuntimeError(f"the run on {checkout} failed:\n{out.stderr}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def git_worktree(rev: str, where: Path) -> Path:
    """Check ``rev`` out (detached) at ``where``; returns it."""
    subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev],
        check=True, capture_output=True, text=True,
    )  # fmt: skip
    return where


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--rounds", type=int, default=3, help="alternating pairs of runs")
    ap.add_argument("--baseline", type=Path, default=None, help="a baseline checkout")
    ap.add_argument("--rev", default="main", help="git revision of the baseline (no --baseline)")
    ap.add_argument(
        "--changed-behaviour", action="store_true",
        help="the baseline is known to run §5 differently (e.g. the issue's baseline, "
        "88f1a2a, from before the obstacle map): require only that each checkout repeats "
        "its own run summary",
    )  # fmt: skip
    args = ap.parse_args()
    if not args.seconds > 0.0:
        ap.error(f"--seconds must be > 0, got {args.seconds!r}")
    if args.baseline is not None and not (args.baseline / "console").is_dir():
        ap.error(f"--baseline {args.baseline} is not a checkout (no console/ in it)")
    tmp = None
    try:
        if args.baseline is None:
            tmp = Path(tempfile.mkdtemp(prefix="bench-speed-")) / "base"
            base = git_worktree(args.rev, tmp)
            base_label = f"baseline ({args.rev})"
        else:
            base, base_label = args.baseline.resolve(), f"baseline ({args.baseline})"
        print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
        runs: dict[str, list[dict]] = {base_label: [], "this checkout": []}
        for _ in range(max(args.rounds, 1)):
            runs[base_label].append(run_once(base, args.seconds))
            runs["this checkout"].append(run_once(ROOT, args.seconds))
        print(f"load average after: {os.getloadavg()[0]:.2f}")
    finally:
        if tmp is not None:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp)],
                           check=False, capture_output=True)  # fmt: skip
            tmp.parent.rmdir()

    med = {}
    rows = []
    for label, rr in runs.items():
        n = rr[0]["cycles"]
        wall = [r["wall"] / n for r in rr]
        cpu = [r["cpu"] / n for r in rr]
        med[label] = (statistics.median(wall), statistics.median(cpu))
        rows.append([
            label, str(n), format_time(med[label][0]), " / ".join(format_time(w) for w in wall),
            format_time(med[label][1]), " / ".join(format_time(c) for c in cpu),
            f"{args.seconds / (med[label][0] * n):.2f}x",
        ])  # fmt: skip
    print_table(
        ["checkout", "fast cycles", "wall / cycle", "(each run)", "CPU / cycle", "(each run)",
         "x real time (wall)"],
        rows,
        title=f"§5 on the virtual clock, {args.seconds:g} s simulated, "
        f"{max(args.rounds, 1)} runs each, alternating",
    )  # fmt: skip
    (bw, bc), (nw, nc) = med.values()
    print_table(
        ["figure", "baseline / this", "target", "met"],
        [[f"speed-up, {what}", f"{format_time(b)} / {format_time(n)} = {format_ratio(b / n)}",
          f">= {format_ratio(TARGET)}", "yes" if b / n >= TARGET else "no"]
         for what, b, n in (("CPU time", bc, nc), ("wall time", bw, nw))],
        title="This checkout against the baseline",
    )  # fmt: skip
    if args.changed_behaviour:
        for label, rr in runs.items():
            if len({json.dumps(r["summary"], sort_keys=True) for r in rr}) != 1:
                print(f"DIFFERENT RESULTS: the runs of {label} differ among themselves")
                return 1
        print("each checkout repeats its own run summary (the two differ by design)")
        return 0
    summaries = [json.dumps(r["summary"], sort_keys=True) for rr in runs.values() for r in rr]
    if len(set(summaries)) != 1:
        print("DIFFERENT RESULTS: the runs' summaries differ between or within checkouts")
        for label, rr in runs.items():
            print(f"{label}: {rr[0]['summary']}")
        return 1
    print("same run summary on both checkouts (every run)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
