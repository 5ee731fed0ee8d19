"""Planner settings: FSM/PSM on or off, gains, LSRF shape."""

from __future__ import annotations

from fastapi import APIRouter

from console.api.commands import COMMAND_ERRORS, run_command
from console.api.deps import Ctx, Operator
from console.protocol import SETTING_BOUNDS, Ack, PlannerSettings

router = APIRouter(prefix="/api", tags=["planner"], responses=COMMAND_ERRORS)

#: The ranges as the OpenAPI document states them, from the schema's (the planner's) bounds.
_RANGES = "; ".join(f"`{name}`: {b.describe()}" for name, b in SETTING_BOUNDS.items())


@router.get("/planner-settings", responses={})
async def get_planner_settings(ctx: Ctx) -> dict:
    """The settings in force."""
    return dict((await ctx.fresh_snapshot()).settings)


@router.put(
    "/planner-settings",
    description=f"Change some settings; fields left out keep their value. Ranges: {_RANGES}; "
    "a value outside is refused with 422 naming the field and the bound.",
)
async def put_planner_settings(ctx: Ctx, _: Operator, body: PlannerSettings) -> Ack:
    """Change some settings; fields left out keep their value."""
    return await run_command(ctx, body)
