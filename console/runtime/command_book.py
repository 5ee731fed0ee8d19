"""The command book: what operators have set up — via points, obstacles, planner settings.

Plain state, changed only by the command handlers (:mod:`console.runtime.handlers`) and,
for ``via_index``, by the task planner, all in the loop thread.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from console.runtime.commands import ViaTarget
from planner.fsm import FSMConfig
from planner.world import World

#: Via points the queue holds at most.
MAX_QUEUED_VIA_POINTS = 4096


@dataclass
class CommandBook:
    """Via points (``via``, with ``via_index`` the next to reach), the emulated world and
    the FSM settings in force (the PSM's live in the shape commander)."""

    world: World
    fsm_config: FSMConfig
    fsm_enabled: bool = True
    psm_enabled: bool = True
    via: list[ViaTarget] = field(default_factory=list)
    via_index: int = 0
