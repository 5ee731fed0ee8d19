"""A lean chunked MCAP writer whose chunks are compressed and written off the caller's thread.

The recorder adds a message every fast cycle, so the per-message work is kept to one
``struct`` pack and two appends: the message record goes straight into the open chunk's
buffer and its (log time, offset) into that chunk's per-channel index. :meth:`flush`
hands the chunk to a writer thread of its own, which compresses it with zstd (the
compressor and ``zlib.crc32`` release the interpreter lock, so this runs beside the
loops), writes the chunk and its message indexes and flushes the file. Every file write
happens on that thread, in the order the requests were made.

The file is plain MCAP (https://mcap.dev/spec): magic, header, the schemas and channels
(outside chunks), chunks each followed by their message indexes, metadata, and on
:meth:`close` the data end, the summary (schemas, channels, statistics, chunk and metadata
indexes, with summary offsets) and the footer. CRCs are written for chunks; the data
section's and the summary's CRC fields are 0 ("not computed", as the spec allows).
"""

from __future__ import annotations

import queue
import struct
import threading
import zlib
from collections import defaultdict

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

MAGIC = b"\x89MCAP0\r\n"
#: A message record's opcode, length, channel id, sequence, log time, publish time.
_MESSAGE = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = 2 + 4 + 8 + 8  # bytes of a message record's content before its data
#: A message index record's opcode, length, channel id and records length.
_INDEX_HEAD = struct.Struct("<BQHI")
QUEUE_CHUNKS = 16  # chunks waiting for the writer thread before a flush waits for it


class ChunkWriter:
    """Writes an MCAP file to the binary stream ``fh`` (closed by :meth:`close`).

    Parameters
    ----------
    fh : binary file
        Opened for writing, positioned at 0.
    profile, library : str
        The header's fields.
    chunk_bytes : int
        A chunk is handed to the writer thread once its records pass this size (bytes).
    """

    def __init__(self, fh, *, profile: str, library: str, chunk_bytes: int) -> None:
        self._fh = fh
        self.chunk_bytes = int(chunk_bytes)
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._counts: dict[int, int] = defaultdict(int)
        self._start: int | None = None
        self._end = 0
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._chunks = 0
        self._metadata = 0
        self._new_chunk()
        self._jobs: queue.Queue = queue.Queue(maxsize=QUEUE_CHUNKS)
        self._error: BaseException | None = None
        self._closed = False
        rb = RecordBuilder()
        Header(profile=profile, library=library).write(rb)
        fh.write(MAGIC + rb.end())
        self._thread = threading.Thread(target=self._work, name="mcap-chunks", daemon=True)
        self._thread.start()

    # -- the caller's side ---------------------------------------------------------------
    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._put(("record", schema))
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int) -> int:
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata={},
        )
        self._channels.append(channel)
        self._put(("record", channel))
        return channel.id

    def _new_chunk(self) -> None:
        self._buf = bytearray()
        self._index: dict[int, list[int]] = defaultdict(list)  # channel: [t0, off0, t1, ...]
        self._chunk_start: int | None = None
        self._chunk_end = 0

    def add_message(self, channel_id: int, log_time: int, data: bytes, sequence: int) -> None:
        """Add one message (publish time = log time, ns) to the open chunk."""
        buf = self._buf
        self._index[channel_id] += (log_time, len(buf))
        buf += _MESSAGE.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence,
                             log_time, log_time)  # fmt: skip
        buf += data
        self._counts[channel_id] += 1
        if self._chunk_start is None or log_time < self._chunk_start:
            self._chunk_start = log_time
        if log_time > self._chunk_end:
            self._chunk_end = log_time
        if len(buf) > self.chunk_bytes:
            self.flush()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self._metadata += 1
        self._put(("metadata", Metadata(name=name, metadata=dict(data))))

    def flush(self) -> None:
        """Close the open chunk (if it holds messages): the writer thread compresses and
        writes it and flushes the file."""
        if self._chunk_start is None:
            return
        start, end = self._chunk_start, self._chunk_end
        if self._start is None or start < self._start:
            self._start = start
        self._end = max(self._end, end)
        self._chunks += 1
        self._put(("chunk", bytes(self._buf), dict(self._index), start, end))
        self._new_chunk()

    def close(self) -> None:
        """Write the last chunk, the summary and the footer; wait for the writer thread;
        close the file."""
        if self._closed:
            return
        self.flush()
        stats = Statistics(
            message_count=sum(self._counts.values()), schema_count=len(self._schemas),
            channel_count=len(self._channels), attachment_count=0,
            metadata_count=self._metadata, chunk_count=self._chunks,
            message_start_time=self._start or 0, message_end_time=self._end,
            channel_message_counts={c.id: self._counts.get(c.id, 0) for c in self._channels},
        )  # fmt: skip
        self._closed = True
        self._jobs.put(("finish", stats))
        self._jobs.put(None)
        self._thread.join()
        self._fh.close()
        self._raise()

    def _put(self, job) -> None:
        self._raise()
        if self._closed:
            raise ValueError("the MCAP file is closed")
        self._jobs.put(job)

    def _raise(self) -> None:
        if self._error is not None:
            error, self._error = self._error, None
            raise OSError(f"writing the MCAP file failed: {error!r}") from error

    # -- the writer thread -----------------------------------------------------------------
    def _work(self) -> None:
        compressor = zstandard.ZstdCompressor()
        while True:
            job = self._jobs.get()
            if job is None:
                return
            if self._error is not None:
                continue  # drain: the caller is told at its next call
            try:
                kind = job[0]
                if kind == "record":
                    self._write(job[1])
                elif kind == "metadata":
                    offset = self._fh.tell()
                    length = self._write(job[1])
                    self._metadata_indexes.append(
                        MetadataIndex(offset=offset, length=length, name=job[1].name)
                    )
                elif kind == "chunk":
                    self._write_chunk(compressor, *job[1:])
                    self._fh.flush()
                elif kind == "finish":
                    self._finish(job[1])
            except BaseException as exc:  # reported to the caller
                self._error = exc

    def _write(self, record) -> int:
        rb = RecordBuilder()
        record.write(rb)
        data = rb.end()
        self._fh.write(data)
        return len(data)

    def _write_chunk(self, compressor, raw: bytes, index: dict, start: int, end: int) -> None:
        packed = compressor.compress(raw)
        chunk = Chunk(compression="zstd", data=packed, message_start_time=start,
                      message_end_time=end, uncompressed_crc=zlib.crc32(raw),
                      uncompressed_size=len(raw))  # fmt: skip
        chunk_offset = self._fh.tell()
        chunk_length = self._write(chunk)
        offsets: dict[int, int] = {}
        parts = []
        at = chunk_offset + chunk_length
        for channel_id, flat in index.items():
            pairs = np.asarray(flat, dtype="<u8").tobytes()  # (log time, offset) pairs
            offsets[channel_id] = at
            parts.append(_INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(pairs), channel_id,
                                          len(pairs)))  # fmt: skip
            parts.append(pairs)
            at += _INDEX_HEAD.size + len(pairs)
        indexes = b"".join(parts)
        self._fh.write(indexes)
        index_record = ChunkIndex(
            message_start_time=start, message_end_time=end, chunk_start_offset=chunk_offset,
            chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(indexes), compression="zstd",
            compressed_size=len(packed), uncompressed_size=len(raw),
        )  # fmt: skip
        self._chunk_indexes.append(index_record)

    def _finish(self, stats: Statistics) -> None:
        rb = RecordBuilder()
        DataEnd(data_section_crc=0).write(rb)
        self._fh.write(rb.end())
        summary_start = self._fh.tell()
        summary = RecordBuilder()
        offsets = []
        groups = (
            (Opcode.SCHEMA, self._schemas),
            (Opcode.CHANNEL, self._channels),
            (Opcode.STATISTICS, [stats]),
            (Opcode.CHUNK_INDEX, self._chunk_indexes),
            (Opcode.METADATA_INDEX, self._metadata_indexes),
        )
        for opcode, records in groups:
            if not records:
                continue
            group_start = summary.count
            for record in records:
                record.write(summary)
            offsets.append(SummaryOffset(group_opcode=opcode,
                                         group_start=summary_start + group_start,
                                         group_length=summary.count - group_start))  # fmt: skip
        offset_start = summary_start + summary.count
        for offset in offsets:
            offset.write(summary)
        Footer(summary_start=summary_start, summary_offset_start=offset_start,
               summary_crc=0).write(summary)  # fmt: skip
        self._fh.write(summary.end() + MAGIC)
        self._fh.flush()
