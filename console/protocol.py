"""The wire schema: every command and reply on REST, websocket and the line socket.

One source for all transports. Each message is a pydantic model with a ``type`` tag;
numbers are finite and bounded, lists are bounded, unknown fields are refused, so nothing
malformed gets past parsing and nothing non-finite can reach the control loop.
"""

from __future__ import annotations

import math
from types import MappingProxyType
from typing import Annotated, Any, Literal, get_args

from pydantic import BaseModel, ConfigDict, Field, TypeAdapter

from planner.bounds import Bounds
from planner.fsm import FSM_BOUNDS
from planner.obstacle_map import OBSTACLE_MAP_BOUNDS
from planner.psm import IR_PUSH_BOUNDS

# Bounds (SI). The arm is ~4.9 m long; anything far outside that is a typo, not a target.
MAX_COORD_M = 50.0
MAX_ANGLE_RAD = 50.0
MAX_VIA_POINTS = 256
MAX_JOG_SPEED_M_S = 1.0
MAX_JOG_RATE_RAD_S = 2.0
MAX_POLYGON_VERTICES = 64

Coord = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_COORD_M, le=MAX_COORD_M)]
Angle = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_ANGLE_RAD, le=MAX_ANGLE_RAD)]
Length = Annotated[float, Field(allow_inf_nan=False, gt=0.0, le=MAX_COORD_M)]
Speed = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_JOG_SPEED_M_S, le=MAX_JOG_SPEED_M_S)]
Rate = Annotated[float, Field(allow_inf_nan=False, ge=-MAX_JOG_RATE_RAD_S, le=MAX_JOG_RATE_RAD_S)]

# Planner settings: each range is the planner's own (planner.fsm.FSM_BOUNDS,
# planner.psm.IR_PUSH_BOUNDS, checked by the configs the controller builds from them), so a
# value the schema accepts is one the planner accepts. Where the planner leaves a field open
# above, a practical cap (inclusive) keeps typos out:
MAX_FSM_PUSH_GAIN = 100.0
"""FSM push gain g (1/cycle): 500 times ``FSMConfig``'s default 0.2; whatever g is, the
avoidance step per cycle is capped by ``FSMConfig.max_offset_step``."""
MAX_PSM_PUSH_RATE_M_S = 10.0
"""PSM push growth (m/s): the default 0.10 m cap in 10 ms, five fast cycles."""
MAX_SAFETY_DISTANCE_M = 3.0
"""FSM safety distance d_s (m): beyond the sonars' 2.5 m range, so every echo counts."""
MAX_OBSTACLE_MAP_DECAY_S = 60.0
"""Obstacle map decay time τ (s): a minute; the map is short-term memory, not a model of
the environment."""

SETTING_BOUNDS: MappingProxyType[str, Bounds] = MappingProxyType(
    {
        "fsm_push_gain": FSM_BOUNDS["push_gain"].capped(MAX_FSM_PUSH_GAIN),
        "psm_push_rate": IR_PUSH_BOUNDS["growth_rate"].capped(MAX_PSM_PUSH_RATE_M_S),
        "safety_distance": FSM_BOUNDS["safe_distance"].capped(MAX_SAFETY_DISTANCE_M),
        "obstacle_map_decay_s": OBSTACLE_MAP_BOUNDS["decay_s"].capped(MAX_OBSTACLE_MAP_DECAY_S),
    }
)
"""Range of each numeric field of :class:`PlannerSettings` (field name -> Bounds): the
planner's range of the config field it sets, capped as above. The schema, its OpenAPI
document and the operator panel's inputs all take their bounds from here."""


def bounded_float(bounds: Bounds, description: str) -> Any:
    """A finite float type constrained to ``bounds`` (gt/ge, lt/le), for a schema field.

    Both ends must be finite: the wire schema bounds every number.
    """
    if not (math.isfinite(bounds.low) and math.isfinite(bounds.high)):
        raise ValueError(f"Expected `bounds` with finite ends for a wire field, got {bounds}")
    return Annotated[
        float,
        Field(
            allow_inf_nan=False,
            description=description,
            **{"ge" if bounds.low_inclusive else "gt": bounds.low},
            **{"le" if bounds.high_inclusive else "lt": bounds.high},
        ),
    ]


FsmPushGain = bounded_float(
    SETTING_BOUNDS["fsm_push_gain"],
    "FSM push gain g (1/cycle): obstacle-point speed per metre of intrusion "
    "(planner FSMConfig.push_gain)",
)
PsmPushRate = bounded_float(
    SETTING_BOUNDS["psm_push_rate"],
    "growth of a detecting IR sensor's PSM push (m/s; 0 = no growth, a detection holds the "
    "push where it is) (planner IRPushModel.growth_rate)",
)
SafetyDistance = bounded_float(
    SETTING_BOUNDS["safety_distance"],
    "FSM safety distance d_s (m): sonar readings below it push (planner FSMConfig.safe_distance)",
)
ObstacleMapDecay = bounded_float(
    SETTING_BOUNDS["obstacle_map_decay_s"],
    "obstacle map decay time (s): a mapped point no reading sees again is forgotten this long "
    "after it was last seen (planner ObstacleMapConfig.decay_s)",
)
ObstacleId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]
CommandId = Annotated[str, Field(max_length=64)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class StrictIn(Strict):
    """An incoming message: strict types (a boolean or a string is not a number, a number
    is not a boolean), the same on every transport."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


class ViaPoint(StrictIn):
    """An end-effector via point: position (m) and backbone tip angle θ (rad, clockwise)."""

    x: Coord
    y: Coord
    theta: Angle = 0.0


class Point(StrictIn):
    x: Coord
    y: Coord


class _Command(StrictIn):
    id: CommandId | None = Field(default=None, description="echoed in the acknowledgement")


class AddViaPoints(_Command):
    type: Literal["via_points"] = "via_points"
    points: list[ViaPoint] = Field(min_length=1, max_length=MAX_VIA_POINTS)
    replace: bool = Field(default=False, description="clear the queue first")


class ClearViaPoints(_Command):
    type: Literal["clear_via_points"] = "clear_via_points"


class RemoveViaPoint(_Command):
    type: Literal["remove_via_point"] = "remove_via_point"
    index: int = Field(ge=0, lt=MAX_VIA_POINTS)


class MoveViaPoint(_Command):
    type: Literal["move_via_point"] = "move_via_point"
    index: int = Field(ge=0, lt=MAX_VIA_POINTS)
    point: ViaPoint


class Execute(_Command):
    type: Literal["execute"] = "execute"


class Pause(_Command):
    type: Literal["pause"] = "pause"


class Resume(_Command):
    type: Literal["resume"] = "resume"


class Home(_Command):
    """Return to the straight backbone."""

    type: Literal["home"] = "home"


class Jog(_Command):
    """Teleoperation: end-effector velocity (m/s, m/s, rad/s); must be re-sent to persist."""

    type: Literal["jog"] = "jog"
    vx: Speed = 0.0
    vy: Speed = 0.0
    omega: Rate = 0.0


class EStop(_Command):
    type: Literal["estop"] = "estop"


class Rearm(_Command):
    type: Literal["rearm"] = "rearm"


class ResetFaults(_Command):
    type: Literal["reset_faults"] = "reset_faults"


class PlannerSettings(_Command):
    """Switch FSM/PSM and the obstacle map and tune them; fields left out keep their value.
    Switching the map or changing its decay time starts it empty."""

    type: Literal["planner_settings"] = "planner_settings"
    fsm: bool | None = None
    psm: bool | None = None
    lsrf: Literal["triangle", "cosine"] | None = None
    fsm_push_gain: FsmPushGain | None = None
    psm_push_rate: PsmPushRate | None = None
    safety_distance: SafetyDistance | None = None
    obstacle_map: bool | None = Field(
        default=None,
        description="keep the short-term obstacle map and act on it (PSM and FSM); off: "
        "no map and no effect",
    )
    obstacle_map_decay_s: ObstacleMapDecay | None = None


class AddCircle(_Command):
    type: Literal["add_circle"] = "add_circle"
    obstacle_id: ObstacleId | None = None
    x: Coord
    y: Coord
    radius: Length


class AddPolygon(_Command):
    type: Literal["add_polygon"] = "add_polygon"
    obstacle_id: ObstacleId | None = None
    vertices: list[Point] = Field(min_length=3, max_length=MAX_POLYGON_VERTICES)


class AddWall(_Command):
    type: Literal["add_wall"] = "add_wall"
    obstacle_id: ObstacleId | None = None
    a: Point
    b: Point


class MoveObstacle(_Command):
    type: Literal["move_obstacle"] = "move_obstacle"
    obstacle_id: ObstacleId
    x: Coord
    y: Coord


class RemoveObstacle(_Command):
    type: Literal["remove_obstacle"] = "remove_obstacle"
    obstacle_id: ObstacleId


class LoadScenario(_Command):
    type: Literal["load_scenario"] = "load_scenario"
    name: Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.-]+$")]


Command = Annotated[
    AddViaPoints
    | ClearViaPoints
    | RemoveViaPoint
    | MoveViaPoint
    | Execute
    | Pause
    | Resume
    | Home
    | Jog
    | EStop
    | Rearm
    | ResetFaults
    | PlannerSettings
    | AddCircle
    | AddPolygon
    | AddWall
    | MoveObstacle
    | RemoveObstacle
    | LoadScenario,
    Field(discriminator="type"),
]
COMMAND = TypeAdapter(Command)


class Ack(Strict):
    """Reply to a command: accepted or refused with a message saying why."""

    type: Literal["ack"] = "ack"
    id: CommandId | None = None
    command: str
    ok: bool
    message: str = ""
    t: float = Field(description="controller time at which the command was handled (s)")


# --- Session messages (sockets only) and replies ---------------------------------------

MAX_TOKEN_CHARS = 256
MIN_STREAM_HZ = 0.01
MAX_STREAM_HZ = 1000.0


class Auth(_Command):
    """First message on a socket that did not send the token on connect."""

    type: Literal["auth"] = "auth"
    token: str = Field(min_length=1, max_length=MAX_TOKEN_CHARS)


class LeaseAcquire(_Command):
    """Take the operator lease for this connection (409 while someone else holds it)."""

    type: Literal["lease_acquire"] = "lease_acquire"


class LeaseHeartbeat(_Command):
    """Keep the lease fresh; any accepted command from the holder also counts."""

    type: Literal["lease_heartbeat"] = "lease_heartbeat"


class LeaseRelease(_Command):
    type: Literal["lease_release"] = "lease_release"


class RecorderStart(_Command):
    """Start recording the live console into a new MCAP file (needs the lease; an
    ``error`` 409 if a recording already runs). Replied to with ``recorder``."""

    type: Literal["recorder_start"] = "recorder_start"


class RecorderStop(_Command):
    """Stop the running recording and close its file (needs the lease; 409 if none runs)."""

    type: Literal["recorder_stop"] = "recorder_stop"


class RecorderStatus(_Command):
    """Whether a recording runs, and how far it got (no lease needed)."""

    type: Literal["recorder_status"] = "recorder_status"


class Subscribe(StrictIn):
    """Change the rate or detail of a ``/ws/state`` stream."""

    type: Literal["subscribe"] = "subscribe"
    hz: Annotated[float, Field(allow_inf_nan=False, ge=MIN_STREAM_HZ, le=MAX_STREAM_HZ)] | None = (
        None
    )
    detail: bool | None = None


SESSION_TYPES = (
    "auth",
    "lease_acquire",
    "lease_heartbeat",
    "lease_release",
    "recorder_start",
    "recorder_stop",
    "recorder_status",
)
_COMMAND_UNION = get_args(Command)[0]
ControlMessage = Annotated[
    _COMMAND_UNION
    | Auth
    | LeaseAcquire
    | LeaseHeartbeat
    | LeaseRelease
    | RecorderStart
    | RecorderStop
    | RecorderStatus,
    Field(discriminator="type"),
]
CONTROL_MESSAGE = TypeAdapter(ControlMessage)
#: Every ``type`` tag accepted on the control websocket and the line socket.
COMMAND_TYPES: tuple[str, ...] = tuple(
    sorted(m.model_fields["type"].default for m in get_args(_COMMAND_UNION))
)
CONTROL_TYPES: tuple[str, ...] = COMMAND_TYPES + SESSION_TYPES


class AuthOk(Strict):
    """The socket is authenticated; ``lease_timeout_s`` is how often to heartbeat at least."""

    type: Literal["auth_ok"] = "auth_ok"
    id: CommandId | None = None
    lease_timeout_s: float


class LeaseInfo(Strict):
    """Lease state: ``lease_id`` is only ever sent to its holder."""

    type: Literal["lease"] = "lease"
    id: CommandId | None = None
    held: bool
    lease_id: str | None = None
    timeout_s: float
    expires_in: float | None = Field(default=None, description="seconds until stale")


class RecorderInfo(Strict):
    """Reply to ``recorder_*``: whether a recording runs, its file (a name listed by
    ``GET /api/recordings``), frames written and dropped, and when it started (Unix s)."""

    type: Literal["recorder"] = "recorder"
    id: CommandId | None = None
    ok: bool = True
    message: str = ""
    active: bool
    file: str | None = None
    frames: int | None = None
    dropped: int | None = None
    started: float | None = None


#: Validation errors quoted in one error message at most.
MAX_ERRORS_REPORTED = 5


def describe_errors(errors: list[dict], tag: str | None = None) -> str:
    """``loc: message; ...`` for the first few validation errors, without echoing input.

    One wording for every transport: REST (where FastAPI puts ``body`` first in ``loc``),
    the control websocket and the line socket all say the same about the same mistake.
    A leading ``body`` and the message's own ``type`` tag (``tag``, or any command tag
    when None) are left out of the location.
    """
    parts = []
    for err in errors[:MAX_ERRORS_REPORTED]:
        loc = [str(x) for x in err.get("loc", ())]
        if loc and loc[0] == "body":
            loc = loc[1:]
        if loc and (loc[0] == tag or (tag is None and loc[0] in CONTROL_TYPES)):
            loc = loc[1:]
        where = ".".join(loc) or "message"
        parts.append(f"{where}: {err.get('msg')}")
    more = len(errors) - len(parts)
    return "; ".join(parts) + (f" (and {more} more)" if more > 0 else "")


class Error(Strict):
    """A message the server could not take: ``code`` follows HTTP (400, 401, 409, 413, 422, 429)."""

    type: Literal["error"] = "error"
    id: CommandId | None = None
    code: int
    error: str = Field(description="short machine-readable name, e.g. no_lease")
    message: str
