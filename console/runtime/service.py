"""What the operator server needs from the runtime: the control-service interface.

Transports (REST, websocket, line socket, the browser view) only ever talk to a
:class:`ControlService`: they read the newest :class:`Snapshot` and submit typed commands
(:mod:`console.runtime.commands`; the edges map wire messages to them, see
:mod:`console.control.wire`). The implementation is :class:`console.runtime.live.LiveService`
(the controller on the wall clock in its own thread); tests can run the same class on a
virtual clock and step it by hand.
"""

from __future__ import annotations

from typing import Protocol

from console.runtime.commands import Command, Reply
from console.runtime.snapshot import Snapshot

FRESH_WAIT_S = 0.25  # longest a read after an ack waits for the snapshot showing it (s)
FRESH_POLL_S = 5e-4  # how often it looks (s)


class ControlService(Protocol):
    """The controller seen from the server. Every method is thread-safe; only
    :meth:`submit` waits, for at most a few cycles."""

    def snapshot(self) -> Snapshot:
        """The newest snapshot (one per fast cycle); never blocks on the loops."""
        ...

    def submit(self, command: Command) -> Reply:
        """Hand a validated command to the controller; the Ack says accepted or why not.

        Domain checks happen here (e.g. an unreachable via point is refused with ``ok``
        False and a message naming it) so nothing invalid reaches the loops. Commands are
        applied at the start of the next fast cycle, in submission order; while the loops
        run, an accepted command's Ack is returned once the loop has applied it, and
        :meth:`fresh_snapshot` read after the Ack shows it.
        """
        ...

    def fresh_snapshot(self, timeout_s: float = FRESH_WAIT_S) -> Snapshot:
        """The newest snapshot once it shows every command acked so far (read your writes;
        waits at most ``timeout_s``). A service may also expose ``acked``, the number of
        the last command acked, so an async caller can poll :meth:`snapshot` instead."""
        ...

    def health(self) -> dict:
        """``status`` (ok / unhealthy), ``reasons`` when unhealthy (a loop dead, stalled, or
        latched in a fault that needs a restart), and the newest frame's cycle, time,
        safety state and faults."""
        ...

    def scenario_names(self) -> list[str]:
        """Scenarios that ``load_scenario`` accepts."""
        ...

    def start(self) -> None:
        """Start the loops (idempotent)."""
        ...

    def stop(self) -> None:
        """Stop the loops and close the recorder (idempotent)."""
        ...
