"""What every handler shares: the service, settings, lease, limits, counters, encoder."""

from __future__ import annotations

import asyncio
import concurrent.futures
import itertools
import json
import logging
import math
import os
import threading
import time
from collections import Counter, OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field

import anyio.to_thread

from console.api.audit import Audit, default_state_dir, rest_client
from console.api.fanout import OperatorPriority, StateFanout
from console.api.ratelimit import RateLimiter
from console.control.lease import LeaseManager
from console.control.submit import submit_wire
from console.protocol import Ack, Command, Pause
from console.runtime.service import FRESH_POLL_S, FRESH_WAIT_S, ControlService
from console.runtime.snapshot import Snapshot
from console.settings import ConsoleSettings

#: Controller modes in which a lost lease must stop the arm, and the command that does it:
#: a trajectory pauses (``resume`` continues it), homing stops where it is (pause). A jog
#: needs nothing: its watchdog stops it within 300 ms of the last jog command, and any
#: accepted command refreshes the lease.
HOLD_COMMANDS: dict[str, Callable[[str], Command]] = {
    "executing": lambda cid: Pause(id=cid),
    "homing": lambda cid: Pause(id=cid),
}


def _finite(obj):
    """Replace non-finite floats by None, recursively (JSON has no NaN or inf)."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def encode_public(snapshot: Snapshot, *, detail: bool) -> str:
    """``snapshot.to_public(detail=...)`` as compact JSON text (non-finite numbers as null)."""
    public = snapshot.to_public(detail=detail)
    try:
        return json.dumps(public, separators=(",", ":"), allow_nan=False)
    except ValueError:
        return json.dumps(_finite(public), separators=(",", ":"), allow_nan=False)


class StateEncoder:
    """Encodes snapshots once per detail level however many clients read them.

    Viewers pass the stream tick they are serving (``tick``): every viewer of the same rate
    and detail on the same tick shares one encoding, whichever snapshot is newest when the
    last of them gets there. Without a tick (REST), a cached encoding younger than
    ``max_age_s`` is served as is.

    Parameters
    ----------
    max_age_s : float
        Longest a cached encoding is reused for untagged reads (s), >= 0.
    max_ticks : int
        Tick encodings remembered (one per rate/detail group in use), >= 1.
    clock : callable, optional
        Monotonic clock (s).
    """

    def __init__(
        self,
        max_age_s: float = 0.005,
        *,
        max_ticks: int = 16,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if not max_age_s >= 0.0:
            raise ValueError(f"expected max_age_s >= 0, got {max_age_s!r}")
        if max_ticks < 1:
            raise ValueError(f"expected max_ticks >= 1, got {max_ticks!r}")
        self.max_age_s = float(max_age_s)
        self.max_ticks = int(max_ticks)
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: dict[bool, tuple[Snapshot, str, float]] = {}
        self._ticks: OrderedDict[tuple, str] = OrderedDict()
        self.encodings = 0

    def newest(self, service: ControlService, *, detail: bool, tick: tuple | None = None) -> str:
        """The newest state as JSON text, shared with readers of the same ``tick``."""
        now = self._clock()
        with self._lock:
            if tick is not None and (hit := self._ticks.get((detail, *tick))) is not None:
                return hit
            latest = self._latest.get(detail)
        if tick is None and latest is not None and now - latest[2] < self.max_age_s:
            return latest[1]
        text = self.encode(service.snapshot(), detail=detail, now=now)
        if tick is not None:
            with self._lock:
                self._ticks[(detail, *tick)] = text
                while len(self._ticks) > self.max_ticks:
                    self._ticks.popitem(last=False)
        return text

    def encode(self, snapshot: Snapshot, *, detail: bool, now: float | None = None) -> str:
        """``snapshot`` as JSON text (cached while it is the newest one encoded)."""
        with self._lock:
            hit = self._latest.get(detail)
            if hit is not None and hit[0] is snapshot:
                return hit[1]
        text = encode_public(snapshot, detail=detail)
        with self._lock:
            self._latest[detail] = (snapshot, text, self._clock() if now is None else now)
            self.encodings += 1
        return text


@dataclass
class ClientStats:
    """One open connection (state stream, control websocket or line socket).

    For a state-stream viewer (:mod:`console.api.fanout`), ``send_started`` is the
    monotonic time since which its socket has been behind (a frame still being written;
    None when it keeps up), ``pending_bytes`` what the server holds for it (the frame
    handed over plus the unsent bytes in the transport's buffer, at most about one
    frame), ``ticks_skipped`` the ticks it got no frame on because it was behind,
    ``dropped`` whether the server ended the connection because it stayed behind.
    """

    id: int
    kind: str
    peer: str
    connected_at: float
    hz: float | None = None
    detail: bool | None = None
    frames_sent: int = 0
    bytes_sent: int = 0
    ticks_skipped: int = 0
    messages_received: int = 0
    send_started: float | None = None
    pending_bytes: int = 0
    dropped: bool = False

    def public(self, now: float) -> dict:
        return {
            "id": self.id,
            "kind": self.kind,
            "connected_for_s": now - self.connected_at,
            "hz": self.hz,
            "detail": self.detail,
            "frames_sent": self.frames_sent,
            "bytes_sent": self.bytes_sent,
            "ticks_skipped": self.ticks_skipped,
            "messages_received": self.messages_received,
            "send_waiting_s": 0.0 if self.send_started is None else now - self.send_started,
            "pending_bytes": self.pending_bytes,
        }


class ClientRegistry:
    """Open connections per kind, with caps; stats are updated in place by their owner."""

    def __init__(self, caps: dict[str, int]) -> None:
        self._caps = dict(caps)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._open: dict[int, ClientStats] = {}
        self.totals: Counter[str] = Counter()

    def open(self, kind: str, peer: str) -> ClientStats | None:
        """Register a connection, or None when ``kind`` is at its cap."""
        with self._lock:
            if sum(1 for c in self._open.values() if c.kind == kind) >= self._caps[kind]:
                return None
            stats = ClientStats(next(self._ids), kind, peer, time.monotonic())
            self._open[stats.id] = stats
            return stats

    def close(self, stats: ClientStats) -> None:
        with self._lock:
            if self._open.pop(stats.id, None) is not None:
                self.totals[f"{stats.kind}.frames_sent"] += stats.frames_sent
                self.totals[f"{stats.kind}.bytes_sent"] += stats.bytes_sent
                self.totals[f"{stats.kind}.ticks_skipped"] += stats.ticks_skipped
                self.totals[f"{stats.kind}.dropped"] += int(stats.dropped)

    def snapshot(self) -> list[ClientStats]:
        with self._lock:
            return list(self._open.values())

    def count(self, kind: str) -> int:
        with self._lock:
            return sum(1 for c in self._open.values() if c.kind == kind)

    def sum(self, kind: str, attr: str) -> int:
        with self._lock:
            live = sum(getattr(c, attr) for c in self._open.values() if c.kind == kind)
            return live + self.totals[f"{kind}.{attr}"]


class PendingPool:
    """Connections that have not authenticated yet, apart from the authenticated ones.

    The per-channel caps of :class:`ClientRegistry` count authenticated connections only;
    a connection waits here until it authenticates (or its deadline passes). At most
    ``per_address`` connections of one remote address and ``total`` overall wait at once:
    a newcomer over either cap evicts the oldest waiting connection (of its own address
    first), so strangers holding connections open can never keep the operator out; the
    operator's connection authenticates with its first message, long before a flood
    could push it out.

    Parameters
    ----------
    per_address, total : int
        Caps (>= 1).
    """

    def __init__(self, per_address: int, total: int) -> None:
        if per_address < 1 or total < 1:
            raise ValueError(f"expected caps >= 1, got {per_address!r} and {total!r}")
        self.per_address = int(per_address)
        self.total = int(total)
        self._lock = threading.Lock()
        self._ids = itertools.count(1)
        self._waiting: OrderedDict[int, tuple[str, Callable[[], None]]] = OrderedDict()
        self.evicted = 0

    def admit(self, address: str, evict: Callable[[], None]) -> int:
        """Register a waiting connection; ``evict()`` is called (from any thread) to end it
        if a newcomer needs its place. Returns the key for :meth:`leave`."""
        with self._lock:
            victim = None
            same = [k for k, (a, _) in self._waiting.items() if a == address]
            if len(same) >= self.per_address:
                victim = same[0]
            elif len(self._waiting) >= self.total:
                victim = next(iter(self._waiting))
            callback = self._waiting.pop(victim)[1] if victim is not None else None
            key = next(self._ids)
            self._waiting[key] = (address, evict)
            self.evicted += victim is not None
        if callback is not None:
            callback()
        return key

    def leave(self, key: int) -> None:
        """The connection authenticated or ended (a no-op if it was evicted)."""
        with self._lock:
            self._waiting.pop(key, None)

    def count(self) -> int:
        with self._lock:
            return len(self._waiting)


#: Niceness asked for the control lane's thread (Linux; refused without the privilege).
LANE_NICE = -10


class ControlLane:
    """A thread with its own event loop for the operator's control path.

    The line socket is served there, and the control websocket's messages are handled
    there (parsed, checked, submitted to the service, answered), so a command never waits
    for the main event loop to get through a burst of state-stream frames, and the thread
    that waits for the service is the lane itself (no worker-thread hop). The thread asks
    the OS for a higher priority (``nice``); what it got is in :attr:`status`.

    Parameters
    ----------
    nice : int or None
        Niceness tried for the thread (``LANE_NICE``); None keeps the process's.
    """

    def __init__(self, *, nice: int | None = LANE_NICE) -> None:
        self.nice = nice
        self.loop: asyncio.AbstractEventLoop | None = None
        self.status = "not started"
        self._thread: threading.Thread | None = None

    def start(self) -> None:
        """Start the thread and its loop (returns once the loop runs)."""
        if self._thread is not None:
            return
        ready = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(ready,), name="control-lane", daemon=True
        )
        self._thread.start()
        ready.wait()

    def _run(self, ready: threading.Event) -> None:
        loop = asyncio.new_event_loop()
        asyncio.set_event_loop(loop)
        self.status = self._raise_priority()
        self.loop = loop
        loop.call_soon(ready.set)
        try:
            loop.run_forever()
            tasks = asyncio.all_tasks(loop)
            for task in tasks:
                task.cancel()
            loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
        finally:
            loop.close()

    def _raise_priority(self) -> str:
        if self.nice is None:
            return "default priority"
        try:
            os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), self.nice)
        except (AttributeError, OSError) as exc:
            return f"nice {self.nice} refused ({exc})"
        return f"nice {self.nice}"

    def stop(self, timeout_s: float = 5.0) -> None:
        """Stop the loop (cancelling what still runs there) and join the thread."""
        thread, loop = self._thread, self.loop
        if thread is None or loop is None:
            return
        loop.call_soon_threadsafe(loop.stop)
        thread.join(timeout_s)
        self._thread, self.loop = None, None

    def is_current(self) -> bool:
        """True when called from the lane's own thread."""
        return self._thread is not None and threading.current_thread() is self._thread

    def spawn(self, coro: Awaitable) -> concurrent.futures.Future:
        """Run ``coro`` on the lane; its future (thread-safe; cancel cancels the task)."""
        assert self.loop is not None, "the control lane is not running"
        return asyncio.run_coroutine_threadsafe(coro, self.loop)

    async def run(self, coro: Awaitable):
        """Await ``coro`` run on the lane, from any event loop (directly if already there)."""
        if self.is_current():
            return await coro
        return await asyncio.wrap_future(self.spawn(coro))


@dataclass
class ConsoleContext:
    """Everything the transports share; one per app (``app.state.console``)."""

    service: ControlService
    settings: ConsoleSettings
    lease: LeaseManager
    limiter: RateLimiter
    clients: ClientRegistry
    encoder: StateEncoder
    commands: Counter[tuple[str, str]] = field(default_factory=Counter)
    started_at: float = field(default_factory=time.monotonic)
    line_port: int | None = None
    holds: int = 0
    stream_stall_s: float = 10.0  # a viewer unwritable this long is dropped (s)
    fanout: StateFanout | None = None  # the state stream's scheduler (made from the above)
    priority: OperatorPriority = field(default_factory=OperatorPriority)  # operator first
    lane: ControlLane | None = None  # the control path's own thread (the app's lifespan)
    pending: PendingPool = field(default_factory=lambda: PendingPool(8, 64))
    audit: Audit = field(default_factory=lambda: Audit(None, stderr_level="off"))
    _lease_owner: str | None = field(default=None, init=False, repr=False)
    _faults_seen: set = field(default_factory=set, init=False, repr=False)
    _count_lock: threading.Lock = field(default_factory=threading.Lock, init=False, repr=False)

    def __post_init__(self) -> None:
        if self.fanout is None:
            self.fanout = StateFanout(
                self.encoder, self.service, stall_s=self.stream_stall_s, priority=self.priority
            )

    @classmethod
    def from_settings(cls, service: ControlService, settings: ConsoleSettings) -> ConsoleContext:
        return cls(
            service=service,
            settings=settings,
            lease=LeaseManager(settings.lease_timeout_s),
            limiter=RateLimiter(
                settings.rate_limit_hz,
                settings.rate_limit_burst,
                max_keys=settings.rate_limit_clients,
            ),
            encoder=StateEncoder(settings.stream_coalesce_s),
            stream_stall_s=settings.stream_stall_s,
            pending=PendingPool(settings.auth_pending_per_address, settings.auth_pending_max),
            audit=Audit(
                settings.state_dir or default_state_dir(), stderr_level=settings.audit_stderr_level
            ),
            clients=ClientRegistry(
                {
                    "state": settings.max_state_clients,
                    "control": settings.max_control_clients,
                    "line": settings.max_line_clients,
                }
            ),
        )

    def count(self, transport: str, result: str) -> None:
        with self._count_lock:  # the event loop and the control lane both count
            self.commands[(transport, result)] += 1

    async def _call_service(self, fn: Callable, *args):
        """``fn(*args)`` for the service: directly on the control lane (its thread is there
        to wait for the service), else in a worker thread, off the event loop."""
        if self.lane is not None and self.lane.is_current():
            return fn(*args)
        return await anyio.to_thread.run_sync(fn, *args)

    async def fresh_snapshot(self, timeout_s: float = FRESH_WAIT_S) -> Snapshot:
        """The newest snapshot, once it shows every command acked so far (read your
        writes for the REST reads; at most ``timeout_s``). A service without an ``acked``
        count (in-process) is always fresh. Never blocks the event loop."""
        service = self.service
        snap = service.snapshot()
        acked = getattr(service, "acked", 0)
        if snap.applied >= acked:
            return snap
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        while snap.applied < acked and loop.time() < deadline:
            await asyncio.sleep(FRESH_POLL_S)
            snap = service.snapshot()
        return snap

    async def submit(
        self, command: Command, transport: str, *, client: str | None = None,
        lease: str | None = None,
    ) -> Ack:  # fmt: skip
        """Hand a validated command to the service off the event loop; count the outcome.

        ``submit`` may run domain checks (inverse kinematics for a via point) and waits for
        the loop to apply the command, so it runs on the control lane's thread (or a worker
        thread) and never stalls the event loop. Callers await it, so commands from one
        connection reach the service in the order they were sent.
        """
        with self.priority.serving():
            ack = await self._call_service(self._submit_audited, command, transport, client, lease)
        self.count(transport, "ok" if ack.ok else "refused")
        return ack

    def _submit_audited(self, command: Command, transport: str, client, lease) -> Ack:
        """Submit, then write the command's audit record (durable before the reply goes
        out; this runs on the lane's or a worker thread, never on an event loop)."""
        if client is None:  # REST: the request's client (console.api.audit.AuditContext)
            client, lease = rest_client.get()
        ack = submit_wire(self.service, command)
        self.audit_command(command, ack, transport, client, lease)
        return ack

    def audit_command(self, command, ack: Ack, transport: str, client, lease) -> None:
        self.audit.command(command.type, ack, transport=transport, client=client, lease=lease)

    def audit_refused(self, transport: str, client, code: int, error: str, reason: str,
                      command: str | None = None) -> None:  # fmt: skip
        """A message refused before it reached the service (never waits for the disk)."""
        self.audit.refused(transport, client, code, error, reason, command)

    def audit_watch(self) -> None:
        """Lease changes and newly latched faults, as audit records (the lease watcher
        calls it every period)."""
        st = self.lease.status()
        owner = st.owner if st.held else None
        if owner != self._lease_owner:
            self.audit.log("lease", held=st.held, owner=owner, previous=self._lease_owner)
            self._lease_owner = owner
        for f in self.service.snapshot().faults:
            key = (f.name, f.source, f.t)
            if key not in self._faults_seen:
                self._faults_seen.add(key)
                self.audit.log("fault", level=logging.ERROR, name=f.name, source=f.source,
                               reason=f.message, t=f.t, bays=list(f.bays))  # fmt: skip

    async def hold_if_lost(self) -> list[Ack]:
        """If an operator lease was lost (stale, or its connection dropped), hold the arm.

        Sends the mode's hold command (:data:`HOLD_COMMANDS`) to the service; nothing when
        the arm is not moving on its own. Returns the service's acks (empty if none sent).
        """
        lost = self.lease.take_lost()
        if not lost:
            return []
        hold = HOLD_COMMANDS.get(self.service.snapshot().mode)
        if hold is None:
            return []
        with self._count_lock:
            self.holds += 1
            command = hold(f"lease-lost-{self.holds}")
        self.audit.log("lease", level=logging.WARNING, held=False, owner=None, lost=True)
        ack = await self._call_service(self._submit_audited, command, "lease", "server", None)
        self.count("lease", "hold" if ack.ok else "hold_refused")
        return [ack]

    async def watch_lease(self, period_s: float) -> None:
        """Check the lease every ``period_s`` (s) and hold the arm when it is lost; runs
        until cancelled (the app's lifespan starts and cancels it)."""
        while True:
            await asyncio.sleep(period_s)
            try:
                self.lease.status()  # notices a lease that went stale since the last call
                await self.hold_if_lost()
                self.audit_watch()
            except Exception:  # keep watching whatever one check ran into
                self.count("lease", "watch_error")
