"""Recording and replay of runs: MCAP (``.mcap``) or JSON lines (any other suffix).

A recording holds everything needed to re-run and check a run:

* a ``header``: format version, the scenario's TOML text, duration, seed, via points and
  the SHA-256 ``checksum`` of them all (:func:`header_checksum`; replay refuses a header
  that does not match it);
* ``input`` lines: every operator command with the controller time it was applied at;
* ``cycle`` lines: one per fast cycle — time, mode, leg commands and read-backs (m), the
  realised end pose (m, m, rad), PSM amplitudes (m), latched fault names;
* a ``summary`` line at the end.

In JSON lines each of these is one line (``jq``, pandas ``read_json(lines=True)``); in
MCAP each is a channel, beside the scene and metrics channels Foxglove draws and plots
(:mod:`console.recording.mcap_io`, the ``recording`` extra). :func:`open_recorder` picks
the format by the file's suffix and :func:`read_recording` by its first bytes, so the
JSON-lines recordings made before MCAP still replay; :func:`jsonl_to_mcap` converts one.
Replaying re-runs the scenario with the recorded inputs on the virtual clock and compares
every cycle bit for bit (:func:`~console.headless.runner.replay`). A recording without
its end (the process was killed) is read up to its last whole part, and says so.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import IO

FORMAT = "snakebed-recording/1"
#: The header fields its checksum covers (everything that decides what replay re-runs).
CHECKED_FIELDS = ("format", "scenario", "source", "duration", "seed", "via_points")


class RecordingError(ValueError):
    """A recording that cannot be replayed as it is (its header fails its checksum)."""


def header_checksum(header: dict) -> str:
    """SHA-256 (hex) of the header's :data:`CHECKED_FIELDS` as canonical JSON."""
    fields = {k: header.get(k) for k in CHECKED_FIELDS}
    text = json.dumps(fields, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()


def make_header(text: str, source: str, duration: float, seed: int, via_points) -> dict:
    """A recording's header with its checksum; ``via_points`` as ``[[x m, y m, θ rad]]``."""
    header = {"type": "header", "format": FORMAT, "scenario": text, "source": source,
              "duration": duration, "seed": seed,
              "via_points": [[float(v) for v in p] for p in via_points]}  # fmt: skip
    header["checksum"] = header_checksum(header)
    return header


def check_header(header: dict, path) -> None:
    """Raise :class:`RecordingError` unless ``header`` matches its own checksum (a header
    written before checksums existed has none and is accepted)."""
    if "checksum" not in header:
        return
    if header["checksum"] != header_checksum(header):
        raise RecordingError(
            f"{path}: the recording's header does not match its checksum: its scenario, "
            "duration, seed or via points were changed after it was recorded, so replaying "
            "it would not re-run the recorded run (re-record it instead)"
        )


def cycle_record(f) -> dict:
    """The ``cycle`` line of one fast cycle's :class:`~console.runtime.publisher.Frame`."""
    return {
        "type": "cycle",
        "t": f.t,
        "cycle": f.cycle,
        "mode": f.mode,
        "legs_commanded": f.legs_cmd.reshape(-1).tolist(),
        "legs_measured": f.chain.legs.reshape(-1).tolist(),
        "end_pose": f.chain.frames[-1].tolist(),
        "psm": f.psm_amplitudes.tolist(),
        "faults": [fault.name for fault in f.faults],
    }


class Recorder:
    """Writes a JSON-lines recording; use as a context manager so the file is closed."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._fh: IO[str] | None = self.path.open("w", encoding="utf-8")
        self.lines = 0

    def write(self, record: dict) -> None:
        if self._fh is None:
            raise ValueError(f"recording {self.path} is closed")
        self._fh.write(json.dumps(record, separators=(",", ":"), allow_nan=False) + "\n")
        self.lines += 1

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None

    def __enter__(self) -> Recorder:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # the interface the runner writes through (shared with McapRecorder)
    needs_cycle_record = True

    def write_header(self, header: dict) -> None:
        self.write(header)

    def write_input(self, record: dict) -> None:
        self.write({"type": "input", **record})

    def write_frame(self, frame, cycle: dict) -> None:
        self.write(cycle)

    def write_summary(self, t: float, summary: dict) -> None:
        self.write({"type": "summary", **summary})


def is_mcap_path(path: str | Path) -> bool:
    """True if ``path`` names an MCAP file by its suffix (``.mcap``)."""
    return Path(path).suffix.lower() == ".mcap"


def open_recorder(path: str | Path):
    """A recorder for ``path``: MCAP for ``.mcap`` (the ``recording`` extra), JSON lines
    otherwise. Both offer ``write_header``, ``write_input``, ``write_frame``,
    ``write_summary`` and ``close``."""
    if is_mcap_path(path):
        from console.recording.mcap_io import McapRecorder

        return McapRecorder(path)
    return Recorder(path)


@dataclass(frozen=True)
class Recording:
    """A recording read back. ``complete`` is False when the file lost its end (the
    recording process was killed); ``note`` then says how much of it is whole."""

    header: dict
    inputs: list[dict]
    cycles: list[dict]
    summary: dict | None
    complete: bool = True
    note: str = ""


def read_recording(path: str | Path) -> Recording:
    """Read a recording, MCAP or JSON lines (told apart by the first bytes).

    Raises
    ------
    ValueError
        Not a recording, or a JSON-lines line in the middle that is malformed.
    RecordingError
        The header does not match its checksum.
    """
    path = Path(path)
    with path.open("rb") as fh:
        start = fh.read(8)
    if start == b"\x89MCAP0\r\n":
        rec = _read_mcap(path)
    else:
        rec = _read_jsonl(path)
    check_header(rec.header, path)
    return rec


def _read_mcap(path: Path) -> Recording:
    from console.recording import mcap_io

    got = mcap_io.read_mcap(path)
    if got.header is None or got.header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} recording (no header message)")
    m = got.messages
    summaries = m[mcap_io.SUMMARY]
    return Recording(got.header, m[mcap_io.INPUT], m[mcap_io.CYCLE],
                     summaries[-1] if summaries else None, got.complete, got.note)  # fmt: skip


def _read_jsonl(path: Path) -> Recording:
    header, inputs, cycles, summary = None, [], [], None
    with path.open(encoding="utf-8", errors="replace") as fh:
        lines = fh.readlines()
    cut_note = ""
    for lineno, line in enumerate(lines, start=1):
        try:
            rec = json.loads(line)
            kind = rec["type"]
        except (json.JSONDecodeError, KeyError, TypeError) as exc:
            if lineno == len(lines) and not line.endswith("\n"):  # the end was cut off
                cut_note = f"line {lineno} is cut short"
                break
            raise ValueError(f"{path}:{lineno}: not a recording line ({exc})") from None
        if kind == "header":
            header = rec
        elif kind == "input":
            inputs.append(rec)
        elif kind == "cycle":
            cycles.append(rec)
        elif kind == "summary":
            summary = rec
    if header is None or header.get("format") != FORMAT:
        raise ValueError(f"{path}: not a {FORMAT} recording (no header line)")
    if summary is not None:
        return Recording(header, inputs, cycles, summary)
    last = cycles[-1]["t"] if cycles else 0.0
    note = (f"{path} was cut ({cut_note or 'no summary line'}): the whole part holds "
            f"{last:.3f} s")  # fmt: skip
    return Recording(header, inputs, cycles, None, False, note)


def jsonl_to_mcap(src: str | Path, dst: str | Path) -> Path:
    """Write the JSON-lines recording ``src`` as the MCAP recording ``dst`` (header, inputs,
    cycles and summary channels; there is no scene to convert: JSON-lines recordings carry
    none). Returns ``dst``."""
    from console.recording import cycle_pb, mcap_io

    rec = _read_jsonl(Path(src))
    w = mcap_io.McapRecorder(dst)
    try:
        w.write_header(rec.header)
        for i in rec.inputs:
            w._add(mcap_io.INPUT, i["t"], mcap_io._dumps(i))
        for c in rec.cycles:
            w._add(mcap_io.CYCLE, c["t"], cycle_pb.encode_record(c))
        if rec.summary is not None:
            t = rec.cycles[-1]["t"] if rec.cycles else 0.0
            w.write_summary(t, rec.summary)
    finally:
        w.close()
    return Path(dst)
