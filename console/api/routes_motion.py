"""Motion routes: via points, execute / pause / resume / home, jog, and any command."""

from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Path, Request

from console.api.commands import COMMAND_ERRORS, run_command
from console.api.deps import Authenticated, Ctx, LeaseHeader, Operator, enforce_lease, enforce_rate
from console.api.schemas import ViaPoints
from console.protocol import (
    MAX_VIA_POINTS,
    Ack,
    AddViaPoints,
    ClearViaPoints,
    Command,
    Execute,
    Home,
    Jog,
    MoveViaPoint,
    Pause,
    RemoveViaPoint,
    Resume,
    ViaPoint,
)

router = APIRouter(prefix="/api", tags=["motion"], responses=COMMAND_ERRORS)

Index = Annotated[int, Path(ge=0, lt=MAX_VIA_POINTS, description="queue position")]


@router.get("/via-points", responses={})
async def list_via_points(ctx: Ctx) -> ViaPoints:
    """The queued via points and the index of the next one to reach."""
    public = (await ctx.fresh_snapshot()).to_public(detail=False)
    return {"points": public["via_points"], "index": public["via_index"]}


@router.post("/via-points")
async def add_via_points(ctx: Ctx, _: Operator, body: AddViaPoints) -> Ack:
    """Queue end-effector via points (``replace`` clears the queue first)."""
    return await run_command(ctx, body)


@router.delete("/via-points")
async def clear_via_points(ctx: Ctx, _: Operator) -> Ack:
    return await run_command(ctx, ClearViaPoints())


@router.put("/via-points/{index}")
async def move_via_point(ctx: Ctx, _: Operator, index: Index, body: ViaPoint) -> Ack:
    return await run_command(ctx, MoveViaPoint(index=index, point=body))


@router.delete("/via-points/{index}")
async def remove_via_point(ctx: Ctx, _: Operator, index: Index) -> Ack:
    return await run_command(ctx, RemoveViaPoint(index=index))


@router.post("/execute")
async def execute(ctx: Ctx, _: Operator, body: Execute | None = None) -> Ack:
    """Start (or restart) the trajectory through the queued via points."""
    return await run_command(ctx, body or Execute())


@router.post("/pause")
async def pause(ctx: Ctx, _: Operator, body: Pause | None = None) -> Ack:
    return await run_command(ctx, body or Pause())


@router.post("/resume")
async def resume(ctx: Ctx, _: Operator, body: Resume | None = None) -> Ack:
    return await run_command(ctx, body or Resume())


@router.post("/home")
async def home(ctx: Ctx, _: Operator, body: Home | None = None) -> Ack:
    """Return to the straight backbone."""
    return await run_command(ctx, body or Home())


@router.post("/jog")
async def jog(ctx: Ctx, _: Operator, body: Jog) -> Ack:
    """End-effector velocity (m/s, m/s, rad/s); re-send to keep moving."""
    return await run_command(ctx, body)


@router.post("/commands")
async def command(
    ctx: Ctx, request: Request, _: Authenticated, body: Command, lease_id: LeaseHeader = None
) -> Ack:
    """Any command of the wire schema, tagged by ``type`` (e-stop needs no lease)."""
    if body.type != "estop":
        enforce_rate(ctx, request)
        enforce_lease(ctx, lease_id)
    return await run_command(ctx, body)
