"""Emulated-world routes: obstacles and scenarios."""

from __future__ import annotations

from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Path
from pydantic import Field

from console.api.commands import COMMAND_ERRORS, run_command
from console.api.deps import Ctx, Operator
from console.api.schemas import Obstacles, ScenarioNames
from console.protocol import (
    Ack,
    AddCircle,
    AddPolygon,
    AddWall,
    LoadScenario,
    MoveObstacle,
    Point,
    RemoveObstacle,
)

router = APIRouter(prefix="/api", tags=["world"], responses=COMMAND_ERRORS)

ObstaclePath = Annotated[
    str, Path(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$", description="obstacle id")
]
NewObstacle = Annotated[AddCircle | AddPolygon | AddWall, Field(discriminator="type")]


@router.get("/obstacles", responses={})
async def list_obstacles(ctx: Ctx) -> Obstacles:
    """Obstacles where they are now, with their clearance from the arm (m)."""
    snap = await ctx.fresh_snapshot()
    return {"obstacles": snap.to_public(detail=False)["obstacles"]}


@router.post("/obstacles")
async def add_obstacle(ctx: Ctx, _: Operator, body: NewObstacle) -> Ack:
    """Add a circle, convex polygon or wall (``type``: add_circle, add_polygon, add_wall)."""
    return await run_command(ctx, body)


@router.put("/obstacles/{obstacle_id}")
async def move_obstacle(ctx: Ctx, _: Operator, obstacle_id: ObstaclePath, body: Point) -> Ack:
    """Move an obstacle's reference point to (x, y) (m): how the operator brings it close."""
    return await run_command(ctx, MoveObstacle(obstacle_id=obstacle_id, x=body.x, y=body.y))


@router.delete("/obstacles/{obstacle_id}")
async def remove_obstacle(ctx: Ctx, _: Operator, obstacle_id: ObstaclePath) -> Ack:
    return await run_command(ctx, RemoveObstacle(obstacle_id=obstacle_id))


@router.get("/scenarios", responses={})
async def list_scenarios(ctx: Ctx) -> ScenarioNames:
    """Scenario names that ``POST /api/scenario`` accepts."""
    return {"names": list(await anyio.to_thread.run_sync(ctx.service.scenario_names))}


@router.post("/scenario")
async def load_scenario(ctx: Ctx, _: Operator, body: LoadScenario) -> Ack:
    """Reset the emulated world and the controller to a named scenario."""
    return await run_command(ctx, body)
