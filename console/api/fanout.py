"""State-stream fan-out: every viewer gets the newest frame at its rate, never a backlog.

One scheduler task (:class:`StateFanout`) serves all state-stream viewers. Each viewer
has a :class:`ViewerSlot`: its rate, its detail level, the next tick it is due on, and a
one-frame mailbox its sender task empties. On each pass the scheduler takes the viewers
that are due and, for each:

* if its socket is **behind** (its previous frame is still being written: the sender is
  blocked in ``send``, or bytes of it wait in the transport's user-space buffer because
  the kernel's socket buffer is full), the tick is skipped (counted); the viewer gets the
  newest frame on the first tick after its socket caught up, never the frames it missed;
* otherwise the newest encoding (one per detail level and pass, shared by every viewer
  served in that pass) replaces whatever is in its mailbox and its sender is woken.

So a slow viewer's rate falls to what its connection takes, the server holds at most
one frame per viewer, and nobody else waits for it. The scheduler hands out at most
``per_turn`` frames per event-loop iteration and yields in between, so the loop polls its
sockets (the operator's control channel among them) between chunks of a pass; there is
no timer per viewer, one for the scheduler.

"Still being written" means more than the last ``send`` call: asyncio's transports take
writes until 64 KiB pile up in user space (several frames of stale state), so a frame is
handed over only while the transport's buffer is empty. The ASGI middleware
:class:`TransportProbe` finds the transport (under uvicorn); elsewhere (tests' in-process
clients) only a blocked ``send`` counts as behind. :func:`tighten_writes` is the same rule
for a forwarding proxy, whose sends must wait for an empty buffer.

The operator comes first: while any operator message is between being read and being
answered (:class:`OperatorPriority`, counted by the control channel, the line socket and
the REST command routes), the scheduler holds back its next chunk, for at most
``max_defer_s`` at a time, so a command's round trip (the main loop reading it, the
control lane handling it, the main loop sending the reply) never queues behind a burst
of frames, and the threads on that path get the interpreter lock and the CPU at once.

The viewers as a whole get at most a ``duty`` share of the event loop: after a pass that
took ``T`` (handing out and sending), the next starts no sooner than ``T * (1 - duty) /
duty`` later. When the machine is busy or the viewers many, every viewer's rate falls
together, and the loop stays free for the operator at least ``1 - duty`` of the time.

A viewer behind for ``stall_s`` in a row is dropped: its ``ended`` future is resolved
and the connection's handler closes it.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import threading
import time
from collections.abc import Callable, Iterator
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from console.api.context import ClientStats, StateEncoder

#: Unsent bytes the kernel may hold for a viewer's socket beyond which it reports the
#: socket unwritable (``TCP_NOTSENT_LOWAT``), so a viewer on a slow link is found behind
#: instead of its frames queueing in the kernel's send buffer.
NOTSENT_LOWAT_BYTES = 16 * 1024
#: After a pass that raised, the scheduler waits this long before the next (s).
ERROR_PAUSE_S = 0.1
#: Where :class:`TransportProbe` puts the connection's transport in the ASGI scope.
TRANSPORT_KEY = "snakebed.transport"


def tighten_writes(transport) -> bool:
    """Make ``transport`` pause its protocol as soon as anything is buffered (and resume
    when the buffer is empty), so an awaited send waits until the previous frame has all
    gone to the kernel. Returns False when ``transport`` cannot (None, or not asyncio's)."""
    setter = getattr(transport, "set_write_buffer_limits", None)
    if setter is None:
        return False
    try:
        setter(high=0, low=0)
    except (RuntimeError, ValueError, OSError):  # closing, or a transport without limits
        return False
    return True


def limit_unsent(transport, lowat: int = NOTSENT_LOWAT_BYTES) -> bool:
    """Set ``TCP_NOTSENT_LOWAT`` on the transport's TCP socket; False where unavailable."""
    option = getattr(socket, "TCP_NOTSENT_LOWAT", None)
    get = getattr(transport, "get_extra_info", None)
    sock = get("socket") if get is not None else None
    if option is None or sock is None or sock.family not in (socket.AF_INET, socket.AF_INET6):
        return False
    try:
        sock.setsockopt(socket.IPPROTO_TCP, option, int(lowat))
    except OSError:
        return False
    return True


def buffered_bytes(transport) -> int:
    """Bytes ``transport`` holds in user space (0 when unknown)."""
    get = getattr(transport, "get_write_buffer_size", None)
    if get is None:
        return 0
    try:
        return int(get())
    except (RuntimeError, OSError, ValueError):
        return 0


class OperatorPriority:
    """How many operator messages are in flight (read, not yet answered); thread-safe.

    ``begin`` when a message is taken in, ``end`` when its reply has gone out (or it
    was dropped); :attr:`busy` while the count is above zero."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._in_flight = 0
        self.deferrals = 0

    def begin(self) -> None:
        with self._lock:
            self._in_flight += 1

    def end(self) -> None:
        with self._lock:
            self._in_flight = max(0, self._in_flight - 1)

    @property
    def busy(self) -> bool:
        return self._in_flight > 0

    @contextlib.contextmanager
    def serving(self) -> Iterator[None]:
        """``begin`` ... ``end`` around a block."""
        self.begin()
        try:
            yield
        finally:
            self.end()


class TransportProbe:
    """ASGI middleware: for websockets, put the server's transport in the scope.

    uvicorn hands the app its protocol's bound ``send``; the protocol's ``transport`` is
    the asyncio transport of the connection. Anything else leaves the scope alone.
    """

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "websocket":
            transport = getattr(getattr(send, "__self__", None), "transport", None)
            if transport is not None and hasattr(transport, "get_write_buffer_size"):
                scope[TRANSPORT_KEY] = transport
        await self.app(scope, receive, send)


class ViewerSlot:
    """One state-stream viewer as the scheduler sees it.

    Parameters
    ----------
    stats : ClientStats
        The connection's counters (frames, bytes, ticks skipped, send wait), updated here.
    hz : float
        Frames per second asked for, > 0.
    detail : bool
        Backbones and truss in the frames.
    transport : asyncio transport, optional
        The connection's (:class:`TransportProbe`); its buffered bytes count as behind.
    """

    __slots__ = ("_frame", "_waiter", "detail", "due", "ended", "hz", "sending", "stats",
                 "transport")  # fmt: skip

    def __init__(self, stats: ClientStats, hz: float, detail: bool, transport=None) -> None:
        if not (math.isfinite(hz) and hz > 0.0):
            raise ValueError(f"expected hz > 0, got {hz!r}")
        self.stats = stats
        self.hz = float(hz)
        self.detail = bool(detail)
        self.transport = transport
        self.due = -math.inf  # loop time of the next tick it is served on
        self.sending = False  # its sender is inside ``send``
        self.ended: asyncio.Future | None = None  # resolved when the scheduler drops it
        self._frame: str | None = None
        self._waiter: asyncio.Future | None = None

    @property
    def buffered(self) -> int:
        """Bytes of earlier frames in the transport's user-space buffer (0 if unknown)."""
        return buffered_bytes(self.transport)

    @property
    def behind(self) -> bool:
        """The previous frame is still being written."""
        return self.sending or self.buffered > 0

    @property
    def pending(self) -> str | None:
        """The frame in the mailbox (handed over, not yet taken by the sender)."""
        return self._frame

    def offer(self, text: str) -> bool:
        """Put ``text`` in the mailbox (replacing an untaken frame: returns False then)."""
        replaced = self._frame is not None
        self._frame = text
        waiter, self._waiter = self._waiter, None
        if waiter is not None and not waiter.done():
            waiter.set_result(None)
        return not replaced

    async def take(self) -> str:
        """The next frame (waits for the scheduler to hand one over)."""
        while self._frame is None:
            self._waiter = asyncio.get_running_loop().create_future()
            await self._waiter
        text, self._frame = self._frame, None
        return text


class StateFanout:
    """The scheduler of every state-stream viewer of one app (see the module docstring).

    Parameters
    ----------
    encoder : StateEncoder
        Encodes the newest snapshot (one per detail level and pass).
    snapshot_source : object
        What ``encoder.newest`` reads (the service).
    per_turn : int
        Frames handed out per event-loop iteration, >= 1.
    stall_s : float
        A viewer behind this long without a break is dropped (s), > 0.
    priority : OperatorPriority, optional
        The operator's messages in flight; frames wait while it is busy.
    max_defer_s : float
        Longest the scheduler holds a chunk back for the operator (s), >= 0.
    poll_s : float
        How often it looks whether the operator is done meanwhile (s), > 0.
    duty : float
        Largest share of the event loop's time the passes take, in (0, 1].
    clock : callable, optional
        Monotonic clock for the stall limit (s).
    """

    def __init__(
        self,
        encoder: StateEncoder,
        snapshot_source,
        *,
        per_turn: int = 10,
        stall_s: float = 10.0,
        priority: OperatorPriority | None = None,
        max_defer_s: float = 0.02,
        poll_s: float = 0.001,
        duty: float = 0.5,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        if per_turn < 1:
            raise ValueError(f"expected per_turn >= 1, got {per_turn!r}")
        if not (math.isfinite(stall_s) and stall_s > 0.0):
            raise ValueError(f"expected stall_s > 0, got {stall_s!r}")
        if not (math.isfinite(max_defer_s) and max_defer_s >= 0.0):
            raise ValueError(f"expected max_defer_s >= 0, got {max_defer_s!r}")
        if not (math.isfinite(poll_s) and poll_s > 0.0):
            raise ValueError(f"expected poll_s > 0, got {poll_s!r}")
        if not (math.isfinite(duty) and 0.0 < duty <= 1.0):
            raise ValueError(f"expected duty in (0, 1], got {duty!r}")
        self.duty = float(duty)
        self.priority = priority if priority is not None else OperatorPriority()
        self.max_defer_s = float(max_defer_s)
        self.poll_s = float(poll_s)
        self.encoder = encoder
        self.source = snapshot_source
        self.per_turn = int(per_turn)
        self.stall_s = float(stall_s)
        self._clock = clock
        self._slots: dict[int, ViewerSlot] = {}
        self._task: asyncio.Task | None = None
        self._loop: asyncio.AbstractEventLoop | None = None
        self._wake: asyncio.Future | None = None
        self.passes = 0
        self.errors = 0

    def __len__(self) -> int:
        return len(self._slots)

    # -- membership ---------------------------------------------------------------------
    def add(self, slot: ViewerSlot) -> None:
        """Serve ``slot`` from now on (its first frame goes out on the next pass)."""
        loop = asyncio.get_running_loop()
        slot.ended = loop.create_future()
        slot.due = loop.time()
        self._slots[id(slot)] = slot
        if self._task is None or self._task.done() or self._loop is not loop:
            self._loop = loop
            self._task = loop.create_task(self._run(), name="state-fanout")
        else:
            self.poke()

    def remove(self, slot: ViewerSlot) -> None:
        self._slots.pop(id(slot), None)

    def retimed(self, slot: ViewerSlot) -> None:
        """``slot.hz`` changed: serve it on the next pass, then on its new grid."""
        if self._loop is not None:
            slot.due = min(slot.due, self._loop.time())
            self.poke()

    def poke(self) -> None:
        """Wake the scheduler if it sleeps (a viewer came or changed its rate)."""
        wake, self._wake = self._wake, None
        if wake is not None and not wake.done():
            wake.set_result(None)

    async def close(self) -> None:
        """Stop the scheduler (the app is shutting down)."""
        task, self._task = self._task, None
        if task is not None:
            task.cancel()
            with contextlib.suppress(BaseException):  # cancelled on purpose
                await task

    # -- scheduling ---------------------------------------------------------------------
    async def _run(self) -> None:
        loop = asyncio.get_running_loop()
        rest = (1.0 - self.duty) / self.duty
        not_before = -math.inf
        while self._slots:
            now = loop.time()
            due = [s for s in self._slots.values() if s.due <= now]
            if not due or now < not_before:
                nxt = max(not_before, min(s.due for s in self._slots.values()))
                await self._sleep_until(nxt)
                continue
            try:
                await self.serve(due, now)
                await asyncio.sleep(0)  # the last chunk's sends go out
            except Exception:  # e.g. a snapshot that failed to encode: keep serving
                self.errors += 1
                await asyncio.sleep(ERROR_PAUSE_S)
            end = loop.time()
            not_before = end + (end - now) * rest

    async def _sleep_until(self, when: float) -> None:
        loop = asyncio.get_running_loop()
        self._wake = wake = loop.create_future()
        handle = loop.call_at(when, lambda: wake.done() or wake.set_result(None))
        try:
            await wake
        finally:
            handle.cancel()
            self._wake = None

    async def serve(self, due: list[ViewerSlot], now: float) -> None:
        """One pass over the viewers due at loop time ``now``: hand each the newest frame,
        or skip it if its socket is behind; ``per_turn`` at a time, yielding between."""
        self.passes += 1
        texts: dict[bool, str] = {}
        for i, slot in enumerate(due):
            if i % self.per_turn == 0:
                if i:
                    await asyncio.sleep(0)  # the loop polls its sockets, the sends go out
                await self._yield_to_operator()
            if id(slot) not in self._slots:  # left meanwhile
                continue
            period = 1.0 / slot.hz
            slot.due = (math.floor(now / period) + 1) * period
            self._offer(slot, texts)

    async def _yield_to_operator(self) -> None:
        """Wait while an operator message is in flight (at most ``max_defer_s``)."""
        if not self.priority.busy:
            return
        loop = asyncio.get_running_loop()
        deadline = loop.time() + self.max_defer_s
        self.priority.deferrals += 1
        while self.priority.busy and loop.time() < deadline:
            await asyncio.sleep(self.poll_s)

    def _offer(self, slot: ViewerSlot, texts: dict[bool, str]) -> None:
        """``stats.send_started`` is when the viewer was first found behind (its
        ``send_waiting_s``), ``stats.pending_bytes`` what the server holds for it."""
        stats = slot.stats
        if slot.behind:
            stats.ticks_skipped += 1
            stats.pending_bytes = slot.buffered + len(slot.pending or "")
            t = self._clock()
            if stats.send_started is None:
                stats.send_started = t
            elif t - stats.send_started >= self.stall_s:
                stats.dropped = True
                self.remove(slot)
                if slot.ended is not None and not slot.ended.done():
                    slot.ended.set_result(None)
            return
        stats.send_started = None
        text = texts.get(slot.detail)
        if text is None:
            key = ("pass", self.passes)
            text = texts[slot.detail] = self.encoder.newest(
                self.source, detail=slot.detail, tick=key
            )
        if not slot.offer(text):
            stats.ticks_skipped += 1  # its sender had not taken the previous one yet
        stats.pending_bytes = len(text)


async def send_frames(ws, slot: ViewerSlot) -> None:
    """A viewer's sender: send each frame the scheduler hands over, until cancelled.

    ``ws.send_text`` returns once the frame is written to the transport (it waits while
    the transport's buffer is over its high-water mark); while it waits, the viewer is
    behind."""
    stats = slot.stats
    while True:
        text = await slot.take()
        slot.sending = True
        try:
            await ws.send_text(text)
        finally:
            slot.sending = False
        stats.pending_bytes = slot.buffered
        stats.frames_sent += 1
        stats.bytes_sent += len(text)
