"""The HTML pieces of a run's report (rig/report.py) and of the stands' own sections: an embedded PNG, a
table, a number."""
from __future__ import annotations

import base64
import html
import math
from typing import Any

__all__ = ["img", "table", "fmt"]


def img(png: bytes, alt: str) -> str:
    import struct

    w, h = struct.unpack(">II", png[16:24])          # the PNG's IHDR: its true pixel size
    data = base64.b64encode(png).decode()
    return f'<img class="plot" alt="{html.escape(alt)}" width="{w}" height="{h}" src="data:image/png;base64,{data}">'


def table(header: list[str], rows: list[list[Any]], left: int = 1) -> str:
    th = "".join(f'<th class="{"l" if i < left else ""}">{html.escape(str(h))}</th>' for i, h in enumerate(header))
    body = []
    for r in rows:
        body.append("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{c}</td>' for i, c in enumerate(r))
                    + "</tr>")
    return f"<table><tr>{th}</tr>{''.join(body)}</table>"


def fmt(x: Any, fmt: str = "{:.4g}") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return fmt.format(x) if isinstance(x, (int, float)) else html.escape(str(x))
