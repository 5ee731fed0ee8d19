"""Websockets: ``/ws/state`` (telemetry at the client's rate) and ``/ws/control`` (operator).

State stream: one sender task per client sends the newest snapshot, then sleeps to its next
tick. ``send`` waits while the connection's write buffer is full (uvicorn's flow control), so
a slow or stalled reader holds at most that buffer plus one frame; ticks that pass meanwhile
are coalesced (counted as skipped) and the next frame sent is the newest state. Nothing is
queued per client. A viewer whose buffer stays full for ``ctx.stream_stall_s`` (10 s) is
dropped: its sender ends, its slot is freed, and uvicorn closes the transport.

Control channel: commands in, one reply each (see :mod:`console.api.session`). It carries no
telemetry, and while a command is being handled the state senders hold back (up to one
period), so on a busy event loop commands never wait behind state frames.

Both refuse an upgrade from a foreign ``Origin`` with 403 before accepting.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect
from fastapi.responses import JSONResponse
from pydantic import ValidationError

from console.api.context import ClientStats, ConsoleContext
from console.api.security import bearer_token, origin_allowed, token_matches
from console.api.session import ControlSession
from console.protocol import Error, Subscribe

router = APIRouter()

#: Websocket close codes.
CLOSE_POLICY = 1008
CLOSE_TOO_BIG = 1009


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


class _Subscription:
    __slots__ = ("detail", "hz")

    def __init__(self, hz: float, detail: bool) -> None:
        self.hz = hz
        self.detail = detail


def _check_hz(ctx: ConsoleContext, hz: float) -> float:
    lo, hi = ctx.settings.stream_hz_min, ctx.settings.stream_hz_max
    if not (math.isfinite(hz) and lo <= hz <= hi):
        raise ValueError(f"expected hz in [{lo:g}, {hi:g}], got {hz!r}")
    return hz


async def _send_states(
    ws: WebSocket, ctx: ConsoleContext, sub: _Subscription, stats: ClientStats
) -> None:
    """Send the newest state on every tick of a grid shared by all viewers of the same rate.

    Ticks are multiples of the period on the loop clock, so viewers at one rate wake
    together and share one encoding. A tick that passes while a send is still waiting for
    buffer room is skipped (counted), never queued.
    """
    loop = asyncio.get_running_loop()
    period = 1.0 / sub.hz
    tick = math.floor(loop.time() / period)
    last_tick, last_period = None, None
    while True:
        await ctx.after_commands(period)  # commands first, for at most one period
        text = ctx.encoder.newest(ctx.service, detail=sub.detail, tick=(period, tick))
        stats.send_started, stats.pending_bytes = time.monotonic(), len(text)
        try:  # waits while this client's write buffer is full, up to the stall limit
            await asyncio.wait_for(ws.send_text(text), ctx.stream_stall_s)
        except TimeoutError:
            stats.dropped = True
            return
        stats.send_started, stats.pending_bytes = None, 0
        stats.frames_sent += 1
        stats.bytes_sent += len(text)
        if last_tick is not None and period == last_period:
            stats.ticks_skipped += max(0, tick - last_tick - 1)
        last_tick, last_period = tick, period
        period = 1.0 / sub.hz
        now = loop.time()
        tick = math.floor(now / period) + 1
        await asyncio.sleep(tick * period - now)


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
    sub = _Subscription(hz, detail)
    tasks: list[asyncio.Task] = []
    try:
        await websocket.accept()
        tasks = [
            asyncio.create_task(_send_states(websocket, ctx, sub, stats)),
            asyncio.create_task(_receive_subscriptions(websocket, ctx, sub, stats)),
        ]
        # Ends when the client leaves (receiver) or is dropped as stalled (sender).
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(BaseException):
                await task
        ctx.clients.close(stats)


async def _receive_subscriptions(
    ws: WebSocket, ctx: ConsoleContext, sub: _Subscription, stats: ClientStats
) -> None:
    """Apply the viewer's ``subscribe`` messages until it disconnects."""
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
            change = Subscribe.model_validate(json.loads(raw))
            if change.hz is not None:
                sub.hz = stats.hz = _check_hz(ctx, change.hz)
            if change.detail is not None:
                sub.detail = stats.detail = change.detail
        except (ValueError, ValidationError):
            pass  # the stream is read-only; a bad subscribe changes nothing


@router.websocket("/ws/control")
async def control_channel(websocket: WebSocket) -> None:
    """Operator channel: token on connect (``Authorization`` header or ``token`` query) or a
    first ``{"type": "auth", "token": ...}`` message; then commands and lease messages, one
    reply each, in order."""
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
    stats = ctx.clients.open("control", _peer(websocket))
    if stats is None:
        return await _deny(websocket, 503, "too many control clients")
    session = ControlSession(
        ctx,
        transport="ws",
        peer=_peer(websocket),
        authenticated=given is not None,
        max_bytes=settings.ws_max_message_bytes,
    )
    try:
        await websocket.accept()
        while True:
            try:
                msg = await asyncio.wait_for(
                    websocket.receive(),
                    None if session.authenticated else settings.auth_timeout_s,
                )
            except TimeoutError:
                await websocket.close(code=CLOSE_POLICY, reason="authentication timeout")
                break
            if msg["type"] == "websocket.disconnect":
                break
            stats.messages_received += 1
            raw = msg.get("text") if msg.get("text") is not None else msg.get("bytes")
            if raw is None:
                continue
            if len(raw) > settings.ws_max_message_bytes:
                err = Error(code=413, error="too_large", message="message exceeds the size limit")
                ctx.count("ws", "too_large")
                await websocket.send_text(err.model_dump_json())
                await websocket.close(code=CLOSE_TOO_BIG)
                break
            reply, close = await session.handle(raw)
            text = reply.model_dump_json()
            await websocket.send_text(text)
            stats.frames_sent += 1
            stats.bytes_sent += len(text)
            if close:
                await websocket.close(code=CLOSE_POLICY)
                break
    except (WebSocketDisconnect, RuntimeError, OSError):
        pass
    finally:
        session.close()
        ctx.clients.close(stats)


__all__ = ["router"]
