"""One handler per command type: its check and its apply, together, in the loop thread.

A handler returns '' when it applied the command, or the reason it refused it (then it
changed nothing). Motion commands (execute, resume, home, jog) ask the safety latch
first: refused while e-stopped or faulted; accepted while held after a re-arm, they end
the hold. Nothing here raises for a command the edge accepted: a value the planner's own
validation rejects becomes a refusal naming it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import numpy as np

from console.runtime import commands as c
from console.runtime.command_book import MAX_QUEUED_VIA_POINTS
from console.runtime.world_edits import fresh_id, move_obstacle_to
from planner.obstacle_map import OBSTACLE_MAP_BOUNDS
from planner.world import MovingObstacle, Static


class CommandHandlers:
    """The handlers of one controller.

    Parameters
    ----------
    book : CommandBook
    latch : SafetyLatch
    task : TaskPlanner
    shape : ShapeCommander
    on_reset : callable
        Called when faults are reset (the controller clears its fault sources).
    memory : ObstacleMemory, optional
        The obstacle map the settings switch and tune (none: those settings are refused).
    """

    def __init__(self, book, latch, task, shape, on_reset: Callable[[], None], memory=None):
        self.book, self.latch, self.task, self.shape = book, latch, task, shape
        self.memory = memory
        self._on_reset = on_reset
        self._table: dict[type, str] = {
            c.AddViaPoints: "via_points",
            c.ClearViaPoints: "clear_via_points",
            c.RemoveViaPoint: "remove_via_point",
            c.MoveViaPoint: "move_via_point",
            c.Execute: "execute",
            c.Pause: "pause",
            c.Resume: "resume",
            c.Home: "home",
            c.Jog: "jog",
            c.EStop: "estop",
            c.Rearm: "rearm",
            c.ResetFaults: "reset_faults",
            c.ChangeSettings: "settings",
            c.AddObstacle: "add_obstacle",
            c.MoveObstacle: "move_obstacle",
            c.RemoveObstacle: "remove_obstacle",
        }

    def handle(self, command: c.Command, t: float) -> str:
        """Check and apply ``command`` given at time ``t`` (s): '' or why it was refused."""
        name = self._table.get(type(command))
        if name is None:
            return f"the controller does not handle {command.kind!r} commands"
        return getattr(self, name)(command, t)

    # -- via points -----------------------------------------------------------------------
    def via_points(self, cmd: c.AddViaPoints, t: float) -> str:
        if len(cmd.targets) != len(cmd.points):
            return "via points were not checked for reachability"
        book = self.book
        kept = 0 if cmd.replace else len(book.via)
        if kept + len(cmd.targets) > MAX_QUEUED_VIA_POINTS:
            return (f"the queue holds at most {MAX_QUEUED_VIA_POINTS} via points "
                    f"({kept} queued, {len(cmd.targets)} more sent)")  # fmt: skip
        if cmd.replace:
            book.via, book.via_index = [], 0
        book.via.extend(cmd.targets)
        return ""

    def clear_via_points(self, cmd, t: float) -> str:
        self.book.via, self.book.via_index = [], 0
        self.task.via_cleared()
        return ""

    def _no_via(self, index: int) -> str:
        n = len(self.book.via)
        return "" if index < n else f"no via point {index}: {n} queued"

    def remove_via_point(self, cmd: c.RemoveViaPoint, t: float) -> str:
        if why := self._no_via(cmd.index):
            return why
        book = self.book
        del book.via[cmd.index]
        if cmd.index < book.via_index:
            book.via_index -= 1
        return ""

    def move_via_point(self, cmd: c.MoveViaPoint, t: float) -> str:
        if why := self._no_via(cmd.index):
            return why
        if cmd.target is None:
            return "the via point was not checked for reachability"
        self.book.via[cmd.index] = cmd.target
        return ""

    # -- motion -------------------------------------------------------------------------
    def _motion(self) -> str:
        """'' when a motion command may run (and then a re-armed arm is released)."""
        why = self.latch.refuse_motion()
        if not why:
            self.latch.release()
        return why

    def execute(self, cmd, t: float) -> str:
        if not self.book.via:
            return "nothing to execute: queue via points first"
        if why := self._motion():
            return why
        self.task.execute()
        return ""

    def pause(self, cmd, t: float) -> str:
        self.task.pause()
        return ""

    def resume(self, cmd, t: float) -> str:
        if why := self._motion():
            return why
        self.task.resume()
        return ""

    def home(self, cmd, t: float) -> str:
        if why := self._motion():
            return why
        self.task.home()
        return ""

    def jog(self, cmd: c.Jog, t: float) -> str:
        if why := self._motion():
            return why
        self.task.jog(np.array([cmd.vx, cmd.vy, cmd.omega]), t)
        return ""

    # -- safety -------------------------------------------------------------------------
    def estop(self, cmd, t: float) -> str:
        self.latch.trip_estop()
        return ""

    def rearm(self, cmd, t: float) -> str:
        return self.latch.rearm()

    def reset_faults(self, cmd, t: float) -> str:
        self.latch.reset_faults()
        self._on_reset()
        return ""

    # -- settings and world -------------------------------------------------------------
    def settings(self, cmd: c.ChangeSettings, t: float) -> str:
        book, shape = self.book, self.shape
        fsm_config, ir_push = book.fsm_config, shape.ir_push
        # The configs are rebuilt by their own constructors, which check every field
        # against planner.fsm.FSM_BOUNDS / planner.psm.IR_PUSH_BOUNDS; the wire schema's
        # ranges are those bounds (console.protocol.SETTING_BOUNDS), so a parsed command
        # passes; anything else is refused here, naming the bound, and changes nothing.
        # psm_push_rate = 0 is the planner's "no growth" (a detection holds its push).
        fsm_changes = {"push_gain": cmd.fsm_push_gain, "safe_distance": cmd.safety_distance}
        fsm_changes = {k: v for k, v in fsm_changes.items() if v is not None}
        try:
            if fsm_changes:
                fsm_config = replace(fsm_config, **fsm_changes)
            if cmd.psm_push_rate is not None:
                ir_push = replace(ir_push, growth_rate=cmd.psm_push_rate)
        except ValueError as exc:
            return f"planner settings refused: {exc}"
        if cmd.lsrf is not None and cmd.lsrf not in ("triangle", "cosine"):
            return f"unknown response function {cmd.lsrf!r}; expected 'triangle' or 'cosine'"
        why = self._check_map_settings(cmd)
        if why:
            return why
        decay = cmd.obstacle_map_decay_s
        if cmd.fsm is not None:
            book.fsm_enabled = cmd.fsm
        if cmd.psm is not None:
            book.psm_enabled = cmd.psm
        if cmd.lsrf is not None:
            shape.set_lsrf(cmd.lsrf)
        book.fsm_config, shape.ir_push = fsm_config, ir_push
        if cmd.obstacle_map is not None or decay is not None:
            self.memory.configure(cmd.obstacle_map, decay)
        return ""

    def _check_map_settings(self, cmd: c.ChangeSettings) -> str:
        """'' or why the obstacle map settings of ``cmd`` are refused (the map's bounds)."""
        if cmd.obstacle_map is None and cmd.obstacle_map_decay_s is None:
            return ""
        if self.memory is None:
            return "planner settings refused: this controller has no obstacle map"
        if cmd.obstacle_map is not None and not isinstance(cmd.obstacle_map, bool):
            return (
                f"planner settings refused: `obstacle_map` must be a bool, got {cmd.obstacle_map!r}"
            )
        decay = cmd.obstacle_map_decay_s
        bounds = OBSTACLE_MAP_BOUNDS["decay_s"]
        if decay is not None and not bounds.contains(decay):
            return (
                f"planner settings refused: Expected `obstacle_map_decay_s` to be "
                f"{bounds.describe()}, got {decay!r}"
            )
        return ""

    def add_obstacle(self, cmd: c.AddObstacle, t: float) -> str:
        world = self.book.world
        if cmd.obstacle_id is not None and cmd.obstacle_id in world.ids:
            return f"obstacle {cmd.obstacle_id!r} exists already"
        oid = cmd.obstacle_id or fresh_id(world.ids)
        shape = cmd.shape if cmd.shape.id == oid else replace(cmd.shape, id=oid)
        self.book.world = world.with_obstacle(MovingObstacle(shape, Static()))
        return ""

    def _unknown_obstacle(self, oid: str) -> str:
        ids = self.book.world.ids
        return "" if oid in ids else f"no obstacle {oid!r}; known: {list(ids)}"

    def move_obstacle(self, cmd: c.MoveObstacle, t: float) -> str:
        if why := self._unknown_obstacle(cmd.obstacle_id):
            return why
        self.book.world = move_obstacle_to(self.book.world, cmd.obstacle_id, cmd.xy)
        return ""

    def remove_obstacle(self, cmd: c.RemoveObstacle, t: float) -> str:
        if why := self._unknown_obstacle(cmd.obstacle_id):
            return why
        self.book.world = self.book.world.without(cmd.obstacle_id)
        return ""
