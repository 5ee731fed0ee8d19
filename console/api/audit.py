"""The audit trail: every operator action and safety event as one JSON line.

Records go through the standard :mod:`logging` module (logger ``snakebed.audit``) to a
rotating file, ``audit.jsonl`` under the state directory (``CONSOLE_STATE_DIR``), and to
stderr from a chosen level (``CONSOLE_AUDIT_STDERR_LEVEL``). Each record is one object:
``ts`` (Unix time, s), ``level``, ``event`` (``command``, ``estop``, ``rearm``,
``refused``, ``lease``, ``fault``, ``viewer_dropped``) and the event's fields
(``transport``, ``client``, ``lease``, ``command``, ``id``, ``ok``, ``reason``, ...).
Transports are ``rest``, ``ws``, ``line`` and ``view`` (the browser console: client
``browser <id> <address>``; its Take and Release control are ``lease`` records with
``command`` ``lease_acquire`` / ``lease_release``).

A writer thread of its own does the writing and flushes after every record, so neither
the control loops (another process) nor an event loop ever waits for the disk. A
command's record is durable before its reply leaves: the thread that waited for the
service's ack (the control lane, or a worker thread for REST) also waits until the
writer has flushed the record (:meth:`Audit.log` with ``durable=True``), so a kill right
after an ack never loses that command. The newest records are kept in memory for
``GET /api/audit``.
"""

from __future__ import annotations

import contextvars
import json
import logging
import logging.handlers
import os
import queue
import sys
import threading
import time
from collections import deque
from pathlib import Path

LOGGER = "snakebed.audit"
FILE_NAME = "audit.jsonl"
#: Records kept in memory for ``GET /api/audit``.
RECENT = 2000
#: Longest a command's reply waits for its record to be flushed (s).
DURABLE_WAIT_S = 2.0
LEVELS = {"debug": logging.DEBUG, "info": logging.INFO, "warning": logging.WARNING,
          "error": logging.ERROR}  # fmt: skip

#: The REST client of the request being handled (set by :class:`AuditContext`).
rest_client: contextvars.ContextVar[tuple[str, str | None]] = contextvars.ContextVar(
    "rest_client", default=("?", None)
)


def default_state_dir() -> Path:
    """``$XDG_STATE_HOME/snakebed``, else ``~/.local/state/snakebed``."""
    base = os.environ.get("XDG_STATE_HOME") or os.path.join(Path.home(), ".local", "state")
    return Path(base) / "snakebed"


class JsonLines(logging.Formatter):
    """A record as one JSON object: ``ts``, ``level``, ``event`` and its fields."""

    def format(self, record: logging.LogRecord) -> str:
        return json.dumps(getattr(record, "audit", {"event": record.getMessage()}),
                          separators=(",", ":"), default=str)  # fmt: skip


class Audit:
    """The audit logger of one app.

    Parameters
    ----------
    state_dir : path or None
        Directory of ``audit.jsonl`` (created); None writes no file.
    stderr_level : str
        ``debug``, ``info``, ``warning``, ``error`` or ``off``: records from this level on
        also go to stderr.
    max_bytes, backups : int
        Rotation: the file is rolled over at ``max_bytes``, ``backups`` old files kept.
    """

    def __init__(self, state_dir, *, stderr_level: str = "warning",
                 max_bytes: int = 10 * 2**20, backups: int = 5) -> None:  # fmt: skip
        self.logger = logging.getLogger(f"{LOGGER}.{id(self)}")
        self.logger.setLevel(logging.DEBUG)
        self.logger.propagate = False
        self.path: Path | None = None
        fmt = JsonLines()
        if state_dir is not None:
            directory = Path(state_dir)
            directory.mkdir(parents=True, exist_ok=True)
            self.path = directory / FILE_NAME
            file = logging.handlers.RotatingFileHandler(
                self.path, maxBytes=max_bytes, backupCount=backups, encoding="utf-8"
            )  # StreamHandler.emit flushes after every record
            file.setFormatter(fmt)
            self.logger.addHandler(file)
        if stderr_level != "off":
            err = logging.StreamHandler(sys.stderr)
            err.setLevel(LEVELS[stderr_level])
            err.setFormatter(fmt)
            self.logger.addHandler(err)
        self.recent: deque[dict] = deque(maxlen=RECENT)
        self._recent_lock = threading.Lock()
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._write, name="audit-writer", daemon=True)
        self._thread.start()

    def log(self, event: str, *, level: int = logging.INFO, durable: bool = False,
            **fields) -> dict:  # fmt: skip
        """Queue one record (never waits for the disk unless ``durable``: then it returns
        once the record is flushed, or after ``DURABLE_WAIT_S``). Returns the record."""
        record = {"ts": time.time(), "level": logging.getLevelName(level).lower(),
                  "event": event, **fields}  # fmt: skip
        with self._recent_lock:
            self.recent.append(record)
        if not self._thread.is_alive():  # closed: write here, at once
            self._emit(level, record)
            return record
        done = threading.Event() if durable else None
        self._queue.put((level, record, done))
        if done is not None:
            done.wait(DURABLE_WAIT_S)
        return record

    def command(self, command_type: str, ack, *, transport: str, client, lease) -> dict:
        """The record of a command the service answered (``ack``, a ``protocol.Ack``):
        event ``estop``, ``rearm`` or ``command``, durable before it returns (call it from
        the thread that waited for the service, never from an event loop)."""
        event = command_type if command_type in ("estop", "rearm") else "command"
        level = logging.WARNING if event == "estop" else logging.INFO
        return self.log(event, level=level, durable=True, transport=transport, client=client,
                        lease=lease[:12] if lease else None, command=command_type,
                        id=ack.id, ok=ack.ok, reason=ack.message)  # fmt: skip

    def refused(self, transport: str, client, code: int, error: str, reason: str,
                command: str | None = None) -> dict:  # fmt: skip
        """The record of a message refused before it reached the service (``code`` as the
        HTTP status of the refusal; never waits for the disk)."""
        return self.log("refused", level=logging.WARNING, transport=transport, client=client,
                        command=command, code=code, error=error, reason=reason)  # fmt: skip

    def flush(self, timeout_s: float = 5.0) -> None:
        """Return once every record queued so far is written (or after ``timeout_s``)."""
        if self._thread.is_alive():
            done = threading.Event()
            self._queue.put((None, None, done))
            done.wait(timeout_s)

    def since(self, ts: float, limit: int) -> list[dict]:
        """The kept records with ``ts`` after ``ts``, oldest first, at most ``limit``."""
        with self._recent_lock:
            out = [r for r in self.recent if r["ts"] > ts]
        return out[-limit:]

    def _write(self) -> None:
        while True:
            item = self._queue.get()
            if item is None:
                return
            level, record, done = item
            if record is not None:
                self._emit(level, record)
            if done is not None:
                done.set()

    def _emit(self, level: int, record: dict) -> None:
        try:
            self.logger.log(level, record["event"], extra={"audit": record})
        except Exception:  # a full disk must not stop the writer
            pass

    def close(self) -> None:
        """Write what is queued, stop the writer and close the handlers (records logged
        after this are dropped with the handlers)."""
        if self._thread.is_alive():
            self._queue.put(None)
            self._thread.join(5.0)
        for h in list(self.logger.handlers):
            h.close()
            self.logger.removeHandler(h)


class AuditContext:
    """ASGI middleware: the REST client (address, lease header) of each request, for the
    audit records of what the request does (:data:`rest_client`)."""

    def __init__(self, app) -> None:
        self.app = app

    async def __call__(self, scope, receive, send) -> None:
        if scope["type"] == "http":
            client = scope.get("client")
            peer = f"{client[0]}:{client[1]}" if client else "?"
            lease = dict(scope.get("headers", ())).get(b"x-lease-id")
            token = rest_client.set((peer, lease.decode("latin-1")[:12] if lease else None))
            try:
                return await self.app(scope, receive, send)
            finally:
                rest_client.reset(token)
        await self.app(scope, receive, send)
