"""Start the operator server in a subprocess on free loopback ports, for end-to-end tests.

``ServerProcess`` runs ``console.serve.serve`` in a fresh interpreter (``python -c``) with
port 0 for HTTP and the line socket, reads the bound ports from the banner, and terminates
the process (SIGINT, then SIGKILL) when closed. ``service="fake"`` uses the test double of
``_fake_service``; ``"live"`` the real wall-clock service.
"""

from __future__ import annotations

import base64
import os
import queue
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

TESTS = Path(__file__).resolve().parent
START_TIMEOUT_S = 30.0
STOP_TIMEOUT_S = 10.0

SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from console.serve import serve
from console.settings import ConsoleSettings
service = None
if {service!r} == "fake":
    from _fake_service import FakeService
    service = FakeService(rate_hz={fake_hz!r})
sys.exit(serve(ConsoleSettings(port=0, line_port=0, **{overrides!r}), service=service))
"""


class ServerProcess:
    def __init__(
        self,
        *,
        service: str = "live",
        token: str = "test-token-0123456789",
        fake_hz: float = 200.0,
        **overrides,
    ):
        """The keywords are :class:`ConsoleSettings` fields (e.g. ``stream_stall_s``);
        ``fake_hz`` is the rate of the fake service's new snapshots (0: only when a
        command changes something, so a browser view redraws only then)."""
        self.token = token
        env = dict(os.environ, CONSOLE_TOKEN=token, OPENBLAS_NUM_THREADS="1", PYTHONUNBUFFERED="1")
        script = SCRIPT.format(tests=str(TESTS), service=service, overrides=overrides,
                               fake_hz=float(fake_hz))  # fmt: skip
        self.proc = subprocess.Popen(
            [sys.executable, "-c", script],
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            env=env,
        )
        self.lines: queue.Queue[str] = queue.Queue()
        self.output: list[str] = []
        threading.Thread(target=self._pump, daemon=True).start()
        self.port, self.line_port = self._wait_ports()
        self.base_url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}"

    def _pump(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.output.append(line)
            self.lines.put(line)

    def _wait_ports(self) -> tuple[int, int]:
        deadline = time.monotonic() + START_TIMEOUT_S
        port = line_port = None
        while time.monotonic() < deadline and (port is None or line_port is None):
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.proc.poll() is not None:
                    break
                continue
            if m := re.match(r"API docs\s+http://[\d.]+:(\d+)/docs", line):
                port = int(m.group(1))
            if m := re.match(r"line socket\s+tcp://[\d.]+:(\d+)", line):
                line_port = int(m.group(1))
        if port is None or line_port is None:
            self.close()
            raise RuntimeError("server did not start:\n" + "".join(self.output))
        return port, line_port

    def rss_bytes(self) -> int:
        """Resident memory of the server process (from /proc)."""
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    return int(line.split()[1]) * 1024
        raise RuntimeError("no VmRSS")

    def proc_status(self, key: str) -> int:
        """An integer field of /proc/<pid>/status (e.g. ``Threads``; ``VmRSS`` in kB)."""
        with open(f"/proc/{self.proc.pid}/status") as f:
            for line in f:
                if line.startswith(f"{key}:"):
                    return int(line.split()[1])
        raise RuntimeError(f"no {key} in /proc/{self.proc.pid}/status")

    def cpu_seconds(self) -> float:
        """User + system CPU time of the server process so far (from /proc/<pid>/stat)."""
        with open(f"/proc/{self.proc.pid}/stat") as f:
            fields = f.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")

    def interrupt(self) -> int:
        """Ctrl-C the server; returns its exit code."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=STOP_TIMEOUT_S)
        return self.proc.returncode

    def close(self) -> None:
        self.interrupt()


def stalled_viewer(port: int, path: str, *, rcvbuf: int = 4096, timeout_s: float = 10.0):
    """A websocket client on 127.0.0.1:``port`` that completes the handshake for ``path``
    and then never reads (a small receive buffer, so the server's sends back up soon)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
    s.settimeout(timeout_s)
    s.connect(("127.0.0.1", port))
    key = base64.b64encode(os.urandom(16)).decode()
    s.sendall(
        (
            f"GET {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nUpgrade: websocket\r\n"
            f"Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\nSec-WebSocket-Version: 13\r\n\r\n"
        ).encode()
    )
    head = b""
    while b"\r\n\r\n" not in head:
        head += s.recv(1)
    if not head.startswith(b"HTTP/1.1 101"):
        s.close()
        raise RuntimeError(f"stalled viewer refused: {head[:80]!r}")
    return s
