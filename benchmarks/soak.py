"""Load and soak of the operator server on loopback: viewers, stalled viewers, an operator
streaming commands, then a reconnect storm. Exits non-zero if a target is missed.

Run: ``python benchmarks/soak.py [--duration 60] [--viewers 100] [--stalled 10]
[--cmd-rate 50] [--storm-clients 50] [--storm-rate 10] [--storm-duration 60]``
(about two and a half minutes at the defaults). The measuring code is ``tests/_soak.py``,
shared with the short CI run ``tests/test_soak.py``.

Targets: zero operator commands lost, command-ack p99 < 50 ms, no client with more than
1 MiB pending, every stalled viewer dropped, server RSS growth < 50 MiB; the storm: no
failed or hung connect, no leaked threads, asyncio tasks or clients. The fast loop's
lateness p99 is reported.
"""

from __future__ import annotations

import argparse
import os
import sys

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.join(HERE, "..", "tests"), os.path.join(HERE, "..")]
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _soak import SoakConfig, describe, failures, run_load, run_storm, start_server  # noqa: E402

ACK_P99_TARGET_S = 0.050
MAX_GROWTH_MB = 50.0
MAX_PENDING_BYTES = 2**20


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=60.0, help="load phase (s)")
    ap.add_argument("--viewers", type=int, default=100, help="state-stream viewers in all")
    ap.add_argument("--stalled", type=int, default=10, help="viewers that never read")
    ap.add_argument("--cmd-rate", type=float, default=50.0, help="operator commands per s")
    ap.add_argument("--hz", type=float, default=30.0, help="state-stream rate (Hz)")
    ap.add_argument("--light", action="store_true", help="viewers without detail")
    ap.add_argument("--storm-clients", type=int, default=50)
    ap.add_argument("--storm-rate", type=float, default=10.0, help="reconnects per client per s")
    ap.add_argument("--storm-duration", type=float, default=60.0, help="storm phase (s)")
    args = ap.parse_args()
    cfg = SoakConfig(
        duration_s=args.duration,
        viewers=args.viewers,
        stalled=args.stalled,
        cmd_rate=args.cmd_rate,
        hz=args.hz,
        detail=not args.light,
        storm_clients=args.storm_clients,
        storm_rate_hz=args.storm_rate,
        storm_s=args.storm_duration,
    )
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}", flush=True)
    server = start_server()
    try:
        load = run_load(server, cfg)
        storm = run_storm(server, cfg)
    finally:
        server.close()
    for line in describe(cfg, load, storm):
        print(line)
    failed = failures(
        load,
        storm,
        max_growth_mb=MAX_GROWTH_MB,
        ack_p99_s=ACK_P99_TARGET_S,
        max_pending_bytes=MAX_PENDING_BYTES,
    )
    for f in failed:
        print(f"FAILED: {f}")
    print("all targets met" if not failed else f"{len(failed)} target(s) missed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
