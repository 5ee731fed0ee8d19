"""The inbox: commands waiting for the loop thread, each answered once its frame is out.

Any thread queues a (prepared) command and waits on its :class:`PendingCommand`; the
fast tick takes the whole inbox at its start, handles each command, and answers them all
after it has published the frame that shows them (read your writes). A caller that gives
up withdraws its command, unless the loop has taken it already.
"""

from __future__ import annotations

import threading
from collections import deque

from console.runtime import commands as c


class PendingCommand:
    """A queued command; ``reply`` is set, then ``done``, once it was handled."""

    __slots__ = ("cancelled", "command", "done", "reply", "t", "taken")

    def __init__(self, command: c.Command, t: float):
        self.command, self.t = command, t
        self.reply: c.Reply | None = None
        self.done = threading.Event()
        self.taken = self.cancelled = False


class Inbox:
    """Commands between the callers' threads and the loop thread."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._queue: deque[PendingCommand] = deque()
        self._handled: list[PendingCommand] = []

    def put(self, command: c.Command, t: float) -> PendingCommand:
        """Queue ``command`` given at time ``t`` (s) (any thread)."""
        pending = PendingCommand(command, t)
        with self._lock:
            self._queue.append(pending)
        return pending

    def cancel(self, pending: PendingCommand) -> bool:
        """Withdraw a command the loop has not taken yet; True if withdrawn."""
        with self._lock:
            if not pending.taken:
                pending.cancelled = True
        return pending.cancelled

    def take(self) -> list[PendingCommand]:
        """Everything queued and not withdrawn (loop thread); answer them with
        :meth:`answer_taken` once their frame is out."""
        if not self._queue:
            return []
        with self._lock:
            queue, self._queue = list(self._queue), deque()
            for p in queue:
                p.taken = True
        taken = [p for p in queue if not p.cancelled]
        self._handled.extend(taken)
        return taken

    def answer_taken(self) -> None:
        """Wake the callers of every command taken so far (their replies are set)."""
        handled, self._handled = self._handled, []
        for pending in handled:
            pending.done.set()
