"""Operator-server latency and fan-out on loopback, against a real server subprocess.

Run: ``python benchmarks/bench_api.py [--viewers 50] [--hz 30] [--seconds 5]``.

Measured, with the live wall-clock service running in the server:

- REST command latency: ``POST /api/jog`` (token + lease + rate check, validation,
  ``service.submit`` in a worker thread, the Ack) round trip, p50/p99 over sequential
  requests on one keep-alive connection. Baseline: ``GET /api/lease`` on the same
  connection (the HTTP stack without a command).
- Websocket command-ack latency: ``jog`` on ``/ws/control`` to its ``ack``, p50/p99.
  Baseline: ``lease_heartbeat`` on the same socket (the session without the service).
- State fan-out: ``--viewers`` clients on ``/ws/state?hz=..&detail=true`` for
  ``--seconds``: server CPU (``/proc/<pid>/stat`` user+system, % of one core) against the
  same window with no viewer, the achieved per-viewer rates, and the fast loop's lateness
  p99 (from the snapshot's timing) with and without viewers.

Targets: command ack p99 < 20 ms; 50 viewers at 30 Hz using < 50 % of one core.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import queue
import re
import signal
import statistics
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import httpx
from _timing import format_ratio, format_time, print_table
from websockets.asyncio.client import connect
from websockets.sync.client import connect as sync_connect

TOKEN = "bench-token-0123456789abcdef"
SERVER = (
    "import sys; sys.path.insert(0, {tests!r});"
    "from console.serve import serve; from console.settings import ConsoleSettings;"
    "service = None\n"
    "if {fake!r}:\n from _fake_service import FakeService; service = FakeService(rate_hz=500)\n"
    "sys.exit(serve(ConsoleSettings(port=0, line_port=0, rate_limit_hz=1e5,"
    " rate_limit_burst=100000, lease_timeout_s=30.0, max_state_clients=1000), service=service))"
)
TESTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests")


class Server:
    def __init__(self, fake: bool) -> None:
        env = dict(os.environ, CONSOLE_TOKEN=TOKEN, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        self.proc = subprocess.Popen(
            [sys.executable, "-c", SERVER.format(tests=TESTS, fake=fake)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env,
        )  # fmt: skip
        lines: queue.Queue[str] = queue.Queue()
        threading.Thread(
            target=lambda: [lines.put(x) for x in self.proc.stdout], daemon=True
        ).start()
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            m = re.match(r"API docs\s+http://127\.0\.0\.1:(\d+)/", lines.get(timeout=30))
            if m:
                self.port = int(m.group(1))
                return
        raise RuntimeError("server did not start")

    def cpu_seconds(self) -> float:
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def close(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


def pct(samples: list[float], q: float) -> float:
    s = sorted(samples)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def rest_latency(base: str, n: int) -> tuple[list[float], list[float]]:
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with httpx.Client(base_url=base, timeout=5.0) as http:
        lease = http.post("/api/lease", headers=auth).json()["lease_id"]
        h = {**auth, "X-Lease-Id": lease}
        cmd, base_ = [], []
        for i in range(n + 20):
            t0 = time.perf_counter()
            http.post("/api/jog", json={"vx": 0.0}, headers=h)
            t1 = time.perf_counter()
            http.get("/api/lease")
            t2 = time.perf_counter()
            if i >= 20:
                cmd.append(t1 - t0)
                base_.append(t2 - t1)
        http.delete("/api/lease", headers=h)
    return cmd, base_


def ws_latency(ws_base: str, n: int) -> tuple[list[float], list[float]]:
    hdr = {"Authorization": f"Bearer {TOKEN}"}
    with sync_connect(f"{ws_base}/ws/control", additional_headers=hdr) as ws:
        ws.send(json.dumps({"type": "lease_acquire"}))
        json.loads(ws.recv())
        cmd, base_ = [], []
        for i in range(n + 20):
            t0 = time.perf_counter()
            ws.send(json.dumps({"type": "jog", "id": f"j{i}", "vx": 0.0}))
            reply = json.loads(ws.recv())
            t1 = time.perf_counter()
            ws.send(json.dumps({"type": "lease_heartbeat", "id": f"h{i}"}))
            ws.recv()
            t2 = time.perf_counter()
            assert reply["type"] == "ack", reply
            if i >= 20:
                cmd.append(t1 - t0)
                base_.append(t2 - t1)
        ws.send(json.dumps({"type": "lease_release"}))
        ws.recv()
    return cmd, base_


async def _viewer(url: str, seconds: float, counts: list[int], i: int, go: asyncio.Event) -> None:
    async with connect(url, max_size=None, open_timeout=10) as ws:
        await ws.recv()
        await go.wait()
        t_end = time.monotonic() + seconds + 2.0  # outlive the measurement window
        while time.monotonic() < t_end:
            await ws.recv()
            counts[i] += 1


def encodings(base: str) -> int:
    text = httpx.get(f"{base}/api/metrics").text
    return int(re.search(r"^console_state_encodings_total (\d+)$", text, re.M).group(1))


def frames_sent(base: str) -> dict[int, int]:
    clients = httpx.get(f"{base}/api/clients").json()["clients"]
    return {c["id"]: c["frames_sent"] for c in clients if c["kind"] == "state"}


def fast_lateness_p99(base: str) -> float:
    timing = httpx.get(f"{base}/api/state", params={"detail": False}).json()["timing"]
    return next((t["lateness_p99"] for t in timing if t["name"] == "fast"), float("nan"))


def fan_out(server: Server, base: str, viewers: int, hz: float, seconds: float):
    # Baseline window: the server with no viewer.
    c0 = server.cpu_seconds()
    time.sleep(seconds)
    idle_cpu = (server.cpu_seconds() - c0) / seconds
    idle_late = fast_lateness_p99(base)

    async def run():
        counts = [0] * viewers  # frames each viewer read (a sanity check: all kept reading)
        go = asyncio.Event()
        url = f"ws://127.0.0.1:{server.port}/ws/state?hz={hz:g}&detail=true"
        tasks = [asyncio.create_task(_viewer(url, seconds, counts, i, go)) for i in range(viewers)]
        await asyncio.sleep(1.0)  # all connected and streaming
        e1 = await asyncio.to_thread(encodings, base)
        f1 = await asyncio.to_thread(frames_sent, base)
        c1, t1 = server.cpu_seconds(), time.monotonic()
        go.set()
        await asyncio.sleep(seconds)
        dt = time.monotonic() - t1
        cpu = (server.cpu_seconds() - c1) / dt
        enc = (await asyncio.to_thread(encodings, base) - e1) / dt
        f2 = await asyncio.to_thread(frames_sent, base)
        sent = [(f2[k] - f1[k]) / dt for k in f1 if k in f2]
        late = await asyncio.to_thread(fast_lateness_p99, base)
        await asyncio.gather(*tasks)
        return cpu, late, sent, enc

    cpu, late, rates, enc = asyncio.run(run())
    return idle_cpu, idle_late, cpu, late, rates, enc


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--viewers", type=int, default=50)
    ap.add_argument("--hz", type=float, default=30.0)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("-n", type=int, default=500, help="commands per latency run")
    ap.add_argument("--fake", action="store_true", help="a test double instead of the live loops")
    args = ap.parse_args()
    print(
        f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}, "
        f"service: {'fake (transport only)' if args.fake else 'live'}"
    )
    server = Server(args.fake)
    base = f"http://127.0.0.1:{server.port}"
    try:
        rest, rest_base = rest_latency(base, args.n)
        ws, ws_base = ws_latency(f"ws://127.0.0.1:{server.port}", args.n)
        idle_cpu, idle_late, cpu, late, rates, enc = fan_out(
            server, base, args.viewers, args.hz, args.seconds
        )
    finally:
        server.close()
    rows = []
    for name, s, b in (("REST POST /api/jog", rest, rest_base), ("ws jog -> ack", ws, ws_base)):
        rows.append([name, format_time(pct(s, 0.5)), format_time(pct(s, 0.99)),
                     format_time(pct(b, 0.5)), format_ratio(pct(s, 0.5) / pct(b, 0.5)),
                     "yes" if pct(s, 0.99) < 0.020 else "NO"])  # fmt: skip
    print_table(
        ["command", "p50", "p99", "baseline p50", "p50 / baseline", "p99 < 20 ms"],
        rows,
        title=f"Command latency on loopback ({args.n} sequential; baseline: GET /api/lease, "
        "lease_heartbeat)",
    )
    print()
    print_table(
        ["viewers", "hz", "server CPU", "idle CPU", "viewer cost", "sent min", "sent median",
         "encodings/s",
         "fast lateness p99 (idle / viewers)", "< 50% core"],
        [[args.viewers, f"{args.hz:g}", f"{100 * cpu:.1f}%", f"{100 * idle_cpu:.1f}%",
          f"{100 * (cpu - idle_cpu):.1f}%", f"{min(rates):.1f} Hz",
          f"{statistics.median(rates):.1f} Hz", f"{enc:.0f}",
          f"{format_time(idle_late)} / {format_time(late)}",
          "yes" if cpu - idle_cpu < 0.5 else "NO"]],
        title="State fan-out (detail=true frames; CPU in % of one core, /proc/<pid>/stat)",
    )  # fmt: skip


if __name__ == "__main__":
    main()
