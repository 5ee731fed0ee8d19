"""A latest-value slot in shared memory: one process writes bytes, another reads the newest.

The writer never blocks and never waits for the reader (a pipe would fill up and stall the
control loops when the server is slow). Layout of the mapped file::

    0   sequence number (uint64): odd while a write is in progress
    8   payload length (uint64)
    16  CRC-32 of the payload (uint64)
    24  payload

On Linux the slot is an anonymous memory file (``memfd_create``): it has no name in
/dev/shm at all, and the other side opens it through ``/proc/<pid>/fd/<fd>`` of the
creating process, so however either process dies, nothing is left behind. Elsewhere the
creating side deletes the backing file as soon as the other side has opened it
(:meth:`LatestSlot.unlink`). A reader copies the payload between two reads of the
sequence number and accepts it when both are equal and even and the CRC matches
(seqlock), so a torn read is never returned.
"""

from __future__ import annotations

import mmap
import os
import struct
import tempfile
import zlib
from pathlib import Path

_HEADER = struct.Struct("<QQQ")


class LatestSlot:
    """One shared-memory slot of ``size`` bytes, backed by a file (in /dev/shm if present).

    Parameters
    ----------
    path : path
        The backing file. :meth:`create` makes a new one; the other side opens it by path.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fd: int | None = None  # the creator's memfd (anonymous slots)
        with open(self.path, "r+b") as f:
            self._mm = mmap.mmap(f.fileno(), 0)
        self.size = len(self._mm) - _HEADER.size
        self._seq = _HEADER.unpack_from(self._mm, 0)[0]

    @classmethod
    def create(cls, size: int = 8 << 20) -> LatestSlot:
        """A new zeroed slot holding payloads of up to ``size`` bytes (anonymous where the
        OS has ``memfd_create`` and ``/proc``)."""
        memfd = getattr(os, "memfd_create", None)
        proc = f"/proc/{os.getpid()}/fd"
        if memfd is not None and os.path.isdir(proc):
            fd = memfd("snakebed-slot")
            try:
                os.ftruncate(fd, size + _HEADER.size)
                slot = cls(f"{proc}/{fd}")
            except BaseException:
                os.close(fd)
                raise
            slot._fd = fd  # kept open: the other side opens it through /proc
            return slot
        where = "/dev/shm" if os.path.isdir("/dev/shm") else None
        fd, name = tempfile.mkstemp(prefix="snakebed-slot-", dir=where)
        try:
            os.ftruncate(fd, size + _HEADER.size)
        finally:
            os.close(fd)
        return cls(name)

    def write(self, data: bytes) -> None:
        """Publish ``data`` (writer side only; one writer)."""
        n = len(data)
        if n > self.size:
            raise ValueError(f"Expected a payload of at most {self.size} bytes, got {n}")
        mm = self._mm
        self._seq += 1
        struct.pack_into("<Q", mm, 0, self._seq)  # odd: write in progress
        mm[_HEADER.size : _HEADER.size + n] = data
        struct.pack_into("<QQ", mm, 8, n, zlib.crc32(data))
        self._seq += 1
        struct.pack_into("<Q", mm, 0, self._seq)

    def read(self, after: int = 0, attempts: int = 100) -> tuple[int, bytes | None]:
        """The newest payload if its sequence number is past ``after``: (seq, data), or
        (seq, None) when there is nothing newer (or no consistent copy was obtained)."""
        mm = self._mm
        for _ in range(attempts):
            seq = _HEADER.unpack_from(mm, 0)[0]
            if seq <= after:
                return seq, None
            if seq & 1:
                continue
            _, n, crc = _HEADER.unpack_from(mm, 0)
            data = mm[_HEADER.size : _HEADER.size + min(n, self.size)]
            if _HEADER.unpack_from(mm, 0)[0] == seq and zlib.crc32(data) == crc:
                return seq, data
        return after, None

    def unlink(self) -> None:
        """Delete the backing file once the other side has it open: both mappings stay
        valid, and the memory goes when the last process unmaps it or dies, so a killed
        process leaves nothing behind in /dev/shm. Nothing to do for an anonymous slot."""
        if not self.anonymous:
            self.path.unlink(missing_ok=True)

    @property
    def anonymous(self) -> bool:
        """The slot has no name in the file system (a memfd, opened through /proc)."""
        return str(self.path).startswith("/proc/")

    def close(self, unlink: bool = False) -> None:
        """Unmap; ``unlink`` also deletes the backing file (the creating side)."""
        try:
            self._mm.close()
        except (BufferError, ValueError):
            pass
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None
        if unlink and not self.anonymous:
            self.path.unlink(missing_ok=True)
