"""Runtime benchmark: wall-clock loop rates and lateness, and virtual-clock speed.

    python benchmarks/bench_runtime.py [--duration 30] [--viewers 20] [--scenario-seconds 40]

Measured, each for --duration seconds of wall time, on the idle arm:

1. Baselines: the platform's own floor, ``cyclictest`` (Debian's ``rt-tests``: a C thread
   at ``SCHED_FIFO`` 90 with locked memory waking every 1 ms; skipped with a note when it is
   not installed or not permitted), run before and after the loops so that the figures
   bracket them in time; and a bare 1 kHz loop doing no work on the WallClock, as a normal
   thread that only sleeps (what the OS alone costs) and with the loop thread's real-time
   settings (``SCHED_FIFO`` if permitted, spin before due times).
2. The control loops in their own process (``ProcessService``, as the server runs them),
   without OS settings (a normal thread, sleep only, automatic garbage collection), with
   the default ``RealtimeSettings``, the same with the slow loop's planning in the loop
   thread (``slow_thread=False``) instead of on its own thread, and with the actuator
   servo in a process of its own (``servo_process=True``), each with the command acks'
   latency; and, planning on its thread and in place, with the arm moving from side to
   side through via points (the IK and the FSM at work every slow tick).
3. A real operator server (subprocess, the live service) read through ``/api/metrics``:
   idle, then with --viewers websocket clients on ``/ws/state?hz=30&detail=true``.
4. The §5 scenario on the virtual clock: simulated seconds per wall second; then a second
   run with the emulation's parts timed, for the split of a fast cycle's time.

Loop statistics cover a sliding window of the last 2000 cycles of each loop (2 s of the
1 kHz servo); they are sampled every 2 s: p50 is the median of the windows' p50, p99 the
median of the windows' p99 (worst window in brackets), max the largest.
Targets: servo (1 kHz) p99 lateness < 200 µs idle; §5 ≥ 20x real time.
"""

from __future__ import annotations

import argparse
import asyncio
import os
import queue
import re
import shutil
import signal
import statistics
import subprocess
import sys
import threading
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(1, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))  # the checkout
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import numpy as np
from _timing import format_ratio, format_time, print_table

from console.control.wire import to_domain
from console.headless.runner import run_scenario
from console.headless.scenario import SCENARIO_DIR
from console.protocol import AddViaPoints, Execute, PlannerSettings, ViaPoint
from console.runtime.clock import WallClock
from console.runtime.process import ProcessService
from console.runtime.realtime import RealtimeSettings

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOKEN = "bench-token-0123456789abcdef"
TESTS = os.path.join(ROOT, "tests")
SERVER = (
    "import sys; sys.path.insert(0, {tests!r});"
    "from console.serve import serve; from console.settings import ConsoleSettings;"
    "sys.exit(serve(ConsoleSettings(port=0, line_port=0, max_state_clients=1000)))"
)
SWEEP = [ViaPoint(x=x, y=4.6, theta=0.5 * x) for x in (0.4, -0.4)] * 3  # side to side
TARGET_P99_S = 200e-6
TARGET_SPEED = 20.0
SAMPLE_S = 2.0
LOOPS = ("servo", "fast", "slow")


def bare_loop(seconds: float, realtime: RealtimeSettings | None) -> np.ndarray:
    """Lateness (s) of a 1 kHz loop doing nothing, in a fresh thread."""
    out: list[np.ndarray] = []

    def run():
        spin = 0.0
        if realtime is not None:
            realtime.apply_to_current_thread()
            spin = realtime.spin_s
        clock = WallClock(spin_s=spin)
        n = int(seconds * 1000)
        late = np.empty(n)
        t0 = clock.now() + 0.01
        for k in range(n):
            due = t0 + k * 1e-3
            clock.sleep_until(due)
            late[k] = clock.now() - due
        out.append(late)

    th = threading.Thread(target=run)
    th.start()
    th.join()
    return out[0]


def cyclictest(seconds: float) -> np.ndarray | str:
    """Lateness (s) of ``cyclictest`` at 1 kHz for ``seconds``, from its µs histogram; or
    why it could not run."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return "cyclictest not installed (apt-get install rt-tests)"
    loops = int(seconds * 1000)
    cmd = [exe, "-m", "-p", "90", "-i", "1000", "-l", str(loops), "-q", "-h", "20000"]
    try:
        out = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds + 30)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"cyclictest failed ({exc})"
    bins = [line.split() for line in out.stdout.splitlines() if line[:1].isdigit()]
    if out.returncode != 0 or not bins:
        return f"cyclictest failed (exit {out.returncode}: {out.stderr.strip()[:120]})"
    us = np.array([int(b[0]) for b in bins], dtype=float)
    counts = np.array([int(b[1]) for b in bins])
    late = np.repeat(us, counts) * 1e-6
    over = re.search(r"# Max Latencies:\s*(\d+)", out.stdout)
    if over and int(over.group(1)) * 1e-6 > late.max():  # beyond the histogram: keep the max
        late = np.append(late, int(over.group(1)) * 1e-6)
    return late


def lateness_row(label: str, late: np.ndarray) -> list[str]:
    p99 = np.percentile(late, 99)
    return [label, "1000 Hz", format_time(np.percentile(late, 50)), format_time(p99),
            format_time(late.max()), "-", format_ratio(p99 / TARGET_P99_S)]  # fmt: skip


class Windows:
    """Loop statistics sampled every SAMPLE_S from a snapshot-like source."""

    def __init__(self):
        self.rows: dict[str, list[tuple[float, float, float, float, int]]] = {}

    def add(self, name, rate, p50, p99, mx, overruns):
        self.rows.setdefault(name, []).append((rate, p50, p99, mx, overruns))

    def table_rows(self, label: str) -> list[list[str]]:
        rows = []
        for name in LOOPS:
            w = self.rows.get(name, [])[1:]  # the first window holds the start-up
            if not w:
                continue
            rate, p50, p99, mx, ov = zip(*w, strict=True)
            row = [f"{label}: {name}", f"{statistics.median(rate):.0f} Hz"]
            row += [format_time(statistics.median(p50))]
            row += [f"{format_time(statistics.median(p99))} ({format_time(max(p99))})"]
            row += [format_time(max(mx)), str(ov[-1] - ov[0])]
            if name == "servo":
                row.append(format_ratio(statistics.median(p99) / TARGET_P99_S))
            else:
                row.append("")
            rows.append(row)
        return rows


def sample_service(svc: ProcessService, seconds: float, moving: bool = False) -> Windows:
    """Loop statistics every SAMPLE_S; with ``moving`` the arm executes via points from
    side to side all along (IK and the FSM at work every slow tick)."""
    w = Windows()
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        if moving and svc.snapshot().mode == "idle":
            svc.submit(to_domain(AddViaPoints(points=SWEEP)))
            svc.submit(to_domain(Execute()))
        time.sleep(SAMPLE_S)
        for lt in svc.snapshot().timing:
            w.add(lt.name, lt.rate_hz, lt.lateness_p50, lt.lateness_p99, lt.lateness_max,
                  lt.overruns)  # fmt: skip
    return w


def service_io(svc: ProcessService, seconds: float = 3.0, commands: int = 30) -> str:
    """Distinct snapshots the parent sees per second, then the round trip of accepted
    commands (ack only after the loop applied it and a snapshot showing it is out)."""
    seen, last = 0, None
    t_end = time.monotonic() + seconds
    while time.monotonic() < t_end:
        snap = svc.snapshot()
        if snap is not last:
            seen, last = seen + 1, snap
        time.sleep(0.002)
    acks = []
    for k in range(commands):
        t0 = time.perf_counter()
        ack = svc.submit(to_domain(PlannerSettings(id=f"bench-{k}", fsm=True)))
        acks.append(time.perf_counter() - t0)
        assert ack.ok, ack.message
        time.sleep(0.05)
    p50, p99 = (format_time(np.percentile(acks, q)) for q in (50, 99))
    return f"snapshots {seen / seconds:.1f}/s (asked {svc.publish_hz:g}); ack p50 {p50}, p99 {p99}"


class Server:
    """The operator server in a subprocess on a free loopback port (live service)."""

    def __init__(self) -> None:
        env = dict(os.environ, CONSOLE_TOKEN=TOKEN, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [ROOT, env.get("PYTHONPATH")]))
        self.proc = subprocess.Popen(
            [sys.executable, "-c", SERVER.format(tests=TESTS)],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, cwd=ROOT,
        )  # fmt: skip
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(
            target=lambda: [self.lines.put(x) for x in self.proc.stdout], daemon=True
        ).start()
        self.status = ""
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            line = self.lines.get(timeout=60)
            if m := re.match(r"API docs\s+http://127\.0\.0\.1:(\d+)/", line):
                self.port = int(m.group(1))
                return
        raise RuntimeError("server did not start")

    def close(self) -> None:
        while not self.lines.empty():
            line = self.lines.get()
            if line.startswith("control loops:"):
                self.status = line.strip()
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()


_METRIC = re.compile(r'^(console_loop_\w+)\{loop="(\w+)"(?:,quantile="([\d.]+)")?\} (\S+)$', re.M)


def sample_metrics(port: int, seconds: float) -> Windows:
    import httpx

    w = Windows()
    t_end = time.monotonic() + seconds
    with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=10.0) as http:
        while time.monotonic() < t_end:
            time.sleep(SAMPLE_S)
            values: dict[tuple[str, str, str | None], float] = {}
            for name, loop, q, v in _METRIC.findall(http.get("/api/metrics").text):
                values[(name, loop, q or None)] = float(v)
            for loop in LOOPS:
                lat = "console_loop_lateness_seconds"
                w.add(loop, values[("console_loop_rate_hz", loop, None)],
                      values[(lat, loop, "0.5")], values[(lat, loop, "0.99")],
                      values[(lat, loop, "1")],
                      int(values[("console_loop_overruns_total", loop, None)]))  # fmt: skip
    return w


async def _viewers(port: int, n: int, seconds: float, counts: list[int]) -> None:
    from websockets.asyncio.client import connect

    url = f"ws://127.0.0.1:{port}/ws/state?hz=30&detail=true"

    async def one(i: int) -> None:
        async with connect(url, max_size=None, open_timeout=20) as ws:
            t_end = time.monotonic() + seconds
            while time.monotonic() < t_end:
                await ws.recv()
                counts[i] += 1

    await asyncio.gather(*(one(i) for i in range(n)))


def with_viewers(port: int, n: int, seconds: float) -> tuple[Windows, float]:
    counts = [0] * n
    th = threading.Thread(target=lambda: asyncio.run(_viewers(port, n, seconds + 3.0, counts)))
    th.start()
    time.sleep(2.0)  # connected and streaming
    c0 = sum(counts)
    t0 = time.monotonic()
    w = sample_metrics(port, seconds)
    rate = (sum(counts) - c0) / (time.monotonic() - t0) / n
    th.join()
    return w, rate


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--duration", "--seconds", type=float, default=30.0,
                    help="wall seconds per wall-clock measurement")  # fmt: skip
    ap.add_argument("--viewers", type=int, default=20)
    ap.add_argument("--scenario-seconds", type=float, default=40.0)
    ap.add_argument("--skip", default="", help="comma list of: bare,process,server,virtual")
    args = ap.parse_args()
    skip = set(filter(None, args.skip.split(",")))
    d = max(args.duration, 2 * SAMPLE_S + 1)
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}")
    headers = ["loop", "achieved", "late p50", "late p99 (worst window)", "late max",
               "overruns", "p99 / target"]  # fmt: skip
    rows: list[list[str]] = []
    notes: list[str] = []

    def floor(when: str) -> None:
        late = cyclictest(min(d, 10.0))
        if isinstance(late, str):
            notes.append(f"platform floor {when}: {late}")
        else:
            rows.append(lateness_row(f"cyclictest (C), {when}", late))

    if "bare" not in skip:
        floor("before")
        for label, rt in (("bare 1 kHz, sleep only", None),
                          ("bare 1 kHz, real-time settings", RealtimeSettings())):  # fmt: skip
            rows.append(lateness_row(label, bare_loop(min(d, 10.0), rt)))
    status = ""
    io_lines: list[str] = []
    if "process" not in skip:
        settings = RealtimeSettings()
        configs = (("process, no OS settings", None, False, True, False),
                   ("process, RealtimeSettings()", settings, False, True, False),
                   ("  … slow planning in place", settings, False, False, False),
                   ("  … arm moving", settings, False, True, True),
                   ("  … arm moving, slow planning in place", settings, False, False, True),
                   ("process + servo process", settings, True, True, False))  # fmt: skip
        for label, rt, servo, slow_thread, moving in configs:
            svc = ProcessService(realtime=rt, servo_process=servo, slow_thread=slow_thread)
            svc.start()
            if servo:
                status = svc.realtime_status()
            w = sample_service(svc, d, moving)
            if not moving:
                io_lines.append(f"{label}: {service_io(svc)}")
            svc.stop()
            rows += w.table_rows(label)
    viewer_rate = None
    server_status = ""
    if "server" not in skip:
        server = Server()
        try:
            time.sleep(2.0)
            rows += sample_metrics(server.port, d).table_rows("server, idle")
            w, viewer_rate = with_viewers(server.port, args.viewers, d)
            rows += w.table_rows(f"server, {args.viewers} viewers")
        finally:
            server.close()
            server_status = server.status
    if "bare" not in skip:
        floor("after")
    title = f"Wall clock, {d:g} s per row, arm idle unless said (servo 1 kHz, fast 500 Hz)"
    print_table(headers, rows, title=title)
    for line in notes:
        print(line)
    if status:
        print(f"loop thread: {status}")
    for line in io_lines:
        print(line)
    if server_status:
        print(f"server's {server_status}")
    if viewer_rate is not None:
        print(f"state frames per viewer: {viewer_rate:.1f} /s (asked 30)")

    if "virtual" not in skip:
        path = SCENARIO_DIR / "section5.toml"
        s = run_scenario(path.read_text(), source=str(path), duration=args.scenario_seconds)
        print_table(
            ["scenario", "simulated", "wall", "speed (x real time)", "fast cycles/s",
             "speed / target"],
            [[s.scenario, f"{s.duration:g} s", f"{s.wall_time:.2f} s", f"{s.speed:.2f}x",
              f"{s.fast_cycles / s.wall_time:.0f}", format_ratio(s.speed / TARGET_SPEED)]],
            title="Virtual clock",
        )  # fmt: skip
        split = cycle_split(path, args.scenario_seconds)
        budget = 2e-3 / TARGET_SPEED  # per 2 ms fast cycle at the target speed
        print_table(
            ["part", "per fast cycle", "share", "/ the 20x budget"],
            [[name, format_time(v), f"{v / split['whole run']:.0%}", f"{v / budget:.2f}"]
             for name, v in split.items()],
            title=f"Virtual clock: where a fast cycle's time goes (a second run, timed parts); "
            f"20x real time leaves {format_time(budget)} per 2 ms cycle",
        )  # fmt: skip


def cycle_split(path, seconds: float) -> dict[str, float]:
    """Mean wall time per fast cycle (s) of the emulation's parts in a §5 run: the sensor
    physics, the bus poll and the servo, each timed around its call; the rest is the
    planner, the controller, the scheduler and the runner's samples."""
    from console.testbed.actuators import LeadScrewAxes
    from console.testbed.driver import BusDriver
    from console.testbed.emulated import EmulatedPhysics

    parts = {"emulated sensor physics": (EmulatedPhysics, "update"),
             "bus poll (20 IR reads)": (BusDriver, "poll"),
             "servo (2 steps)": (LeadScrewAxes, "update")}  # fmt: skip
    spent = dict.fromkeys(parts, 0.0)
    originals = {}
    for name, (cls, attr) in parts.items():
        originals[name] = fn = getattr(cls, attr)

        def timed(*a, _fn=fn, _name=name, **k):
            t0 = time.perf_counter()
            try:
                return _fn(*a, **k)
            finally:
                spent[_name] += time.perf_counter() - t0

        setattr(cls, attr, timed)
    try:
        s = run_scenario(path.read_text(), source=str(path), duration=seconds)
    finally:
        for name, (cls, attr) in parts.items():
            setattr(cls, attr, originals[name])
    n = s.fast_cycles
    out = {name: v / n for name, v in spent.items()}
    out["planner, controller, scheduler, runner"] = s.wall_time / n - sum(out.values())
    out["whole run"] = s.wall_time / n
    return out


if __name__ == "__main__":
    main()
