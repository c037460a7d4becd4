"""MCAP run-log reader: :func:`read_log`, :class:`LogData`, :class:`ChannelData`.

Reading walks the file's records in order, so a file whose writer was killed
(no footer, a half-written chunk) still yields everything up to the last
complete chunk; such a log is flagged ``truncated``. A chunk whose data is cut
short, fails to decompress or fails its CRC is skipped (and the log flagged).

Fast path, for logs of any length: the output arrays of every signal channel
are allocated once (exact row counts from the writer's metadata record in the
summary; else the message counts of the summary's statistics or, in a
truncated file, of the message indexes; grown if those fall short), chunks are
decompressed into one buffer per batch of ~16 MB, and a compiled kernel
(:func:`_decode_batch`, numba) walks the batch's records and parses each
message's protobuf fields (``double`` or ``float``, packed batches of rows as
:mod:`rig.mcap_writer` writes them, or one row of singular fields as older
logs and other writers have them) straight into its channel's float64 arrays.
Whatever the kernel does not handle comes back to Python: schema and channel
records inside chunks, events (JSON), and messages that do not fit (fields
missing, other wire types), which fall back to a generic protobuf decode.
"""

from __future__ import annotations

import json
import os
import struct
import zlib
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.records import Channel, Metadata, Schema, Statistics
from llvmlite import ir
from numba import njit, types
from numba.extending import intrinsic

from rig.mcap_schema import (EVENT_SCHEMA_NAME, EVENTS_TOPIC, MAGIC, MSG_HEADER, REC_HDR, REC_HEADER,
                             ROWS_METADATA, decode_rows, numeric_fields)

__all__ = ["ChannelData", "LogData", "read_log"]

# record opcodes (MCAP spec)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
_STATISTICS, _METADATA, _METADATA_INDEX = 11, 12, 13
_FOOTER_LEN = 20  # summary_start u64, summary_offset_start u64, summary_crc u32
_LOG_TIME = REC_HEADER + 6  # offset of log_time in a message record
#: decompressed bytes decoded per kernel call
_BATCH_BYTES = 16 << 20
#: threads decompressing batches (while the reading thread decodes)
_WORKERS = max(1, min(2, (os.cpu_count() or 1) - 1))
#: a chunk claiming more than this many bytes uncompressed is treated as damaged
_MAX_CHUNK = 1 << 31
#: rows per message assumed when allocating without exact row counts (a real-time logger's blocks at 1 kHz)
_HINT_ROWS = 10
#: slot codes of channels in the kernel's table
_UNKNOWN, _SKIP, _OTHER = -1, -2, -3
#: kernel results
_DONE, _NEED_PY, _FULL, _OTHER_FULL = 0, 1, 2, 3


@dataclass
class ChannelData:
    """The rows of one signal channel.

    Attributes:
        topic: MCAP topic.
        signals: Signal names, without ``t``.
        units: Unit per signal name (and ``"t": "s"``).
        t: Row times [s], shape ``(n,)``.
        values: Shape ``(n, m)``, columns in ``signals`` order (float64, whatever the storage).
        precision: How the values were stored: ``"float64"`` or ``"float32"`` (``t`` is always float64).
    """

    topic: str
    signals: list[str]
    units: dict[str, str]
    t: np.ndarray
    values: np.ndarray
    precision: str = "float64"

    def as_stored(self, values: np.ndarray) -> np.ndarray:
        """``values`` rounded the way this channel stores them (float64 out): a float64 computation of
        the same signals compares bit for bit with the log only after this."""
        values = np.asarray(values, dtype=np.float64)
        return values.astype(np.float32).astype(np.float64) if self.precision == "float32" else values

    def __getitem__(self, name: str) -> np.ndarray:
        if name == "t":
            return self.t
        try:
            return self.values[:, self.signals.index(name)]
        except ValueError:
            raise KeyError(f"signal {name!r} not in channel {self.topic!r}; available: {self.signals}") from None

    def __len__(self) -> int:
        return int(self.t.shape[0])


@dataclass
class LogData:
    """Everything read from one log.

    Attributes:
        path: The file read.
        channels: Signal channels by topic.
        events: ``{"t", "kind", "message", "values"}`` dicts sorted by ``t``.
        metadata: Metadata records by name.
        truncated: True if the file had no valid footer or ended mid-record (writer killed).
    """

    path: Path
    channels: dict[str, ChannelData]
    events: list[dict] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    truncated: bool = False

    def signal(self, name: str) -> tuple[np.ndarray, np.ndarray, str]:
        """Find a signal in any channel.

        Args:
            name: Signal name, e.g. ``"em/speed"``.

        Returns:
            ``(t, values, unit)`` of the first channel that has it.

        Raises:
            KeyError: No channel has the signal (the message lists the available ones).
        """
        for ch in self.channels.values():
            if name in ch.signals:
                return ch.t, ch[name], ch.units.get(name, "")
        raise KeyError(f"signal {name!r} not in log {self.path}; available: {self.signal_names()}")

    def has(self, name: str) -> bool:
        """Return True if any channel has the signal ``name``."""
        return any(name in ch.signals for ch in self.channels.values())

    def signal_names(self) -> list[str]:
        """Return all signal names of all channels (without ``t``), in channel order."""
        return [s for ch in self.channels.values() for s in ch.signals]


# --------------------------------------------------------------------------- the kernel
@intrinsic
def _u64(typingctx, buf, pos):  # pragma: no cover - compiled
    """The little-endian 8 bytes at ``buf[pos:]`` (a uint8 array) as an int64: one unaligned load."""
    sig = types.int64(buf, types.intp)

    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(array.data, [args[1]]), ir.IntType(64).as_pointer())
        return builder.load(ptr, align=1)

    return sig, codegen


@intrinsic
def _store(typingctx, addr, value):  # pragma: no cover - compiled
    """Store the int64 ``value`` at the (8-aligned) address ``addr``."""
    sig = types.void(types.int64, types.int64)

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.IntType(64).as_pointer())
        builder.store(args[1], ptr, align=8)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def _f32(typingctx, buf, pos):  # pragma: no cover - compiled
    """The little-endian float32 at ``buf[pos:]`` (a uint8 array), widened to float64: one unaligned load."""
    sig = types.float64(buf, types.intp)

    def codegen(context, builder, signature, args):
        array = context.make_array(signature.args[0])(context, builder, args[0])
        ptr = builder.bitcast(builder.gep(array.data, [args[1]]), ir.FloatType().as_pointer())
        return builder.fpext(builder.load(ptr, align=1), ir.DoubleType())

    return sig, codegen


@intrinsic
def _store_f64(typingctx, addr, value):  # pragma: no cover - compiled
    """Store the float64 ``value`` at the (8-aligned) address ``addr``."""
    sig = types.void(types.int64, types.float64)

    def codegen(context, builder, signature, args):
        ptr = builder.inttoptr(args[0], ir.DoubleType().as_pointer())
        builder.store(args[1], ptr, align=8)
        return context.get_dummy_value()

    return sig, codegen


@njit(cache=True, nogil=True, inline="always")
def _varint(buf, p, end):  # pragma: no cover - compiled
    """A protobuf varint at ``buf[p:end]``: ``(value, position after it)``; position -1 if malformed."""
    value = np.int64(0)
    shift = 0
    while p < end and shift < 63:
        b = np.int64(buf[p])
        p += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, p
        shift += 7
    return value, -1


@njit(cache=True, nogil=True)
def _decode_batch(buf, starts, ends, ci, pos, slot_of_cid, f_base, f_max, f_dst, f_width, f_mark, n_fields,
                  has_t, n_vals, t_addr, v_addr, rows, caps, other, state):  # pragma: no cover - compiled
    """Walk the records of chunks ``ci..`` of ``buf`` from ``pos``; copy each message's rows into its arrays.

    ``starts``/``ends``: each chunk's records in ``buf``. Per channel id, ``slot_of_cid`` is a slot (>= 0: a
    channel of doubles/floats), or _UNKNOWN / _SKIP / _OTHER (its messages go to ``other`` for Python). For
    slot ``s`` and field number ``k <= f_max[s]``, ``f_dst[f_base[s] + k]`` is where the field goes (-1:
    ``t``; >= 0: that value column; -3: not a field of the schema) and ``f_width[...]`` its width (8 double,
    4 float). A message fits if it holds each of the ``n_fields[s]`` fields exactly once, packed (wire type
    2, all with the same number of values) or singular (wire type 1/5: one row), and nothing else; its
    rows go to rows ``rows[s]..`` of the slot's ``t`` and (row-major) ``values`` arrays at ``t_addr[s]`` and
    ``v_addr[s]``, which have room for ``caps[s]`` rows (checked before every message: the kernel writes
    nowhere else). A slot without a ``t`` field (``has_t[s] == 0``) takes the log time of one-row
    messages as ``t``. Messages that do not fit are listed in ``other`` as (channel id,
    position, length); ``state[0]`` counts them, ``state[1]`` counts damaged chunks (a record running
    past the chunk's end: the rest of that chunk is dropped), ``state[2]`` numbers messages (for
    ``f_mark``, which catches a field given twice).

    Returns:
        ``(status, ci, pos, arg)``: _DONE; _NEED_PY (the record at ``pos`` is for Python: a schema, a
        channel, a message of an unknown channel); _FULL (slot ``arg`` has no room for the message at
        ``pos``); _OTHER_FULL (``other`` is full).
    """
    n_chunks = starts.shape[0]
    while ci < n_chunks:
        end = ends[ci]
        if pos < starts[ci]:
            pos = starts[ci]
        while pos < end:
            if pos + 9 > end:
                state[1] += 1
                break
            op = buf[pos]
            length = _u64(buf, pos + 1)
            nxt = pos + 9 + length
            if length < 0 or nxt > end:
                state[1] += 1
                break
            if op == 5 and length >= 22:  # (a shorter message record is malformed: skipped)
                cid = np.int64(buf[pos + 9]) | (np.int64(buf[pos + 10]) << 8)
                s = slot_of_cid[cid]
                if s == -2:
                    pos = nxt
                    continue
                if s == -1:
                    return 1, ci, pos, 0
                fits = s >= 0
                count = 0
                row = 0
                p = pos + 31
                if fits:  # the number of rows, from the first field
                    key, q = _varint(buf, p, nxt)
                    k = key >> 3
                    if q < 0 or k > f_max[s] or f_dst[f_base[s] + k] == -3:
                        fits = False
                    elif key & 7 == 2:
                        nbytes, q = _varint(buf, q, nxt)
                        w = f_width[f_base[s] + k]
                        count = nbytes // w
                        fits = q >= 0 and count > 0 and count * w == nbytes
                    else:
                        count = 1
                    if has_t[s] == 0 and count != 1:
                        fits = False  # no t field: one row per message (its log time)
                if fits:
                    row = rows[s]
                    if row + count > caps[s]:
                        return 2, ci, pos, s
                    serial = state[2] + 1
                    state[2] = serial
                    seen = 0
                    base = f_base[s]
                    nv = n_vals[s]
                    while p < nxt:
                        key, p = _varint(buf, p, nxt)
                        k = key >> 3
                        if p < 0 or k > f_max[s] or f_dst[base + k] == -3 or f_mark[base + k] == serial:
                            fits = False
                            break
                        f_mark[base + k] = serial
                        w = f_width[base + k]
                        wire = key & 7
                        if wire == 2:
                            nbytes, p = _varint(buf, p, nxt)
                            if p < 0 or nbytes != count * w:
                                fits = False
                                break
                        elif (wire == 1 and w == 8) or (wire == 5 and w == 4):
                            if count != 1:
                                fits = False
                                break
                        else:
                            fits = False
                            break
                        if p + count * w > nxt:
                            fits = False
                            break
                        d = f_dst[base + k]
                        for j in range(count):
                            at = t_addr[s] + 8 * (row + j) if d < 0 else v_addr[s] + 8 * (nv * (row + j) + d)
                            if w == 8:
                                _store(at, _u64(buf, p))
                            else:
                                _store_f64(at, _f32(buf, p))
                            p += w
                        seen += 1
                    if fits and seen == n_fields[s] and p == nxt:
                        if has_t[s] == 0:  # no t field: the log time [ns] (converted later)
                            _store(t_addr[s] + 8 * row, _u64(buf, pos + 9 + 14))
                    else:
                        fits = False
                if not fits:
                    k = state[0]
                    if k >= other.shape[0]:
                        return 3, ci, pos, 0
                    other[k, 0] = cid
                    other[k, 1] = pos
                    other[k, 2] = length
                    state[0] = k + 1
                    pos = nxt
                    continue
                rows[s] = row + count
            elif op == 3 or op == 4:
                return 1, ci, pos, 0
            pos = nxt
        ci += 1
        if ci < n_chunks:
            pos = starts[ci]
    return 0, ci, pos, 0


# --------------------------------------------------------------------------- per-channel state
class _Acc:
    """Per-channel state while reading: the kind, and for channels of doubles the output arrays."""

    def __init__(self, channel: Channel, schema: Schema | None, hint: int):
        self.channel = channel
        self.kind = "skip"
        self.odd: list[tuple[int, bytes]] = []  # (log_time, payload) not in the fixed layout
        self.raw: list[bytes] = []  # json payloads
        if channel.topic == EVENTS_TOPIC or (schema is not None and schema.name == EVENT_SCHEMA_NAME):
            if channel.message_encoding == "json":
                self.kind = "events"
            return
        if channel.message_encoding != "protobuf" or schema is None or schema.encoding != "protobuf":
            return
        try:
            fields = numeric_fields(schema)
        except Exception:  # noqa: BLE001 - a schema we cannot use: skip the channel
            return
        if not fields:
            return
        self.kind = "doubles"
        self.numbers = [num for num, _, _ in fields]
        self.widths = [w for _, _, w in fields]
        names = [name for _, name, _ in fields]
        units = [""] * len(names)
        try:
            meta_names = json.loads(channel.metadata.get("signals", "null"))
            meta_units = json.loads(channel.metadata.get("units", "null"))
            if isinstance(meta_names, list) and len(meta_names) == len(names):
                names = [str(x) for x in meta_names]
            if isinstance(meta_units, list) and len(meta_units) == len(names):
                units = [str(x) for x in meta_units]
        except (TypeError, ValueError):
            pass
        self.names, self.units = names, units
        m = len(names)
        self.ti = names.index("t") if "t" in names else None
        self.keep = [k for k in range(m) if k != self.ti]
        # per field number: where it goes (-1: t; column; -3: not a field) and its width
        self.f_max = max(self.numbers)
        self.f_dst = [-3] * (self.f_max + 1)
        self.f_width = [8] * (self.f_max + 1)
        for k, (num, width) in enumerate(zip(self.numbers, self.widths)):
            self.f_dst[num] = -1 if k == self.ti else self.keep.index(k)
            self.f_width[num] = width
        self.rows = 0
        try:
            self.alloc(max(int(hint), 0))
        except (MemoryError, ValueError, OverflowError):  # a count no file of this size can hold
            self.alloc(0)

    def alloc(self, cap: int) -> None:
        """Allocate room for ``cap`` rows."""
        self.t = np.empty(cap, dtype=np.float64)
        self.vals = np.empty((cap, len(self.keep)), dtype=np.float64)
        self.cap = cap

    def grow(self, cap: int) -> None:
        """Make room for ``cap`` rows keeping the rows read so far (``ndarray.resize``: a copy, new rows
        zeroed). Only when the row counts fell short: never for a file with a summary, for a truncated
        one only without message indexes. Nothing else refers to the arrays while reading (the kernel
        gets their addresses anew after this)."""
        self.t.resize(cap, refcheck=False)
        self.vals.resize((cap, len(self.keep)), refcheck=False)
        self.cap = cap

    def finish(self) -> ChannelData | None:
        if self.kind != "doubles":
            return None
        n = self.rows
        t, vals = self.t[:n], self.vals[:n]
        if self.ti is None:
            t = t.view(np.int64) / 1e9  # the kernel stored log times [ns]
        if self.odd:
            decoded, t_extra = [], []
            for lt, payload in self.odd:
                try:
                    got = decode_rows(payload, self.numbers, self.widths)
                except (ValueError, IndexError, struct.error):
                    continue  # a message we cannot parse: dropped (the kernel flags damage elsewhere)
                decoded.append(got)
                t_extra.append(np.full(len(got), lt / 1e9) if self.ti is None else got[:, self.ti])
            extra = np.concatenate(decoded) if decoded else np.empty((0, len(self.names)))
            t_extra = np.concatenate(t_extra) if t_extra else np.empty(0)
            t = np.concatenate([t, t_extra])
            vals = np.concatenate([vals, extra[:, np.asarray(self.keep, dtype=np.intp)]])
        if t.shape[0] > 1 and np.any(t[1:] < t[:-1]):
            order = np.argsort(t, kind="stable")
            t, vals = t[order], vals[order]
        signals = [self.names[k] for k in self.keep]
        units = {self.names[k]: self.units[k] for k in range(len(self.names))}
        precision = "float32" if any(self.widths[k] == 4 for k in self.keep) else "float64"
        return ChannelData(topic=self.channel.topic, signals=signals, units=units, t=t, values=vals,
                           precision=precision)


def _inflate(pending: list[tuple[str, memoryview, int, int]],
             buf: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Decompress and check chunks into one buffer: ``(buf, starts, ends, damaged)`` (a worker thread's job).

    Args:
        pending: ``(compression, data, uncompressed size, crc)`` per chunk.
        buf: A buffer to reuse if it is large enough.

    A chunk that fails to decompress, fails its CRC or is larger than it says is left out (``damaged``).
    """
    import zstandard

    zstd = zstandard.ZstdDecompressor()
    total = sum(size for _, _, size, _ in pending)
    if buf is None or buf.shape[0] < total:
        buf = np.empty(max(total, _BATCH_BYTES + (1 << 20)), dtype=np.uint8)
    view = memoryview(buf)
    starts, ends = [], []
    pos = 0
    damaged = False
    for compression, data, size, crc in pending:
        try:
            if compression == "zstd":  # straight into the buffer
                reader = zstd.stream_reader(data, read_size=max(len(data), 1), read_across_frames=False)
                n = 0
                while n < size:
                    got = reader.readinto(view[pos + n:pos + size])
                    if not got:
                        break
                    n += got
                if n == size and reader.read(1):
                    raise ValueError("chunk larger than its uncompressed size")
            else:
                out = _decompress(compression, data, size)
                n = len(out)
                if n > size:
                    raise ValueError("chunk larger than its uncompressed size")
                buf[pos:pos + n] = np.frombuffer(out, dtype=np.uint8)
            if crc and zlib.crc32(view[pos:pos + n]) != crc:
                raise ValueError("chunk CRC mismatch")
        except Exception:  # noqa: BLE001 - a damaged chunk: skip it, keep reading
            damaged = True
            continue
        starts.append(pos)
        ends.append(pos + n)
        pos += n
    return buf, np.array(starts, dtype=np.int64), np.array(ends, dtype=np.int64), damaged


def _decompress(compression: str, data, size: int) -> bytes:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(data, max_output_size=size)
    if compression == "lz4":
        import lz4.frame

        return lz4.frame.decompress(data)
    if compression == "":
        return bytes(data)
    raise ValueError(f"unsupported chunk compression {compression!r}")


class _LogReader:
    """The state of one read: schemas, channels, metadata, the kernel's tables and the pending chunks."""

    def __init__(self, hints: dict[int, int], slack: int = 0, rows: dict[str, int] | None = None) -> None:
        self.hints = hints   # messages per channel id
        self.slack = slack   # rows the hints may not cover
        self.rows_by_topic = rows or {}
        self.schemas: dict[int, Schema] = {}
        self.accs: dict[int, _Acc] = {}
        self.metadata: dict[str, dict[str, str]] = {}
        self.damaged = False
        self.slots: list[_Acc] = []
        self.slot_of_cid = np.full(1 << 16, _UNKNOWN, dtype=np.int64)
        self.other = np.empty((4096, 3), dtype=np.int64)
        self.state = np.zeros(3, dtype=np.int64)
        self.pending: list[tuple[str, memoryview, int, int]] = []  # (compression, data, size, crc)
        self.pending_bytes = 0
        self.pool: ThreadPoolExecutor | None = None
        self.inflight: deque[Future] = deque()  # batches being decompressed, in file order
        self.spare: list[np.ndarray] = []  # batch buffers decoded and free again
        self._tables()

    # ------------------------------------------------------------------ records
    def schema(self, rec: Schema) -> None:
        self.schemas[rec.id] = rec

    def channel(self, rec: Channel) -> None:
        if rec.id in self.accs:
            return
        if rec.topic in self.rows_by_topic:    # exact, from the writer
            hint = self.rows_by_topic[rec.topic]
        else:   # messages times rows per message (at most 10: grown if short)
            try:
                per = min(max(int(rec.metadata.get("max_rows_per_message", "1")), 1), _HINT_ROWS)
            except ValueError:
                per = 1
            hint = self.hints.get(rec.id, 0) * per + self.slack
        acc = _Acc(rec, self.schemas.get(rec.schema_id), hint)
        self.accs[rec.id] = acc
        if acc.kind == "doubles":
            self.slot_of_cid[rec.id] = len(self.slots)
            self.slots.append(acc)
            self._tables()
        else:
            self.slot_of_cid[rec.id] = _OTHER if acc.kind == "events" else _SKIP

    def message(self, cid: int, log_time: int, data: bytes) -> None:
        """A message outside any chunk (unchunked files)."""
        acc = self.accs.get(cid)
        if acc is None or acc.kind == "skip":
            return
        if acc.kind == "events":
            acc.raw.append(data)
        else:
            acc.odd.append((log_time, data))

    # ------------------------------------------------------------------ the kernel's tables
    def _tables(self) -> None:
        """Flatten the slots' layouts into the kernel's arrays (again after a channel or a reallocation)."""
        slots = self.slots
        i64 = np.int64
        self.f_base = np.cumsum([0] + [a.f_max + 1 for a in slots]).astype(i64)
        self.f_max = np.array([a.f_max for a in slots], dtype=i64)
        self.f_dst = np.array([d for a in slots for d in a.f_dst], dtype=i64)
        self.f_width = np.array([w for a in slots for w in a.f_width], dtype=i64)
        self.f_mark = np.zeros(max(int(self.f_base[-1]), 1), dtype=i64)
        self.n_fields = np.array([len(a.numbers) for a in slots], dtype=i64)
        self.has_t = np.array([0 if a.ti is None else 1 for a in slots], dtype=i64)
        self.n_vals = np.array([len(a.keep) for a in slots], dtype=i64)
        self.caps = np.array([a.cap for a in slots], dtype=i64)
        self.rows = np.array([a.rows for a in slots], dtype=i64)
        # where the kernel writes (the arrays stay referenced by their _Acc; a reallocation rebuilds this)
        self.t_addr = np.array([a.t.ctypes.data for a in slots], dtype=i64)
        self.v_addr = np.array([a.vals.ctypes.data for a in slots], dtype=i64)

    def _sync_rows(self) -> None:
        for a, n in zip(self.slots, self.rows.tolist()):
            a.rows = n

    # ------------------------------------------------------------------ chunks
    def chunk(self, body: memoryview) -> None:
        """A chunk record's body: queued, decoded with the next batch."""
        _start, _end, size, crc, clen = struct.unpack_from("<QQQII", body, 0)
        compression = bytes(body[32:32 + clen]).decode()
        (dlen,) = struct.unpack_from("<Q", body, 32 + clen)
        data = body[40 + clen:40 + clen + dlen]
        if len(data) != dlen or size > _MAX_CHUNK:
            self.damaged = True
            return
        self.pending.append((compression, data, size, crc))
        self.pending_bytes += size
        if self.pending_bytes >= _BATCH_BYTES:
            self.flush()

    def flush(self, last: bool = False) -> None:
        """Decode the queued chunks: worker threads decompress the next batches while this one is decoded.

        Args:
            last: Also wait for every batch in flight (at the end of the file).
        """
        if self.pending:
            pending, self.pending, self.pending_bytes = self.pending, [], 0
            if self.pool is None:
                self.pool = ThreadPoolExecutor(max_workers=_WORKERS, thread_name_prefix="rig-mcap-inflate")
            buf = self.spare.pop() if self.spare else None
            self.inflight.append(self.pool.submit(_inflate, pending, buf))
        while self.inflight and (last or len(self.inflight) > _WORKERS):
            self._decode_inflated(self.inflight.popleft().result())

    def close(self) -> None:
        if self.pool is not None:
            self.pool.shutdown(wait=True, cancel_futures=True)
            self.pool = None
        self.inflight.clear()
        self.spare.clear()

    def _decode_inflated(self, inflated: tuple[np.ndarray, np.ndarray, np.ndarray, bool]) -> None:
        buf, starts, ends, damaged = inflated
        self.damaged |= damaged
        if len(starts):
            self._decode(buf, starts, ends)
        self.spare.append(buf)  # reused by a later batch (no fresh pages per batch)

    def _decode(self, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray) -> None:
        ci, pos = 0, int(starts[0])
        while True:
            status, ci, pos, arg = _decode_batch(
                buf, starts, ends, ci, pos, self.slot_of_cid, self.f_base, self.f_max, self.f_dst, self.f_width,
                self.f_mark, self.n_fields, self.has_t, self.n_vals, self.t_addr, self.v_addr, self.rows,
                self.caps, self.other, self.state)
            if status == _DONE:
                break
            if status == _NEED_PY:
                op, length = REC_HDR.unpack_from(buf, pos)
                body = buf[pos + REC_HEADER:pos + REC_HEADER + length].tobytes()
                try:
                    if op == _CHANNEL:
                        self._sync_rows()
                        self.channel(Channel.read(ReadDataStream(BytesIO(body))))
                    elif op == _SCHEMA:
                        self.schema(Schema.read(ReadDataStream(BytesIO(body))))
                    else:  # a message of a channel never announced: ignored
                        cid = body[0] | (body[1] << 8)
                        if cid not in self.accs:
                            self.slot_of_cid[cid] = _SKIP
                except (struct.error, ValueError, UnicodeDecodeError, IndexError):
                    self.damaged = True     # a record we cannot parse: skipped
                pos += REC_HEADER + length
            elif status == _FULL:
                self._sync_rows()
                acc = self.slots[arg]  # the counts fell short (no summary; chunks without message index)
                acc.grow(acc.cap + max(acc.cap // 4, 4096))  # (resize zero-fills the new rows)
                self._tables()
            elif status == _OTHER_FULL:
                self._take_other(buf)
        self._take_other(buf)
        self._sync_rows()
        if self.state[1]:
            self.damaged = True
            self.state[1] = 0

    def _take_other(self, buf: np.ndarray) -> None:
        """Hand the messages the kernel listed to their channels (events, rows outside the fixed layout)."""
        n = int(self.state[0])
        for cid, pos, length in self.other[:n].tolist():
            acc = self.accs.get(cid)
            if acc is None or acc.kind == "skip":
                continue
            payload = buf[pos + REC_HEADER + MSG_HEADER:pos + REC_HEADER + length].tobytes()
            if acc.kind == "events":
                acc.raw.append(payload)
            else:
                log_time = int(buf[pos + _LOG_TIME:pos + _LOG_TIME + 8].view("<u8")[0])
                acc.odd.append((log_time, payload))
        self.state[0] = 0


# --------------------------------------------------------------------------- the file
def _summary_counts(fh: BinaryIO, size: int) -> tuple[dict[int, int], dict[str, int]] | None:
    """``(message counts per channel id, row counts per topic)`` from the summary: its statistics and
    the writer's :data:`rig.mcap_schema.ROWS_METADATA` record (``{}`` if it has none); None without a
    valid summary."""
    tail_len = REC_HEADER + _FOOTER_LEN + len(MAGIC)
    if size < len(MAGIC) + tail_len:
        return None
    fh.seek(size - tail_len)
    tail = fh.read(tail_len)
    op, length = REC_HDR.unpack_from(tail, 0)
    if tail[-len(MAGIC):] != MAGIC or op != _FOOTER or length != _FOOTER_LEN:
        return None
    summary_start, _offsets_start, _crc = struct.unpack_from("<QQI", tail, REC_HEADER)
    footer_pos = size - tail_len
    if not len(MAGIC) <= summary_start <= footer_pos:
        return None
    fh.seek(summary_start)
    section = fh.read(footer_pos - summary_start)   # chunk indexes: ~100 bytes per 0.1 s of a run
    counts: dict[int, int] | None = None
    rows: dict[str, int] = {}
    pos = 0
    while pos + REC_HEADER <= len(section):
        op, length = REC_HDR.unpack_from(section, pos)
        body = section[pos + REC_HEADER:pos + REC_HEADER + length]
        if op == _STATISTICS:
            counts = dict(Statistics.read(ReadDataStream(BytesIO(body))).channel_message_counts)
        elif op == _METADATA_INDEX and length >= 20:
            offset, rec_len, name_len = struct.unpack_from("<QQI", body, 0)
            if bytes(body[20:20 + name_len]) == ROWS_METADATA.encode() and offset + rec_len <= footer_pos:
                fh.seek(offset + REC_HEADER)
                meta = Metadata.read(ReadDataStream(BytesIO(fh.read(max(rec_len - REC_HEADER, 0)))))
                rows = {str(k): int(v) for k, v in meta.metadata.items() if str(v).isdigit()}
        pos += REC_HEADER + length
    return None if counts is None else (counts, rows)


def _index_counts(fh: BinaryIO, size: int) -> tuple[dict[int, int], int]:
    """Row counts for a file without a summary: ``(counts per channel id, slack)``.

    The counts come from the message-index records (messages); ``slack`` bounds the rows per channel
    of the complete chunks they do not cover (none follow the chunk, or the file ends among them): a
    chunk's uncompressed size over the smallest row (its ``t``). Room for the slack is allocated but,
    unused, never touched (not resident).
    """
    counts: dict[int, int] = {}
    least = 8  # the smallest row: its t
    slack = 0
    last = 0  # uncompressed size of the last complete chunk while only message indexes followed it
    indexed = False  # ... and whether any did
    pos = len(MAGIC)
    fh.seek(pos)
    footer = False
    while pos + REC_HEADER <= size:
        head = fh.read(REC_HEADER)
        if len(head) < REC_HEADER:
            break
        op, length = REC_HDR.unpack(head)
        end = pos + REC_HEADER + length
        if end > size:  # the file ends inside this record
            break
        if op == _MESSAGE_INDEX and length >= 6:
            cid, entries = struct.unpack("<HI", fh.read(6))
            counts[cid] = counts.get(cid, 0) + entries // 16
            indexed = True
            fh.seek(length - 6, 1)
        elif op == _FOOTER:
            footer = True
            break
        else:
            if last and not indexed:  # a chunk without message indexes
                slack += last // least
            last, indexed = 0, False
            if op == _CHUNK and length >= 24:
                last = struct.unpack("<QQQ", fh.read(24))[2]
                fh.seek(length - 24, 1)
            else:
                fh.seek(length, 1)
        pos = end
    if last and not footer:  # the file ends after a chunk, maybe among its message indexes
        slack += last // least
    return counts, slack


def _walk(fh: BinaryIO, size: int, state: _LogReader) -> bool:
    """Read every record after the magic; returns True if the file ends with a valid footer and magic."""
    fh.seek(len(MAGIC))
    pos = len(MAGIC)
    read = fh.read
    while True:
        head = read(REC_HEADER)
        if len(head) < REC_HEADER:
            return False
        op, length = REC_HDR.unpack(head)
        end = pos + REC_HEADER + length
        if end > size:
            return False
        if op == _MESSAGE_INDEX or (op not in (_CHUNK, _MESSAGE, _CHANNEL, _SCHEMA, _METADATA, _FOOTER)):
            fh.seek(length, 1)
            pos = end
            continue
        body = read(length)
        if len(body) < length:
            return False
        pos = end
        if op == _CHUNK:
            state.chunk(memoryview(body))
        elif op == _MESSAGE:
            cid, _seq, log_time, _pub = struct.unpack_from("<HIQQ", body, 0)
            state.message(cid, log_time, body[MSG_HEADER:])
        elif op == _CHANNEL:
            state.channel(Channel.read(ReadDataStream(BytesIO(body))))
        elif op == _SCHEMA:
            state.schema(Schema.read(ReadDataStream(BytesIO(body))))
        elif op == _METADATA:
            rec = Metadata.read(ReadDataStream(BytesIO(body)))
            if rec.name != ROWS_METADATA:   # the writer's row counts: for allocation only
                state.metadata[rec.name] = dict(rec.metadata)
        elif op == _FOOTER:
            return length == _FOOTER_LEN and read(len(MAGIC)) == MAGIC


def read_log(path: str | Path) -> LogData:
    """Read a run log, also one whose writer was killed.

    Args:
        path: The MCAP file.

    Returns:
        The decoded log; ``truncated`` is True if the file ended without a valid footer or mid-record,
        or a chunk was damaged.

    Raises:
        ValueError: The file is not an MCAP file.
        FileNotFoundError: The file does not exist.
    """
    path = Path(path)
    with open(path, "rb") as fh:
        head = fh.read(len(MAGIC))
        if head != MAGIC:
            what = "is empty" if not head else "does not start with the MCAP magic"
            raise ValueError(f"{path}: not an MCAP file ({what})")
        size = fh.seek(0, 2)
        errors = (struct.error, UnicodeDecodeError, ValueError, MemoryError, IndexError, OverflowError)
        rows: dict[str, int] = {}
        try:  # row counts, to allocate every channel's arrays once
            summary, slack = _summary_counts(fh, size), 0
            if summary is None:
                hints, slack = _index_counts(fh, size)
            else:
                hints, rows = summary
        except errors:
            hints, slack = {}, 0
        state = _LogReader(hints, slack, rows)
        try:
            try:
                footer = _walk(fh, size, state)
            except errors:
                footer = False
            try:
                state.flush(last=True)
            except errors:
                state.damaged = True
        finally:
            state.close()
    channels: dict[str, ChannelData] = {}
    events: list[dict] = []
    for acc in state.accs.values():
        if acc.kind == "events":
            events.extend(_parse_event(raw) for raw in acc.raw)
        else:
            ch = acc.finish()
            if ch is not None:
                channels[ch.topic] = ch
    events = [e for e in events if e is not None]
    events.sort(key=lambda e: e["t"])
    return LogData(path=path, channels=channels, events=events, metadata=state.metadata,
                   truncated=(not footer) or state.damaged)


def _parse_event(raw: bytes) -> dict | None:
    try:
        obj = json.loads(raw)
        values = obj.get("values") or {}
        return {
            "t": float(obj["t"]),
            "kind": str(obj.get("kind", "")),
            "message": str(obj.get("message", "")),
            "values": {str(k): (float("nan") if v is None else float(v)) for k, v in values.items()},
        }
    except (ValueError, KeyError, TypeError, AttributeError):
        return None
