"""MCAP recordings: the writer, the reader, and what a cut file still holds.

Channels (log times are controller time, ns):

==================  =========  ===========================  ==================================
topic               encoding   schema                       what, how often
==================  =========  ===========================  ==================================
/snakebed/header    json       snakebed.Header (jsonschema)  once, t = 0: format, scenario text,
                                                             duration, seed, via points, checksum
/snakebed/input     json       snakebed.Input                every operator command applied
/snakebed/cycle     protobuf   snakebed.Cycle                every fast cycle (replay compares it)
/snakebed/metrics   json       snakebed.Metrics              every ``metrics_every`` fast cycles
/scene              protobuf   foxglove.SceneUpdate          ``scene_hz`` times a simulated second
/tf                 protobuf   foxglove.FrameTransforms      with every scene
/snakebed/summary   json       snakebed.Summary              once, at the end (headless runs)
==================  =========  ===========================  ==================================

The header is also stored as the file's ``snakebed`` metadata record.

Chunks are closed whenever half a second has passed, simulated or wall-clock, since the
last one, then zstd-compressed, written and flushed to the OS by the writer's own thread
(:mod:`console.recording.mcap_writer`, milliseconds later): a process killed during a
recording loses at most that. A complete file ends with MCAP's summary and footer; a file
without them was cut, and :func:`read_mcap` then reads it chunk by chunk up to the first
chunk that is not whole, and says so (:attr:`McapRecording.note`).
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from console.recording import require_extra

require_extra()

from google.protobuf import descriptor_pb2  # noqa: E402
from mcap.reader import make_reader  # noqa: E402
from mcap.records import Channel, Chunk, Message, Schema  # noqa: E402
from mcap.stream_reader import StreamReader, breakup_chunk  # noqa: E402

from console.recording import cycle_pb  # noqa: E402
from console.recording.mcap_writer import ChunkWriter  # noqa: E402
from console.recording.scene import SceneBuilder, metrics_record  # noqa: E402

PROFILE = "snakebed"
MAGIC = b"\x89MCAP0\r\n"
FLUSH_S = 0.5  # at most this long (simulated or wall-clock s) between two closed chunks
CHUNK_BYTES = 4 * 1024 * 1024  # a chunk is closed earlier if it grows past this (bytes)
SCENE_HZ = 10.0
METRICS_EVERY = 50  # 10 Hz at the 500 Hz fast loop

HEADER, INPUT, CYCLE, METRICS, SUMMARY = (
    "/snakebed/header",
    "/snakebed/input",
    "/snakebed/cycle",
    "/snakebed/metrics",
    "/snakebed/summary",
)
SCENE, TF = "/scene", "/tf"
REPLAY_TOPICS = (HEADER, INPUT, CYCLE, SUMMARY)

_NUM = {"type": "number"}
_OBJ = {"type": "object"}
#: JSON schemas of the snakebed channels (what a generic tool needs to read them).
JSON_SCHEMAS = {
    HEADER: ("snakebed.Header", {
        "type": "object",
        "required": ["format", "scenario", "duration", "seed", "checksum"],
        "properties": {
            "format": {"type": "string"}, "scenario": {"type": "string"},
            "source": {"type": "string"}, "duration": _NUM, "seed": {"type": "integer"},
            "via_points": {"type": "array"}, "checksum": {"type": "string"},
        },
    }),
    INPUT: ("snakebed.Input", {
        "type": "object", "required": ["t", "ok", "command"],
        "properties": {"t": _NUM, "ok": {"type": "boolean"}, "command": _OBJ},
    }),
    METRICS: ("snakebed.Metrics", {
        "type": "object",
        "properties": {
            "t": _NUM, "cycle": {"type": "integer"}, "end_error": _OBJ, "clearance": _OBJ,
            "stroke": _OBJ, "psm": _OBJ, "fsm": _OBJ, "period": _NUM, "loops": _OBJ,
            "faults": _OBJ,
        },
    }),
    SUMMARY: ("snakebed.Summary", {"type": "object"}),
}  # fmt: skip


def _descriptor_set(descriptor) -> bytes:
    """The serialized FileDescriptorSet of a protobuf message type and its imports."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(descriptor.file)
    return fds.SerializeToString()


def _dumps(record: dict) -> bytes:
    return json.dumps(record, separators=(",", ":"), allow_nan=False).encode()


def _ns(t: float) -> int:
    return max(0, round(t * 1e9))


class McapRecorder:
    """Writes an MCAP recording (see the module docstring for its channels).

    Parameters
    ----------
    path : path
        The file to write (replaced if it exists).
    scene_hz : float
        Scene and transform messages per simulated second.
    metrics_every : int
        Fast cycles between two metrics messages.
    flush_s : float
        Longest time (simulated or wall-clock s) between two closed, flushed chunks.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        scene_hz: float = SCENE_HZ,
        metrics_every: int = METRICS_EVERY,
        flush_s: float = FLUSH_S,
    ):
        if not scene_hz > 0 or int(metrics_every) < 1 or not flush_s > 0:
            raise ValueError(
                f"Expected scene_hz > 0, metrics_every >= 1 and flush_s > 0, got "
                f"{scene_hz!r}, {metrics_every!r}, {flush_s!r}"
            )
        self.path = Path(path)
        self._fh = self.path.open("wb")
        self._w = ChunkWriter(self._fh, profile=PROFILE, library="snakebed",
                              chunk_bytes=CHUNK_BYTES)  # fmt: skip
        self.counts: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        for topic, (name, schema) in JSON_SCHEMAS.items():
            sid = self._w.register_schema(name, "jsonschema", json.dumps(schema).encode())
            self._channels[topic] = self._w.register_channel(topic, "json", sid)
        from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
        from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate

        for topic, msg in ((SCENE, SceneUpdate), (TF, FrameTransforms)):
            desc = msg.DESCRIPTOR
            sid = self._w.register_schema(desc.full_name, "protobuf", _descriptor_set(desc))
            self._channels[topic] = self._w.register_channel(topic, "protobuf", sid)
        sid = self._w.register_schema(cycle_pb.NAME, "protobuf", cycle_pb.descriptor_set())
        self._channels[CYCLE] = self._w.register_channel(CYCLE, "protobuf", sid)
        self.scene_period = 1.0 / float(scene_hz)
        self.metrics_every = int(metrics_every)
        self.flush_s = float(flush_s)
        self._builder = SceneBuilder()
        self._next_scene = 0.0
        self._last_metrics: tuple[float, int] | None = None
        self._flushed_t = 0.0
        self._flushed_wall = time.monotonic()
        self._closed = False

    # -- writing ---------------------------------------------------------------------
    def _add(self, topic: str, t: float, data: bytes) -> None:
        if self._closed:
            raise ValueError(f"recording {self.path} is closed")
        n = self.counts.get(topic, 0)
        ns = _ns(t)
        self._w.add_message(self._channels[topic], ns, data, n)
        self.counts[topic] = n + 1

    def _maybe_flush(self, t: float) -> None:
        if t - self._flushed_t < self.flush_s and self.counts[CYCLE] % 25:
            return  # the wall clock is looked at every 25th cycle (50 ms at 500 Hz)
        now = time.monotonic()
        if t - self._flushed_t >= self.flush_s or now - self._flushed_wall >= self.flush_s:
            self._w.flush()
            self._flushed_t, self._flushed_wall = t, now

    def write_header(self, header: dict) -> None:
        """The header (with its checksum) as the first message and as metadata."""
        self._add(HEADER, 0.0, _dumps(header))
        self._w.add_metadata(PROFILE, {"header": json.dumps(header)})
        self._w.flush()

    def write_input(self, record: dict) -> None:
        """One operator command as applied: ``{"t", "ok", "command"}``."""
        self._add(INPUT, record["t"], _dumps(record))

    #: The runner need not build the JSON-lines cycle record for this recorder.
    needs_cycle_record = False

    def write_frame(self, frame, cycle: dict | None = None) -> None:
        """One fast cycle (``cycle``, its JSON-lines record, is not needed: the frame is
        encoded directly), and metrics and scene when they are due."""
        t = frame.t
        self._add(CYCLE, t, cycle_pb.encode_frame(frame))
        if frame.cycle % self.metrics_every == 0:
            self._add(METRICS, t, _dumps(metrics_record(frame, self._last_metrics)))
            self._last_metrics = (t, frame.cycle)
        if t >= self._next_scene - 1e-9:
            self._next_scene = t + self.scene_period
            self._add(SCENE, t, self._builder.scene_bytes(frame))
            self._add(TF, t, self._builder.transforms(frame).SerializeToString())
        self._maybe_flush(t)

    def write_summary(self, t: float, summary: dict) -> None:
        self._add(SUMMARY, t, _dumps(summary))

    def close(self) -> None:
        """Write the summary section and footer, and close the file."""
        if not self._closed:
            self._closed = True
            self._w.close()

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- reading ---------------------------------------------------------------------------
@dataclass
class McapRecording:
    """What :func:`read_mcap` found.

    ``complete`` is False for a cut file; ``note`` then says where it was cut and how much
    of it is whole. ``messages`` maps topic to the decoded JSON records (the topics
    asked for); ``counts`` maps every topic to its message count in the whole part.
    """

    header: dict | None
    messages: dict[str, list] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    schemas: dict[str, tuple[str, str]] = field(default_factory=dict)  # topic: (name, enc)
    complete: bool = True
    note: str = ""


def is_mcap(path: str | Path) -> bool:
    """True if the file starts with MCAP's magic bytes."""
    with Path(path).open("rb") as fh:
        return fh.read(len(MAGIC)) == MAGIC


def _has_footer(fh) -> bool:
    fh.seek(0, 2)
    size = fh.tell()
    if size < 2 * len(MAGIC) + 29:
        return False
    fh.seek(size - len(MAGIC))
    return fh.read(len(MAGIC)) == MAGIC


def read_mcap(path: str | Path, topics=REPLAY_TOPICS) -> McapRecording:
    """Read a recording's JSON channels ``topics`` (all channels are counted).

    A complete file is read through its summary; a cut one (no footer at the end: found at
    once) record by record up to the first chunk that is not whole.

    Raises
    ------
    ValueError
        The file is not an MCAP recording.
    """
    path = Path(path)
    want = set(topics)
    out = McapRecording(header=None, messages={t: [] for t in want})
    with path.open("rb") as fh:
        if fh.read(len(MAGIC)) != MAGIC:
            raise ValueError(f"{path}: not an MCAP file (it does not start with MCAP's magic)")
        if _has_footer(fh):
            fh.seek(0)
            reader = make_reader(fh)
            summary = reader.get_summary()
            if summary is not None and summary.statistics is not None:
                for cid, ch in summary.channels.items():
                    sc = summary.schemas.get(ch.schema_id)
                    out.schemas[ch.topic] = (sc.name if sc else "", ch.message_encoding)
                    out.counts[ch.topic] = summary.statistics.channel_message_counts.get(cid, 0)
                for _, channel, message in reader.iter_messages(topics=list(want)):
                    out.messages[channel.topic].append(decode_message(channel.topic, message.data))
                _finish(out)
                return out
        fh.seek(0)
        _read_linear(fh, out, want, path)
    _finish(out)
    return out


def _read_linear(fh, out: McapRecording, want: set, path: Path) -> None:
    """Read chunk by chunk; keep what is in whole chunks; note where the file stops."""
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    whole_bytes = 0
    last_t = 0
    problem = None
    reader = StreamReader(fh, emit_chunks=True, validate_crcs=True)
    records = reader.records
    while True:
        try:
            record = next(records)
            chunked = isinstance(record, Chunk)
            inner = breakup_chunk(record, validate_crc=True) if chunked else [record]
        except StopIteration:
            break
        except Exception as exc:  # a cut or damaged record: McapError, struct, zstd, CRC
            problem = f"{type(exc).__name__}"
            break
        whole_bytes = fh.tell()
        for r in inner:
            if isinstance(r, Schema):
                schemas[r.id] = r
            elif isinstance(r, Channel):
                channels[r.id] = r
                sc = schemas.get(r.schema_id)
                out.schemas[r.topic] = (sc.name if sc else "", r.message_encoding)
                out.counts.setdefault(r.topic, 0)
            elif isinstance(r, Message):
                topic = channels[r.channel_id].topic
                out.counts[topic] += 1
                last_t = max(last_t, r.log_time)
                if topic in want:
                    out.messages[topic].append(decode_message(topic, r.data))
    size = fh.seek(0, 2)
    out.complete = False
    out.note = (
        f"{path} was cut ({problem or 'no summary or footer'} after byte {whole_bytes} of "
        f"{size}): the whole part holds {last_t / 1e9:.3f} s"
    )


def decode_message(topic: str, data: bytes):
    """A snakebed channel's message as a dict (the cycle channel: its JSON-lines record)."""
    return cycle_pb.decode_cycle(data) if topic == CYCLE else json.loads(data)


def _finish(out: McapRecording) -> None:
    headers = out.messages.get(HEADER)
    out.header = headers[0] if headers else None


def read_window(path: str | Path, t0: float, t1: float, topics=None) -> dict[str, list]:
    """The messages with log times in [t0, t1) s, per topic (raw bytes), read through the
    chunk index (only the chunks that overlap the window are decompressed)."""
    got: dict[str, list] = {}
    with Path(path).open("rb") as fh:
        reader = make_reader(fh)
        for _, channel, message in reader.iter_messages(
            topics=topics, starting_at=_ns(t0), ending_before=_ns(t1)
        ):
            got.setdefault(channel.topic, []).append(message.data)
    return got
