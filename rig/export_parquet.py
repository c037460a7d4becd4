"""Export a run log to Parquet (through pyarrow): one file per channel plus ``events.parquet``.

The output is a directory. Channel files are named like the CSV ones
(``/measurements`` -> ``measurements.parquet``, ``/model/state`` ->
``model_state.parquet``). Each holds a column ``t`` [s] and one float64
column per signal, named after the signal (``em/speed``); the values are the
log's own doubles (NaN stays NaN, not null), so they read back bit-exact.

Metadata, all strings:

* each field: ``unit`` (``"s"`` for ``t``, ``""`` for a dimensionless
  signal), ``topic`` and ``signal`` (the signal name again);
* each file's schema: ``topic``, ``source_log``, ``truncated``
  (``"true"``/``"false"``) and ``rig.metadata``, the log's metadata records
  (``run``, ``provenance``, ...) as one JSON object.

``events.parquet`` has the columns ``t`` (float64), ``kind``, ``message`` and
``values`` (strings; ``values`` is the event's values as JSON) and the same
schema metadata with ``topic`` ``/events``. pyarrow is imported inside
:func:`export_parquet`, so importing this module (and ``rig --help``) stays fast.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from rig.export_columns import channel_stems, safe_text, signal_columns
from rig.mcap_log import EVENTS_TOPIC, LogData

__all__ = ["export_parquet", "PARQUET_COMPRESSIONS"]

PARQUET_COMPRESSIONS = ("none", "snappy", "zstd", "lz4", "gzip")


def _schema_metadata(log: LogData, topic: str) -> dict[str, str]:
    return {
        "topic": safe_text(topic),
        "source_log": safe_text(log.path),
        "truncated": "true" if log.truncated else "false",
        "rig.metadata": json.dumps({safe_text(name): {safe_text(k): safe_text(v) for k, v in rec.items()}
                                    for name, rec in log.metadata.items()}, sort_keys=True),
    }


def _field(pa, name: str, unit: str, topic: str, type_=None):
    return pa.field(safe_text(name), type_ if type_ is not None else pa.float64(), nullable=False,
                    metadata={"unit": safe_text(unit), "topic": safe_text(topic), "signal": safe_text(name)})


def export_parquet(log: LogData, out_dir: str | Path, *, compression: str = "zstd") -> list[Path]:
    """Write one Parquet file per channel and ``events.parquet``.

    Args:
        log: A log read with :func:`rig.mcap_log.read_log` (a truncated log exports what it has).
        out_dir: Output directory (created if missing).
        compression: Parquet column compression: one of :data:`PARQUET_COMPRESSIONS`.

    Returns:
        The written files: channel files in channel order, then ``events.parquet``.

    Raises:
        ValueError: Unknown ``compression``.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    if compression not in PARQUET_COMPRESSIONS:
        raise ValueError(f"compression must be one of {', '.join(PARQUET_COMPRESSIONS)}; got {compression!r}")
    codec = None if compression == "none" else compression
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    stems = channel_stems(log)
    for topic, ch in log.channels.items():
        fields = [_field(pa, "t", "s", topic)]
        fields += [_field(pa, name, ch.units.get(name, ""), topic) for name in ch.signals]
        cols = signal_columns(ch.values)  # one contiguous row per signal: pyarrow takes it without a copy
        arrays = [pa.array(np.ascontiguousarray(ch.t, dtype=np.float64))] + [pa.array(c) for c in cols]
        schema = pa.schema(fields, metadata=_schema_metadata(log, topic))
        path = out / f"{stems[topic]}.parquet"
        pq.write_table(pa.Table.from_arrays(arrays, schema=schema), path, compression=codec)
        written.append(path)

    ev = log.events
    t = np.array([float(e["t"]) for e in ev], dtype=np.float64)
    texts = {
        "kind": [safe_text(e["kind"]) for e in ev],
        "message": [safe_text(e["message"]) for e in ev],
        "values": [json.dumps(e.get("values") or {}, sort_keys=True) for e in ev],
    }
    fields = [_field(pa, "t", "s", EVENTS_TOPIC)] + [_field(pa, name, "", EVENTS_TOPIC, pa.string()) for name in texts]
    schema = pa.schema(fields, metadata=_schema_metadata(log, EVENTS_TOPIC))
    arrays = [pa.array(t)] + [pa.array(v, type=pa.string()) for v in texts.values()]
    path = out / "events.parquet"
    pq.write_table(pa.Table.from_arrays(arrays, schema=schema), path, compression=codec)
    written.append(path)
    return written
