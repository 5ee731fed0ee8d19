"""The control loops in their own process, behind the same ControlService interface.

On a machine with two cores the real-time loops and the server cannot share one Python
interpreter: every JSON encoding, HTTP request or snapshot built for a viewer holds the
interpreter lock and delays the 1 kHz servo and 500 Hz fast loop by milliseconds. Here the
:class:`LiveService` runs in a child process (the paper's real-time computer) and the
server talks to it over a pipe and shared memory (the paper's sockets to the
workstation):

* commands: the parent sends ``("submit", command)`` and waits for the child's ``Reply``;
  the child answers from a thread of its own once the loop has handled the command, and
  publishes a snapshot showing it right after; the parent's
  :meth:`ProcessService.fresh_snapshot` waits for that one (read your writes);
* e-stop: its own lane, two counters in shared memory (:class:`EStopLane`) that the
  parent increments and the child's servo and fast ticks read first; it never waits
  behind the command pipe or a command being checked;
* snapshots: ``publish_hz`` times a second the loop thread asks (from a gap between
  cycles) a publisher thread to build the newest snapshot and write it, pickled, into a
  shared-memory latest-value slot (:class:`LatestSlot`) while the loop sleeps; after a
  command, the command thread does the same at once. The parent unpickles the newest one
  when asked. Reading never waits for the child, however slow the parent is.

The loop thread asks the OS for real-time scheduling and collects garbage only between
cycles (:class:`RealtimeSettings`); what it obtained is printed once to stderr.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import pickle
import sys
import threading
import time

from console.runtime import commands as c
from console.runtime.controller import ControllerConfig
from console.runtime.live import RESTART_FAULTS, STALL_S, _health
from console.runtime.realtime import RealtimeSettings
from console.runtime.safety import EStopLane
from console.runtime.service import FRESH_POLL_S, FRESH_WAIT_S
from console.runtime.slot import LatestSlot
from console.runtime.snapshot import Snapshot

DEFAULT_REALTIME = RealtimeSettings()


PUBLISH_FALLBACK_S = 0.25  # the publisher's own period when the loop does not kick it (s)


class _Publisher:
    """Writes the child's newest snapshot into the slot, and remembers which command it
    covered last, so the command thread can skip a publication that one already made.

    Building and pickling a snapshot takes about a millisecond, more than any gap between
    the 1 kHz servo cycles, so the loop thread only *asks* for a publication
    (:meth:`kick`, from an idle gap, every ``1/publish_hz`` s); the publisher thread then
    does the work while the loop sleeps. The command thread publishes itself right after
    it acks a command (:meth:`publish_covering`). One lock keeps the slot to one writer.
    """

    def __init__(self, service, slot: LatestSlot) -> None:
        self.service, self.slot = service, slot
        self.covered: tuple[object, int] = (None, -1)  # (controller, applied) last written
        self._lock = threading.Lock()
        self._kicked = threading.Event()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="snapshot-publisher", daemon=True)

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop = True
        self._kicked.set()
        self._thread.join(timeout=5.0)

    def kick(self) -> None:
        """Ask the publisher thread for a publication (cheap; never waits)."""
        self._kicked.set()

    def _run(self) -> None:
        while True:
            # Kicked by the loop; without kicks (the loop has stopped) it still publishes
            # every PUBLISH_FALLBACK_S, so a latched fault reaches the server.
            self._kicked.wait(PUBLISH_FALLBACK_S)
            self._kicked.clear()
            if self._stop:
                return
            try:
                self.publish()
            except Exception as exc:  # a failed publication must not end publishing
                print(f"snapshot publication failed: {exc!r}", file=sys.stderr, flush=True)

    def publish(self) -> None:
        with self._lock:
            controller = self.service.controller
            snap = controller.snapshot()
            self.slot.write(pickle.dumps(snap, protocol=pickle.HIGHEST_PROTOCOL))
            self.covered = (controller, snap.applied)

    def publish_covering(self, seq: int | None) -> None:
        """Publish from the calling thread (the command thread, right after an ack) unless
        a publication already shows command ``seq`` (None: publish regardless, e.g. after
        a scenario load)."""
        controller = self.service.controller
        with self._lock:
            covered = self.covered
            if seq is not None and covered[0] is controller and covered[1] >= seq:
                return
        self.publish()


#: How often the control process checks that the server is still its parent (s).
PARENT_WATCH_S = 0.1


def _watch_parent(parent: int) -> None:
    """End this process at once when the server that started it is gone (killed, even
    during start-up, before the command pipe is read): a control process never outlives
    its server. Its servo process, if any, notices its own parent go the same way."""
    while os.getppid() == parent:
        time.sleep(PARENT_WATCH_S)
    os._exit(3)


def _child(config, scenarios, commands, slot_path, publish_hz, realtime, servo, slow_thread,
           estop_buffer, parent) -> None:  # fmt: skip
    threading.Thread(target=_watch_parent, args=(parent,), name="parent-watch",
                     daemon=True).start()  # fmt: skip
    from console.runtime.live import LiveService

    service = LiveService(config, scenarios=scenarios, realtime=realtime,
                          servo_process=servo, slow_thread=slow_thread,
                          estop_buffer=estop_buffer)  # fmt: skip
    publisher = _Publisher(service, LatestSlot(slot_path))
    service.estop_hook = publisher.kick  # the snapshot showing an e-stop goes out at once
    publisher.publish()
    publisher.start()
    service.idle_jobs.append((publisher.kick, 1.0 / publish_hz))
    service.start()
    deadline = time.monotonic() + 2.0
    while realtime is not None and not service.realtime_status and time.monotonic() < deadline:
        time.sleep(0.01)
    if service.realtime_status:
        print(f"control loops: {service.realtime_status}", file=sys.stderr, flush=True)
    commands.send(("ready", None))  # a pipe message, not a named semaphore in /dev/shm
    recorders: dict = {}  # the running recording, if any (``recorder`` requests)
    try:
        while True:
            try:
                kind, payload = commands.recv()
            except (EOFError, OSError):
                break
            if kind == "submit":
                reply = service.submit(payload)
                commands.send(reply)
                if reply.ok and isinstance(payload, c.LoadScenario):
                    publisher.publish_covering(None)
                elif reply.seq is not None:
                    publisher.publish_covering(reply.seq)
            elif kind == "scenarios":
                commands.send(service.scenario_names())
            elif kind == "status":
                commands.send(service.realtime_status)
            elif kind == "stop":
                commands.send(None)
                break
            elif kind == "recorder":  # a recorder request (it runs off the loop thread)
                commands.send(_recorder_reply(payload, service, recorders))
    finally:
        if recorders:  # close a running recording's file, stop a live Foxglove server
            _recorder_reply(_Stop(), service, recorders)
        service.stop()
        publisher.stop()
        publisher.slot.close()


class _Stop:
    """Ends a running recording and a live Foxglove server when the child stops (a request
    like the parent's)."""

    def apply(self, service, state: dict) -> dict:
        for key in ("active", "foxglove"):
            running = state.pop(key, None)
            if running is not None:
                running.stop()
        return {}


def _recorder_reply(request, service, state: dict) -> dict:
    """Run a recorder request (an object with ``apply(service, state) -> dict``, e.g.
    console.recording.live's, unpickled here) and answer with its reply dict."""
    try:
        return request.apply(service, state)
    except Exception as exc:  # a failed recording request must not end the control loops
        return {"ok": False, "message": f"recorder request failed: {exc!r}"}


class ProcessService:
    """Implements :class:`console.runtime.service.ControlService` with the loops in a child
    process. Parameters as :class:`LiveService`; ``publish_hz`` is the snapshot rate,
    ``realtime`` the OS settings of the child's loop thread (default: ask for
    ``SCHED_FIFO``, spin before due times, collect garbage between cycles) and
    ``servo_process`` runs the actuator servo in a process of its own beside it
    (:mod:`console.runtime.servo_process`; see ``ConsoleSettings.servo_process`` for the
    trade-off) and ``slow_thread`` plans the slow loop on a thread of its own."""

    def __init__(
        self,
        config: ControllerConfig | None = None,
        *,
        scenarios=None,
        publish_hz: float = 30.0,
        realtime: RealtimeSettings | None = DEFAULT_REALTIME,
        servo_process: bool = False,
        slow_thread: bool = True,
    ):
        self._ctx = mp.get_context("spawn")
        self.slow_thread = bool(slow_thread)
        self.config = ControllerConfig.testbed() if config is None else config
        self.scenarios = scenarios
        self.publish_hz = float(publish_hz)
        self.realtime = realtime
        self.servo_process = bool(servo_process)
        self._lock = threading.Lock()
        self._read_lock = threading.Lock()
        self._proc = None
        self._slot: LatestSlot | None = None
        self._seq = 0
        self._latest: Snapshot | None = None
        self._acked = 0
        self._estop_buffer = self._ctx.RawArray("q", 2)
        self.lane = EStopLane(self._estop_buffer)  # the e-stop's own lane into the child
        self._estops_acked = 0
        self._seen = (-1, 0.0)  # (fast cycle, monotonic time first seen): stalls

    def start(self) -> None:
        with self._lock:
            if self._proc is not None and self._proc.is_alive():
                return
            self._cmd, child_cmd = self._ctx.Pipe()
            self._slot = LatestSlot.create()
            self._seq = 0
            self._proc = self._ctx.Process(
                target=_child, name="control-loops", daemon=True,
                args=(self.config, self.scenarios, child_cmd, str(self._slot.path),
                      self.publish_hz, self.realtime, self.servo_process, self.slow_thread,
                      self._estop_buffer, os.getpid()),
            )  # fmt: skip
            self._proc.start()
            child_cmd.close()
            deadline = time.monotonic() + 60.0
            while not self._ready(0.1):
                if not self._proc.is_alive() or time.monotonic() > deadline:
                    code = self._proc.exitcode
                    self._proc = None
                    self._slot.close(unlink=True)
                    raise RuntimeError(f"the control process failed to start (exit code {code})")
            self._slot.unlink()  # the child has it open (it signals ready after)
        deadline = time.monotonic() + 10.0
        while self._read() is None and time.monotonic() < deadline:
            time.sleep(0.005)

    def _ready(self, timeout_s: float) -> bool:
        """Whether the child said it is ready within ``timeout_s`` (s)."""
        try:
            if not self._cmd.poll(timeout_s):
                return False
            return self._cmd.recv() == ("ready", None)
        except (EOFError, OSError):
            return False

    def _read(self) -> Snapshot | None:
        """The newest published snapshot (unpickled once per publication)."""
        with self._read_lock:
            slot = self._slot
            if slot is not None:
                seq, data = slot.read(self._seq)
                if data is not None:
                    self._latest, self._seq = pickle.loads(data), seq
            return self._latest

    def snapshot(self) -> Snapshot:
        if self._latest is None:
            self.start()
        return self._read()  # type: ignore[return-value]

    @property
    def acked(self) -> int:
        """The highest command number acked as applied: a snapshot with ``applied`` below
        it is older than a command some client was told is done (see
        :meth:`fresh_snapshot`)."""
        return self._acked

    def fresh_snapshot(self, timeout_s: float = FRESH_WAIT_S) -> Snapshot:
        """The newest snapshot, waiting (at most ``timeout_s``) until it shows every
        command acked so far: read your writes. The child publishes right after each ack,
        so the wait is a publication (about a millisecond) at most."""
        snap = self.snapshot()
        deadline = time.monotonic() + timeout_s
        while (snap.applied < self._acked or snap.estops < self._estops_acked) and (
            time.monotonic() < deadline
        ):
            time.sleep(FRESH_POLL_S)
            snap = self.snapshot()
        return snap

    def _ask(self, kind: str, payload=None):
        if self._proc is None or not self._proc.is_alive():
            self.start()
        with self._lock:
            self._cmd.send((kind, payload))
            return self._cmd.recv()

    def submit(self, command: c.Command) -> c.Reply:
        """As :meth:`LiveService.submit`: the reply comes once the child's loop handled the
        command; the snapshot showing it is published right after (:meth:`fresh_snapshot`
        waits for it, :meth:`snapshot` never waits). An e-stop goes through the shared
        lane, never through the command pipe."""
        if isinstance(command, c.EStop):
            return self._estop(command)
        reply = self._ask("submit", command)
        if isinstance(command, c.LoadScenario) and reply.ok:
            self._acked = 0  # a new controller counts from 0; its snapshot is out already
        elif reply.seq is not None:
            self._acked = max(self._acked, reply.seq)
        return reply

    def _estop(self, command: c.EStop) -> c.Reply:
        t = self._latest.t if self._latest is not None else 0.0
        if self._proc is None or not self._proc.is_alive():
            self.start()
        seq = self.lane.request()
        if self.lane.wait_applied(seq, 0.5):
            self._estops_acked = max(self._estops_acked, seq)
            return c.Reply.accepted(command, t, "e-stop latched: the arm holds; re-arm to move")
        why = ("e-stop requested but not confirmed by the control process within 0.5 s; "
               "it latches as soon as its loops run")  # fmt: skip
        return c.Reply.refused(command, why, t)

    def health(self) -> dict:
        """As :meth:`LiveService.health`, seen from the parent: the child process alive,
        its published fast-cycle count advancing, no fault that needs a restart."""
        proc = self._proc
        reasons = []
        if proc is None or not proc.is_alive():
            code = None if proc is None else proc.exitcode
            reasons.append(f"the control process is not running (exit code {code})")
        snap = self._read()
        if snap is None:
            return _health(reasons or ["no snapshot published yet"], -1, 0.0, "unknown", ())
        now = time.monotonic()
        cycle, since = self._seen
        if snap.cycle != cycle:
            self._seen = (snap.cycle, now)
        elif now - since > STALL_S and not reasons:
            reasons.append(f"the control loops are stalled: fast cycle {cycle} has not "
                           f"advanced for {now - since:.1f} s")  # fmt: skip
        reasons += [f.message for f in snap.faults if f.name in RESTART_FAULTS]
        return _health(reasons, snap.cycle, snap.t, snap.safety, snap.faults)

    def scenario_names(self) -> list[str]:
        return [] if self.scenarios is None else self.scenarios.names()

    def recorder(self, request) -> dict:
        """Run a recorder request in the control process, where the frames are
        (console.recording.live: start, stop, status); returns its reply dict."""
        return self._ask("recorder", request)

    def realtime_status(self) -> str:
        """What the child's loop thread obtained from the OS (priority, pinning, spin)."""
        return self._ask("status")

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
            self._cmd.close()
        with self._read_lock:
            if self._slot is not None:
                self._slot.close(unlink=True)
                self._slot = None
