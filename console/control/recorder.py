"""Live recording requests shared by the REST routes, the sockets and the browser view.

:func:`recorder_action` starts, stops or reports the control process's MCAP recording
(:mod:`console.recording.live`) and returns its reply (``ok``, ``message``, ``active``,
``file``, ``frames``, ``dropped``, ``started``); a refused request raises
:class:`RecorderRefused` with the HTTP-style code the transports answer with (409: one
already runs or none does; 503: the ``recording`` extra is missing). Files are written to
:func:`recordings_dir` under names made here (``live-YYYYmmdd-HHMMSS.mcap``).
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Literal

import anyio.to_thread

from console.resources import MissingExtraError

Action = Literal["start", "stop", "status"]


class RecorderRefused(Exception):
    """A recorder request the server did not carry out: ``code`` (409, 503), a short
    ``error`` name and a ``message`` saying why."""

    def __init__(self, code: int, error: str, message: str) -> None:
        super().__init__(message)
        self.code, self.error, self.message = code, error, message


def recordings_dir() -> Path:
    """Where live recordings are written (``CONSOLE_RECORDINGS_DIR``, default
    ``./recordings``)."""
    return Path(os.environ.get("CONSOLE_RECORDINGS_DIR", "recordings")).resolve()


def live_module():
    """:mod:`console.recording.live`, or :class:`RecorderRefused` (503) without the extra."""
    try:
        from console.recording import live
    except MissingExtraError as exc:
        raise RecorderRefused(503, "unavailable", str(exc)) from None
    return live


def recorder_request(service, action: Action) -> dict:
    """Run ``action`` on ``service``'s recorder and return the reply (blocking: it waits
    for the control process); raise :class:`RecorderRefused` if refused."""
    live = live_module()
    if action == "start":
        name = time.strftime("live-%Y%m%d-%H%M%S.mcap")
        request = live.StartRecording(str(recordings_dir() / name))
    elif action == "stop":
        request = live.StopRecording()
    elif action == "status":
        request = live.RecordingStatus()
    else:
        raise ValueError(f"unknown recorder action {action!r}; expected start, stop or status")
    reply = live.control(service, request)
    if not reply.get("ok"):
        raise RecorderRefused(409, "refused", reply.get("message", "refused"))
    return reply


async def recorder_action(service, action: Action) -> dict:
    """:func:`recorder_request` off the event loop."""
    return await anyio.to_thread.run_sync(recorder_request, service, action)
