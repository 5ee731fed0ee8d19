"""Response models of the read routes, so the OpenAPI document types every reply.

They describe what :meth:`console.runtime.snapshot.Snapshot.to_public` and the routes
return (SI units: m, rad, s, Hz); schemathesis checks the replies against them
(``tests/test_api_schema.py``). ``extra="allow"`` where a server may add fields later
without breaking a generated client.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field


class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Pose(_Open):
    """A planar pose: position (m) and heading θ (rad, clockwise from the y axis)."""

    x: float
    y: float
    theta: float


class FaultOut(_Open):
    name: str
    source: str
    message: str
    t: float = Field(description="controller time the fault latched (s)")
    bays: list[int]


class SensorOut(_Open):
    id: int
    name: str
    kind: Literal["ir", "us"]
    s: float = Field(description="arc length of the sensor along the arm (m)")
    side: int = Field(description="+1 right, -1 left of the arm")
    position: list[float] = Field(description="(x, y) on the arm (m)")
    axis: list[float] = Field(description="unit beam axis (x, y)")
    reading: float | bool | None = Field(
        description="ultrasonic: range (m) or null; infrared: whether it detects"
    )
    t: float | None = Field(description="time of the reading (s)")
    age: float | None = Field(description="age of the reading (s)")
    fault: str | None = Field(None, description="a latched sensor fault, if any")


class EscalationOut(_Open):
    sensor_ids: list[int]
    bays: list[int]
    reason: str
    t: float


class ObstacleOut(_Open):
    id: str
    kind: str = Field(description="circle, polygon or wall")
    points: list[list[float]] = Field(
        description="(k, 2) points (m): the centre of a circle, polygon vertices, wall ends"
    )
    size: float = Field(description="radius (circle) or thickness (wall), 0 for a polygon (m)")
    moving: bool
    clearance: float | None = Field(description="distance to the arm (m); null if unknown")


class LoopTimingOut(_Open):
    name: str
    period: float = Field(description="nominal period (s)")
    rate_hz: float
    cycles: int
    overruns: int
    lateness_p50: float = Field(description="cycle-start lateness quantiles (s)")
    lateness_p99: float
    lateness_max: float


class State(_Open):
    """The newest snapshot (``GET /api/state``, ``/ws/state`` frames)."""

    t: float = Field(description="controller time (s)")
    cycle: int
    mode: str = Field(description="idle, executing, paused, jogging, homing, estop or fault")
    estop: bool
    safety: Literal["armed", "held", "estopped", "faulted"] = Field(
        description="the safety latch: held after a re-arm until a motion command"
    )
    faults: list[FaultOut]
    end_effector: Pose
    end_target: Pose
    end_error: Pose
    legs: list[list[float]] = Field(description="(n_bays, 3) measured leg lengths (m)")
    legs_commanded: list[list[float]] = Field(description="(n_bays, 3) leg commands (m)")
    stroke_usage: list[list[float]] = Field(description="(n_bays, 3): 0 mid-stroke, 1 limit")
    sensors: list[SensorOut]
    psm_active: list[int] = Field(description="sensor ids deforming the shape (PSM)")
    fsm_active: list[int] = Field(description="sensor ids pushing the FSM")
    escalations: list[EscalationOut]
    via_points: list[Pose]
    via_index: int = Field(description="the next via point to reach")
    obstacles: list[ObstacleOut]
    min_clearance: float | None = Field(description="smallest obstacle clearance (m)")
    timing: list[LoopTimingOut]
    settings: dict[str, Any] = Field(description="planner settings")
    obstacle_map: list[list[float]] | None = Field(
        None,
        description="(M, 3) the obstacle map's points: x, y (m), weight 0..1; absent while "
        "the map is off",
    )
    backbone: list[list[float]] | None = Field(
        None, description="(n+1, 2) modified backbone (m); with detail=true"
    )
    reference: list[list[float]] | None = Field(
        None, description="(n+1, 2) FSM reference backbone (m); with detail=true"
    )
    frames: list[list[float]] | None = Field(
        None, description="(n_bays+1, 3) plate frames (x, y, θ); with detail=true"
    )
    truss: list[list[list[float]]] | None = Field(
        None, description="(n_segments, 2, 2) truss segments (m); with detail=true"
    )


class Sensors(BaseModel):
    t: float = Field(description="controller time of the readings (s)")
    sensors: list[SensorOut]


class Obstacles(BaseModel):
    obstacles: list[ObstacleOut]


class ViaPoints(BaseModel):
    points: list[Pose]
    index: int = Field(description="the next via point to reach")


class ScenarioNames(BaseModel):
    names: list[str]


class Clients(BaseModel):
    clients: list[dict[str, Any]]


class Health(_Open):
    """Liveness and a one-line summary; ``status`` is "ok" or "unhealthy" (then
    ``reasons`` says why)."""

    status: Literal["ok", "unhealthy"]
    reasons: list[str] = Field(default_factory=list, description="why it is unhealthy")
    t: float
    cycle: int
    safety: str = Field(description="the safety latch: armed, held, estopped or faulted")
    mode: str
    estop: bool
    faults: int = Field(description="latched faults")
    uptime_s: float
    loops: dict[str, float] = Field(description="achieved rate of each loop (Hz)")
    clients: dict[str, int] = Field(description="open connections per channel")
    viewers_dropped: int
    lease_held: bool
    lease_holds: int = Field(description="arm holds after a lost operator lease")
    control_lane: str
    tasks: int
    threads: int
