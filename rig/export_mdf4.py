"""Export a run log to one ASAM MDF 4.10 file (through asammdf).

Layout of the file:

* one channel group per MCAP channel (topic): the group's acquisition name is
  the topic, its master channel is ``time`` [s] (the log's ``t``), and every
  signal is a float64 channel with its unit and a comment that names the
  signal, its topic and the run log it came from;
* the events twice: as MDF4 event blocks (EVBLOCK: name = kind, comment =
  message, a point in time in seconds, so MDF tools show them as markers) and as
  a channel group ``/events`` with the string channels ``kind``, ``message`` and
  ``values`` (the event's values as JSON) on the event times, so the event table
  reads back like any other group;
* the header (HDBLOCK) comment: a description, ``author``/``project``/
  ``subject`` and one tree per metadata record of the log (``run``,
  ``provenance``, ...), plus ``source_log`` and ``truncated``; the start time
  from ``run.started_utc`` when the log has it; a file-history entry saying
  that rig exported it.

Values and times are written as they are in the log (float64, NaN and -0.0
included), so they read back bit-exact. asammdf is imported inside
:func:`export_mdf4`, so importing this module (and ``rig --help``) stays fast.
"""

from __future__ import annotations

import json
import os
from datetime import datetime
from pathlib import Path
from xml.sax.saxutils import escape

import numpy as np

from rig.export_columns import safe_text, signal_columns
from rig.mcap_log import LogData

__all__ = ["export_mdf4", "MDF_SUFFIX"]

MDF_SUFFIX = ".mf4"


def _mdf_path(log: LogData, out: str | Path) -> Path:
    path = Path(out)
    if path.is_dir() or str(out).endswith(("/", os.sep)):
        path = path / (log.path.stem + MDF_SUFFIX)
    path.parent.mkdir(parents=True, exist_ok=True)
    return path


def _tool_version() -> str:
    import importlib.metadata

    try:
        return importlib.metadata.version("hil-rig")
    except importlib.metadata.PackageNotFoundError:
        return "unknown"


def _header(mdf, log: LogData) -> None:
    """Run metadata into the HDBLOCK comment (common properties) and the start time."""
    run = log.metadata.get("run", {})
    prov = log.metadata.get("provenance", {})
    hd = mdf.header
    what = f"rig run log {log.path.name}"
    if log.truncated:
        what += " (truncated: the writer stopped early; this file holds everything the log had)"
    hd.description = safe_text(what)
    hd.author = safe_text(prov.get("user", ""))
    hd.project = "hil-rig"
    hd.subject = safe_text(run.get("cyclogram", run.get("stand", "")))
    props = hd._common_properties  # the HDcomment <common_properties>; asammdf has no public setter for trees
    props["source_log"] = safe_text(log.path)
    props["truncated"] = "true" if log.truncated else "false"
    for name, record in log.metadata.items():
        props[safe_text(name)] = {safe_text(k): safe_text(v) for k, v in record.items()}
    started = run.get("started_utc")
    if started:
        try:
            hd.start_time = datetime.fromisoformat(started)
        except (TypeError, ValueError):
            pass


def _history(mdf, log: LogData) -> None:
    from asammdf.blocks.v4_blocks import FileHistory

    fh = FileHistory()
    fh.comment = (f"<FHcomment>\n<TX>exported by rig export from {escape(safe_text(log.path))}</TX>\n"
                  f"<tool_id>rig</tool_id>\n<tool_vendor>hil-rig</tool_vendor>\n"
                  f"<tool_version>{escape(_tool_version())}</tool_version>\n</FHcomment>")
    mdf.file_history.append(fh)


def _strings(items: list[str]) -> np.ndarray:
    """UTF-8 bytes for a string channel (asammdf stores them as variable-length strings)."""
    return np.array([safe_text(s).encode("utf-8") for s in items], dtype=np.bytes_).reshape(-1)


def _add_events(mdf, log: LogData) -> None:
    from asammdf import Signal
    from asammdf.blocks import v4_constants as v4c
    from asammdf.blocks.v4_blocks import EventBlock

    t = np.array([float(e["t"]) for e in log.events], dtype=np.float64)
    columns = {
        "kind": ([e["kind"] for e in log.events], "event kind"),
        "message": ([e["message"] for e in log.events], "event message"),
        "values": ([json.dumps(e.get("values") or {}, sort_keys=True) for e in log.events],
                   "event values as JSON (NaN written as NaN)"),
    }
    signals = [Signal(_strings(texts), t, name=name, unit="", encoding="utf-8",
                      comment=f"{comment}; topic /events of {safe_text(log.path.name)}")
               for name, (texts, comment) in columns.items()]
    mdf.append(signals, acq_name="/events", comment=f"events of {safe_text(log.path.name)}")
    for ev in log.events:
        block = EventBlock(event_type=v4c.EVENT_TYPE_MARKER, sync_type=v4c.EVENT_SYNC_TYPE_S,
                           range_type=v4c.EVENT_RANGE_TYPE_POINT, cause=v4c.EVENT_CAUSE_TOOL,
                           sync_base=1, sync_factor=float(ev["t"]))
        block.name = safe_text(ev["kind"])
        block.comment = safe_text(ev["message"])
        mdf.events.append(block)


def export_mdf4(log: LogData, out: str | Path, *, compression: str = "none") -> list[Path]:
    """Write the log as one MDF 4.10 file.

    Args:
        log: A log read with :func:`rig.mcap_log.read_log` (a truncated log exports what it has).
        out: The ``.mf4`` file to write (parent directories are created); an existing directory,
            or a path ending in ``/``, gets ``<log stem>.mf4`` inside it.
        compression: Data-block compression: ``"none"`` (fastest; the default) or ``"deflate"``
            (transposed deflate, the MDF 4.10 way: much smaller files of smooth signals, slower).

    Returns:
        ``[path]``, the file written.

    Raises:
        ValueError: Unknown ``compression``.
    """
    from asammdf import MDF, Signal
    from asammdf.blocks.v4_constants import CompressionAlgorithm

    algo = {"none": CompressionAlgorithm.NO_COMPRESSION,
            "deflate": CompressionAlgorithm.TRANSPOSED_DEFLATE}.get(compression)
    if algo is None:
        raise ValueError(f"compression must be none or deflate; got {compression!r}")
    path = _mdf_path(log, out)
    source = safe_text(log.path.name)
    git = log.metadata.get("provenance", {}).get("git_revision")
    origin = f"run log {source}" + (f" (git {safe_text(git)})" if git else "")
    mdf = MDF(version="4.10")
    try:
        _header(mdf, log)
        _history(mdf, log)
        for topic, ch in log.channels.items():
            t = np.ascontiguousarray(ch.t, dtype=np.float64)
            cols = signal_columns(ch.values)  # one contiguous row per signal
            signals = []
            for j, name in enumerate(ch.signals):
                unit = ch.units.get(name, "")
                comment = f"{name} [{unit or '-'}] on topic {topic}; {origin}"
                signals.append(Signal(cols[j], t, name=safe_text(name), unit=safe_text(unit),
                                      comment=safe_text(comment)))
            if not signals:  # a channel with only t: keep its rows as a group with its master alone
                signals = [Signal(np.zeros(t.shape[0], dtype=np.uint8), t, name="rows",
                                  comment=f"channel {topic} has no signals besides t")]
            mdf.append(signals, acq_name=safe_text(topic), comment=safe_text(f"topic {topic} of {origin}"))
        _add_events(mdf, log)
        mdf.save(path, overwrite=True, compression=algo)
    finally:
        mdf.close()
    return [path]
