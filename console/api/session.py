"""One control connection (control websocket or line socket): auth, lease, limits, commands.

Both socket transports feed raw messages to :meth:`ControlSession.handle` and send back the
one reply it returns, so they speak exactly the same protocol: the messages of
:mod:`console.protocol` (commands, ``auth``, ``lease_*``) in, ``ack`` / ``auth_ok`` / ``lease``
/ ``error`` out. A malformed or refused message gets an ``error`` and the connection stays
usable; only a failed authentication ends it.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable

from pydantic import BaseModel, ValidationError

from console.api.context import ConsoleContext
from console.api.security import token_matches
from console.control.lease import LeaseError
from console.protocol import (
    CONTROL_MESSAGE,
    CONTROL_TYPES,
    Auth,
    AuthOk,
    Error,
    LeaseAcquire,
    LeaseHeartbeat,
    LeaseInfo,
    LeaseRelease,
    describe_errors,
)


def describe_validation(e: ValidationError, tag: str | None) -> str:
    """``loc: message`` for the first few errors, without echoing the input."""
    return describe_errors(e.errors(include_url=False, include_input=False), tag)


class ControlSession:
    """Protocol state of one socket connection.

    Parameters
    ----------
    ctx : ConsoleContext
    transport : str
        ``ws`` or ``line`` (labels counters and server-assigned command ids).
    peer : str
        Remote address, for the lease owner label.
    authenticated : bool
        The token was already given on connect (header or query parameter).
    max_bytes : int
        Largest message accepted (bytes).
    on_auth : callable, optional
        Called once the token matched, before ``auth_ok``: takes the connection's place
        among the authenticated ones and returns False when there is none left (the
        reply is then a 503 ``busy`` and the connection closes).
    """

    def __init__(
        self,
        ctx: ConsoleContext,
        *,
        transport: str,
        peer: str,
        authenticated: bool,
        max_bytes: int,
        on_auth: Callable[[], bool] | None = None,
    ) -> None:
        self.ctx = ctx
        self.on_auth = on_auth
        self.transport = transport
        self.peer = peer
        self.authenticated = authenticated
        self.max_bytes = max_bytes
        self.lease_id: str | None = None
        self._bucket = ctx.limiter.bucket()
        self._ids = itertools.count(1)

    def _error(self, mid: str | None, code: int, error: str, message: str) -> Error:
        self.ctx.count(self.transport, error)
        self.ctx.audit_refused(self.transport, self.peer, code, error, message)
        return Error(id=mid, code=code, error=error, message=message)

    def _lease_info(self, mid: str | None) -> LeaseInfo:
        st = self.ctx.lease.status()
        mine = st.held and self.lease_id is not None
        if mine:
            try:
                self.ctx.lease.check(self.lease_id)
            except LeaseError:
                mine = False
        return LeaseInfo(
            id=mid,
            held=st.held,
            lease_id=self.lease_id if mine else None,
            timeout_s=st.timeout_s,
            expires_in=st.expires_in,
        )

    async def handle(self, raw: str | bytes) -> tuple[BaseModel, bool]:
        """Handle one message; returns (reply, close the connection after sending it).

        The transports call it on the control lane (:class:`~console.api.context.ControlLane`)
        when the app runs one, one message at a time per connection."""
        if len(raw) > self.max_bytes:
            err = f"message of {len(raw)} bytes exceeds the limit of {self.max_bytes}"
            return self._error(None, 413, "too_large", err), False
        try:
            obj = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as e:
            return self._error(None, 400, "malformed_json", f"not valid JSON: {e}"), False
        except RecursionError:
            msg = "not valid JSON: nested too deeply (a command is a few levels deep)"
            return self._error(None, 400, "malformed_json", msg), False
        if not isinstance(obj, dict):
            got = type(obj).__name__
            return self._error(None, 400, "malformed_json", f"expected a JSON object, got {got}"), (
                False
            )
        mid = obj.get("id") if isinstance(obj.get("id"), str) and len(obj["id"]) <= 64 else None
        tag = obj.get("type")
        if not self.authenticated and tag != "auth":
            msg = 'authenticate first with {"type": "auth", "token": "..."}'
            return self._error(mid, 401, "unauthorized", msg), True
        if tag not in CONTROL_TYPES:
            msg = f"unknown message type {tag!r}; expected one of {', '.join(CONTROL_TYPES)}"
            return self._error(mid, 400, "unknown_type", msg), False
        if tag != "estop" and not self._bucket.allow():
            msg = f"command rate limit exceeded ({self.ctx.settings.rate_limit_hz:g}/s)"
            return self._error(mid, 429, "rate_limited", msg), False
        try:
            message = CONTROL_MESSAGE.validate_python(obj)
        except ValidationError as e:
            return self._error(mid, 422, "invalid", describe_validation(e, tag)), not (
                self.authenticated
            )
        return await self._dispatch(message, mid)

    async def _dispatch(self, message: BaseModel, mid: str | None) -> tuple[BaseModel, bool]:
        ctx = self.ctx
        if isinstance(message, Auth):
            if not token_matches(message.token, ctx.settings.token):
                return self._error(mid, 401, "unauthorized", "wrong operator token"), True
            if not self.authenticated and self.on_auth is not None and not self.on_auth():
                msg = f"too many authenticated {self.transport} clients"
                return self._error(mid, 503, "busy", msg), True
            self.authenticated = True
            return AuthOk(id=mid, lease_timeout_s=ctx.lease.timeout_s), False
        if isinstance(message, LeaseAcquire):
            try:
                grant = ctx.lease.acquire(f"{self.transport} {self.peer}", self.lease_id)
            except LeaseError as e:
                return self._error(mid, 409, e.reason, e.message), False
            self.lease_id = grant.lease_id
            await ctx.hold_if_lost()  # a previous holder's loss is handled before we command
            return self._lease_info(mid), False
        if isinstance(message, LeaseHeartbeat):
            try:
                ctx.lease.check(self.lease_id)
            except LeaseError as e:
                return self._error(mid, 409, e.reason, e.message), False
            return self._lease_info(mid), False
        if isinstance(message, LeaseRelease):
            ctx.lease.release(self.lease_id)
            self.lease_id = None
            return self._lease_info(mid), False
        if message.type.startswith("recorder_"):  # recorder_start / _stop / _status
            return await self._recorder(message, mid), False
        if message.type != "estop":
            try:
                ctx.lease.check(self.lease_id)
            except LeaseError as e:
                return self._error(mid, 409, e.reason, e.message), False
        if message.id is None:
            message = message.model_copy(update={"id": f"{self.transport}-{next(self._ids)}"})
        return await ctx.submit(message, self.transport, client=self.peer,
                                lease=self.lease_id), False  # fmt: skip

    async def _recorder(self, message: BaseModel, mid: str | None) -> BaseModel:
        """``recorder_start`` / ``_stop`` (lease holder) and ``_status``: the REST routes'
        code (:func:`console.control.recorder.recorder_action`), answered with ``recorder``."""
        from console.control.recorder import RecorderRefused, recorder_action
        from console.protocol import RecorderInfo

        if message.type != "recorder_status":
            try:
                self.ctx.lease.check(self.lease_id)
            except LeaseError as e:
                return self._error(mid, 409, e.reason, e.message)
        try:
            reply = await recorder_action(self.ctx.service, message.type.split("_", 1)[1])
        except RecorderRefused as e:
            return self._error(mid, e.code, e.error, e.message)
        return RecorderInfo(id=mid, **reply)

    def close(self) -> None:
        """The connection ended: give back its lease, as lost (the server holds the arm)."""
        if self.lease_id is not None:
            self.ctx.lease.release(self.lease_id, lost=True)
            self.lease_id = None
