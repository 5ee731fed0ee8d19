"""Python clients of the operator server: :class:`ConsoleClient` (sync) and
:class:`AsyncConsoleClient` (asyncio), with the same operations.

REST for everything; the control websocket (``client.control()``) for low-latency command
streams such as jogging; ``AsyncConsoleClient.stream()`` for telemetry. Commands are built
with the models of :mod:`console.protocol`, so invalid input fails here (pydantic
``ValidationError``) before anything is sent. A refusal by the server raises
:class:`ConsoleError` with the HTTP-style status and the server's message.

``with client.lease():`` holds the operator lease for a block: it heartbeats from the
background (four times per lease timeout) and gives the lease back on exit. Reads
(``GET``) that get 429 or 503 with ``Retry-After`` wait as told and try again (a few times,
a few seconds at most); commands are never retried, since a command that moves the arm
must not run twice. ``AsyncConsoleClient.stream()`` reconnects with backoff when the
stream drops, and logs each reconnection (logger ``console.client``).

Examples
--------
>>> with ConsoleClient("http://127.0.0.1:8000", token) as c:  # doctest: +SKIP
...     with c.lease():
...         c.add_via_points([(0.5, 4.6, 0.2)])
...         c.execute()
...     print(c.state()["end_effector"])
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import httpx

from console.protocol import (
    COMMAND,
    Ack,
    AddCircle,
    AddPolygon,
    AddViaPoints,
    AddWall,
    Command,
    EStop,
    Execute,
    Home,
    Jog,
    LoadScenario,
    MoveObstacle,
    Pause,
    PlannerSettings,
    Point,
    Rearm,
    RemoveObstacle,
    ResetFaults,
    Resume,
    ViaPoint,
)

LEASE_HEADER = "X-Lease-Id"
#: Heartbeats per lease timeout sent by ``lease()``.
HEARTBEATS_PER_TIMEOUT = 4.0
#: A read answered 429/503 with ``Retry-After`` is tried again at most this many times,
#: waiting what the server asks but never longer than ``MAX_RETRY_AFTER_S`` (s) each time.
READ_RETRIES = 3
MAX_RETRY_AFTER_S = 5.0
#: The state stream reconnects after ``STREAM_BACKOFF_S`` (s), doubling up to the maximum.
STREAM_BACKOFF_S = 0.25
STREAM_MAX_BACKOFF_S = 5.0
#: Modes in which ``wait_idle`` keeps waiting, and those that end the wait with an error.
MOVING_MODES = frozenset({"executing", "homing", "jogging"})
STOPPED_MODES = frozenset({"paused", "estop", "fault"})

log = logging.getLogger("console.client")


class ConsoleError(Exception):
    """The server refused a request: ``status`` (HTTP code or socket error code), ``detail``."""

    def __init__(self, status: int, detail: Any) -> None:
        super().__init__(f"{status}: {detail}")
        self.status = status
        self.detail = detail


def _via(p: ViaPoint | dict | Sequence[float]) -> ViaPoint:
    if isinstance(p, ViaPoint):
        return p
    if isinstance(p, dict):
        return ViaPoint(**p)
    return ViaPoint(**dict(zip(("x", "y", "theta"), p, strict=False)))


def _point(p: Point | dict | Sequence[float]) -> Point:
    if isinstance(p, Point):
        return p
    if isinstance(p, dict):
        return Point(**p)
    x, y = p
    return Point(x=x, y=y)


def _ws_url(base_url: str, path: str) -> str:
    u = httpx.URL(base_url)
    scheme = "wss" if u.scheme == "https" else "ws"
    return str(u.copy_with(scheme=scheme, path=path, query=None))


@dataclass(frozen=True)
class _Req:
    """One REST call: method, path, JSON body (a model or dict), query, how to read the reply."""

    method: str
    path: str
    body: Any = None
    params: dict | None = None
    parse: Callable[[httpx.Response], Any] = field(default=lambda r: r.json())


def _ack(r: httpx.Response) -> Ack:
    return Ack.model_validate_json(r.content)


def _cmd(method: str, path: str, command: Any) -> _Req:
    return _Req(method, path, command, parse=_ack)


class _Api:
    """Request builders shared by the sync and async clients."""

    state = staticmethod(lambda detail: _Req("GET", "/api/state", params={"detail": detail}))
    sensors = staticmethod(lambda: _Req("GET", "/api/sensors", parse=lambda r: r.json()["sensors"]))
    via_points = staticmethod(lambda: _Req("GET", "/api/via-points"))
    obstacles = staticmethod(
        lambda: _Req("GET", "/api/obstacles", parse=lambda r: r.json()["obstacles"])
    )
    scenarios = staticmethod(
        lambda: _Req("GET", "/api/scenarios", parse=lambda r: r.json()["names"])
    )
    planner_settings = staticmethod(lambda: _Req("GET", "/api/planner-settings"))
    health = staticmethod(lambda: _Req("GET", "/api/health"))
    metrics = staticmethod(lambda: _Req("GET", "/api/metrics", parse=lambda r: r.text))
    lease_status = staticmethod(lambda: _Req("GET", "/api/lease"))

    @staticmethod
    def add_via_points(points: Iterable, replace: bool) -> _Req:
        cmd = AddViaPoints(points=[_via(p) for p in points], replace=replace)
        return _cmd("POST", "/api/via-points", cmd)

    @staticmethod
    def add_obstacle(command: AddCircle | AddPolygon | AddWall) -> _Req:
        return _cmd("POST", "/api/obstacles", command)

    @staticmethod
    def move_obstacle(obstacle_id: str, x: float, y: float) -> _Req:
        cmd = MoveObstacle(obstacle_id=obstacle_id, x=x, y=y)  # validates the id and numbers
        return _cmd("PUT", f"/api/obstacles/{cmd.obstacle_id}", Point(x=cmd.x, y=cmd.y))

    @staticmethod
    def remove_obstacle(obstacle_id: str) -> _Req:
        cmd = RemoveObstacle(obstacle_id=obstacle_id)
        return _cmd("DELETE", f"/api/obstacles/{cmd.obstacle_id}", None)


def _body(req: _Req) -> dict | None:
    if req.body is None:
        return None
    if hasattr(req.body, "model_dump"):
        return req.body.model_dump(mode="json", exclude_none=True)
    return req.body


def _retry_after(r: httpx.Response, attempt: int) -> float | None:
    """Seconds to wait before trying a read again, or None to give up (not retryable)."""
    if r.status_code not in (429, 503) or attempt >= READ_RETRIES:
        return None
    value = r.headers.get("Retry-After")
    if value is None:
        return None
    try:
        wait = float(value)
    except ValueError:
        return None  # an HTTP date: not sent by this server
    return min(max(wait, 0.0), MAX_RETRY_AFTER_S)


def _check_idle(state: dict) -> bool:
    mode = state.get("mode")
    if mode in STOPPED_MODES:
        raise ConsoleError(409, f"the arm stopped before arriving: mode {mode}")
    return mode not in MOVING_MODES


def _raise_for(r: httpx.Response) -> None:
    if r.status_code < 400:
        return
    try:
        detail = r.json().get("detail", r.text)
    except (ValueError, AttributeError):
        detail = r.text
    raise ConsoleError(r.status_code, detail)


class _Shared:
    """Operations defined once, as request builders, for both clients."""

    def _headers(self) -> dict[str, str]:
        h = {}
        if self.token is not None:
            h["Authorization"] = f"Bearer {self.token}"
        if self.lease_id is not None:
            h[LEASE_HEADER] = self.lease_id
        return h

    def _control_headers(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"} if self.token is not None else {}


class ConsoleClient(_Shared):
    """Blocking client (httpx). Use as a context manager, or call :meth:`close`.

    Parameters
    ----------
    base_url : str
        Server URL, default ``http://127.0.0.1:8000``.
    token : str, optional
        Operator token; without it only reads work.
    timeout : float
        Per-request timeout (s).
    transport : httpx.BaseTransport, optional
        For in-process use (e.g. ``httpx.WSGITransport``); default a network connection.
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        token: str | None = None,
        *,
        timeout: float = 5.0,
        transport: httpx.BaseTransport | None = None,
    ) -> None:
        self.base_url, self.token, self.timeout = base_url, token, timeout
        self.lease_id: str | None = None
        self.lease_timeout_s: float | None = None
        self._http = httpx.Client(base_url=base_url, timeout=timeout, transport=transport)

    def close(self) -> None:
        self._http.close()

    def __enter__(self) -> ConsoleClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _do(self, req: _Req) -> Any:
        for attempt in itertools.count():
            r = self._http.request(
                req.method, req.path, json=_body(req), params=req.params, headers=self._headers()
            )
            wait = _retry_after(r, attempt) if req.method == "GET" else None  # reads only
            if wait is None:
                break
            time.sleep(wait)
        _raise_for(r)
        return req.parse(r)

    # reads ----------------------------------------------------------------------------
    def state(self, detail: bool = True) -> dict:
        """The newest snapshot (``GET /api/state``)."""
        return self._do(_Api.state(detail))

    def sensors(self) -> list[dict]:
        return self._do(_Api.sensors())

    def via_points(self) -> dict:
        return self._do(_Api.via_points())

    def obstacles(self) -> list[dict]:
        return self._do(_Api.obstacles())

    def scenarios(self) -> list[str]:
        return self._do(_Api.scenarios())

    def planner_settings(self) -> dict:
        return self._do(_Api.planner_settings())

    def health(self) -> dict:
        return self._do(_Api.health())

    def metrics(self) -> str:
        return self._do(_Api.metrics())

    def lease_status(self) -> dict:
        return self._do(_Api.lease_status())

    # lease ----------------------------------------------------------------------------
    def acquire_lease(self, timeout_s: float | None = None) -> str:
        """Take the operator lease; later requests carry it. Returns the lease id.

        ``timeout_s`` asks for a lease that goes stale after that long without a heartbeat
        (at most 10 s; default the server's, 1 s), for scripts that heartbeat slowly.
        """
        params = {"timeout_s": timeout_s} if timeout_s is not None else None
        info = self._do(_Req("POST", "/api/lease", params=params))
        self.lease_id, self.lease_timeout_s = info["lease_id"], info["timeout_s"]
        return self.lease_id

    def heartbeat(self) -> None:
        self._do(_Req("POST", "/api/lease/heartbeat"))

    def release_lease(self) -> None:
        if self.lease_id is not None:
            self._do(_Req("DELETE", "/api/lease"))
            self.lease_id = None

    @contextlib.contextmanager
    def lease(self, timeout_s: float | None = None) -> Iterator[str]:
        """Hold the lease for a block: heartbeats from a background thread (four per lease
        timeout), released on exit. A heartbeat the server refuses (the lease was lost)
        stops the heartbeats and is logged; the next command then raises the 409."""
        lease_id = self.acquire_lease(timeout_s)
        period = self.lease_timeout_s / HEARTBEATS_PER_TIMEOUT
        halt = threading.Event()

        def beat() -> None:
            while not halt.wait(period):
                try:
                    self.heartbeat()
                except ConsoleError as e:
                    log.warning("operator lease lost: %s", e.detail)
                    return
                except httpx.HTTPError as e:  # a network hiccup: the next beat may pass
                    log.warning("lease heartbeat failed: %s", e)

        thread = threading.Thread(target=beat, daemon=True, name="lease-heartbeat")
        thread.start()
        try:
            yield lease_id
        finally:
            halt.set()
            thread.join(timeout=2.0)
            with contextlib.suppress(ConsoleError, httpx.HTTPError):
                self.release_lease()

    def wait_idle(self, timeout_s: float = 60.0, poll_s: float = 0.1) -> dict:
        """Wait until the arm has finished moving (mode idle); return that state.

        Raises
        ------
        ConsoleError
            The arm stopped instead (paused, e-stop or fault: status 409).
        TimeoutError
            Still moving after ``timeout_s``.
        """
        deadline = time.monotonic() + timeout_s
        while True:
            state = self.state(detail=False)
            if _check_idle(state):
                return state
            if time.monotonic() > deadline:
                raise TimeoutError(f"the arm is still {state.get('mode')} after {timeout_s:g} s")
            time.sleep(poll_s)

    # commands -------------------------------------------------------------------------
    def send(self, command: Command | dict) -> Ack:
        """Any command of the wire schema (``POST /api/commands``)."""
        cmd = COMMAND.validate_python(command) if isinstance(command, dict) else command
        return self._do(_cmd("POST", "/api/commands", cmd))

    def add_via_points(self, points: Iterable, *, replace: bool = False) -> Ack:
        """Queue via points: ViaPoint, {"x","y","theta"} dicts or (x, y[, θ]) tuples (m, rad)."""
        return self._do(_Api.add_via_points(points, replace))

    def clear_via_points(self) -> Ack:
        return self._do(_cmd("DELETE", "/api/via-points", None))

    def execute(self) -> Ack:
        return self._do(_cmd("POST", "/api/execute", Execute()))

    def pause(self) -> Ack:
        return self._do(_cmd("POST", "/api/pause", Pause()))

    def resume(self) -> Ack:
        return self._do(_cmd("POST", "/api/resume", Resume()))

    def home(self) -> Ack:
        return self._do(_cmd("POST", "/api/home", Home()))

    def jog(self, vx: float = 0.0, vy: float = 0.0, omega: float = 0.0) -> Ack:
        """End-effector velocity (m/s, m/s, rad/s); re-send to keep moving."""
        return self._do(_cmd("POST", "/api/jog", Jog(vx=vx, vy=vy, omega=omega)))

    def estop(self) -> Ack:
        return self._do(_cmd("POST", "/api/estop", EStop()))

    def rearm(self) -> Ack:
        return self._do(_cmd("POST", "/api/rearm", Rearm()))

    def reset_faults(self) -> Ack:
        return self._do(_cmd("POST", "/api/reset-faults", ResetFaults()))

    def add_circle(self, x: float, y: float, radius: float, obstacle_id: str | None = None) -> Ack:
        cmd = AddCircle(x=x, y=y, radius=radius, obstacle_id=obstacle_id)
        return self._do(_Api.add_obstacle(cmd))

    def add_polygon(self, vertices: Iterable, obstacle_id: str | None = None) -> Ack:
        cmd = AddPolygon(vertices=[_point(v) for v in vertices], obstacle_id=obstacle_id)
        return self._do(_Api.add_obstacle(cmd))

    def add_wall(self, a: Sequence[float], b: Sequence[float], obstacle_id: str | None = None):
        cmd = AddWall(a=_point(a), b=_point(b), obstacle_id=obstacle_id)
        return self._do(_Api.add_obstacle(cmd))

    def move_obstacle(self, obstacle_id: str, x: float, y: float) -> Ack:
        return self._do(_Api.move_obstacle(obstacle_id, x, y))

    def remove_obstacle(self, obstacle_id: str) -> Ack:
        return self._do(_Api.remove_obstacle(obstacle_id))

    def load_scenario(self, name: str) -> Ack:
        return self._do(_cmd("POST", "/api/scenario", LoadScenario(name=name)))

    def set_planner(self, **fields: Any) -> Ack:
        """Change planner settings (fsm, psm, lsrf, fsm_push_gain, psm_push_rate, …)."""
        return self._do(_cmd("PUT", "/api/planner-settings", PlannerSettings(**fields)))

    # websockets -----------------------------------------------------------------------
    def control(self, *, timeout: float | None = None) -> ControlChannel:
        """Open the control websocket (authenticated with the token on connect)."""
        from websockets.sync.client import connect

        ws = connect(
            _ws_url(self.base_url, "/ws/control"),
            additional_headers=self._control_headers(),
            open_timeout=timeout or self.timeout,
        )
        return ControlChannel(ws, timeout or self.timeout)


class _Channel:
    _ids = itertools.count(1)

    @staticmethod
    def _message(command: Command | dict) -> dict:
        msg = command.model_dump(mode="json") if hasattr(command, "model_dump") else dict(command)
        if msg.get("id") is None:
            msg["id"] = f"c{next(_Channel._ids)}"
        return msg

    @staticmethod
    def _check(reply: dict) -> dict:
        if reply.get("type") == "error":
            raise ConsoleError(reply.get("code", 400), reply.get("message", ""))
        if reply.get("type") == "ack" and not reply.get("ok"):
            raise ConsoleError(422, reply.get("message", ""))
        return reply


class ControlChannel(_Channel):
    """The control websocket, blocking: one request, one reply, in order."""

    def __init__(self, ws, timeout: float) -> None:
        self._ws, self._timeout = ws, timeout
        self.lease_id: str | None = None

    def __enter__(self) -> ControlChannel:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._ws.close()

    def request(self, message: Command | dict) -> dict:
        """Send one message and return its reply (raises ConsoleError on refusal)."""
        msg = self._message(message)
        self._ws.send(json.dumps(msg))
        while True:
            reply = json.loads(self._ws.recv(timeout=self._timeout))
            if reply.get("id") in (msg["id"], None):
                return self._check(reply)

    def send(self, command: Command | dict) -> Ack:
        return Ack.model_validate(self.request(command))

    def acquire_lease(self) -> str:
        self.lease_id = self.request({"type": "lease_acquire"})["lease_id"]
        return self.lease_id

    def heartbeat(self) -> None:
        self.request({"type": "lease_heartbeat"})

    def release_lease(self) -> None:
        self.request({"type": "lease_release"})
        self.lease_id = None


class AsyncControlChannel(_Channel):
    """The control websocket, asyncio: one request, one reply, in order."""

    def __init__(self, ws, timeout: float) -> None:
        self._ws, self._timeout = ws, timeout
        self.lease_id: str | None = None
        self._lock = asyncio.Lock()

    async def __aenter__(self) -> AsyncControlChannel:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    async def close(self) -> None:
        await self._ws.close()

    async def request(self, message: Command | dict) -> dict:
        msg = self._message(message)
        async with self._lock:
            await self._ws.send(json.dumps(msg))
            while True:
                raw = await asyncio.wait_for(self._ws.recv(), self._timeout)
                reply = json.loads(raw)
                if reply.get("id") in (msg["id"], None):
                    return self._check(reply)

    async def send(self, command: Command | dict) -> Ack:
        return Ack.model_validate(await self.request(command))

    async def acquire_lease(self) -> str:
        self.lease_id = (await self.request({"type": "lease_acquire"}))["lease_id"]
        return self.lease_id

    async def heartbeat(self) -> None:
        await self.request({"type": "lease_heartbeat"})

    async def release_lease(self) -> None:
        await self.request({"type": "lease_release"})
        self.lease_id = None


class AsyncConsoleClient(_Shared):
    """Asyncio client (httpx + websockets); same operations as :class:`ConsoleClient`.

    Parameters
    ----------
    base_url, token, timeout
        As for :class:`ConsoleClient`.
    transport : httpx.AsyncBaseTransport, optional
        E.g. ``httpx.ASGITransport(app)`` for in-process use (REST only).
    """

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        token: str | None = None,
        *,
        timeout: float = 5.0,
        transport: httpx.AsyncBaseTransport | None = None,
    ) -> None:
        self.base_url, self.token, self.timeout = base_url, token, timeout
        self.lease_id: str | None = None
        self.lease_timeout_s: float | None = None
        self._http = httpx.AsyncClient(base_url=base_url, timeout=timeout, transport=transport)

    async def aclose(self) -> None:
        await self._http.aclose()

    async def __aenter__(self) -> AsyncConsoleClient:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.aclose()

    async def _do(self, req: _Req) -> Any:
        for attempt in itertools.count():
            r = await self._http.request(
                req.method, req.path, json=_body(req), params=req.params, headers=self._headers()
            )
            wait = _retry_after(r, attempt) if req.method == "GET" else None  # reads only
            if wait is None:
                break
            await asyncio.sleep(wait)
        _raise_for(r)
        return req.parse(r)

    async def state(self, detail: bool = True) -> dict:
        return await self._do(_Api.state(detail))

    async def sensors(self) -> list[dict]:
        return await self._do(_Api.sensors())

    async def via_points(self) -> dict:
        return await self._do(_Api.via_points())

    async def obstacles(self) -> list[dict]:
        return await self._do(_Api.obstacles())

    async def scenarios(self) -> list[str]:
        return await self._do(_Api.scenarios())

    async def planner_settings(self) -> dict:
        return await self._do(_Api.planner_settings())

    async def health(self) -> dict:
        return await self._do(_Api.health())

    async def metrics(self) -> str:
        return await self._do(_Api.metrics())

    async def lease_status(self) -> dict:
        return await self._do(_Api.lease_status())

    async def acquire_lease(self, timeout_s: float | None = None) -> str:
        """As :meth:`ConsoleClient.acquire_lease`."""
        params = {"timeout_s": timeout_s} if timeout_s is not None else None
        info = await self._do(_Req("POST", "/api/lease", params=params))
        self.lease_id, self.lease_timeout_s = info["lease_id"], info["timeout_s"]
        return self.lease_id

    async def heartbeat(self) -> None:
        await self._do(_Req("POST", "/api/lease/heartbeat"))

    async def release_lease(self) -> None:
        if self.lease_id is not None:
            await self._do(_Req("DELETE", "/api/lease"))
            self.lease_id = None

    @contextlib.asynccontextmanager
    async def lease(self, timeout_s: float | None = None) -> AsyncIterator[str]:
        """Hold the lease for a block, heartbeating from a background task (as
        :meth:`ConsoleClient.lease`)."""
        lease_id = await self.acquire_lease(timeout_s)
        period = self.lease_timeout_s / HEARTBEATS_PER_TIMEOUT

        async def beat() -> None:
            while True:
                await asyncio.sleep(period)
                try:
                    await self.heartbeat()
                except ConsoleError as e:
                    log.warning("operator lease lost: %s", e.detail)
                    return
                except httpx.HTTPError as e:
                    log.warning("lease heartbeat failed: %s", e)

        task = asyncio.create_task(beat())
        try:
            yield lease_id
        finally:
            task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await task
            with contextlib.suppress(ConsoleError, httpx.HTTPError):
                await self.release_lease()

    async def wait_idle(self, timeout_s: float = 60.0, poll_s: float = 0.1) -> dict:
        """As :meth:`ConsoleClient.wait_idle`."""
        deadline = time.monotonic() + timeout_s
        while True:
            state = await self.state(detail=False)
            if _check_idle(state):
                return state
            if time.monotonic() > deadline:
                raise TimeoutError(f"the arm is still {state.get('mode')} after {timeout_s:g} s")
            await asyncio.sleep(poll_s)

    async def send(self, command: Command | dict) -> Ack:
        cmd = COMMAND.validate_python(command) if isinstance(command, dict) else command
        return await self._do(_cmd("POST", "/api/commands", cmd))

    async def add_via_points(self, points: Iterable, *, replace: bool = False) -> Ack:
        return await self._do(_Api.add_via_points(points, replace))

    async def clear_via_points(self) -> Ack:
        return await self._do(_cmd("DELETE", "/api/via-points", None))

    async def execute(self) -> Ack:
        return await self._do(_cmd("POST", "/api/execute", Execute()))

    async def pause(self) -> Ack:
        return await self._do(_cmd("POST", "/api/pause", Pause()))

    async def resume(self) -> Ack:
        return await self._do(_cmd("POST", "/api/resume", Resume()))

    async def home(self) -> Ack:
        return await self._do(_cmd("POST", "/api/home", Home()))

    async def jog(self, vx: float = 0.0, vy: float = 0.0, omega: float = 0.0) -> Ack:
        return await self._do(_cmd("POST", "/api/jog", Jog(vx=vx, vy=vy, omega=omega)))

    async def estop(self) -> Ack:
        return await self._do(_cmd("POST", "/api/estop", EStop()))

    async def rearm(self) -> Ack:
        return await self._do(_cmd("POST", "/api/rearm", Rearm()))

    async def reset_faults(self) -> Ack:
        return await self._do(_cmd("POST", "/api/reset-faults", ResetFaults()))

    async def add_circle(
        self, x: float, y: float, radius: float, obstacle_id: str | None = None
    ) -> Ack:
        cmd = AddCircle(x=x, y=y, radius=radius, obstacle_id=obstacle_id)
        return await self._do(_Api.add_obstacle(cmd))

    async def add_polygon(self, vertices: Iterable, obstacle_id: str | None = None) -> Ack:
        cmd = AddPolygon(vertices=[_point(v) for v in vertices], obstacle_id=obstacle_id)
        return await self._do(_Api.add_obstacle(cmd))

    async def add_wall(
        self, a: Sequence[float], b: Sequence[float], obstacle_id: str | None = None
    ) -> Ack:
        cmd = AddWall(a=_point(a), b=_point(b), obstacle_id=obstacle_id)
        return await self._do(_Api.add_obstacle(cmd))

    async def move_obstacle(self, obstacle_id: str, x: float, y: float) -> Ack:
        return await self._do(_Api.move_obstacle(obstacle_id, x, y))

    async def remove_obstacle(self, obstacle_id: str) -> Ack:
        return await self._do(_Api.remove_obstacle(obstacle_id))

    async def load_scenario(self, name: str) -> Ack:
        return await self._do(_cmd("POST", "/api/scenario", LoadScenario(name=name)))

    async def set_planner(self, **fields: Any) -> Ack:
        return await self._do(_cmd("PUT", "/api/planner-settings", PlannerSettings(**fields)))

    @contextlib.asynccontextmanager
    async def control(self, *, timeout: float | None = None) -> AsyncIterator[AsyncControlChannel]:
        """The control websocket, authenticated with the token on connect."""
        from websockets.asyncio.client import connect

        async with connect(
            _ws_url(self.base_url, "/ws/control"),
            additional_headers=self._control_headers(),
            open_timeout=timeout or self.timeout,
        ) as ws:
            yield AsyncControlChannel(ws, timeout or self.timeout)

    async def stream(
        self, hz: float = 30.0, *, detail: bool = True, reconnect: bool = True
    ) -> AsyncIterator[dict]:
        """Snapshots from ``/ws/state`` at ``hz``, newest first whenever the reader lags.

        When the connection drops (or cannot be opened) and ``reconnect`` is true, it is
        opened again after ``STREAM_BACKOFF_S``, doubling up to ``STREAM_MAX_BACKOFF_S``
        while it keeps failing; each reconnection is logged as a warning. A refusal of the
        upgrade itself (other than 503, server busy) is raised, not retried.
        """
        from websockets.asyncio.client import connect
        from websockets.exceptions import ConnectionClosed, InvalidStatus

        url = _ws_url(self.base_url, "/ws/state")
        params = f"?hz={hz:g}&detail={'true' if detail else 'false'}"
        backoff = STREAM_BACKOFF_S
        while True:
            try:
                async with connect(url + params, open_timeout=self.timeout, max_size=None) as ws:
                    async for raw in ws:
                        backoff = STREAM_BACKOFF_S  # a frame arrived: the link is good again
                        yield json.loads(raw)
                    reason = f"closed by the server (code {ws.close_code})"
            except InvalidStatus as e:
                status = e.response.status_code
                if not reconnect or status != 503:
                    raise ConsoleError(status, "state stream refused") from None
                reason = "refused with 503 (server busy)"
            except (ConnectionClosed, OSError, TimeoutError) as e:
                reason = f"{type(e).__name__}: {e}"
            if not reconnect:
                return
            log.warning("state stream lost (%s); reconnecting in %.2f s", reason, backoff)
            await asyncio.sleep(backoff)
            backoff = min(2.0 * backoff, STREAM_MAX_BACKOFF_S)
