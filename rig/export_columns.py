"""What the export formats share: file stems per channel, text that survives UTF-8 and XML, and the
signals as contiguous columns (:mod:`rig.export`, :mod:`rig.export_mdf4`, :mod:`rig.export_parquet`)."""
from __future__ import annotations

import re

import numpy as np

from rig.mcap_log import LogData

_BAD_TEXT = re.compile(r"[\x00-\x08\x0b\x0c\x0e-\x1f\ufffe\uffff]")


def safe_text(text: object) -> str:
    """Text that survives UTF-8 and XML: lone surrogates become ``?``, control characters U+FFFD."""
    return _BAD_TEXT.sub("\ufffd", str(text).encode("utf-8", "replace").decode("utf-8"))


def csv_name(topic: str) -> str:
    """File stem for a topic: ``"/model/state"`` -> ``"model_state"``.

    Args:
        topic: MCAP topic.

    Returns:
        A file-name-safe stem (``"channel"`` if nothing usable is left).
    """
    stem = re.sub(r"[^A-Za-z0-9._-]+", "_", topic.strip("/")).strip("_.")
    return stem or "channel"


def channel_stems(log: LogData) -> dict[str, str]:
    """File stem per topic, unique and never ``"events"`` (``/a/b`` and ``/a_b`` get ``a_b``, ``a_b_2``)."""
    stems: dict[str, str] = {}
    used = {"events"}
    for topic in log.channels:
        stem, k = csv_name(topic), 2
        base = stem
        while stem in used:
            stem, k = f"{base}_{k}", k + 1
        used.add(stem)
        stems[topic] = stem
    return stems


def signal_columns(values: np.ndarray, block: int = 4096) -> np.ndarray:
    """The transpose of ``values`` (rows, signals) as a C-contiguous float64 (signals, rows) array.

    Copied a block of rows at a time, which keeps both sides in cache (about twice as fast as
    ``np.ascontiguousarray(values.T)`` on a one-hour log), so each signal is a contiguous row
    that asammdf and pyarrow take without another copy.
    """
    values = np.asarray(values, dtype=np.float64)
    n = values.shape[0]
    out = np.empty((values.shape[1], n), dtype=np.float64)
    for i in range(0, n, block):
        out[:, i:i + block] = values[i:i + block].T
    return out
