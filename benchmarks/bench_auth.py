"""The operator's login with and without 64 junk connections, on the line socket and the
control websocket, against a real server subprocess (the test double service: the
transports only).

Run: ``python benchmarks/bench_auth.py [-n 30] [--addresses 1]``.

One sample is one login: connect, send ``auth`` with the token, read ``auth_ok``
(seconds from connecting to the reply). Per transport, ``-n`` rounds, each a login on a
quiet server (the baseline) and then one with 64 fresh junk connections open (the kinds
of tests/_junk.py: idle, trickling every 2 s, 70 KB never finished, on the websocket also
slow headers; from ``--addresses`` loopback addresses, 1 = the operator's own), so both
see the same load on the machine. The junk's auth deadline is 60 s, so it never makes
room by timing out. Printed: p50 and p99 of both, the ratio of the p50s, and the issue's
target (#15 item 2): with 64 junk connections open the operator authenticates within 1 s.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.join(HERE, "..", "tests"))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

from _junk import JUNK, line_junk, line_login, ws_junk, ws_login  # noqa: E402
from _server import ServerProcess  # noqa: E402
from _timing import format_ratio, format_time, print_table  # noqa: E402

TOKEN = "bench-auth-token-0123456789abcdef"
#: The issue's bound on the operator's login with junk open (s).
TARGET_S = 1.0
#: After opening the junk, before the login: the server has taken it all in (s).
SETTLE_S = 0.3


def pct(samples: list[float], q: float) -> float:
    s = sorted(samples)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def rounds(login, junk, port: int, n: int, addresses: int) -> tuple[list[float], list[float]]:
    """``n`` rounds of (a login on a quiet server, a login with ``JUNK`` junk open)."""
    quiet, loaded = [], []
    for _ in range(n):
        took, reply = login(port, TOKEN)
        assert reply.get("type") == "auth_ok", reply
        quiet.append(took)
        j = junk(port, JUNK, addresses)
        try:
            time.sleep(SETTLE_S)
            took, reply = login(port, TOKEN)
            assert reply.get("type") == "auth_ok", reply
            loaded.append(took)
        finally:
            j.close()
        time.sleep(SETTLE_S)  # the server has let the junk go
    return quiet, loaded


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("-n", type=int, default=30, help="rounds per transport")
    ap.add_argument("--addresses", type=int, default=1,
                    help="junk source addresses (1: the operator's own)")  # fmt: skip
    args = ap.parse_args()
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}, "
          f"junk: {JUNK} connections from {args.addresses} address(es)")  # fmt: skip
    srv = ServerProcess(service="fake", token=TOKEN, auth_timeout_s=60.0, view_enabled=False)
    try:
        line = rounds(line_login, line_junk, srv.line_port, args.n, args.addresses)
        ws = rounds(ws_login, ws_junk, srv.port, args.n, args.addresses)
    finally:
        srv.close()
    print(f"load average at the end: {os.getloadavg()[0]:.2f}")
    rows = []
    for name, (quiet, loaded) in (("line socket", line), ("control websocket", ws)):
        rows.append([name, format_time(pct(quiet, 0.5)), format_time(pct(quiet, 0.99)),
                     format_time(pct(loaded, 0.5)), format_time(pct(loaded, 0.99)),
                     format_ratio(pct(loaded, 0.5) / pct(quiet, 0.5)),
                     "yes" if max(loaded) < TARGET_S else "NO"])  # fmt: skip
    print_table(
        ["transport", "quiet p50", "quiet p99", f"{JUNK} junk p50", f"{JUNK} junk p99",
         "p50 junk / quiet", "all < 1 s"],
        rows,
        title=f"Operator login (connect -> auth_ok), {args.n} rounds of quiet + junk",
    )  # fmt: skip


if __name__ == "__main__":
    main()
