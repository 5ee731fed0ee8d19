"""Junk connections of the kinds seen from a hostile client on this machine, and the
operator's login timed against them (tests/test_socket_slots.py, benchmarks/bench_auth.py).

Line socket (:func:`line_junk`), in turn:

- ``idle``: connects and sends nothing;
- ``trickle``: a bare ``\\n`` every ``TRICKLE_S`` (a per-line deadline would never expire);
- ``bulk``: 70 KB without a newline (longer than a line may be), then nothing.

Control websocket (:func:`ws_junk`), in turn:

- ``idle``: completes the upgrade without a token, then sends nothing;
- ``trickle``: upgraded, then a ping frame every ``TRICKLE_S`` (alive, never a message);
- ``bulk``: upgraded, then 70 KB of a 100 KB frame, then nothing (a message never ends);
- ``slow headers``: the upgrade request one header line every ``TRICKLE_S``.

Connections come from ``addresses`` loopback source addresses: with one, 127.0.0.1, the
operator's own (a local attacker's connections come from there); with more, 127.0.0.2
and up (strangers, so the pool's total cap rather than its per-address cap is met). A
thread keeps the trickling ones trickling until :meth:`Junk.close`; a connection the
server ended is left alone.
"""

from __future__ import annotations

import base64
import json
import os
import socket
import struct
import threading
import time

#: How many junk connections (the issue's figure).
JUNK = 64
#: Seconds between a trickling connection's bytes ("every few seconds").
TRICKLE_S = 2.0
BULK = b"x" * 70_000
LINE_KINDS = ("idle", "trickle", "bulk")
WS_KINDS = ("idle", "trickle", "bulk", "slow headers")


def _source(i: int, addresses: int) -> str:
    """One address: 127.0.0.1, the operator's own; more: 127.0.0.2, 127.0.0.3, ..."""
    return "127.0.0.1" if addresses == 1 else f"127.0.0.{2 + i % addresses}"


def _connect(port: int, source: str) -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.settimeout(10.0)
    s.bind((source, 0))
    s.connect(("127.0.0.1", port))
    return s


def _upgrade_lines(port: int, path: str) -> list[bytes]:
    key = base64.b64encode(os.urandom(16)).decode()
    return [
        f"GET {path} HTTP/1.1\r\n".encode(),
        f"Host: 127.0.0.1:{port}\r\n".encode(),
        b"Upgrade: websocket\r\n",
        b"Connection: Upgrade\r\n",
        f"Sec-WebSocket-Key: {key}\r\n".encode(),
        b"Sec-WebSocket-Version: 13\r\n",
        b"\r\n",
    ]


def _read_head(s: socket.socket) -> bytes:
    head = b""
    while b"\r\n\r\n" not in head:
        chunk = s.recv(1024)
        if not chunk:
            break
        head += chunk
    return head


def _frame(opcode: int, payload: bytes, announced: int | None = None) -> bytes:
    """A masked client frame (mask key 0: the payload goes as it is); ``announced``
    overrides the length in the header (a frame that never ends)."""
    n = len(payload) if announced is None else announced
    if n < 126:
        head = struct.pack("!BB", 0x80 | opcode, 0x80 | n)
    elif n < 2**16:
        head = struct.pack("!BBH", 0x80 | opcode, 0x80 | 126, n)
    else:
        head = struct.pack("!BBQ", 0x80 | opcode, 0x80 | 127, n)
    return head + b"\0\0\0\0" + payload


class Junk:
    """Open junk connections; :meth:`close` ends them and the trickle thread."""

    def __init__(self) -> None:
        self.sockets: list[tuple[str, socket.socket]] = []
        self._trickle: list[tuple[socket.socket, list[bytes]]] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="junk-trickle", daemon=True)

    def add(self, kind: str, s: socket.socket, drip: list[bytes] | None = None) -> None:
        self.sockets.append((kind, s))
        if drip is not None:
            self._trickle.append((s, drip))

    def start(self) -> Junk:
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop.wait(TRICKLE_S):
            for s, drip in self._trickle:
                if not drip:
                    continue
                piece = drip[0] if len(drip) == 1 else drip.pop(0)  # repeat the last one
                try:
                    s.sendall(piece)
                except OSError:  # the server ended it
                    drip.clear()

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(5.0)
        for _, s in self.sockets:
            s.close()


def line_junk(port: int, n: int = JUNK, addresses: int = 1) -> Junk:
    """``n`` unauthenticated line-socket connections, the kinds in turn."""
    junk = Junk()
    for i in range(n):
        kind = LINE_KINDS[i % len(LINE_KINDS)]
        s = _connect(port, _source(i, addresses))
        if kind == "bulk":
            s.sendall(BULK)
        junk.add(kind, s, [b"\n"] if kind == "trickle" else None)
    return junk.start()


def ws_junk(port: int, n: int = JUNK, addresses: int = 1, path: str = "/ws/control") -> Junk:
    """``n`` unauthenticated control-websocket connections, the kinds in turn."""
    junk = Junk()
    for i in range(n):
        kind = WS_KINDS[i % len(WS_KINDS)]
        s = _connect(port, _source(i, addresses))
        lines = _upgrade_lines(port, path)
        if kind == "slow headers":
            s.sendall(lines[0])
            junk.add(kind, s, [*lines[1:-1], b"X-Slow: 1\r\n"])
            continue
        s.sendall(b"".join(lines))
        if not _read_head(s).startswith(b"HTTP/1.1 101"):
            junk.add(kind, s)  # refused at once: nothing more to send
            continue
        if kind == "bulk":
            s.sendall(_frame(0x1, BULK, announced=100_000))
        junk.add(kind, s, [_frame(0x9, b"")] if kind == "trickle" else None)
    return junk.start()


def line_login(port: int, token: str) -> tuple[float, dict]:
    """The operator on the line socket: (seconds from connecting to ``auth``'s reply,
    that reply); the connection is closed afterwards."""
    t0 = time.perf_counter()
    with socket.create_connection(("127.0.0.1", port), timeout=30.0) as s:
        s.sendall(json.dumps({"type": "auth", "token": token}).encode() + b"\n")
        reply = s.makefile("rb").readline()
        took = time.perf_counter() - t0
    return took, json.loads(reply) if reply else {}


def ws_login(port: int, token: str) -> tuple[float, dict]:
    """The operator on the control websocket: (seconds from connecting to ``auth``'s
    reply, that reply)."""
    from websockets.sync.client import connect

    t0 = time.perf_counter()
    with connect(f"ws://127.0.0.1:{port}/ws/control", open_timeout=30.0) as ws:
        ws.send(json.dumps({"type": "auth", "token": token}))
        reply = json.loads(ws.recv(timeout=30.0))
        took = time.perf_counter() - t0
    return took, reply
