"""E-stop (token only, never rate limited, latches), re-arm and fault reset (lease)."""

from __future__ import annotations

from fastapi import APIRouter

from console.api.commands import COMMAND_ERRORS, run_command
from console.api.deps import Authenticated, Ctx, Operator
from console.protocol import Ack, EStop, Rearm, ResetFaults

router = APIRouter(prefix="/api", tags=["safety"], responses=COMMAND_ERRORS)


@router.post("/estop")
async def estop(ctx: Ctx, _: Authenticated, body: EStop | None = None) -> Ack:
    """Stop now and latch. Any authenticated client may press it; no lease needed."""
    return await run_command(ctx, body or EStop())


@router.post("/rearm")
async def rearm(ctx: Ctx, _: Operator, body: Rearm | None = None) -> Ack:
    """Release a latched e-stop (the operator lease holder only)."""
    return await run_command(ctx, body or Rearm())


@router.post("/reset-faults")
async def reset_faults(ctx: Ctx, _: Operator, body: ResetFaults | None = None) -> Ack:
    """Clear latched faults whose cause is gone."""
    return await run_command(ctx, body or ResetFaults())
