"""Killing the server (SIGKILL) at any moment of its start-up leaves no process of it and
nothing of it in /dev/shm: 20 kills at seeded random moments between launch and the
banner, each followed by a search of /proc for any process that carries this run's mark
in its environment (children inherit it, whoever their parent is by then)."""

from __future__ import annotations

import os
import random
import re
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

KILLS = 20
#: After a kill, how long the server's children may take to notice and go (s).
GONE_WAIT_S = 5.0
SHM = Path("/dev/shm")
SHM_NAMES = re.compile(r"^(snakebed-slot-|sem\.mp-|pym-)")


def _marked(mark: str) -> list[int]:
    pids = []
    for d in Path("/proc").iterdir():
        if not d.name.isdigit():
            continue
        try:
            env = (d / "environ").read_bytes()
        except OSError:
            continue
        if mark.encode() in env:
            pids.append(int(d.name))
    return pids


def _shm() -> set[str]:
    if not SHM.is_dir():
        return set()
    return {p.name for p in SHM.iterdir() if SHM_NAMES.match(p.name)}


def _launch(mark: str) -> subprocess.Popen:
    env = dict(os.environ, CONSOLE_TOKEN="lifecycle-token-0123456789",
               SNAKEBED_LIFECYCLE_MARK=mark, OPENBLAS_NUM_THREADS="1")  # fmt: skip
    args = [sys.executable, "-m", "console", "--port", "0", "--line-port", "0",
            "--view-port", "0", "--no-realtime"]  # fmt: skip
    return subprocess.Popen(args, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def _wait_gone(mark: str) -> list[int]:
    deadline = time.monotonic() + GONE_WAIT_S
    while (left := _marked(mark)) and time.monotonic() < deadline:
        time.sleep(0.05)
    return left


def _start_time(mark: str) -> float:
    """Seconds from launch to the banner's last line, measured once."""
    t0 = time.monotonic()
    proc = _launch(mark)
    try:
        assert proc.stdout is not None
        for line in proc.stdout:
            if line.startswith(b"browser"):
                return time.monotonic() - t0
        raise AssertionError("the server ended before its banner")
    finally:
        proc.send_signal(signal.SIGINT)
        proc.wait(30)


def test_a_kill_during_start_up_leaves_nothing():
    before = _shm()
    mark = f"lifecycle-{uuid.uuid4().hex}"
    t_start = _start_time(mark)
    assert not _wait_gone(mark)
    rng = random.Random(15)
    survivors = []
    for i in range(KILLS):
        at = rng.uniform(0.0, t_start)
        proc = _launch(mark)
        time.sleep(at)
        proc.kill()
        proc.wait(10)
        left = _wait_gone(mark)
        if left:
            survivors.append((i, round(at, 2), left))
            for pid in left:  # do not leave them running on a shared machine
                os.kill(pid, signal.SIGKILL)
    leaked = _shm() - before
    assert not survivors, f"processes outlived the killed server: {survivors}"
    assert not leaked, f"left in /dev/shm: {sorted(leaked)}"
