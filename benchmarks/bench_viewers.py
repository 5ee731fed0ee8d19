"""Viewers never slow the operator: command acks and the lease with 200 state-stream viewers,
against the operator alone in the same run.

Phases, on one live server on loopback (the control loops in their own process):

1. **alone** (before): the operator on ``/ws/control`` sends ``--cmd-rate`` harmless commands
   a second (``planner_settings`` with ``fsm: true``) and a ``lease_heartbeat`` every
   ``--heartbeat`` s, pipelined on a fixed schedule;
2. **viewers**: the same operator while ``--viewers`` websocket clients read ``/ws/state`` at
   ``--hz`` with detail: ``--stalled`` of them never read (a raw socket with a 4 KiB
   receive buffer), ``--slow`` read one frame every ``1/--slow-hz`` s (a 16 KiB receive
   buffer, no read-ahead in the client library), the rest read as fast as they can.
   The viewers run in a child process at a lower priority (in use they are on other
   machines);
3. **alone** (after), as 1.

Printed per phase: command-ack latency p50 / p99 / max (send to ack, in the operator's
process), commands lost, lease losses (a heartbeat or command refused because the lease
went stale, plus the server's ``lease_holds``); for the viewers phase, frames per second
per viewer (median and minimum of the fast readers, median of the slow ones), how old the
frames the slow readers got were (controller time behind the newest frame any viewer had
seen by then: a backlog would show as seconds), stalled viewers dropped, the largest
number of bytes the server held for one viewer, and the ratio of the viewers phase's ack
p99 to the alone phases'. Target (issue 19 item 7): ack p99 < 50 ms with the viewers, no
lease loss. Exits non-zero if missed.

Run: ``python benchmarks/bench_viewers.py [--duration 15] [--viewers 200] [--stalled 10]
[--slow 40]`` (about a minute at the defaults).
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing as mp
import os
import re
import socket
import statistics
import sys
import time
from dataclasses import dataclass, field

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.join(HERE, "..", "tests"), os.path.join(HERE, "..")]
os.environ["OPENBLAS_NUM_THREADS"] = "1"

import httpx  # noqa: E402
from _server import stalled_viewer  # noqa: E402
from _soak import CONNECT_TIMEOUT_S, STALLED_RCVBUF, VIEWER_NICE, quantile, start_server  # noqa: E402
from websockets.asyncio.client import connect  # noqa: E402
from websockets.exceptions import ConnectionClosed  # noqa: E402

ACK_P99_TARGET_S = 0.050
#: Receive buffer of a slow reader's socket (bytes): frames in it are the client's own backlog.
SLOW_RCVBUF = 16 * 1024
#: Frames a slow reader's websocket library reads ahead (its own backlog, not the
#: server's: the library default, 16, would make every frame it shows 16 reads old).
SLOW_QUEUE = 1
#: Replies not received this long after the last command was sent are lost (s).
ACK_GRACE_S = 3.0
#: A state frame starts ``{"t":<controller time>,``.
T_FIELD = re.compile(r'^\{"t":([-+0-9.eE]+)')


@dataclass
class OperatorResult:
    sent: int = 0
    acked: int = 0
    lost: int = 0
    latencies_s: list[float] = field(default_factory=list)
    heartbeats: int = 0
    lease_losses: int = 0
    server_holds: int = 0
    server_cpu: float = 0.0  # server CPU seconds per second meanwhile
    error: str | None = None


# -- operator (this process) ---------------------------------------------------------------


async def _acquire(ws) -> None:
    await ws.send(json.dumps({"type": "lease_acquire", "id": "acquire"}))


async def run_operator(
    server, seconds: float, cmd_rate: float, heartbeat_s: float
) -> OperatorResult:
    """Commands and heartbeats on a fixed schedule for ``seconds``; every reply matched."""
    result = OperatorResult()
    sent_at: dict[str, tuple[float, str]] = {}
    done = asyncio.Event()
    async with httpx.AsyncClient(base_url=server.base_url, timeout=CONNECT_TIMEOUT_S) as http:
        holds0 = (await http.get("/api/health")).json()["lease_holds"]
        async with connect(
            f"{server.ws_url}/ws/control",
            additional_headers={"Authorization": f"Bearer {server.token}"},
            open_timeout=CONNECT_TIMEOUT_S,
        ) as ws:
            await _acquire(ws)
            reply = json.loads(await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S))
            if not reply.get("lease_id"):
                raise RuntimeError(f"no lease: {reply}")

            async def receive() -> None:
                while sent_at or not done.is_set():
                    try:
                        text = await asyncio.wait_for(ws.recv(), ACK_GRACE_S)
                    except (TimeoutError, ConnectionClosed) as e:
                        result.error = result.error or f"{type(e).__name__}: {e}"
                        return
                    t = time.perf_counter()
                    msg = json.loads(text)
                    t0, kind = sent_at.pop(msg.get("id"), (None, None))
                    if kind == "command":
                        ok = msg.get("type") == "ack" and msg.get("ok")
                        result.acked += bool(ok)
                        if ok:
                            result.latencies_s.append(t - t0)
                        elif "lease" in json.dumps(msg):
                            result.lease_losses += 1
                            await _acquire(ws)
                    elif kind == "heartbeat":
                        if not (msg.get("type") == "lease" and msg.get("lease_id")):
                            result.lease_losses += 1
                            await _acquire(ws)

            receiver = asyncio.create_task(receive())
            cpu0 = server.cpu_seconds()
            start = time.perf_counter()
            n_cmd = int(seconds * cmd_rate)
            schedule = [(i / cmd_rate, "command", f"c{i}") for i in range(n_cmd)]
            n_hb = int(seconds / heartbeat_s)
            schedule += [(i * heartbeat_s, "heartbeat", f"h{i}") for i in range(n_hb)]
            try:
                for at, kind, cid in sorted(schedule):
                    delay = start + at - time.perf_counter()
                    if delay > 0:
                        await asyncio.sleep(delay)
                    sent_at[cid] = (time.perf_counter(), kind)
                    if kind == "command":
                        msg = {"type": "planner_settings", "id": cid, "fsm": True}
                        result.sent += 1
                    else:
                        msg = {"type": "lease_heartbeat", "id": cid}
                        result.heartbeats += 1
                    await ws.send(json.dumps(msg))
            except ConnectionClosed as e:
                result.error = f"control connection closed: {e}"
            done.set()
            result.server_cpu = (server.cpu_seconds() - cpu0) / (time.perf_counter() - start)
            await receiver
            result.lost = result.sent - result.acked  # unanswered or refused
        result.server_holds = (await http.get("/api/health")).json()["lease_holds"] - holds0
    return result


# -- viewers (child process) ---------------------------------------------------------------


def _slow_socket(port: int) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, SLOW_RCVBUF)
    s.setblocking(False)
    return s


async def _reader(url: str, port: int, seconds: float, period: float, newest: list, out: dict):
    """Read frames for ``seconds`` (one every ``period`` s if > 0); frames/s and ages."""
    ages: list[float] = []
    try:
        sock = _slow_socket(port) if period > 0 else None
        if sock is not None:
            await asyncio.get_running_loop().sock_connect(sock, ("127.0.0.1", port))
        queue = SLOW_QUEUE if period > 0 else None  # None: the library's default
        kw = {"max_queue": queue} if queue is not None else {}
        async with connect(url, max_size=None, open_timeout=CONNECT_TIMEOUT_S, sock=sock,
                           **kw) as ws:  # fmt: skip
            await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S)
            n, t0 = 0, time.monotonic()
            while time.monotonic() - t0 < seconds:
                text = await asyncio.wait_for(ws.recv(), CONNECT_TIMEOUT_S)
                n += 1
                m = T_FIELD.match(text)
                if m is not None:
                    t = float(m.group(1))
                    newest[0] = max(newest[0], t)
                    if period > 0:
                        ages.append(newest[0] - t)
                if period > 0:
                    await asyncio.sleep(period)
            out["rate"] = n / (time.monotonic() - t0)
            out["ages"] = ages
    except Exception as e:  # reported, not raised
        out["error"] = f"{type(e).__name__}: {e}"


def _viewers_main(port: int, cfg: dict, conn) -> None:
    os.nice(VIEWER_NICE)
    path = f"/ws/state?hz={cfg['hz']:g}&detail=true"
    stalled = [
        stalled_viewer(port, path, rcvbuf=STALLED_RCVBUF, timeout_s=CONNECT_TIMEOUT_S)
        for _ in range(cfg["stalled"])
    ]
    n_read = cfg["viewers"] - cfg["stalled"]
    outs = [dict(slow=i < cfg["slow"]) for i in range(n_read)]
    newest = [float("-inf")]
    conn.send("ready")
    conn.recv()  # the operator has started

    async def run() -> None:
        url = f"ws://127.0.0.1:{port}{path}"
        slow_period = 1.0 / cfg["slow_hz"]
        await asyncio.gather(
            *(
                _reader(url, port, cfg["duration"], slow_period if o["slow"] else 0.0, newest, o)
                for o in outs
            )
        )

    asyncio.run(run())
    conn.send(outs)
    conn.recv()
    for s in stalled:
        s.close()


# -- report ---------------------------------------------------------------------------------


def _ms(x: float) -> str:
    return f"{x * 1e3:.1f} ms"


def describe_operator(name: str, r: OperatorResult) -> str:
    q = r.latencies_s
    return (
        f"{name:<16} acks {r.acked}/{r.sent}, lost {r.lost}, ack p50 {_ms(quantile(q, 0.5))}, "
        f"p99 {_ms(quantile(q, 0.99))}, max {_ms(quantile(q, 1.0))}; heartbeats "
        f"{r.heartbeats}, lease losses {r.lease_losses}, server holds {r.server_holds}; "
        f"server CPU {r.server_cpu:.2f} s/s" + (f" ({r.error})" if r.error else "")
    )


async def _max_held(server, stop: asyncio.Event, box: list) -> None:
    async with httpx.AsyncClient(base_url=server.base_url, timeout=CONNECT_TIMEOUT_S) as http:
        while not stop.is_set():
            try:
                for c in (await http.get("/api/clients")).json()["clients"]:
                    box[0] = max(box[0], c.get("pending_bytes", 0))
            except httpx.HTTPError:
                pass
            await asyncio.sleep(1.0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, default=15.0, help="each phase (s)")
    ap.add_argument("--viewers", type=int, default=200, help="state-stream viewers in all")
    ap.add_argument("--stalled", type=int, default=10, help="viewers that never read")
    ap.add_argument("--slow", type=int, default=40, help="viewers that read slowly")
    ap.add_argument("--slow-hz", type=float, default=3.0, help="frames a slow viewer reads/s")
    ap.add_argument("--hz", type=float, default=30.0, help="state-stream rate asked (Hz)")
    ap.add_argument("--cmd-rate", type=float, default=50.0, help="operator commands per s")
    ap.add_argument("--heartbeat", type=float, default=0.2, help="lease heartbeat period (s)")
    args = ap.parse_args()
    cfg = dict(vars(args))
    print(f"cores: {os.cpu_count()}, load average: {os.getloadavg()[0]:.2f}", flush=True)
    server = start_server()
    try:
        op = (args.duration, args.cmd_rate, args.heartbeat)
        before = asyncio.run(run_operator(server, *op))
        parent, child = mp.get_context("spawn").Pipe()
        viewers = mp.get_context("spawn").Process(
            target=_viewers_main, args=(server.port, cfg, child), daemon=True
        )
        viewers.start()
        try:
            if not parent.poll(CONNECT_TIMEOUT_S + 30) or parent.recv() != "ready":
                raise RuntimeError("viewer process did not start")

            async def loaded() -> tuple[OperatorResult, int]:
                stop, held = asyncio.Event(), [0]
                sampler = asyncio.create_task(_max_held(server, stop, held))
                parent.send("go")
                await asyncio.sleep(1.0)  # the readers connect
                r = await run_operator(server, *op)
                stop.set()
                await sampler
                return r, held[0]

            during, held = asyncio.run(loaded())
            if not parent.poll(args.duration + 60):
                raise RuntimeError("viewer process did not report")
            outs = parent.recv()

            async def dropped() -> int:
                async with httpx.AsyncClient(base_url=server.base_url) as http:
                    return (await http.get("/api/health")).json()["viewers_dropped"]

            n_dropped = asyncio.run(dropped())
        finally:
            parent.send("close")
            viewers.join(timeout=CONNECT_TIMEOUT_S)
            if viewers.is_alive():
                viewers.kill()
        after = asyncio.run(run_operator(server, *op))
    finally:
        server.close()

    fast = [o["rate"] for o in outs if "rate" in o and not o["slow"]]
    slow = [o["rate"] for o in outs if "rate" in o and o["slow"]]
    ages = [a for o in outs if o["slow"] for a in o.get("ages", ())]
    errors = [o["error"] for o in outs if "error" in o]
    base = before.latencies_s + after.latencies_s
    print(
        f"operator: {args.cmd_rate:g} commands/s + a heartbeat every {args.heartbeat:g} s, "
        f"{args.duration:g} s a phase"
    )
    print(describe_operator("alone (before)", before))
    print(describe_operator("with viewers", during))
    print(describe_operator("alone (after)", after))
    print(
        f"viewers: {args.viewers} at {args.hz:g} Hz with detail ({args.stalled} stalled, "
        f"{args.slow} slow at {args.slow_hz:g} reads/s, {len(fast)} fast); failed {len(errors)}"
        + (f" ({errors[:2]})" if errors else "")
    )
    print(
        f"  frames/s per fast viewer median {statistics.median(fast) if fast else 0:.1f}, min "
        f"{min(fast, default=0):.1f}; per slow viewer median "
        f"{statistics.median(slow) if slow else 0:.1f}"
    )
    print(
        f"  slow viewers' frames behind the newest: p50 {_ms(quantile(ages, 0.5))}, p99 "
        f"{_ms(quantile(ages, 0.99))} (controller time); stalled dropped {n_dropped}; most "
        f"held for one viewer {held} B"
    )
    p99_base, p99_load = quantile(base, 0.99), quantile(during.latencies_s, 0.99)
    print(
        f"ack p99 with viewers / alone: {p99_load * 1e3:.1f} / {p99_base * 1e3:.1f} ms = "
        f"{p99_load / p99_base:.2f}x"
    )
    failed = []
    if not p99_load < ACK_P99_TARGET_S:
        failed.append(f"ack p99 with viewers {_ms(p99_load)} (target < 50 ms)")
    losses = sum(r.lease_losses + r.server_holds for r in (before, during, after))
    if losses:
        failed.append(f"lease lost {losses} time(s)")
    if during.lost or during.error:
        failed.append(f"operator commands lost with viewers: {during.lost} ({during.error})")
    for f in failed:
        print(f"FAILED: {f}")
    print("all targets met" if not failed else f"{len(failed)} target(s) missed")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
