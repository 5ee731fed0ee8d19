"""Recording benchmark: MCAP against the JSON-lines recorder on the §5 run, one run each.

Prints, for the same scenario and duration in the same process:

* wall time of the run without a recording, with a JSON-lines one and with an MCAP one,
  and what each recording costs: the time spent in the recorder's calls as a fraction of
  that run's wall time (target: MCAP <= 10 %; robust to the load of a shared machine),
  and the wall time against the unrecorded run (load drift between runs shows there);
* both files' sizes and their ratio (target: MCAP <= 1/5 of JSON lines);
* the median time to read a 10-s window of the MCAP recording back through its chunk
  index, every channel, the snakebed ones decoded (target: <= 0.2 s).

``python benchmarks/bench_recording.py [--scenario section5] [--duration 40]``
(the ``recording`` extra must be installed). The machine is shared: run it when it is
quiet, and read the cost as a ratio measured in this one run.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

from console.headless import runner
from console.headless.recorder import open_recorder
from console.headless.runner import run_scenario
from console.headless.scenario import resolve_scenario
from console.recording.mcap_io import decode_message, read_window


class _Timed:
    """A recorder whose method calls are timed (s, summed in ``spent``)."""

    def __init__(self, inner):
        self.inner, self.spent = inner, 0.0
        self.needs_cycle_record = inner.needs_cycle_record

    def __getattr__(self, name):
        fn = getattr(self.inner, name)

        def timed(*args):
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                self.spent += time.perf_counter() - t0

        return timed


def _run(text: str, duration: float, record: Path | None) -> tuple[float, float]:
    """(wall time of the run, time spent in the recorder's calls) in s."""
    made = []

    def timed_recorder(path):
        made.append(_Timed(open_recorder(path)))
        return made[-1]

    runner.open_recorder = timed_recorder
    t0 = time.perf_counter()
    run_scenario(text, duration=duration, record=record)
    wall = time.perf_counter() - t0
    runner.open_recorder = open_recorder
    return wall, made[0].spent if made else 0.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="section5")
    ap.add_argument("--duration", type=float, default=40.0, help="simulated seconds")
    ap.add_argument("--window", type=float, default=10.0, help="read-back window (s)")
    args = ap.parse_args(argv)
    text = resolve_scenario(args.scenario).read_text(encoding="utf-8")
    with tempfile.TemporaryDirectory() as tmp:
        jsonl, mcap = Path(tmp) / "run.jsonl", Path(tmp) / "run.mcap"
        bare, _ = _run(text, args.duration, None)
        t_jsonl, in_jsonl = _run(text, args.duration, jsonl)
        t_mcap, in_mcap = _run(text, args.duration, mcap)
        size_j, size_m = jsonl.stat().st_size, mcap.stat().st_size
        t0 = max(0.0, args.duration / 2 - args.window / 2)
        reads = []
        for _ in range(5):
            w0 = time.perf_counter()
            got = read_window(mcap, t0, t0 + args.window)
            for topic, msgs in got.items():
                if topic.startswith("/snakebed/"):
                    for m in msgs:
                        decode_message(topic, m)
            reads.append(time.perf_counter() - w0)
        n_window = sum(len(v) for v in got.values())
    print(f"scenario {args.scenario}, {args.duration:g} s simulated")
    print(f"run without recording   {bare:7.2f} s")
    for name, wall, spent in (("JSON lines", t_jsonl, in_jsonl), ("MCAP", t_mcap, in_mcap)):
        print(f"run + {name:<17} {wall:7.2f} s  wall vs unrecorded {wall / bare - 1:+7.1%}; "
              f"in the recorder {spent:5.2f} s = {spent / wall:5.1%} of the run"
              + ("  (target <= 10%)" if name == "MCAP" else ""))  # fmt: skip
    print(f"size JSON lines         {size_j / 1e6:7.2f} MB")
    print(f"size MCAP               {size_m / 1e6:7.2f} MB  = {size_m / size_j:.3f} of JSON lines "
          f"(target <= 0.200)")  # fmt: skip
    print(f"read {args.window:g}-s window    {statistics.median(reads):7.3f} s median of 5 "
          f"({n_window} messages; target <= 0.2 s)")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
