"""Load, soak and reconnect storm against a real server subprocess (loopback only).

Shared by ``benchmarks/soak.py`` (full settings, timing targets) and ``tests/test_soak.py``
(short, no timing targets). Two phases:

* **load**: ``viewers`` websockets on ``/ws/state`` at ``hz``, ``stalled`` of them raw
  sockets that complete the handshake and never read (a 4 KiB receive buffer), while one
  operator on ``/ws/control`` sends ``cmd_rate`` harmless commands a second
  (``planner_settings`` with ``fsm: true``, which the live controller accepts and which
  changes nothing), each with an id, pipelined on a fixed schedule. Measured: commands
  sent, acknowledged and lost (no ack, a refusal or an error), ack latency from send to
  ack, the largest frame any viewer had waiting in the server (``pending_bytes`` of
  ``/api/clients``; beyond it only the transport's bounded write buffer), whether every
  stalled viewer was dropped, the server's RSS and thread count (/proc) and asyncio task
  count (/api/health) over time, the frames each reading viewer got, and the fast loop's
  lateness p99 (``timing`` of the state). The viewers run in a child process so the
  operator's latencies are not those of a client busy reading 3000 frames a second, at a
  lower priority (``VIEWER_NICE``) so that the load generator, which in use runs on other
  machines, does not take the CPU time of the server it loads.
* **storm**: ``storm_clients`` clients each connecting to ``/ws/state``, reading one frame
  and closing, ``storm_rate_hz`` times a second for ``storm_s``, then the server's threads,
  tasks and open clients compared with before: no hang (every connect within
  ``CONNECT_TIMEOUT_S``), nothing leaked.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing as mp
import os
import statistics
import time
from dataclasses import dataclass, field

import httpx
from _server import ServerProcess, stalled_viewer
from websockets.asyncio.client import connect
from websockets.exceptions import ConnectionClosed

#: A connect, a read or a reply that takes longer than this counts as a hang (s).
CONNECT_TIMEOUT_S = 10.0
#: Commands not acknowledged this long after the last one was sent are lost (s).
ACK_GRACE_S = 3.0
#: Receive buffer of a stalled viewer's socket (bytes).
STALLED_RCVBUF = 4096
#: The server's state is sampled this often (s).
SAMPLE_PERIOD_S = 0.5
#: How long the storm phase waits for closed connections to be cleaned up (s).
SETTLE_S = 3.0
#: Niceness added to the viewer process: the load generator shares the machine with the
#: server it loads (viewers are remote in use), so it must not take the server's CPU time.
VIEWER_NICE = 10


@dataclass(frozen=True)
class SoakConfig:
    """Sizes and durations of both phases (s, Hz, counts)."""

    duration_s: float = 60.0
    viewers: int = 100
    stalled: int = 10
    cmd_rate: float = 50.0
    hz: float = 30.0
    detail: bool = True
    storm_clients: int = 50
    storm_rate_hz: float = 10.0
    storm_s: float = 60.0
    #: Longest wait after the load phase for the stalled viewers to be dropped (s).
    drop_wait_s: float = 30.0


@dataclass
class LoadResult:
    sent: int = 0
    acked: int = 0
    lost: int = 0
    refused: list[str] = field(default_factory=list)
    ack_latencies_s: list[float] = field(default_factory=list)
    max_pending_bytes: int = 0
    max_send_waiting_s: float = 0.0
    stalled: int = 0
    dropped: int = 0
    drop_after_s: float | None = None
    reader_rates_hz: list[float] = field(default_factory=list)
    reader_errors: list[str] = field(default_factory=list)
    rss_start_kb: int = 0
    rss_end_kb: int = 0
    rss_max_kb: int = 0
    threads_start: int = 0
    threads_max: int = 0
    tasks_max: int = 0
    fast_lateness_p99_s: float = float("nan")
    fast_lateness_max_s: float = float("nan")
    control_error: str | None = None

    def ack_quantile(self, q: float) -> float:
        return quantile(self.ack_latencies_s, q)


@dataclass
class StormResult:
    connects: int = 0
    failures: list[str] = field(default_factory=list)
    connect_latencies_s: list[float] = field(default_factory=list)
    threads_before: int = 0
    threads_after: int = 0
    tasks_before: int = 0
    tasks_after: int = 0
    clients_before: dict = field(default_factory=dict)
    clients_after: dict = field(default_factory=dict)
    rss_before_kb: int = 0
    rss_after_kb: int = 0
    achieved_rate_hz: float = 0.0


def quantile(samples: list[float], q: float) -> float:
    if not samples:
        return float("nan")
    s = sorted(samples)
    return s[min(len(s) - 1, round(q * (len(s) - 1)))]


def start_server(**overrides) -> ServerProcess:
    """The live server on free loopback ports, with room for the soak's clients."""
    settings = {
        "view_enabled": False,
        "max_state_clients": 1000,
        "max_control_clients": 16,
    }
    settings.update(overrides)
    return ServerProcess(service="live", **settings)


# -- viewers (child process) --------------------------------------------------------------


async def _reader(url: str, seconds: float, out: list, i: int) -> None:
    try:
        async with connect(url, max_size=None, open_timeout=CONNECT_TIMEOUT_S) as ws:
            await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S)
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < seconds:
                await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S)
                n += 1
            out[i] = n / (time.monotonic() - t0)
    except Exception as e:  # reported, not raised: the parent judges
        out[i] = f"{type(e).__name__}: {e}"


def _viewers_main(port: int, cfg: SoakConfig, conn) -> None:
    """Child process: open the stalled sockets and the readers, report when done."""
    os.nice(VIEWER_NICE)
    path = f"/ws/state?hz={cfg.hz:g}&detail={'true' if cfg.detail else 'false'}"
    stalled = [
        stalled_viewer(port, path, rcvbuf=STALLED_RCVBUF, timeout_s=CONNECT_TIMEOUT_S)
        for _ in range(cfg.stalled)
    ]
    conn.send(("stalled", len(stalled)))
    readers = cfg.viewers - cfg.stalled
    out: list = [None] * readers

    async def run() -> None:
        url = f"ws://127.0.0.1:{port}{path}"
        await asyncio.gather(*(_reader(url, cfg.duration_s, out, i) for i in range(readers)))

    asyncio.run(run())
    conn.send(("readers", out))
    conn.recv()  # the parent says when the stalled sockets may go
    for s in stalled:
        s.close()


# -- operator and sampling (parent) ------------------------------------------------------


async def _operator(ws_url: str, token: str, cfg: SoakConfig, result: LoadResult) -> None:
    sent_at: dict[str, float] = {}
    done = asyncio.Event()
    n_total = int(cfg.duration_s * cfg.cmd_rate)

    async with connect(
        f"{ws_url}/ws/control",
        additional_headers={"Authorization": f"Bearer {token}"},
        open_timeout=CONNECT_TIMEOUT_S,
    ) as ws:
        await ws.send(json.dumps({"type": "lease_acquire", "id": "lease"}))
        reply = json.loads(await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S))
        if reply.get("type") != "lease" or not reply.get("lease_id"):
            raise RuntimeError(f"no lease: {reply}")

        async def receive() -> None:
            while len(sent_at) or not done.is_set():
                try:
                    text = await asyncio.wait_for(ws.recv(), ACK_GRACE_S)
                except TimeoutError:
                    return
                except ConnectionClosed as e:
                    result.control_error = f"control connection closed: {e}"
                    return
                t = time.perf_counter()
                msg = json.loads(text)
                t0 = sent_at.pop(msg.get("id"), None)
                if t0 is None:
                    result.refused.append(f"unexpected reply {msg}")
                    continue
                if msg.get("type") == "ack" and msg.get("ok"):
                    result.acked += 1
                    result.ack_latencies_s.append(t - t0)
                else:
                    result.refused.append(json.dumps(msg)[:200])
                if done.is_set() and not sent_at:
                    return

        receiver = asyncio.create_task(receive())
        start = time.perf_counter()
        try:
            for i in range(n_total):
                delay = start + i / cfg.cmd_rate - time.perf_counter()
                if delay > 0:
                    await asyncio.sleep(delay)
                cid = f"c{i}"
                sent_at[cid] = time.perf_counter()
                await ws.send(json.dumps({"type": "planner_settings", "id": cid, "fsm": True}))
                result.sent += 1
        except ConnectionClosed as e:  # reported (every command not acked is lost)
            result.control_error = f"control connection closed: {e}"
        done.set()
        await receiver
        result.lost = len(sent_at) + len(result.refused)
        if result.control_error is None:
            await ws.send(json.dumps({"type": "lease_release", "id": "release"}))


async def _sample(server: ServerProcess, http: httpx.AsyncClient, result: LoadResult) -> None:
    while True:
        try:
            clients = (await http.get("/api/clients")).json()["clients"]
            health = (await http.get("/api/health")).json()
        except httpx.HTTPError:
            await asyncio.sleep(SAMPLE_PERIOD_S)
            continue
        for c in clients:
            result.max_pending_bytes = max(result.max_pending_bytes, c.get("pending_bytes", 0))
            result.max_send_waiting_s = max(result.max_send_waiting_s, c["send_waiting_s"])
        result.tasks_max = max(result.tasks_max, health["tasks"])
        result.threads_max = max(result.threads_max, server.proc_status("Threads"))
        result.rss_max_kb = max(result.rss_max_kb, server.proc_status("VmRSS"))
        await asyncio.sleep(SAMPLE_PERIOD_S)


async def _fast_timing(http: httpx.AsyncClient) -> tuple[float, float]:
    timing = (await http.get("/api/state", params={"detail": False})).json()["timing"]
    fast = next(t for t in timing if t["name"] == "fast")
    return fast["lateness_p99"], fast["lateness_max"]


def run_load(server: ServerProcess, cfg: SoakConfig) -> LoadResult:
    """The load phase (see the module docstring)."""
    result = LoadResult(
        rss_start_kb=server.proc_status("VmRSS"), threads_start=server.proc_status("Threads")
    )
    parent, child = mp.get_context("spawn").Pipe()
    viewers = mp.get_context("spawn").Process(
        target=_viewers_main, args=(server.port, cfg, child), daemon=True
    )
    viewers.start()
    try:
        if not parent.poll(CONNECT_TIMEOUT_S + 30):
            raise RuntimeError("viewer process did not start")
        _, result.stalled = parent.recv()

        async def go() -> None:
            async with httpx.AsyncClient(base_url=server.base_url, timeout=CONNECT_TIMEOUT_S) as h:
                sampler = asyncio.create_task(_sample(server, h, result))
                await _operator(server.ws_url, server.token, cfg, result)
                while not parent.poll():
                    await asyncio.sleep(0.1)
                _, rates = parent.recv()
                result.reader_rates_hz = [r for r in rates if isinstance(r, float)]
                result.reader_errors = [str(r) for r in rates if not isinstance(r, float)]
                # Stalled viewers: dropped by the server once unwritable for its stall limit.
                t0 = time.monotonic()
                while time.monotonic() - t0 < cfg.drop_wait_s:
                    result.dropped = (await h.get("/api/health")).json()["viewers_dropped"]
                    if result.dropped >= result.stalled:
                        result.drop_after_s = time.monotonic() - t0
                        break
                    await asyncio.sleep(SAMPLE_PERIOD_S)
                sampler.cancel()
                result.fast_lateness_p99_s, result.fast_lateness_max_s = await _fast_timing(h)

        asyncio.run(go())
        result.rss_end_kb = server.proc_status("VmRSS")
    finally:
        parent.send("close")
        viewers.join(timeout=CONNECT_TIMEOUT_S)
        if viewers.is_alive():
            viewers.kill()
    return result


# -- reconnect storm -----------------------------------------------------------------------


async def _health(http: httpx.AsyncClient) -> dict:
    return (await http.get("/api/health")).json()


async def _storm_client(url: str, cfg: SoakConfig, result: StormResult, end: float) -> None:
    period = 1.0 / cfg.storm_rate_hz
    next_at = time.perf_counter()
    while time.perf_counter() < end:
        t0 = time.perf_counter()
        try:
            async with connect(url, open_timeout=CONNECT_TIMEOUT_S, max_size=None) as ws:
                await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S)
            result.connects += 1
            result.connect_latencies_s.append(time.perf_counter() - t0)
        except Exception as e:
            result.failures.append(f"{type(e).__name__}: {e}")
        next_at += period
        await asyncio.sleep(max(0.0, next_at - time.perf_counter()))


def run_storm(server: ServerProcess, cfg: SoakConfig) -> StormResult:
    """The reconnect storm (see the module docstring)."""
    result = StormResult()

    async def go() -> None:
        async with httpx.AsyncClient(base_url=server.base_url, timeout=CONNECT_TIMEOUT_S) as h:
            before = await _health(h)
            result.threads_before = server.proc_status("Threads")
            result.tasks_before, result.clients_before = before["tasks"], before["clients"]
            result.rss_before_kb = server.proc_status("VmRSS")
            url = f"{server.ws_url}/ws/state?hz={cfg.hz:g}&detail=false"
            t0 = time.perf_counter()
            end = t0 + cfg.storm_s
            await asyncio.gather(
                *(_storm_client(url, cfg, result, end) for _ in range(cfg.storm_clients))
            )
            result.achieved_rate_hz = result.connects / (time.perf_counter() - t0)
            deadline = time.monotonic() + SETTLE_S
            while True:  # closed connections are cleaned up asynchronously
                after = await asyncio.wait_for(_health(h), CONNECT_TIMEOUT_S)
                result.tasks_after, result.clients_after = after["tasks"], after["clients"]
                result.threads_after = server.proc_status("Threads")
                settled = (
                    result.tasks_after <= result.tasks_before
                    and result.clients_after == result.clients_before
                    and result.threads_after <= result.threads_before
                )
                if settled or time.monotonic() > deadline:
                    break
                await asyncio.sleep(0.2)
            result.rss_after_kb = server.proc_status("VmRSS")

    asyncio.run(go())
    return result


# -- report --------------------------------------------------------------------------------


def describe(cfg: SoakConfig, load: LoadResult, storm: StormResult) -> list[str]:
    """Every figure, one per line."""
    rates = load.reader_rates_hz
    return [
        f"load: {cfg.viewers} viewers at {cfg.hz:g} Hz (detail={cfg.detail}), {cfg.stalled} "
        f"stalled, operator {cfg.cmd_rate:g} commands/s, {cfg.duration_s:g} s",
        f"  commands sent {load.sent}, acked {load.acked}, lost {load.lost}"
        + (f" ({load.control_error})" if load.control_error else ""),
        f"  ack latency p50 {load.ack_quantile(0.5) * 1e3:.2f} ms, "
        f"p99 {load.ack_quantile(0.99) * 1e3:.2f} ms, max {load.ack_quantile(1.0) * 1e3:.2f} ms",
        f"  reading viewers {len(rates)} ok, {len(load.reader_errors)} failed; rate min "
        f"{min(rates, default=float('nan')):.1f} / median "
        f"{statistics.median(rates) if rates else float('nan'):.1f} Hz",
        f"  most bytes held for one client {load.max_pending_bytes} B (frame handed over plus "
        f"the transport's unsent bytes); longest time behind {load.max_send_waiting_s:.2f} s",
        f"  stalled viewers {load.stalled}, dropped {load.dropped}"
        + (f" ({load.drop_after_s:.1f} s after the load)" if load.drop_after_s is not None else ""),
        f"  server RSS {load.rss_start_kb / 1024:.1f} -> {load.rss_end_kb / 1024:.1f} MiB "
        f"(max {load.rss_max_kb / 1024:.1f}, growth {growth_mb(load):.1f} MiB); threads "
        f"{load.threads_start} (max {load.threads_max}); asyncio tasks max {load.tasks_max}",
        f"  fast loop lateness p99 {load.fast_lateness_p99_s * 1e3:.3f} ms, "
        f"max {load.fast_lateness_max_s * 1e3:.3f} ms",
        f"storm: {cfg.storm_clients} clients x {cfg.storm_rate_hz:g}/s for {cfg.storm_s:g} s",
        f"  connects {storm.connects} ({storm.achieved_rate_hz:.0f}/s), failures "
        f"{len(storm.failures)}, connect+first frame p50 "
        f"{quantile(storm.connect_latencies_s, 0.5) * 1e3:.1f} ms, p99 "
        f"{quantile(storm.connect_latencies_s, 0.99) * 1e3:.1f} ms, max "
        f"{quantile(storm.connect_latencies_s, 1.0) * 1e3:.1f} ms",
        f"  threads {storm.threads_before} -> {storm.threads_after}, asyncio tasks "
        f"{storm.tasks_before} -> {storm.tasks_after}, clients {storm.clients_before} -> "
        f"{storm.clients_after}, RSS {storm.rss_before_kb / 1024:.1f} -> "
        f"{storm.rss_after_kb / 1024:.1f} MiB",
    ]


def growth_mb(load: LoadResult) -> float:
    return (load.rss_end_kb - load.rss_start_kb) / 1024


def failures(
    load: LoadResult,
    storm: StormResult,
    *,
    max_growth_mb: float,
    ack_p99_s: float | None = None,
    max_pending_bytes: int = 2**20,
) -> list[str]:
    """What failed; timing targets only when ``ack_p99_s`` is given (the benchmark)."""
    out = []
    if load.lost or load.sent == 0 or load.acked != load.sent:
        out.append(f"operator commands lost: {load.lost} of {load.sent} ({load.refused[:3]})")
    if load.control_error:
        out.append(load.control_error)
    if load.reader_errors:
        out.append(f"reading viewers failed: {load.reader_errors[:3]}")
    if load.max_pending_bytes >= max_pending_bytes:
        out.append(f"a client had {load.max_pending_bytes} B pending (>= {max_pending_bytes})")
    if load.dropped < load.stalled:
        out.append(f"stalled viewers not dropped: {load.dropped} of {load.stalled}")
    if growth_mb(load) >= max_growth_mb:
        out.append(f"server RSS grew {growth_mb(load):.1f} MiB (>= {max_growth_mb})")
    if storm.failures:
        out.append(f"storm connects failed or hung: {len(storm.failures)} ({storm.failures[:3]})")
    if storm.connects == 0:
        out.append("storm made no connection")
    if storm.threads_after > storm.threads_before:
        out.append(f"threads leaked: {storm.threads_before} -> {storm.threads_after}")
    if storm.tasks_after > storm.tasks_before:
        out.append(f"asyncio tasks leaked: {storm.tasks_before} -> {storm.tasks_after}")
    if storm.clients_after != storm.clients_before:
        out.append(f"clients left open: {storm.clients_before} -> {storm.clients_after}")
    if ack_p99_s is not None and not load.ack_quantile(0.99) < ack_p99_s:
        p99_ms = load.ack_quantile(0.99) * 1e3
        out.append(f"ack p99 {p99_ms:.1f} ms (target < {ack_p99_s * 1e3:g} ms)")
    return out
