"""The control loops in their own process, behind the same ControlService interface.

On a machine with two cores the real-time loops and the server cannot share one Python
interpreter: every JSON encoding, HTTP request or snapshot built for a viewer holds the
interpreter lock and delays the 1 kHz servo and 500 Hz fast loop by milliseconds. Here the
:class:`LiveService` runs in a child process (the paper's real-time computer) and the
server talks to it over two pipes (the paper's sockets to the workstation):

* commands: the parent sends ``("submit", command)`` and waits for the child's ``Ack``;
  the child answers from a thread of its own, so a command never waits for a cycle;
* snapshots: the child builds the newest snapshot ``publish_hz`` times a second and sends
  it; a reader thread in the parent keeps only the newest (a slow parent never makes the
  child queue: the child skips a publication while the pipe is still busy).
"""

from __future__ import annotations

import multiprocessing as mp
import threading
import time
from pathlib import Path

from console.protocol import Ack, Command
from console.runtime.controller import ControllerConfig
from console.runtime.scenario import SCENARIO_DIR, scenario_names
from console.runtime.snapshot import Snapshot


def _child(config, scenario_dir, commands, snapshots, publish_hz, ready) -> None:
    from console.runtime.live import LiveService

    service = LiveService(config, scenario_dir=scenario_dir)
    service.start()
    stop = threading.Event()

    def publish() -> None:
        period = 1.0 / publish_hz
        while not stop.is_set():
            t0 = time.perf_counter()
            try:
                snapshots.send(service.snapshot())
            except (BrokenPipeError, EOFError, OSError):
                stop.set()
                return
            stop.wait(max(0.0, period - (time.perf_counter() - t0)))

    threading.Thread(target=publish, name="snapshot-publisher", daemon=True).start()
    ready.set()
    try:
        while not stop.is_set():
            try:
                kind, payload = commands.recv()
            except (EOFError, OSError):
                break
            if kind == "submit":
                commands.send(service.submit(payload))
            elif kind == "scenarios":
                commands.send(service.scenario_names())
            elif kind == "stop":
                commands.send(None)
                break
    finally:
        stop.set()
        service.stop()


class ProcessService:
    """Implements :class:`console.runtime.service.ControlService` with the loops in a child
    process. Parameters as :class:`LiveService`; ``publish_hz`` is the snapshot rate."""

    def __init__(
        self,
        config: ControllerConfig | None = None,
        *,
        scenario_dir: Path = SCENARIO_DIR,
        publish_hz: float = 30.0,
    ):
        self._ctx = mp.get_context("spawn")
        self.config = ControllerConfig.testbed() if config is None else config
        self.scenario_dir = Path(scenario_dir)
        self.publish_hz = float(publish_hz)
        self._lock = threading.Lock()
        self._proc = None
        self._latest: Snapshot | None = None
        self._got_first = threading.Event()
        self._reader: threading.Thread | None = None

    def start(self) -> None:
        with self._lock:
            if self._proc is not None and self._proc.is_alive():
                return
            self._cmd, child_cmd = self._ctx.Pipe()
            self._snap, child_snap = self._ctx.Pipe(duplex=False)
            ready = self._ctx.Event()
            self._proc = self._ctx.Process(
                target=_child, name="control-loops", daemon=True,
                args=(self.config, self.scenario_dir, child_cmd, child_snap, self.publish_hz,
                      ready),
            )  # fmt: skip
            self._proc.start()
            child_cmd.close()
            child_snap.close()
            deadline = time.monotonic() + 60.0
            while not ready.wait(0.1):
                if not self._proc.is_alive() or time.monotonic() > deadline:
                    code = self._proc.exitcode
                    self._proc = None
                    raise RuntimeError(f"the control process failed to start (exit code {code})")
            self._reader = threading.Thread(target=self._read, name="snapshot-reader", daemon=True)
            self._reader.start()
        self._got_first.wait(10.0)

    def _read(self) -> None:
        conn = self._snap
        while True:
            try:
                snap = conn.recv()
            except (EOFError, OSError):
                return
            self._latest = snap
            self._got_first.set()

    def snapshot(self) -> Snapshot:
        if self._latest is None:
            self.start()
        return self._latest  # type: ignore[return-value]

    def _ask(self, kind: str, payload=None):
        if self._proc is None or not self._proc.is_alive():
            self.start()
        with self._lock:
            self._cmd.send((kind, payload))
            return self._cmd.recv()

    def submit(self, command: Command) -> Ack:
        return self._ask("submit", command)

    def scenario_names(self) -> list[str]:
        return scenario_names(self.scenario_dir)

    def stop(self) -> None:
        with self._lock:
            proc, self._proc = self._proc, None
            if proc is None:
                return
            try:
                self._cmd.send(("stop", None))
                if self._cmd.poll(5.0):
                    self._cmd.recv()
            except (BrokenPipeError, EOFError, OSError):
                pass
            proc.join(timeout=5.0)
            if proc.is_alive():
                proc.terminate()
                proc.join(timeout=2.0)
            for conn in (self._cmd, self._snap):
                conn.close()
