"""Request dependencies as ``Annotated`` aliases: context, token, rate limit, lease.

Order on a mutating route: token (401) → rate limit (429) → lease (409) → body (422).
The dependencies are ``async`` (none of them waits): FastAPI runs a plain ``def``
dependency in a worker thread, four thread hops per command for no work.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Header, HTTPException, Request, status
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from console.api.audit import rest_client
from console.api.context import ConsoleContext
from console.api.security import token_matches
from console.control.lease import LeaseError, LeaseGrant

#: Header carrying the lease id on REST requests.
LEASE_HEADER = "X-Lease-Id"

_bearer = HTTPBearer(auto_error=False, description="the operator token")


async def get_context(request: Request) -> ConsoleContext:
    return request.app.state.console


Ctx = Annotated[ConsoleContext, Depends(get_context)]


async def require_token(
    ctx: Ctx, credentials: Annotated[HTTPAuthorizationCredentials | None, Depends(_bearer)]
) -> None:
    """401 unless ``Authorization: Bearer <operator token>``."""
    given = credentials.credentials if credentials is not None else None
    if not token_matches(given, ctx.settings.token):
        ctx.count("rest", "unauthorized")
        ctx.audit_refused("rest", rest_client.get()[0], 401, "unauthorized", "token")
        raise HTTPException(
            status.HTTP_401_UNAUTHORIZED,
            detail="missing or wrong operator token (send Authorization: Bearer <token>)",
            headers={"WWW-Authenticate": "Bearer"},
        )


def enforce_rate(ctx: ConsoleContext, request: Request) -> None:
    """429 (with ``Retry-After``) when this client exceeds its command rate."""
    key = request.client.host if request.client is not None else "?"
    ok, wait = ctx.limiter.allow(f"rest:{key}")
    if not ok:
        ctx.count("rest", "rate_limited")
        ctx.audit_refused("rest", rest_client.get()[0], 429, "rate_limited", "rate limit")
        raise HTTPException(
            status.HTTP_429_TOO_MANY_REQUESTS,
            detail=f"command rate limit exceeded ({ctx.settings.rate_limit_hz:g}/s); retry later",
            headers={"Retry-After": f"{max(1, round(wait + 0.5))}"},
        )


def enforce_lease(ctx: ConsoleContext, lease_id: str | None) -> LeaseGrant:
    """409 unless ``lease_id`` is the live operator lease (refreshes it)."""
    try:
        return ctx.lease.check(lease_id)
    except LeaseError as e:
        ctx.count("rest", "no_lease")
        ctx.audit_refused("rest", rest_client.get()[0], 409, e.reason, e.message)
        raise HTTPException(status.HTTP_409_CONFLICT, detail=e.message) from None


LeaseHeader = Annotated[
    str | None, Header(alias=LEASE_HEADER, max_length=128, description="operator lease id")
]


async def rate_limit(
    ctx: Ctx, request: Request, _: Annotated[None, Depends(require_token)]
) -> None:
    """Token (401), then the client's command rate (429)."""
    enforce_rate(ctx, request)


async def require_lease(
    ctx: Ctx, _: Annotated[None, Depends(rate_limit)], lease_id: LeaseHeader = None
) -> LeaseGrant:
    """Token (401), rate (429), then the live operator lease in ``X-Lease-Id`` (409)."""
    return enforce_lease(ctx, lease_id)


#: Token checked (401); for reads of operator-only data and e-stop.
Authenticated = Annotated[None, Depends(require_token)]
#: Token and rate checked; e-stop skips this (never rate limited).
Limited = Annotated[None, Depends(rate_limit)]
#: Token, rate and lease checked; every mutating command except e-stop.
Operator = Annotated[LeaseGrant, Depends(require_lease)]
