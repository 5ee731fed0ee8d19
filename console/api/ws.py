"""Websockets: ``/ws/state`` (telemetry at the client's rate) and ``/ws/control`` (operator).

State stream: one scheduler serves every viewer (:class:`~console.api.fanout.StateFanout`):
at each of a viewer's ticks it hands the viewer's sender task the newest frame, unless the
viewer's socket is still writing the previous one; then the tick is skipped (counted) and
the viewer gets the newest frame once it has caught up, never a backlog. So each viewer's
rate adapts to what its connection takes, the server holds at most about one frame per
viewer, and a slow viewer delays nobody. Viewers served on one pass share one encoding,
and at most ``per_turn`` frames are handed out per event-loop iteration, so the loop
polls its sockets, the operator's included, between chunks of a pass. A viewer behind
for ``ctx.stream_stall_s`` (10 s) in a row is dropped: the stream ends, its slot is
freed, and uvicorn closes the transport.

Control channel: commands in, one reply each, in order (see :mod:`console.api.session`). It
carries no telemetry. Messages are handled on the control lane's thread
(:class:`~console.api.context.ControlLane`), pipelined: the next one is read while the
previous waits for the service, so the main loop only moves frames in and out.

Both refuse an upgrade from a foreign ``Origin`` with 403 before accepting.
"""

from __future__ import annotations

import asyncio
import contextlib
import math

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ValidationError

from console.api.context import ClientStats, ConsoleContext
from console.api.fanout import TRANSPORT_KEY, ViewerSlot, limit_unsent, send_frames
from console.api.security import bearer_token, origin_allowed, token_matches
from console.api.session import ControlSession, describe_validation
from console.api.tasks import cancel_and_wait
from console.protocol import Error, Subscribe

router = APIRouter()

#: Websocket close codes.
CLOSE_POLICY = 1008
CLOSE_TOO_BIG = 1009
#: Control messages read ahead of their replies, per connection.
PIPELINE_DEPTH = 64
#: After the client leaves, how long its queued messages may take to be handled (s).
PIPELINE_DRAIN_S = 10.0


def _peer(ws: WebSocket) -> str:
    return f"{ws.client.host}:{ws.client.port}" if ws.client is not None else "?"


async def _deny(ws: WebSocket, status_code: int, message: str) -> None:
    """Refuse the upgrade with an HTTP status (403 if the server cannot send a body)."""
    await ws.send_denial_response(JSONResponse({"detail": message}, status_code=status_code))


def _origin_ok(ws: WebSocket, ctx: ConsoleContext) -> bool:
    return origin_allowed(
        ws.headers.get("origin"), ws.headers.get("host"), ctx.settings.allowed_origins
    )


def _parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in {"1", "true", "yes", "on"}:
        return True
    if t in {"0", "false", "no", "off"}:
        return False
    raise ValueError(f"expected a boolean, got {text!r}")


def _check_hz(ctx: ConsoleContext, hz: float) -> float:
    lo, hi = ctx.settings.stream_hz_min, ctx.settings.stream_hz_max
    if not (math.isfinite(hz) and lo <= hz <= hi):
        raise ValueError(f"expected hz in [{lo:g}, {hi:g}], got {hz!r}")
    return hz


@router.websocket("/ws/state")
async def state_stream(websocket: WebSocket) -> None:
    """Snapshots as JSON text frames at ``hz`` (query, default 30); ``detail=false`` is light.

    The client may send ``{"type": "subscribe", "hz": 10, "detail": false}`` at any time.
    """
    ctx: ConsoleContext = websocket.app.state.console
    if not _origin_ok(websocket, ctx):
        return await _deny(websocket, 403, "foreign Origin refused")
    q = websocket.query_params
    try:
        hz = _check_hz(ctx, float(q.get("hz", ctx.settings.stream_hz_default)))
        detail = _parse_bool(q.get("detail", "true"))
    except ValueError as e:
        return await _deny(websocket, 422, str(e))
    stats = ctx.clients.open("state", _peer(websocket))
    if stats is None:
        return await _deny(websocket, 503, "too many state-stream clients")
    stats.hz, stats.detail = hz, detail
    transport = websocket.scope.get(TRANSPORT_KEY)
    limit_unsent(transport)
    slot = ViewerSlot(stats, hz, detail, transport)
    fanout = ctx.fanout
    tasks: list[asyncio.Task] = []
    try:
        await websocket.accept()
        fanout.add(slot)
        tasks = [
            asyncio.create_task(send_frames(websocket, slot)),
            asyncio.create_task(_receive_subscriptions(websocket, ctx, slot)),
        ]
        # Ends when the client leaves (receiver), the sender fails or the viewer stalls.
        await asyncio.wait([*tasks, slot.ended], return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        fanout.remove(slot)
        await cancel_and_wait(tasks)
        if stats.dropped:
            ctx.audit.log("viewer_dropped", client=stats.peer, stalled_s=ctx.stream_stall_s)
        ctx.clients.close(stats)


async def _receive_subscriptions(ws: WebSocket, ctx: ConsoleContext, slot: ViewerSlot) -> None:
    """Apply the viewer's ``subscribe`` messages until it disconnects."""
    stats = slot.stats
    while True:
        msg = await ws.receive()
        if msg["type"] == "websocket.disconnect":
            return
        stats.messages_received += 1
        raw = msg.get("text") if msg.get("text") is not None else msg.get("bytes")
        if raw is None or len(raw) > ctx.settings.ws_max_message_bytes:
            await ws.close(code=CLOSE_TOO_BIG)
            return
        try:
            change = Subscribe.model_validate_json(raw)
            if change.hz is not None:
                slot.hz = stats.hz = _check_hz(ctx, change.hz)
                ctx.fanout.retimed(slot)
            if change.detail is not None:
                slot.detail = stats.detail = change.detail
        except (ValueError, ValidationError) as e:  # the stream is read-only: nothing changes
            text = f"subscribe refused: {describe_validation(e, 'subscribe')}"
            if not isinstance(e, ValidationError):
                text = f"subscribe refused: {e}"
            err = Error(code=422, error="invalid", message=text)
            with contextlib.suppress(WebSocketDisconnect, RuntimeError, OSError):
                await ws.send_text(err.model_dump_json())


class _Pipeline:
    """One control connection's messages, handled in order on the control lane.

    The websocket's handler (main loop) reads messages and hands them to a consumer task on
    the lane, which handles them one at a time, in order, and hands each reply back to a
    writer task on the main loop that sends them in the same order. Reading goes on while a
    command waits for the service, so the next command is already on the lane when the
    previous ack comes back; at most ``depth`` messages are in the pipeline (then reading
    waits, and TCP pushes back on the client). Without a lane, the consumer runs on the
    main loop.
    """

    def __init__(self, ctx: ConsoleContext, session: ControlSession, depth: int) -> None:
        self.session = session
        self.priority = ctx.priority  # a message counts from read to reply
        self.main = asyncio.get_running_loop()
        lane = ctx.lane if ctx.lane is not None and ctx.lane.loop is not None else None
        self.loop = lane.loop if lane is not None else self.main
        self.inbox: asyncio.Queue = asyncio.Queue()  # used on self.loop only
        self.outbox: asyncio.Queue = asyncio.Queue()  # used on the main loop only
        self.room = asyncio.Semaphore(depth)
        self.pending = 0
        self.drained = asyncio.Event()
        self.drained.set()
        self.closed = False
        coro = self._consume()
        if lane is not None:
            self._consumer = asyncio.wrap_future(lane.spawn(coro))
        else:
            self._consumer = asyncio.ensure_future(coro)

    async def _consume(self) -> None:
        """On the lane: handle each message in order until a None, then close the session.

        After a reply that closes the connection, later messages get no reply (a None)."""
        closing = False
        try:
            while (raw := await self.inbox.get()) is not None:
                out: tuple[BaseModel | None, bool] = (None, False)
                if not closing:
                    try:
                        out = await self.session.handle(raw)
                    except Exception as e:  # never leave the writer waiting for a reply
                        msg = f"internal error: {type(e).__name__}"
                        out = (Error(code=500, error="internal", message=msg), False)
                    closing = out[1]
                with contextlib.suppress(RuntimeError):  # the main loop has closed
                    self.main.call_soon_threadsafe(self.outbox.put_nowait, out)
        finally:
            self.session.close()

    async def put(self, raw: str | bytes) -> None:
        """Queue one message (waits while the pipeline is full)."""
        await self.room.acquire()
        self.pending += 1
        self.priority.begin()
        self.drained.clear()
        try:
            self.loop.call_soon_threadsafe(self.inbox.put_nowait, raw)
        except RuntimeError:  # the lane has stopped (server shutdown): no reply will come
            self.closed = True
            self._replied()

    async def write(self, ws: WebSocket, stats: _Counted) -> None:
        """On the main loop: send the replies in order; close the socket after a closing one."""
        while True:
            reply, close = await self.outbox.get()
            if reply is not None and not self.closed:
                text = reply.model_dump_json()
                try:
                    await ws.send_text(text)
                    stats.sent(len(text))
                    if close:
                        self.closed = True
                        await ws.close(code=CLOSE_POLICY)
                except (WebSocketDisconnect, RuntimeError, OSError):
                    self.closed = True
            self._replied()

    def _replied(self) -> None:
        self.priority.end()
        self.pending -= 1
        self.room.release()
        if self.pending == 0:
            self.drained.set()

    async def finish(self) -> None:
        """End the consumer after what is queued (its session closes), wait for it."""
        try:
            self.loop.call_soon_threadsafe(self.inbox.put_nowait, None)
        except RuntimeError:  # the lane has stopped: its consumer was cancelled
            self.session.close()
        with contextlib.suppress(BaseException):
            await self._consumer


@router.websocket("/ws/control")
async def control_channel(websocket: WebSocket) -> None:
    """Operator channel: token on connect (``Authorization`` header or ``token`` query) or a
    first ``{"type": "auth", "token": ...}`` message; then commands and lease messages, one
    reply each, in order. Until authenticated, each message is answered before the next
    is read; after that they are pipelined (see :class:`_Pipeline`)."""
    ctx: ConsoleContext = websocket.app.state.console
    settings = ctx.settings
    if not _origin_ok(websocket, ctx):
        return await _deny(websocket, 403, "foreign Origin refused")
    given = bearer_token(websocket.headers.get("authorization")) or websocket.query_params.get(
        "token"
    )
    if given is not None and not token_matches(given, settings.token):
        ctx.count("ws", "unauthorized")
        return await _deny(websocket, 401, "wrong operator token")
    stats: ClientStats | None = None
    if given is not None:
        stats = ctx.clients.open("control", _peer(websocket))
        if stats is None:
            return await _deny(websocket, 503, "too many control clients")

    def take_place() -> bool:  # on the lane, when a first-message auth matched
        nonlocal stats
        stats = ctx.clients.open("control", _peer(websocket))
        return stats is not None

    session = ControlSession(
        ctx,
        transport="ws",
        peer=_peer(websocket),
        authenticated=given is not None,
        max_bytes=settings.ws_max_message_bytes,
        on_auth=take_place,
    )
    pipeline: _Pipeline | None = None
    writer: asyncio.Task | None = None
    main = asyncio.get_running_loop()
    evicted = asyncio.Event()
    key = None
    if not session.authenticated:
        address = websocket.client.host if websocket.client is not None else "?"
        key = ctx.pending.admit(address, lambda: main.call_soon_threadsafe(evicted.set))
    deadline = main.time() + settings.auth_timeout_s
    counted = _Counted(stats)
    try:
        await websocket.accept()
        pipeline = _Pipeline(ctx, session, PIPELINE_DEPTH)
        writer = asyncio.create_task(pipeline.write(websocket, counted))
        while not pipeline.closed:
            if not session.authenticated:  # answer each message before reading the next
                await pipeline.drained.wait()
                if pipeline.closed:
                    break
            if session.authenticated:
                if key is not None:
                    ctx.pending.leave(key)
                    key = None
                counted.stats = stats
                msg = await websocket.receive()
            else:
                msg = await _receive_before(websocket, deadline, evicted)
                if msg is None:
                    reason = "evicted" if evicted.is_set() else "authentication timeout"
                    ctx.count("ws", "evicted" if evicted.is_set() else "auth_timeout")
                    await websocket.close(code=CLOSE_POLICY, reason=reason)
                    break
            if msg["type"] == "websocket.disconnect":
                break
            counted.received()
            raw = msg.get("text") if msg.get("text") is not None else msg.get("bytes")
            if raw is None:
                continue
            await pipeline.put(raw)  # the session answers an oversized one with a 413
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        if pipeline is not None:
            with contextlib.suppress(BaseException):
                await asyncio.wait_for(pipeline.drained.wait(), PIPELINE_DRAIN_S)
            await pipeline.finish()
        else:
            session.close()
        if writer is not None:
            writer.cancel()
            with contextlib.suppress(BaseException):
                await writer
        if key is not None:
            ctx.pending.leave(key)
        if stats is not None:
            ctx.clients.close(stats)


class _Counted:
    """The connection's stats once it has a place (messages before that are not counted)."""

    def __init__(self, stats: ClientStats | None) -> None:
        self.stats = stats

    def received(self) -> None:
        if self.stats is not None:
            self.stats.messages_received += 1

    def sent(self, n_bytes: int) -> None:
        if self.stats is not None:
            self.stats.frames_sent += 1
            self.stats.bytes_sent += n_bytes


async def _receive_before(ws: WebSocket, deadline: float, evicted: asyncio.Event):
    """The next message, or None if the deadline (loop time) passes or the connection is
    evicted from the waiting pool first."""
    loop = asyncio.get_running_loop()
    recv = asyncio.ensure_future(ws.receive())
    gone = asyncio.ensure_future(evicted.wait())
    try:
        done, _ = await asyncio.wait(
            {recv, gone}, timeout=max(0.0, deadline - loop.time()),
            return_when=asyncio.FIRST_COMPLETED,
        )  # fmt: skip
    finally:
        gone.cancel()
    if recv in done and not evicted.is_set():
        return recv.result()
    recv.cancel()
    with contextlib.suppress(BaseException):
        await recv
    return None


__all__ = ["router"]
