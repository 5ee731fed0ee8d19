"""The operator lease over REST: acquire, heartbeat, release, status.

The lease id goes in the ``X-Lease-Id`` header of every mutating request.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, HTTPException, Query, Request, status

from console.api.commands import Detail
from console.api.deps import Authenticated, Ctx, LeaseHeader, Limited, enforce_lease
from console.control.lease import MAX_LEASE_TIMEOUT_S, LeaseError
from console.protocol import LeaseInfo

router = APIRouter(prefix="/api", tags=["lease"])

_NO_TOKEN = {401: {"model": Detail, "description": "missing or wrong operator token"}}
_LIMITED = {**_NO_TOKEN, 429: {"model": Detail, "description": "command rate limit exceeded"}}


@router.get("/lease")
async def lease_status(ctx: Ctx) -> LeaseInfo:
    """Whether the lease is held (never its id)."""
    st = ctx.lease.status()
    return LeaseInfo(held=st.held, timeout_s=st.timeout_s, expires_in=st.expires_in)


@router.post(
    "/lease",
    responses={**_LIMITED, 409: {"model": Detail, "description": "held by another client"}},
)
async def acquire_lease(
    ctx: Ctx,
    request: Request,
    _: Limited,
    lease_id: LeaseHeader = None,
    timeout_s: Annotated[
        float | None,
        Query(
            gt=0.0,
            le=MAX_LEASE_TIMEOUT_S,
            allow_inf_nan=False,
            description="ask for a lease that goes stale after this long without a heartbeat "
            f"(s, at most {MAX_LEASE_TIMEOUT_S:g}; default the server's lease timeout), for "
            "scripted clients that heartbeat slowly",
        ),
    ] = None,
) -> LeaseInfo:
    """Take the operator lease; heartbeat more often than ``timeout_s`` to keep it."""
    peer = request.client.host if request.client is not None else "?"
    try:
        grant = ctx.lease.acquire(f"rest {peer}", lease_id, timeout_s=timeout_s)
    except LeaseError as e:
        ctx.count("rest", "lease_busy")
        raise HTTPException(status.HTTP_409_CONFLICT, detail=e.message) from None
    await ctx.hold_if_lost()  # a previous holder's loss is handled before this one commands
    return LeaseInfo(
        held=True, lease_id=grant.lease_id, timeout_s=grant.timeout_s, expires_in=grant.timeout_s
    )


@router.post(
    "/lease/heartbeat",
    responses={
        **_LIMITED,
        409: {
            "model": Detail,
            "description": "not the live lease: expired, released, or held by another client",
        },
    },
)
async def heartbeat(ctx: Ctx, _: Limited, lease_id: LeaseHeader = None) -> LeaseInfo:
    grant = enforce_lease(ctx, lease_id)
    return LeaseInfo(
        held=True, lease_id=grant.lease_id, timeout_s=grant.timeout_s, expires_in=grant.timeout_s
    )


@router.delete("/lease", responses=_NO_TOKEN)
async def release_lease(ctx: Ctx, _: Authenticated, lease_id: LeaseHeader = None) -> LeaseInfo:
    """Give the lease back (a no-op if the id given is not the live lease)."""
    ctx.lease.release(lease_id)
    st = ctx.lease.status()
    return LeaseInfo(held=st.held, timeout_s=st.timeout_s, expires_in=st.expires_in)
