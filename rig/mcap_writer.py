"""MCAP run-log writer: :class:`LogWriter`.

A block of rows becomes as few messages as :data:`rig.mcap_schema.MAX_ROWS_PER_MESSAGE`
allows (one per logger block in a real-time run: 10 rows at 1 kHz), each the
protobuf encoding of packed repeated fields, column by column
(:class:`rig.mcap_schema.BatchLayout`), encoded for all messages of a block at
once with numpy and appended to the open chunk of :class:`mcap.writer.Writer`
in bulk, doing exactly what ``Writer.add_message`` would per message. A
channel stores its signals as ``double`` or, by choice, ``float``
(``precision="float32"``, see :meth:`LogWriter.add_channel`); ``t`` is always
``double``. Chunks are small (64 KiB) and also closed once they span
``chunk_duration_s`` of log time (the logger process uses 0.1 s), and each
completed chunk is flushed to the OS at once, so a killed writer loses at most
one chunk: well under a second of data. At close, a metadata record
(:data:`rig.mcap_schema.ROWS_METADATA`) gives every channel's row count.

Chunks are compressed with zstd (standard MCAP chunk compression: every MCAP
reader and viewer decodes it) with parameters chosen per chunk by how the rows
arrive:

* rows written as they come (blocks shorter than :data:`BULK_SPAN_S` of log
  time: the logger process of a real-time run): :data:`ZSTD_SMALL`, optimal
  parsing with 3-byte matches, a few percent smaller than zstd's level 3 on
  these columns at a cost of ~2 % of a core at 1 kHz;
* rows written in bulk (longer blocks: a stepped run, or a logger catching up
  after a stall): :data:`ZSTD_FAST`, zstd's "fast" strategy (level 1) with
  4-byte matches, so a stepped run is not held up by its logger: on the
  Section 5.1 experiment it writes the 94 s of rows in 0.20 s against 0.24-0.28 s
  for level 3 ("dfast"), for a file 1.3 % larger.

The chunk takes the parameters of the block that closes it. ``compression_level``
selects one plain zstd level for every chunk instead. What is left of a 1 kHz
log is mostly the low mantissa bytes of signals that change every tick: no
lossless byte compressor gets them (``tests/bench/test_bench_logs.py`` measures
the sizes).
"""

from __future__ import annotations

import json
import math
import struct
import zlib
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex, MessageIndex
from mcap.writer import CompressionType, IndexType, Writer

from rig.mcap_schema import (EVENT_JSON_SCHEMA, EVENT_SCHEMA_NAME, EVENTS_TOPIC, MAX_ROWS_PER_MESSAGE, MSG_HEADER,
                             PROTO_PACKAGE, REC_HEADER, ROWS_METADATA, BatchLayout, message_type_name,
                             signal_schema)

__all__ = ["LogWriter", "ZSTD_SMALL", "ZSTD_FAST", "BULK_SPAN_S", "PRECISIONS"]

#: storage precision -> bytes per value
PRECISIONS = {"float64": 8, "float32": 4}

_COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE,
                "": CompressionType.NONE}

#: zstd parameters of chunks of rows written as they come: the "btopt" strategy of zstd's levels 15-17
#: with 3-byte matches, a short search and a window of a chunk (on 1 kHz stand logs: level 15's ratio at
#: ~3x its speed; tests/bench/test_bench_logs.py measures it)
ZSTD_SMALL = dict(window_log=17, chain_log=12, hash_log=17, search_log=1, min_match=3, target_length=8,
                  strategy=zstandard.STRATEGY_BTOPT)
#: zstd parameters of chunks of rows written in bulk: the "fast" strategy (level 1) with 4-byte matches
ZSTD_FAST = dict(window_log=17, chain_log=16, hash_log=16, search_log=1, min_match=4, target_length=0,
                 strategy=zstandard.STRATEGY_FAST)
#: a block of rows spanning at least this much log time is written in bulk [s]
BULK_SPAN_S = 0.5


def _compressor(params: dict, chunk_size: int) -> zstandard.ZstdCompressor:
    params = dict(params)
    params["window_log"] = max(params["window_log"], min(23, (max(chunk_size, 1) - 1).bit_length()))
    return zstandard.ZstdCompressor(compression_params=zstandard.ZstdCompressionParameters(**params))


class _Writer(Writer):
    """:class:`mcap.writer.Writer` whose zstd chunks are compressed with given ``zstandard`` compressors.

    Replaces the (name-mangled) private ``Writer.__finalize_chunk`` of mcap 1.x with the same steps and
    one change: ``small.compress`` or ``bulk.compress`` (by :attr:`rig_bulk`) instead of
    ``zstandard.compress`` (level 3). :func:`_make_writer` uses it only if this mcap version has the
    private attributes it needs.
    """

    _NEEDS = ("_Writer__chunk_builder", "_Writer__statistics", "_Writer__enable_crcs", "_Writer__flush",
              "_Writer__stream", "_Writer__record_builder", "_Writer__index_types", "_Writer__chunk_indices")

    def __init__(self, output, small: zstandard.ZstdCompressor, bulk: zstandard.ZstdCompressor, **kw):
        super().__init__(output, **kw)
        self._rig_small = small
        self._rig_bulk = bulk
        self.rig_bulk = False  # set by LogWriter: the block being written is a bulk one

    def _Writer__finalize_chunk(self) -> None:  # noqa: N802 - overrides Writer.__finalize_chunk
        builder = self._Writer__chunk_builder
        if not builder or builder.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1
        chunk_data = builder.end()
        compressed = (self._rig_bulk if self.rig_bulk else self._rig_small).compress(chunk_data)
        chunk = Chunk(compression="zstd", data=compressed, message_start_time=builder.message_start_time,
                      message_end_time=builder.message_end_time,
                      uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,
                      uncompressed_size=len(chunk_data))
        self._Writer__flush()
        chunk_start_offset = self._Writer__stream.tell()
        records = self._Writer__record_builder
        chunk.write(records)
        index = ChunkIndex(message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
                           chunk_start_offset=chunk_start_offset, chunk_length=records.count,
                           message_index_offsets={}, message_index_length=0, compression=chunk.compression,
                           compressed_size=len(compressed), uncompressed_size=chunk.uncompressed_size)
        self._Writer__flush()
        message_index_start = self._Writer__stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:
            for cid, mindex in builder.message_indices.items():
                index.message_index_offsets[cid] = message_index_start + records.count
                mindex.write(records)
        index.message_index_length = records.count
        self._Writer__flush()
        self._Writer__chunk_indices.append(index)
        builder.reset()


def _make_writer(fh, chunk_size: int, compression: str, level: int | None) -> Writer:
    """An mcap Writer; zstd chunks with our compressor if this mcap version allows (else zstd level 3)."""
    if compression == "zstd":
        if level is None:
            small, bulk = _compressor(ZSTD_SMALL, chunk_size), _compressor(ZSTD_FAST, chunk_size)
        else:
            small = bulk = zstandard.ZstdCompressor(level=level)
        writer = _Writer(fh, small, bulk, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        if all(hasattr(writer, name) for name in _Writer._NEEDS):
            return writer           # (a Writer writes nothing before start())
    return Writer(fh, chunk_size=chunk_size, compression=_COMPRESSION[compression])


class _ChannelSpec:
    """Encoding state of one signal channel: field widths, and a record layout per message size."""

    def __init__(self, cid: int, names: list[str], widths: list[int]):
        self.cid = cid
        self.names = names
        self.widths = widths
        self.dtypes = ["<f8" if w == 8 else "<f4" for w in widths]
        self.rows = 0
        self._layouts: dict[int, tuple[BatchLayout, np.ndarray]] = {}

    def layout(self, rows: int) -> tuple[BatchLayout, np.ndarray]:
        """The layout of a message of ``rows`` rows and its template record (cached)."""
        hit = self._layouts.get(rows)
        if hit is None:
            lay = BatchLayout(range(1, len(self.names) + 1), self.widths, rows)
            hit = self._layouts[rows] = (lay, lay.template(self.cid))
        return hit


class _FastMessageIndex(MessageIndex):
    """A MessageIndex filled a block at a time and written in one go (the same bytes as MessageIndex)."""

    def __init__(self, channel_id: int):
        super().__init__(channel_id=channel_id, records=[])
        self.times: list[int] = []
        self.offsets: list[np.ndarray] = []

    def write(self, stream) -> None:  # noqa: D102
        entries = np.empty((len(self.times), 2), dtype="<u8")
        if self.times:
            entries[:, 0] = self.times
            entries[:, 1] = np.concatenate(self.offsets)
        body = entries.tobytes()
        stream.write(struct.pack("<BQHI", int(Opcode.MESSAGE_INDEX), 6 + len(body), self.channel_id, len(body)))
        stream.write(body)


def _utf8(value: object) -> str:
    """``str(value)`` that encodes as UTF-8: a lone surrogate (e.g. from a file name) becomes ``\\udXXX``."""
    text = str(value)
    try:
        text.encode("utf-8")
        return text
    except UnicodeEncodeError:
        return text.encode("utf-8", "backslashreplace").decode("utf-8")


class LogWriter:
    """Writes one run to an MCAP file.

    Args:
        path: Output file (created or overwritten).
        chunk_size: Uncompressed chunk size in bytes; a killed writer loses at most one chunk.
        compression: ``"zstd"``, ``"lz4"`` or ``"none"``.
        profile: MCAP header profile string.
        chunk_duration_s: Also close the open chunk after a block once it spans more than this much
            log time, so slow channels do not keep a chunk open for long (None: size only).
        compression_level: zstd only: None (default) for :data:`ZSTD_SMALL` on rows written as they
            come and :data:`ZSTD_FAST` on bulk writes (see the module docstring), or one zstd level
            (1..22) for every chunk.
        max_rows_per_message: The most rows one message carries (1: a message per row).

    Example:
        >>> with LogWriter("run.mcap") as log:          # doctest: +SKIP
        ...     log.add_channel("/measurements", [("em/speed", "rad/s")])
        ...     log.write_block("/measurements", t, values)
    """

    def __init__(self, path: str | Path, *, chunk_size: int = 64 * 1024, compression: str = "zstd",
                 profile: str = "", chunk_duration_s: float | None = 0.5, compression_level: int | None = None,
                 max_rows_per_message: int = MAX_ROWS_PER_MESSAGE):
        if not 1 <= int(max_rows_per_message) <= 100000:
            raise ValueError(f"max_rows_per_message must be 1..100000, got {max_rows_per_message!r}")
        self._max_rows = int(max_rows_per_message)
        if compression not in _COMPRESSION:
            raise ValueError(f"compression must be one of zstd, lz4, none; got {compression!r}")
        self.path = Path(path)
        self._fh = open(self.path, "wb")
        self._writer = _make_writer(self._fh, chunk_size, compression, compression_level)
        self._writer.start(profile=profile)
        self._chunk_size = chunk_size
        self._chunk_ns = None if chunk_duration_s is None else int(chunk_duration_s * 1e9)
        self._channels: dict[str, _ChannelSpec] = {}
        self._types: set[str] = set()
        self._events_cid: int | None = None
        self._flushed_chunks: int | None = -1
        self._closed = False
        # Fast path: append whole blocks of pre-encoded message records to the open chunk, doing
        # exactly what Writer.add_message does per row (tests check the files are byte-identical).
        # Falls back to add_message per row if this mcap version's internals look different.
        w = self._writer
        builder = getattr(w, "_Writer__chunk_builder", None)
        self._fast = (builder is not None and hasattr(builder, "record_writer")
                      and hasattr(builder, "message_indices") and hasattr(w, "_Writer__statistics")
                      and hasattr(w, "_Writer__maybe_finalize_chunk")
                      and hasattr(w, "_Writer__chunk_size"))

    # ------------------------------------------------------------------ channels
    def add_channel(self, topic: str, signals: Sequence[tuple[str, str]], precision: str = "float64") -> None:
        """Register a signal channel.

        Args:
            topic: MCAP topic, e.g. ``"/measurements"``.
            signals: ``[(name, unit), ...]``; a first field ``t`` [s] is added automatically.
            precision: How the signals are stored: ``"float64"`` (protobuf ``double``: exact) or
                ``"float32"`` (``float``: 24-bit mantissa, relative rounding <= 6e-8; half the bytes).
                ``t`` is always ``double``.

        Raises:
            ValueError: Duplicate topic, duplicate signal names, a signal named ``t``, an unknown
                precision.
        """
        if precision not in PRECISIONS:
            raise ValueError(f"channel {topic!r}: precision must be one of {sorted(PRECISIONS)}, got {precision!r}")
        self._check_open()
        if topic in self._channels or topic == EVENTS_TOPIC:
            raise ValueError(f"channel {topic!r} already exists")
        names = ["t"] + [str(n) for n, _ in signals]
        units = ["s"] + [str(u) for _, u in signals]
        if len(names) > 2047:  # keeps every protobuf tag within two bytes
            raise ValueError(f"channel {topic!r}: at most 2046 signals per channel, got {len(names) - 1}")
        if len(set(names)) != len(names):
            dup = sorted({n for n in names if names.count(n) > 1})
            raise ValueError(f"channel {topic!r}: duplicate signal names {dup} ('t' is added automatically)")
        type_name = message_type_name(topic)
        base, k = type_name, 2
        while type_name in self._types:
            type_name, k = f"{base}{k}", k + 1
        self._types.add(type_name)
        widths = [8] + [PRECISIONS[precision]] * (len(names) - 1)
        sid = self._writer.register_schema(name=f"{PROTO_PACKAGE}.{type_name}", encoding="protobuf",
                                           data=signal_schema(type_name, names, widths))
        cid = self._writer.register_channel(topic=topic, message_encoding="protobuf", schema_id=sid,
                                            metadata={"signals": json.dumps(names), "units": json.dumps(units),
                                                      "precision": precision,
                                                      "max_rows_per_message": str(self._max_rows)})
        self._channels[topic] = _ChannelSpec(cid, names, widths)

    # ------------------------------------------------------------------ data
    def write_block(self, topic: str, t_s: np.ndarray, values: np.ndarray) -> None:
        """Write rows to a channel: one MCAP message per at most ``max_rows_per_message`` rows.

        The block's rows go into as few messages as that allows (the last one may be shorter); a
        message's log and publish time are those of its first row.

        Args:
            topic: A topic registered with :meth:`add_channel`.
            t_s: Row times in seconds, shape ``(n,)``, non-decreasing; log time is ``round(t*1e9)`` ns.
            values: Shape ``(n, m)`` (m = number of signals of the channel), float64.

        Raises:
            KeyError: Unknown topic.
            ValueError: Shapes do not match, or a time is negative / not finite.
        """
        self._check_open()
        try:
            spec = self._channels[topic]
        except KeyError:
            raise KeyError(f"unknown channel {topic!r}; registered: {sorted(self._channels)}") from None
        t = np.asarray(t_s, dtype=np.float64).reshape(-1)
        vals = np.asarray(values, dtype=np.float64)
        m = len(spec.names) - 1
        n = t.shape[0]
        if vals.ndim == 1 and m == 1:
            vals = vals.reshape(-1, 1)
        if vals.shape != (n, m):
            raise ValueError(f"channel {topic!r}: values shape {vals.shape}, expected ({n}, {m})")
        if n == 0:
            return
        ns_f = np.rint(t * 1e9)
        if not np.all(np.isfinite(ns_f)) or ns_f.min() < 0:
            raise ValueError(f"channel {topic!r}: times must be finite and >= 0")
        ns = ns_f.astype(np.uint64)
        bulk = float(ns_f.max() - ns_f.min()) >= BULK_SPAN_S * 1e9
        if isinstance(self._writer, _Writer):
            self._writer.rig_bulk = bulk  # the compression of chunks this block closes
        per = self._max_rows
        full, rest = divmod(n, per)
        if full:
            self._write_messages(spec, t[:full * per], vals[:full * per], ns[:full * per:per], per)
        if rest:
            self._write_messages(spec, t[full * per:], vals[full * per:], ns[full * per:full * per + 1], rest)
        spec.rows += n
        self._maybe_close_chunk()
        self._flush_file()

    def _write_messages(self, spec: _ChannelSpec, t: np.ndarray, vals: np.ndarray, ns: np.ndarray,
                        rows: int) -> None:
        """Encode ``len(ns)`` messages of ``rows`` rows each and append them to the open chunk."""
        lay, template = spec.layout(rows)
        k = ns.shape[0]
        rec = np.empty((k, lay.size), dtype="u1")
        rec[:] = template
        times = np.ndarray((k, 2), dtype="<u8", buffer=rec, offset=REC_HEADER + 6, strides=(lay.size, 8))
        times[:, 0] = ns
        times[:, 1] = ns
        for col, (off, dtype) in enumerate(zip(lay.data_offsets, spec.dtypes)):
            width = 8 if dtype == "<f8" else 4
            view = np.ndarray((k, rows), dtype=dtype, buffer=rec, offset=off, strides=(lay.size, width))
            src = t if col == 0 else vals[:, col - 1]
            view[:] = src.reshape(k, rows)
        buf = rec.reshape(-1).data if self._fast else rec.tobytes()
        times_ns = ns.tolist()
        if self._fast:
            self._append_fast(spec.cid, buf, lay.size, times_ns)
        else:
            start = REC_HEADER + MSG_HEADER
            add = self._writer.add_message
            for i, lt in enumerate(times_ns):
                add(spec.cid, lt, buf[i * lay.size + start:(i + 1) * lay.size], lt)

    def _flush_file(self) -> None:
        """Flush the file when a chunk was completed since the last flush (always if unknown)."""
        stats = getattr(self._writer, "_Writer__statistics", None)
        chunks = getattr(stats, "chunk_count", None)
        if chunks is None or chunks != self._flushed_chunks:
            self._fh.flush()
            self._flushed_chunks = chunks

    def _maybe_close_chunk(self) -> None:
        builder = getattr(self._writer, "_Writer__chunk_builder", None)
        if self._chunk_ns is None or builder is None or not builder.num_messages:
            return
        if builder.message_end_time - builder.message_start_time > self._chunk_ns and hasattr(self._writer, "flush"):
            self._writer.flush()

    def _append_fast(self, cid: int, buf: bytes | memoryview, size: int, times: list[int]) -> None:
        """Append encoded records to the open chunk in bulk, splitting exactly where add_message would.

        Does per block what ``Writer.add_message`` does per message (statistics, chunk times, message
        index, chunk finalisation); a unit test checks that the resulting files are byte-identical.
        """
        w = self._writer
        stats = w._Writer__statistics  # noqa: SLF001 - see __init__
        chunk_size = w._Writer__chunk_size  # noqa: SLF001
        view = memoryview(buf)
        n = len(times)
        i = 0
        while i < n:
            builder = w._Writer__chunk_builder  # noqa: SLF001
            count = builder.count
            # add_message finalizes after the first message that takes the chunk past chunk_size
            k = min(n - i, max(1, (chunk_size - count) // size + 1))
            block = times[i:i + k]
            lo, hi = min(block), max(block)
            if stats.message_count == 0:
                stats.message_start_time = lo
            else:
                stats.message_start_time = min(lo, stats.message_start_time)
            stats.message_end_time = max(hi, stats.message_end_time)
            stats.channel_message_counts[cid] += k
            stats.message_count += k
            if builder.num_messages == 0:
                builder.message_start_time = lo
            else:
                builder.message_start_time = min(builder.message_start_time, lo)
            builder.message_end_time = max(builder.message_end_time, hi)
            index = builder.message_indices.get(cid)
            if not isinstance(index, _FastMessageIndex):
                fast = _FastMessageIndex(cid)
                if index is not None and index.records:
                    fast.times += [lt for lt, _ in index.records]
                    fast.offsets.append(np.array([off for _, off in index.records], dtype=np.uint64))
                index = builder.message_indices[cid] = fast
            index.times += block
            index.offsets.append(np.arange(count, count + k * size, size, dtype=np.uint64))
            builder.num_messages += k
            builder.record_writer.write(view[i * size:(i + k) * size])
            w._Writer__maybe_finalize_chunk()  # noqa: SLF001
            i += k

    def write_event(self, t_s: float, kind: str, message: str, values: dict[str, float] | None = None) -> None:
        """Write one event to ``/events`` (JSON).

        Args:
            t_s: Run time of the event [s].
            kind: Event kind, e.g. ``"step_start"``, ``"trip"``, ``"run_end"``.
            message: Human-readable text (for ``step_start`` the step name).
            values: Optional numbers attached to the event (non-finite values are written as null).
        """
        self._check_open()
        if self._events_cid is None:
            sid = self._writer.register_schema(name=EVENT_SCHEMA_NAME, encoding="jsonschema",
                                               data=json.dumps(EVENT_JSON_SCHEMA).encode())
            self._events_cid = self._writer.register_channel(topic=EVENTS_TOPIC, message_encoding="json",
                                                             schema_id=sid)
        vals = {str(k): (float(v) if math.isfinite(float(v)) else None) for k, v in (values or {}).items()}
        payload = json.dumps({"t": float(t_s), "kind": str(kind), "message": str(message), "values": vals},
                             allow_nan=False).encode()
        ns = int(round(float(t_s) * 1e9))
        if ns < 0:
            raise ValueError("event time must be >= 0")
        self._writer.add_message(self._events_cid, ns, payload, ns)
        self._flush_file()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        """Write an MCAP metadata record (e.g. ``"provenance"``, ``"run"``); values become strings.

        Args:
            name: Record name.
            data: Key/value pairs.
        """
        self._check_open()
        self._writer.add_metadata(name, {_utf8(k): _utf8(v) for k, v in data.items()})
        self._fh.flush()

    def flush(self) -> None:
        """Close the open chunk and flush it to disk (costs compression ratio; use sparingly)."""
        self._check_open()
        self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary, footer) and close it. Idempotent."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._channels:  # exact row counts: the reader allocates its arrays from them
                self._writer.add_metadata(ROWS_METADATA, {topic: str(spec.rows) for topic, spec in
                                                          self._channels.items()})
            self._writer.finish()
        finally:
            self._fh.close()

    def _check_open(self) -> None:
        if self._closed:
            raise ValueError(f"log writer for {self.path} is closed")

    def __enter__(self) -> "LogWriter":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

