"""Wire format shared by the MCAP log writer and reader: schemas, field names, record layout.

Every signal channel of a run log is a dynamically generated proto3 message
type whose fields are all ``repeated`` ``double`` or ``float`` (``t`` first,
always ``double``), stored as a FileDescriptorSet in the channel's schema so
any standard MCAP viewer can decode it. One message carries a batch of rows
(the rows that arrived together, at most :data:`MAX_ROWS_PER_MESSAGE`), column
by column: a message record costs 31 bytes of header and a 16-byte message
index entry, which per row at 1 kHz would be a third of the log. Events are
JSON with a JSON schema.

:class:`BatchLayout` is the byte layout of one MCAP message record carrying a
batch; it lets :mod:`rig.mcap_writer` encode whole blocks of rows with numpy.
:func:`decode_rows` is the generic (slow) protobuf decoder for messages the
reader's kernel does not take (another writer's, other field order).

This module is internal to ``rig.mcap_*``; the public API is :mod:`rig.mcap_log`.
"""

from __future__ import annotations

import re
import struct
from typing import Sequence

import numpy as np
from google.protobuf import descriptor_pb2
from mcap.opcode import Opcode
from mcap.records import Schema

__all__ = [
    "EVENTS_TOPIC", "EVENT_SCHEMA_NAME", "MAX_ROWS_PER_MESSAGE", "ROWS_METADATA", "EVENT_JSON_SCHEMA", "PROTO_PACKAGE", "MAGIC", "MSG_HEADER",
    "REC_HEADER", "REC_HDR", "varint", "field_identifier", "message_type_name", "signal_schema", "BatchLayout",
    "numeric_fields", "decode_rows",
]

EVENTS_TOPIC = "/events"
EVENT_SCHEMA_NAME = "rig.log.Event"
PROTO_PACKAGE = "rig.log"
MAGIC = bytes([137, 77, 67, 65, 80, 48, 13, 10])
MSG_HEADER = 22  # channel_id u16, sequence u32, log_time u64, publish_time u64
REC_HEADER = 9  # opcode u8, length u64
REC_HDR = struct.Struct("<BQ")  # the record header: opcode, length
#: the most rows one message carries (0.1 s at 1 kHz: a chunk's span in a real-time run)
MAX_ROWS_PER_MESSAGE = 100
#: name of the metadata record with the exact row count of every signal channel (written at close)
ROWS_METADATA = "rig.rows"

EVENT_JSON_SCHEMA = {
    "title": EVENT_SCHEMA_NAME,
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "run time [s]"},
        "kind": {"type": "string"},
        "message": {"type": "string"},
        "values": {"type": "object", "additionalProperties": {"type": ["number", "null"]}},
    },
    "required": ["t", "kind", "message", "values"],
}


# --------------------------------------------------------------------------- names and schemas
def varint(value: int) -> bytes:
    """Encode a non-negative integer as a protobuf base-128 varint (e.g. a field tag)."""
    out = bytearray()
    while True:
        byte = value & 0x7F
        value >>= 7
        if value:
            out.append(byte | 0x80)
        else:
            out.append(byte)
            return bytes(out)


def field_identifier(name: str, taken: set[str]) -> str:
    """Make a protobuf field identifier from a signal name, unique within ``taken``."""
    ident = re.sub(r"[^A-Za-z0-9_]", "_", name).strip("_") or "field"
    if ident[0].isdigit():
        ident = "_" + ident
    base, k = ident, 2
    # protobuf rejects fields whose JSON (camelCase) names collide: compare without "_", case-folded
    while ident.replace("_", "").lower() in taken:
        ident, k = f"{base}_{k}", k + 1
    taken.add(ident.replace("_", "").lower())
    return ident


def message_type_name(topic: str) -> str:
    """Make a protobuf message type name from a topic: ``"/model/state"`` -> ``"ModelState"``."""
    parts = [p for p in re.split(r"[^A-Za-z0-9]+", topic) if p]
    name = "".join(p[:1].upper() + p[1:] for p in parts) or "Channel"
    return ("M" + name) if name[0].isdigit() else name


def signal_schema(type_name: str, names: Sequence[str], widths: Sequence[int] | None = None) -> bytes:
    """Build the schema of a signal channel: a serialized FileDescriptorSet of one proto3 message.

    Every field is ``repeated`` (packed: proto3's default), so one message carries a batch of rows,
    column by column.

    Args:
        type_name: Message type name (unique within the log), placed in package ``rig.log``.
        names: Signal names in field-number order (``t`` first); they become fields numbered from 1,
            with identifiers made by :func:`field_identifier`.
        widths: Bytes per value of each field: 8 (``double``) or 4 (``float``); default all 8.

    Returns:
        The bytes to store as the MCAP schema data (encoding ``"protobuf"``).
    """
    widths = [8] * len(names) if widths is None else list(widths)
    taken: set[str] = set()
    msg = descriptor_pb2.DescriptorProto(name=type_name)
    for number, (name, width) in enumerate(zip(names, widths), start=1):
        ftype = descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE if width == 8 else \
            descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT
        msg.field.add(name=field_identifier(name, taken), number=number, type=ftype,
                      label=descriptor_pb2.FieldDescriptorProto.LABEL_REPEATED)
    fdp = descriptor_pb2.FileDescriptorProto(name=f"rig/log/{type_name}.proto", package=PROTO_PACKAGE,
                                             syntax="proto3")
    fdp.message_type.append(msg)
    return descriptor_pb2.FileDescriptorSet(file=[fdp]).SerializeToString()


# --------------------------------------------------------------------------- record layout
class BatchLayout:
    """Byte layout of one MCAP message record carrying ``rows`` rows of a channel, column by column.

    The record is ``[op u8, length u64, channel_id u16, sequence u32, log_time u64, publish_time u64]``
    followed by the protobuf message: per field, in number order, its tag (wire type 2), the byte length
    as a varint and ``rows`` packed little-endian values (``double`` or ``float``). That is exactly how
    protobuf encodes a message of packed repeated fields, so any protobuf runtime decodes it.

    Args:
        numbers: Protobuf field numbers, in wire order.
        widths: Bytes per value of each field (8 or 4).
        rows: Rows per message (>= 1).
    """

    def __init__(self, numbers: Sequence[int], widths: Sequence[int], rows: int):
        self.rows = int(rows)
        self.widths = [int(w) for w in widths]
        head = bytearray()
        self.data_offsets: list[int] = []
        pos = REC_HEADER + MSG_HEADER
        for num, width in zip(numbers, self.widths):
            pre = varint((num << 3) | 2) + varint(self.rows * width)
            head += pre
            pos += len(pre)
            self.data_offsets.append(pos)
            head += bytes(self.rows * width)
            pos += self.rows * width
        self.size = pos
        self.payload = bytes(head)  # the message with zero values

    def template(self, cid: int) -> np.ndarray:
        """One record as bytes with everything but times and values filled in."""
        rec = struct.pack("<BQHIQQ", int(Opcode.MESSAGE), self.size - REC_HEADER, cid, 0, 0, 0) + self.payload
        return np.frombuffer(rec, dtype="u1").copy()


# --------------------------------------------------------------------------- decoding helpers
def numeric_fields(schema: Schema) -> list[tuple[int, str, int]]:
    """``(number, name, width)`` of the message's fields, by number, if all are ``double`` (8) or
    ``float`` (4), singular or repeated; ``[]`` otherwise (a schema this reader does not decode)."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema.data)
    want = schema.name.lstrip(".")
    width = {descriptor_pb2.FieldDescriptorProto.TYPE_DOUBLE: 8, descriptor_pb2.FieldDescriptorProto.TYPE_FLOAT: 4}
    for fdp in fds.file:
        for msg in fdp.message_type:
            full = f"{fdp.package}.{msg.name}" if fdp.package else msg.name
            if full == want:
                if any(f.type not in width for f in msg.field):
                    return []
                return sorted((f.number, f.name, width[f.type]) for f in msg.field)
    return []


def _varint_at(data: bytes, pos: int) -> tuple[int, int]:
    """Read a protobuf varint at ``pos``; returns (value, position after it)."""
    value, shift = 0, 0
    while True:
        b = data[pos]
        pos += 1
        value |= (b & 0x7F) << shift
        shift += 7
        if not b & 0x80:
            return value, pos


def decode_rows(data: bytes, numbers: list[int], widths: list[int]) -> np.ndarray:
    """Generic protobuf decode of a message of ``double``/``float`` fields into rows ``(n, len(numbers))``.

    Packed and unpacked encodings are both accepted; a message whose fields are all singular values
    is one row (absent fields are 0.0, proto3). A field with fewer values than the longest is padded
    with NaN (another writer's message that does not hold whole rows).
    """
    col = {num: k for k, num in enumerate(numbers)}
    got: list[list[float]] = [[] for _ in numbers]
    pos, n = 0, len(data)
    while pos < n:
        key, pos = _varint_at(data, pos)
        number, wire = key >> 3, key & 7
        k = col.get(number)
        if wire == 1:
            if k is not None:
                got[k].append(struct.unpack_from("<d", data, pos)[0])
            pos += 8
        elif wire == 5:
            if k is not None:
                got[k].append(struct.unpack_from("<f", data, pos)[0])
            pos += 4
        elif wire == 0:
            _value, pos = _varint_at(data, pos)
        elif wire == 2:
            length, pos = _varint_at(data, pos)
            if k is not None:
                w = widths[k]
                if length % w:
                    raise ValueError(f"field {number}: {length} bytes is not a whole number of values")
                got[k].extend(struct.unpack_from(f"<{length // w}{'d' if w == 8 else 'f'}", data, pos))
            pos += length
        else:
            raise ValueError(f"unsupported protobuf wire type {wire}")
        if pos > n:
            raise ValueError("message ends inside a field")
    rows = max((len(g) for g in got), default=0) or 1
    out = np.full((rows, len(numbers)), np.nan)
    for k, g in enumerate(got):
        if not g and rows == 1:
            out[0, k] = 0.0
        else:
            out[:len(g), k] = g
    return out
