"""The ``snakebed.Cycle`` protobuf message: one fast cycle, as replay compares it.

Its fields are those of the JSON-lines ``cycle`` record
(:func:`console.headless.recorder.cycle_record`), the arrays as packed doubles, so a cycle
is stored bit for bit (no decimal round trip) in about a tenth of the time JSON takes::

    message Cycle {
      double t = 1;                        // controller time (s)
      uint64 cycle = 2;                    // fast-cycle counter
      string mode = 3;
      repeated double legs_commanded = 4;  // (n_bays * 3,) m, bay-major
      repeated double legs_measured = 5;   // (n_bays * 3,) m
      repeated double end_pose = 6;        // (3,) x m, y m, θ rad
      repeated double psm = 7;             // PSM amplitudes (m)
      repeated string faults = 8;          // latched fault names
    }

:func:`encode_cycle` writes the wire bytes directly (a few ``tobytes`` calls: the fast
loop pays for this); :func:`decode_cycle` parses them with the protobuf runtime into the
same dict as the JSON-lines record.
"""

from __future__ import annotations

import struct

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

NAME = "snakebed.Cycle"
_F = descriptor_pb2.FieldDescriptorProto


def _file() -> descriptor_pb2.FileDescriptorProto:
    fdp = descriptor_pb2.FileDescriptorProto(
        name="snakebed/Cycle.proto", package="snakebed", syntax="proto3"
    )
    msg = fdp.message_type.add(name="Cycle")
    rep, opt = _F.LABEL_REPEATED, _F.LABEL_OPTIONAL
    for number, (name, kind, label) in enumerate(
        (
            ("t", _F.TYPE_DOUBLE, opt),
            ("cycle", _F.TYPE_UINT64, opt),
            ("mode", _F.TYPE_STRING, opt),
            ("legs_commanded", _F.TYPE_DOUBLE, rep),
            ("legs_measured", _F.TYPE_DOUBLE, rep),
            ("end_pose", _F.TYPE_DOUBLE, rep),
            ("psm", _F.TYPE_DOUBLE, rep),
            ("faults", _F.TYPE_STRING, rep),
        ),
        start=1,
    ):
        msg.field.add(name=name, number=number, type=kind, label=label, json_name=name)
    return fdp


FILE = _file()
_pool = descriptor_pool.DescriptorPool()
_pool.Add(FILE)
Cycle = message_factory.GetMessageClass(_pool.FindMessageTypeByName(NAME))


def descriptor_set() -> bytes:
    """The FileDescriptorSet of ``snakebed.Cycle`` (the MCAP schema's data)."""
    return descriptor_pb2.FileDescriptorSet(file=[FILE]).SerializeToString()


def _varint(n: int) -> bytes:
    out = bytearray()
    while True:
        b = n & 0x7F
        n >>= 7
        if n:
            out.append(b | 0x80)
        else:
            out.append(b)
            return bytes(out)


_T = struct.Struct("<Bd")
_PREFIXES: dict[tuple[int, int], bytes] = {}  # (tag, length): tag and length varint


def _prefix(tag: int, n: int) -> bytes:
    """A length-delimited field's tag and length (cached: the lengths hardly vary)."""
    key = (tag, n)
    p = _PREFIXES.get(key)
    if p is None:
        p = _PREFIXES[key] = bytes((tag,)) + _varint(n)
    return p


def _packed(tag: int, values) -> bytes:
    data = np.ascontiguousarray(values, dtype="<f8").tobytes()
    return _prefix(tag, len(data)) + data


def _string(tag: int, text: str) -> bytes:
    data = text.encode()
    return _prefix(tag, len(data)) + data


def encode_cycle(t, cycle, mode, legs_commanded, legs_measured, end_pose, psm, faults) -> bytes:
    """Wire bytes of one cycle; arrays (any shape) are flattened in C order."""
    parts = [
        _T.pack(0x09, t),
        b"\x10",
        _varint(int(cycle)),
        _string(0x1A, mode),
        _packed(0x22, legs_commanded),
        _packed(0x2A, legs_measured),
        _packed(0x32, end_pose),
        _packed(0x3A, psm),
    ]
    parts += [_string(0x42, name) for name in faults]
    return b"".join(parts)


def encode_frame(f) -> bytes:
    """:func:`encode_cycle` of a :class:`~console.runtime.publisher.Frame`."""
    return encode_cycle(
        f.t, f.cycle, f.mode, f.legs_cmd, f.chain.legs, f.chain.frames[-1], f.psm_amplitudes,
        [fault.name for fault in f.faults],
    )  # fmt: skip


def encode_record(rec: dict) -> bytes:
    """:func:`encode_cycle` of a JSON-lines ``cycle`` record."""
    return encode_cycle(
        rec["t"], rec["cycle"], rec["mode"], rec["legs_commanded"], rec["legs_measured"],
        rec["end_pose"], rec["psm"], rec["faults"],
    )  # fmt: skip


def decode_cycle(data: bytes) -> dict:
    """The JSON-lines ``cycle`` record of wire bytes (floats exactly as written)."""
    m = Cycle.FromString(data)
    return {
        "type": "cycle",
        "t": m.t,
        "cycle": m.cycle,
        "mode": m.mode,
        "legs_commanded": list(m.legs_commanded),
        "legs_measured": list(m.legs_measured),
        "end_pose": list(m.end_pose),
        "psm": list(m.psm),
        "faults": list(m.faults),
    }
