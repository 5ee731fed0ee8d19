"""Wire messages (:mod:`console.protocol`) to domain commands and back.

Every edge (REST, websockets, line socket, browser view, scenario events) parses a wire
message, then :func:`to_domain` turns it into a :mod:`console.runtime.commands` value
with domain types (poses, shapes); a wire message whose content the domain refuses (a
polygon that is not convex, a wall of zero length) raises :class:`CommandError` with the
reason and never reaches the service. :func:`to_ack` turns the service's reply into the
wire acknowledgement.
"""

from __future__ import annotations

from console import protocol as w
from console.runtime import commands as c
from planner.pose import Pose
from planner.world import Circle, ConvexPolygon, Wall


class CommandError(ValueError):
    """A well-formed wire message the domain refuses; the message says why."""


def _pose(p: w.ViaPoint) -> Pose:
    return Pose(p.x, p.y, p.theta)


def _shape(cmd, oid: str):
    if isinstance(cmd, w.AddCircle):
        return Circle(oid, (cmd.x, cmd.y), cmd.radius)
    if isinstance(cmd, w.AddPolygon):
        return ConvexPolygon(oid, [(p.x, p.y) for p in cmd.vertices])
    return Wall(oid, (cmd.a.x, cmd.a.y), (cmd.b.x, cmd.b.y))


_SIMPLE = {
    w.ClearViaPoints: c.ClearViaPoints,
    w.Execute: c.Execute,
    w.Pause: c.Pause,
    w.Resume: c.Resume,
    w.Home: c.Home,
    w.EStop: c.EStop,
    w.Rearm: c.Rearm,
    w.ResetFaults: c.ResetFaults,
}


def to_domain(cmd) -> c.Command:
    """The domain command of a validated wire command (CommandError if refused)."""
    simple = _SIMPLE.get(type(cmd))
    if simple is not None:
        return simple(id=cmd.id)
    if isinstance(cmd, w.AddViaPoints):
        points = tuple(_pose(p) for p in cmd.points)
        return c.AddViaPoints(points=points, replace=cmd.replace, id=cmd.id)
    if isinstance(cmd, w.RemoveViaPoint):
        return c.RemoveViaPoint(index=cmd.index, id=cmd.id)
    if isinstance(cmd, w.MoveViaPoint):
        return c.MoveViaPoint(index=cmd.index, point=_pose(cmd.point), id=cmd.id)
    if isinstance(cmd, w.Jog):
        return c.Jog(vx=cmd.vx, vy=cmd.vy, omega=cmd.omega, id=cmd.id)
    if isinstance(cmd, w.PlannerSettings):
        return c.ChangeSettings(
            fsm=cmd.fsm, psm=cmd.psm, lsrf=cmd.lsrf, fsm_push_gain=cmd.fsm_push_gain,
            psm_push_rate=cmd.psm_push_rate, safety_distance=cmd.safety_distance,
            obstacle_map=cmd.obstacle_map, obstacle_map_decay_s=cmd.obstacle_map_decay_s,
            id=cmd.id,
        )  # fmt: skip
    if isinstance(cmd, w.AddCircle | w.AddPolygon | w.AddWall):
        try:
            shape = _shape(cmd, cmd.obstacle_id or "new")
        except ValueError as exc:
            raise CommandError(str(exc)) from None
        return c.AddObstacle(shape=shape, obstacle_id=cmd.obstacle_id, wire_kind=cmd.type,
                             id=cmd.id)  # fmt: skip
    if isinstance(cmd, w.MoveObstacle):
        return c.MoveObstacle(obstacle_id=cmd.obstacle_id, xy=(cmd.x, cmd.y), id=cmd.id)
    if isinstance(cmd, w.RemoveObstacle):
        return c.RemoveObstacle(obstacle_id=cmd.obstacle_id, id=cmd.id)
    if isinstance(cmd, w.LoadScenario):
        return c.LoadScenario(name=cmd.name, id=cmd.id)
    raise CommandError(f"no domain command for wire message {type(cmd).__name__}")


def to_ack(reply: c.Reply) -> w.Ack:
    """The wire acknowledgement of a service reply."""
    return w.Ack(id=reply.id, command=reply.command, ok=reply.ok, message=reply.message, t=reply.t)


def refused(cmd, message: str, t: float) -> w.Ack:
    """A wire acknowledgement refusing ``cmd`` before it reached the service."""
    return w.Ack(id=cmd.id, command=cmd.type, ok=False, message=message, t=t)
