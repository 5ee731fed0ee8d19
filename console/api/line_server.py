"""The JSON-lines TCP socket: one JSON object per line each way, for C, MATLAB and shells.

The first line must be ``{"type": "auth", "token": "..."}``; after ``auth_ok`` the messages
and replies are those of the control websocket (:mod:`console.api.session`). A malformed
line, an unknown type or a line longer than ``line_max_bytes`` gets an ``error`` line and
the connection stays usable. Replies are written in order and flushed before the next line
is read, so a client that never reads its replies only stalls itself. The socket is served
on the control lane's thread when the app runs one (see
:class:`~console.api.context.ControlLane`).
"""

from __future__ import annotations

import asyncio
import contextlib

from console.api.context import ConsoleContext, ControlLane
from console.api.session import ControlSession
from console.api.tasks import cancel_and_wait
from console.protocol import Error


async def _discard_line(reader: asyncio.StreamReader) -> bool:
    """Drop the rest of an over-long line; False if the peer closed first."""
    while True:
        try:
            await reader.readuntil(b"\n")
            return True
        except asyncio.LimitOverrunError as e:
            await reader.readexactly(e.consumed)
        except asyncio.IncompleteReadError:
            return False


class LineServer:
    """Serves :class:`ControlSession` over newline-delimited JSON on a TCP port."""

    def __init__(self, ctx: ConsoleContext) -> None:
        self.ctx = ctx
        self._server: asyncio.Server | None = None
        self._tasks: set[asyncio.Task] = set()
        self._lane: ControlLane | None = None

    async def start(self, host: str, port: int) -> int:
        """Listen on (host, port); returns the bound port (useful with port 0).

        With the context's control lane running, the socket is served on the lane's loop
        (its connections never wait for the main event loop)."""
        lane = self.ctx.lane
        if lane is not None and lane.loop is not None:
            self._lane = lane
            return await lane.run(self._start(host, port))
        return await self._start(host, port)

    async def _start(self, host: str, port: int) -> int:
        self._server = await asyncio.start_server(
            self._on_connect, host, port, limit=self.ctx.settings.line_max_bytes + 1
        )
        return self._server.sockets[0].getsockname()[1]

    async def stop(self) -> None:
        """Stop listening and end open connections."""
        if self._lane is not None and self._lane.loop is not None:
            await self._lane.run(self._stop())
        else:
            await self._stop()

    async def _stop(self) -> None:
        if self._server is not None:
            self._server.close()
        await cancel_and_wait(self._tasks)
        if self._server is not None:
            with contextlib.suppress(Exception):
                await asyncio.wait_for(self._server.wait_closed(), 1.0)

    async def _on_connect(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        self._tasks.add(task)
        try:
            await self._serve(reader, writer)
        except (ConnectionError, asyncio.IncompleteReadError):
            pass
        finally:
            self._tasks.discard(task)
            writer.close()
            with contextlib.suppress(Exception):
                await asyncio.wait_for(writer.wait_closed(), 1.0)

    async def _read_line(self, reader: asyncio.StreamReader, send) -> bytes | None:
        """The next non-empty line (stripped), None at EOF; over-long lines get a 413."""
        ctx, limit = self.ctx, self.ctx.settings.line_max_bytes
        while True:
            try:
                line = await reader.readuntil(b"\n")
            except asyncio.IncompleteReadError as e:
                if not e.partial.strip():
                    return None
                line = e.partial  # a last line without newline, then EOF
            except asyncio.LimitOverrunError:
                ctx.count("line", "too_large")
                msg = f"line longer than {limit} B"
                await send(Error(code=413, error="too_large", message=msg))
                if not await _discard_line(reader):
                    return None
                continue
            line = line.strip()
            if line:
                return line

    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        """Authenticate within ``auth_timeout_s`` of connecting (waiting in the context's
        :class:`~console.api.context.PendingPool`), then take a place among the
        ``max_line_clients`` authenticated connections and serve commands."""
        ctx, settings = self.ctx, self.ctx.settings
        peername = writer.get_extra_info("peername")
        peer = f"{peername[0]}:{peername[1]}" if peername else "?"
        address = peername[0] if peername else "?"

        async def send(reply) -> None:
            writer.write(reply.model_dump_json().encode() + b"\n")
            await writer.drain()

        stats = None

        def take_place() -> bool:
            nonlocal stats
            stats = ctx.clients.open("line", peer)
            return stats is not None

        session = ControlSession(ctx, transport="line", peer=peer, authenticated=False,
                                 max_bytes=settings.line_max_bytes, on_auth=take_place)  # fmt: skip
        loop = asyncio.get_running_loop()
        task = asyncio.current_task()
        assert task is not None
        evicted = False

        def evict() -> None:
            nonlocal evicted
            evicted = True
            loop.call_soon_threadsafe(task.cancel)

        key = ctx.pending.admit(address, evict)
        try:
            try:
                async with asyncio.timeout(settings.auth_timeout_s):
                    while not session.authenticated:
                        line = await self._read_line(reader, send)
                        if line is None:
                            return
                        reply, close = await self._handle(session, line)
                        await send(reply)
                        if close:
                            return
            except TimeoutError:
                await send(Error(code=401, error="unauthorized", message="auth timeout"))
                return
            except asyncio.CancelledError:
                if not evicted:
                    raise
                task.uncancel()
                ctx.count("line", "evicted")
                msg = "too many connections waiting to authenticate from this address"
                await send(Error(code=503, error="evicted", message=msg))
                return
            finally:
                ctx.pending.leave(key)
            assert stats is not None
            while (line := await self._read_line(reader, send)) is not None:
                stats.messages_received += 1
                reply, close = await self._handle(session, line)
                await send(reply)
                stats.frames_sent += 1
                if close:
                    return
        finally:
            session.close()
            if stats is not None:
                ctx.clients.close(stats)

    async def _handle(self, session: ControlSession, line: bytes):
        try:
            with self.ctx.priority.serving():  # state frames wait meanwhile
                return await session.handle(line)
        except Exception as e:  # an error reply, never a dropped connection
            self.ctx.count("line", "internal")
            msg = f"internal error: {type(e).__name__}"
            return Error(code=500, error="internal", message=msg), False
