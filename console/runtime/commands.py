"""Domain commands: what the controller is asked to do, in its own terms (SI units).

The edges (REST, websockets, line socket, browser view) parse wire messages
(:mod:`console.protocol`) and map them to these (:mod:`console.control.wire`); the runtime
never sees a wire model. Each command is a frozen value with a ``kind``, the wire tag it
came from (echoed in the :class:`Reply`). A command that moves the arm on its own is a
*motion* command (:data:`MOTION_KINDS`): the safety latch refuses those while e-stopped or
faulted, and only one of them, given while armed, ends the hold that follows a re-arm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from planner.pose import Pose


@dataclass(frozen=True)
class Command:
    """Base of every domain command; ``id`` is the caller's, echoed in the reply."""

    kind: ClassVar[str] = ""
    id: str | None = field(default=None, kw_only=True)

    @property
    def type(self) -> str:
        """The wire tag this command came from (what its reply names)."""
        return kind_of(self)


@dataclass(frozen=True)
class ViaTarget:
    """A queued end-effector via point and the modal shape that reaches it.

    ``solution`` (N,) are the participation factors the reachability check found (rad /
    dimensionless, θ modes first); the slow planner starts from them when its own solve,
    warm-started from the arm's shape, does not converge at this via point.
    """

    pose: Pose
    solution: np.ndarray | None = None


@dataclass(frozen=True)
class AddViaPoints(Command):
    kind: ClassVar[str] = "via_points"
    points: tuple[Pose, ...] = ()
    replace: bool = False
    targets: tuple[ViaTarget, ...] = ()  # filled in by the reachability check


@dataclass(frozen=True)
class ClearViaPoints(Command):
    kind: ClassVar[str] = "clear_via_points"


@dataclass(frozen=True)
class RemoveViaPoint(Command):
    kind: ClassVar[str] = "remove_via_point"
    index: int = 0


@dataclass(frozen=True)
class MoveViaPoint(Command):
    kind: ClassVar[str] = "move_via_point"
    index: int = 0
    point: Pose = Pose(0.0, 0.0, 0.0)
    target: ViaTarget | None = None  # filled in by the reachability check


@dataclass(frozen=True)
class Execute(Command):
    kind: ClassVar[str] = "execute"


@dataclass(frozen=True)
class Pause(Command):
    kind: ClassVar[str] = "pause"


@dataclass(frozen=True)
class Resume(Command):
    """Continue a paused trajectory; after a re-arm, release the hold even without one."""

    kind: ClassVar[str] = "resume"


@dataclass(frozen=True)
class Home(Command):
    kind: ClassVar[str] = "home"


@dataclass(frozen=True)
class Jog(Command):
    """End-effector velocity (m/s, m/s, rad/s); must be re-sent to persist."""

    kind: ClassVar[str] = "jog"
    vx: float = 0.0
    vy: float = 0.0
    omega: float = 0.0


@dataclass(frozen=True)
class EStop(Command):
    kind: ClassVar[str] = "estop"


@dataclass(frozen=True)
class Rearm(Command):
    kind: ClassVar[str] = "rearm"


@dataclass(frozen=True)
class ResetFaults(Command):
    kind: ClassVar[str] = "reset_faults"


@dataclass(frozen=True)
class ChangeSettings(Command):
    """Planner switches and gains; None keeps a value (bounds: the planner's own)."""

    kind: ClassVar[str] = "planner_settings"
    fsm: bool | None = None
    psm: bool | None = None
    lsrf: str | None = None
    fsm_push_gain: float | None = None
    psm_push_rate: float | None = None
    safety_distance: float | None = None
    obstacle_map: bool | None = None
    obstacle_map_decay_s: float | None = None


@dataclass(frozen=True)
class AddObstacle(Command):
    """Add ``shape`` (a planner.world shape, already validated); its id is
    ``obstacle_id``, or a fresh one when None."""

    kind: ClassVar[str] = "add_obstacle"
    shape: object = None
    obstacle_id: str | None = None
    wire_kind: str = "add_obstacle"  # the wire tag (add_circle, add_polygon, add_wall)


@dataclass(frozen=True)
class MoveObstacle(Command):
    """Hold obstacle ``obstacle_id`` with its reference point at ``xy`` (m)."""

    kind: ClassVar[str] = "move_obstacle"
    obstacle_id: str = ""
    xy: tuple[float, float] = (0.0, 0.0)


@dataclass(frozen=True)
class RemoveObstacle(Command):
    kind: ClassVar[str] = "remove_obstacle"
    obstacle_id: str = ""


@dataclass(frozen=True)
class LoadScenario(Command):
    kind: ClassVar[str] = "load_scenario"
    name: str = ""


#: Commands that move the arm on their own (refused while e-stopped or faulted).
MOTION_KINDS = frozenset({"execute", "resume", "home", "jog"})


def kind_of(command: Command) -> str:
    """The wire tag a reply names (``add_circle`` rather than ``add_obstacle``)."""
    return command.wire_kind if isinstance(command, AddObstacle) else command.kind


@dataclass(frozen=True)
class Reply:
    """The answer to one command: accepted, or refused with a message saying why.

    ``t`` is the controller time (s) at which it was handled; ``seq`` the command's number
    in the order applied (a snapshot with ``applied >= seq`` shows it), None if refused.
    """

    id: str | None
    command: str
    ok: bool
    message: str = ""
    t: float = 0.0
    seq: int | None = None

    @classmethod
    def refused(cls, command: Command, message: str, t: float) -> Reply:
        return cls(command.id, kind_of(command), False, message, t)

    @classmethod
    def accepted(cls, command: Command, t: float, message: str = "", seq=None) -> Reply:
        return cls(command.id, kind_of(command), True, message, t, seq)
