"""Live Foxglove: the recording's scene, transforms and metrics served over Foxglove's
websocket protocol (``foxglove-sdk``), read-only.

:class:`FoxgloveBridge` subscribes to the controller's public frame hook, as the live
recorder does (:mod:`console.recording.live`): the observer, in the loop thread, only
looks at the frame's time and, ``hz`` times a controller second, puts the frame on a
queue of its own, never waiting (a frame is skipped while :data:`QUEUE_FRAMES` wait to be
encoded). A thread of its own builds the same messages as an MCAP recording's ``/scene``
(``foxglove.SceneUpdate``), ``/tf`` (``foxglove.FrameTransforms``) and
``/snakebed/metrics`` (JSON) channels (:mod:`console.recording.scene`) and logs them to a
``foxglove`` server bound to ``host:port``. The server advertises no capability (no client
publishing, services or parameters): a viewer can watch, never command.

Open it in Foxglove with "Open connection" → Foxglove WebSocket → ``ws://HOST:PORT`` and
the layout ``GET /api/recordings/foxglove-layout.json``. The control loops run in a
process of their own (:mod:`console.runtime.process`); :class:`StartFoxglove` is carried
there like a recorder request, and the bridge stops with that process.
"""

from __future__ import annotations

import json
import queue
import sys
import threading
import time
from dataclasses import dataclass

from console.recording.mcap_io import JSON_SCHEMAS, METRICS, SCENE, SCENE_HZ, TF, _descriptor_set
from console.recording.scene import SceneBuilder, metrics_record

QUEUE_FRAMES = 8  # scenes waiting to be encoded before one is skipped


def _require_sdk():
    try:
        import foxglove
    except ModuleNotFoundError:  # pragma: no cover - depends on the install
        from console.resources import MissingExtraError

        raise MissingExtraError("recording", "live Foxglove needs foxglove-sdk") from None
    return foxglove


class FoxgloveBridge:
    """Serves ``controller``'s frames live at ``ws://host:port`` (port 0: a free one;
    the bound one is :attr:`port`), ``hz`` scenes a controller second."""

    def __init__(self, controller, host: str, port: int, *, hz: float = SCENE_HZ) -> None:
        if not hz > 0:
            raise ValueError(f"Expected hz > 0 (scenes per second), got {hz!r}")
        foxglove = _require_sdk()
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        self.context = foxglove.Context()
        self.server = foxglove.start_server(
            name="snakebed", host=host, port=int(port), context=self.context, capabilities=[]
        )
        self.host, self.port = host, self.server.port
        self.channels = {}
        for topic, msg in ((SCENE, SceneUpdate), (TF, FrameTransforms)):
            desc = msg.DESCRIPTOR
            schema = foxglove.Schema(name=desc.full_name, encoding="protobuf",
                                     data=_descriptor_set(desc))  # fmt: skip
            self.channels[topic] = foxglove.Channel(topic, schema=schema,
                                                    message_encoding="protobuf",
                                                    context=self.context)  # fmt: skip
        name, schema = JSON_SCHEMAS[METRICS]
        self.channels[METRICS] = foxglove.Channel(
            METRICS,
            schema=foxglove.Schema(name=name, encoding="jsonschema",
                                   data=json.dumps(schema).encode()),
            message_encoding="json",
            context=self.context,
        )  # fmt: skip
        self.period = 1.0 / float(hz)
        self.frames = 0
        self.skipped = 0
        self._next = 0.0
        self._builder = SceneBuilder()
        self._last: tuple[float, int] | None = None
        self._queue: queue.Queue = queue.Queue(maxsize=QUEUE_FRAMES)
        self._thread = threading.Thread(target=self._work, name="foxglove-bridge", daemon=True)
        self._thread.start()
        self._unsubscribe = controller.subscribe(self._on_frame)

    def _on_frame(self, frame) -> None:  # loop thread: never waits
        if frame.t < self._next - 1e-9 and frame.t >= self._next - 2 * self.period:
            return
        self._next = frame.t + self.period  # (also after a reset of controller time)
        try:
            self._queue.put_nowait(frame)
        except queue.Full:
            self.skipped += 1

    def _work(self) -> None:
        while True:
            frame = self._queue.get()
            if frame is None:
                return
            try:
                now = time.time_ns()
                self.channels[SCENE].log(self._builder.scene_bytes(frame), log_time=now)
                tf = self._builder.transforms(frame).SerializeToString()
                self.channels[TF].log(tf, log_time=now)
                metrics = json.dumps(metrics_record(frame, self._last), allow_nan=False)
                self.channels[METRICS].log(metrics.encode(), log_time=now)
                self._last = (frame.t, frame.cycle)
                self.frames += 1
            except Exception as exc:  # a failing viewer feed must not end the process
                print(f"foxglove bridge: {exc!r}", file=sys.stderr, flush=True)

    def status(self, active: bool = True) -> dict:
        return {"active": active, "host": self.host, "port": self.port,
                "frames": self.frames, "skipped": self.skipped}  # fmt: skip

    def stop(self) -> dict:
        """Unsubscribe, end the thread, stop the server; return :meth:`status`."""
        self._unsubscribe()
        self._queue.put(None)
        self._thread.join(timeout=10.0)
        self.server.stop()
        return self.status(active=False)


@dataclass(frozen=True)
class StartFoxglove:
    """Start the live Foxglove server at ``host:port`` (refused if one runs)."""

    host: str
    port: int
    hz: float = SCENE_HZ

    def apply(self, service, state: dict) -> dict:
        if state.get("foxglove") is not None:
            return {"ok": False, "message": "the Foxglove server already runs",
                    **state["foxglove"].status()}  # fmt: skip
        try:
            bridge = FoxgloveBridge(service.controller, self.host, self.port, hz=self.hz)
        except Exception as exc:  # the port is taken, the address is not ours, ...
            return {"ok": False, "message": f"cannot serve Foxglove on {self.host}:{self.port}: "
                    f"{exc}"}  # fmt: skip
        state["foxglove"] = bridge
        return {"ok": True, "message": "serving Foxglove", **bridge.status()}


@dataclass(frozen=True)
class StopFoxglove:
    """Stop the live Foxglove server (refused if none runs)."""

    def apply(self, service, state: dict) -> dict:
        bridge = state.pop("foxglove", None)
        if bridge is None:
            return {"ok": False, "message": "no Foxglove server runs", "active": False}
        return {"ok": True, "message": "Foxglove server stopped", **bridge.stop()}
