"""Recording and replay of runs as JSON lines (one JSON object per line).

A recording holds everything needed to re-run and check a run:

* a ``header`` line: format version, the scenario's TOML text, duration, seed;
* ``input`` lines: every operator command with the controller time it was applied at;
* ``cycle`` lines: one per fast cycle — time, mode, leg commands and read-backs (m), the
  realised end pose (m, m, rad), PSM amplitudes (m), latched fault names;
* a ``summary`` line at the end.

Any tool that reads JSON lines can read it (``jq``, pandas ``read_json(lines=True)``).
Replaying re-runs the scenario with the recorded inputs on the virtual clock and compares
every cycle bit for bit (:func:`replay`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import IO

FORMAT = "snakebed-recording/1"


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
    """Writes a recording; use as a context manager so the file is always closed."""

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


@dataclass(frozen=True)
class Recording:
    """A recording read back."""

    header: dict
    inputs: list[dict]
    cycles: list[dict]
    summary: dict | None


def read_recording(path: str | Path) -> Recording:
    """Read a JSON-lines recording (ValueError naming the line if it is malformed)."""
    header, inputs, cycles, summary = None, [], [], None
    with Path(path).open(encoding="utf-8") as fh:
        for lineno, line in enumerate(fh, start=1):
            try:
                rec = json.loads(line)
                kind = rec["type"]
            except (json.JSONDecodeError, KeyError, TypeError) as exc:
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
    return Recording(header, inputs, cycles, summary)
