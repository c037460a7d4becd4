"""Export a run log: :func:`export_log` picks the format; CSV lives here.

Formats (``rig export LOG --format FMT --out PATH``):

* ``csv``: PATH is a directory, one CSV per channel plus ``events.csv`` (below);
* ``mdf4``: PATH is one ``.mf4`` file (:mod:`rig.export_mdf4`, asammdf);
* ``parquet``: PATH is a directory, one ``.parquet`` per channel plus
  ``events.parquet`` (:mod:`rig.export_parquet`, pyarrow).

CSV: one file per channel plus ``events.csv``.

Channel files are named after the topic (``/measurements`` -> ``measurements.csv``,
``/model/state`` -> ``model_state.csv``). The header is ``t [s]`` followed by
``name [unit]`` per signal; numbers are written with full float precision
(shortest repr that round-trips), so a CSV reads back to the same float64 values.
"""

from __future__ import annotations

import csv
from pathlib import Path

from foundation.errors import ConfigError
from rig.export_columns import channel_stems, csv_name, safe_text, signal_columns
from rig.mcap_log import LogData

__all__ = ["FORMATS", "export_log", "export_csv", "csv_name", "channel_stems", "safe_text", "signal_columns"]

FORMATS = ("csv", "mdf4", "parquet")


def export_log(log: LogData, fmt: str, out: str | Path) -> list[Path]:
    """Export a log in one of :data:`FORMATS`.

    Args:
        log: A log read with :func:`rig.mcap_log.read_log` (a truncated log exports what it has).
        fmt: ``"csv"``, ``"mdf4"`` or ``"parquet"``.
        out: ``csv``/``parquet``: the output directory (created if missing); ``mdf4``: the ``.mf4``
            file (an existing directory, or a path ending in ``/``, gets ``<log stem>.mf4`` inside it).

    Returns:
        The files written.

    Raises:
        ConfigError: Unknown format (field ``--format``).
    """
    if fmt == "csv":
        return export_csv(log, out)
    if fmt == "mdf4":
        from rig.export_mdf4 import export_mdf4

        return export_mdf4(log, out)
    if fmt == "parquet":
        from rig.export_parquet import export_parquet

        return export_parquet(log, out)
    raise ConfigError("<args>", None, "--format", f"unknown export format {str(fmt)[:40]!r}; "
                      f"expected one of {', '.join(FORMATS)}")


def _unit(unit: str) -> str:
    return unit if unit else "-"


def export_csv(log: LogData, out_dir: str | Path) -> list[Path]:
    """Write one CSV per channel and ``events.csv``.

    Args:
        log: A log read with :func:`rig.mcap_log.read_log`.
        out_dir: Output directory (created if missing).

    Returns:
        The written files: channel files in channel order, then ``events.csv``.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written: list[Path] = []
    stems = channel_stems(log)
    for topic, ch in log.channels.items():
        path = out / f"{stems[topic]}.csv"
        with open(path, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(["t [s]"] + [f"{name} [{_unit(ch.units.get(name, ''))}]" for name in ch.signals])
            # csv writes floats with repr(): the shortest text that reads back to the same double
            for t, row in zip(ch.t.tolist(), ch.values.tolist()):
                writer.writerow([t, *row])
        written.append(path)
    path = out / "events.csv"
    with open(path, "w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(["t [s]", "kind", "message"])
        for ev in log.events:
            writer.writerow([float(ev["t"]), ev["kind"], ev["message"]])
    written.append(path)
    return written
