"""Read-only routes: state, sensors, health, metrics, clients. No token needed."""

from __future__ import annotations

import asyncio
import threading
import time
from typing import Annotated

import anyio.to_thread
from fastapi import APIRouter, Query
from fastapi.responses import JSONResponse, PlainTextResponse, Response

from console.api.deps import Ctx
from console.api.metrics import render_metrics
from console.api.schemas import Clients, Health, Sensors, State

router = APIRouter(prefix="/api", tags=["state"])


@router.get(
    "/state",
    response_class=Response,
    responses={200: {"model": State, "description": "the newest snapshot"}},
)
async def get_state(
    ctx: Ctx, detail: Annotated[bool, Query(description="include backbones and truss")] = True
) -> Response:
    """The newest snapshot (``Snapshot.to_public``): pose, backbone, legs, sensors, mode…"""
    await ctx.fresh_snapshot()  # one that shows every command acked so far
    text = ctx.encoder.newest(ctx.service, detail=detail)
    return Response(content=text, media_type="application/json")


@router.get("/sensors")
async def get_sensors(ctx: Ctx) -> Sensors:
    """Every sensor with its pose on the arm and its latest reading."""
    snap = await ctx.fresh_snapshot()
    return {"t": snap.t, "sensors": snap.to_public(detail=False)["sensors"]}


@router.get(
    "/health",
    responses={
        503: {
            "model": Health,
            "description": "the control loops are dead or stalled, or latched in a fault "
            "that needs a restart; `reasons` says which",
        }
    },
)
async def get_health(ctx: Ctx) -> Health:
    """Whether the controller is alive (200) or not (503, with the reasons), and a summary:
    safety state, mode, e-stop, fault count, loop rates, clients, viewers dropped as
    stalled, arm holds after a lost lease, what the control lane's thread got from the
    OS, and the server's asyncio task and thread counts (for leak checks)."""
    health = await anyio.to_thread.run_sync(ctx.service.health)
    snap = ctx.service.snapshot()
    lease = ctx.lease.status()
    body = {
        "status": health["status"],
        "reasons": health["reasons"],
        "t": snap.t,
        "cycle": snap.cycle,
        "safety": snap.safety,
        "mode": snap.mode,
        "estop": snap.estop,
        "faults": len(snap.faults),
        "uptime_s": time.monotonic() - ctx.started_at,
        "loops": {lt.name: lt.rate_hz for lt in snap.timing},
        "clients": {k: ctx.clients.count(k) for k in ("state", "control", "line")},
        "viewers_dropped": ctx.clients.sum("state", "dropped"),
        "lease_held": lease.held,
        "lease_holds": ctx.holds,
        "control_lane": ctx.lane.status if ctx.lane is not None else "not running",
        "tasks": len(asyncio.all_tasks()),
        "threads": threading.active_count(),
    }
    return JSONResponse(body, status_code=200 if health["status"] == "ok" else 503)


@router.get("/clients")
async def get_clients(ctx: Ctx) -> Clients:
    """Open connections with their send statistics (no addresses, no tokens)."""
    now = time.monotonic()
    return {"clients": [c.public(now) for c in ctx.clients.snapshot()]}


#: The Prometheus text exposition format's content type.
METRICS_MEDIA_TYPE = "text/plain; version=0.0.4; charset=utf-8"
_METRICS_DOC = {200: {"content": {METRICS_MEDIA_TYPE: {"schema": {"type": "string"}}}}}


@router.get("/metrics", response_class=PlainTextResponse, responses=_METRICS_DOC)
async def get_metrics(ctx: Ctx) -> PlainTextResponse:
    """Loop rates and lateness, clients, commands and faults in Prometheus text format."""
    return PlainTextResponse(render_metrics(ctx), media_type=METRICS_MEDIA_TYPE)


#: ``/metrics`` at the root too, where a Prometheus scrape looks by default.
root_router = APIRouter(tags=["state"])


@root_router.get("/metrics", response_class=PlainTextResponse, responses=_METRICS_DOC)
async def get_prometheus_metrics(ctx: Ctx) -> PlainTextResponse:
    """The same Prometheus text as ``/api/metrics``."""
    return PlainTextResponse(render_metrics(ctx), media_type=METRICS_MEDIA_TYPE)
