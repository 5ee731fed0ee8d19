"""``GET /api/audit``: the newest audit records (token), see :mod:`console.api.audit`."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query
from pydantic import BaseModel, Field

from console.api.audit import RECENT
from console.api.commands import Detail
from console.api.deps import Authenticated, Ctx

router = APIRouter(prefix="/api", tags=["audit"])


class AuditRecords(BaseModel):
    records: list[dict[str, Any]] = Field(
        description="oldest first: ts (Unix time, s), level, event and its fields"
    )
    file: str | None = Field(description="where the full trail is written (none: no file)")


@router.get(
    "/audit",
    responses={401: {"model": Detail, "description": "missing or wrong operator token"}},
)
async def audit_records(
    ctx: Ctx,
    _: Authenticated,
    since: Annotated[
        float,
        Query(allow_inf_nan=False, ge=0.0, description="only records after this Unix time (s)"),
    ] = 0.0,
    limit: Annotated[int, Query(ge=1, le=RECENT, description="at most this many (newest)")] = 500,
) -> AuditRecords:
    """Recent audit records (commands, e-stops, re-arms, refusals, lease changes, faults,
    dropped viewers); the file keeps them all."""
    audit = ctx.audit
    path = str(audit.path) if audit.path is not None else None
    return AuditRecords(records=audit.since(since, limit), file=path)
