"""Recording the live console: an MCAP file written off the loop thread.

:class:`LiveRecorder` subscribes to the controller's public frame hook
(:meth:`~console.runtime.controller.Controller.subscribe`); the observer, called in the
loop thread, only puts the frame (immutable references) on a bounded queue and never
waits; a writer thread of its own encodes and writes it (:class:`McapRecorder`). If the
writer falls behind by more than :data:`QUEUE_FRAMES` frames, frames are dropped and
counted rather than ever delaying a loop.

The control loops run in a child process (:mod:`console.runtime.process`); the requests
here (:class:`StartRecording`, :class:`StopRecording`, :class:`RecordingStatus`) are
picklable and are carried there by the command pipe's ``recorder`` message, where
:meth:`apply` runs them against the child's service. An in-process service
(:class:`~console.runtime.live.LiveService`) runs them directly (:func:`control`).

A live recording is not replayable (its inputs came from operators on the wall clock):
its header says ``"live": true`` and replay refuses it with a message saying so.
"""

from __future__ import annotations

import queue
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from console.headless.recorder import FORMAT, header_checksum
from console.recording.mcap_io import McapRecorder

QUEUE_FRAMES = 2500  # frames the writer may fall behind (5 s at 500 Hz) before dropping


class LiveRecorder:
    """Records every frame of ``controller`` into the MCAP file ``path``."""

    def __init__(self, controller, path: str | Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.recorder = McapRecorder(self.path)
        self.frames = 0
        self.dropped = 0
        self.started = time.time()
        header = {"type": "header", "format": FORMAT, "live": True, "scenario": "",
                  "source": "live console", "duration": None, "seed": None,
                  "via_points": []}  # fmt: skip
        header["checksum"] = header_checksum(header)
        self.recorder.write_header(header)
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._write, name="mcap-writer", daemon=True)
        self._thread.start()
        self._unsubscribe = controller.subscribe(self._on_frame)

    def _on_frame(self, frame) -> None:  # loop thread: never waits
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.dropped += 1

    def _write(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                break
            try:
                self.recorder.write_frame(frame)
                self.frames += 1
            except Exception as exc:  # a failing recording must not end the process
                print(f"recording {self.path} failed: {exc!r}", file=sys.stderr, flush=True)
                break
        self.recorder.close()

    def stop(self) -> dict:
        """Unsubscribe, write what is queued, close the file; return :meth:`status`."""
        self._unsubscribe()
        self._queue.put(None)
        self._thread.join(timeout=30.0)
        return self.status(active=False)

    def status(self, active: bool = True) -> dict:
        return {"active": active, "file": self.path.name, "frames": self.frames,
                "dropped": self.dropped, "started": self.started}  # fmt: skip


@dataclass(frozen=True)
class StartRecording:
    """Start recording into ``path`` (refused if a recording is running)."""

    path: str

    def apply(self, service, state: dict) -> dict:
        if state.get("active") is not None:
            return {"ok": False, "message": "a recording is already running",
                    **state["active"].status()}  # fmt: skip
        controller = getattr(service, "controller", None)
        if controller is None:
            return {"ok": False, "message": "this service has no controller whose frames could "
                    "be recorded", "active": False}  # fmt: skip
        try:
            state["active"] = LiveRecorder(controller, self.path)
        except OSError as exc:
            return {"ok": False, "message": f"cannot write {self.path}: {exc.strerror}"}
        return {"ok": True, "message": "recording", **state["active"].status()}


@dataclass(frozen=True)
class StopRecording:
    """Stop the running recording (refused if none runs)."""

    def apply(self, service, state: dict) -> dict:
        active = state.pop("active", None)
        if active is None:
            return {"ok": False, "message": "no recording is running", "active": False}
        return {"ok": True, "message": "recording stopped", **active.stop()}


@dataclass(frozen=True)
class RecordingStatus:
    """Whether a recording runs, and how far it got."""

    def apply(self, service, state: dict) -> dict:
        active = state.get("active")
        if active is None:
            return {"ok": True, "message": "not recording", "active": False}
        return {"ok": True, "message": "recording", **active.status()}


_LOCAL_STATE: dict = {}


def control(service, request) -> dict:
    """Run a recorder request against ``service``: in its control process when it has one
    (:meth:`~console.runtime.process.ProcessService.recorder`), here otherwise."""
    remote = getattr(service, "recorder", None)
    if remote is not None:
        return remote(request)
    return request.apply(service, _LOCAL_STATE)
