"""``rig review LOG --report DIR``: a self-contained HTML report of a run, beside its JSON summary.

``DIR/index.html`` opens from the file (no server, no network): the plots are
PNGs embedded as data URIs, the style is inline.  ``DIR/summary.json`` is
what ``rig review --json`` prints.  Sections:

1. run identity and provenance;
2. the cyclogram's phases on a timeline, with supervisor levels, trips and
   other events marked, and the event list;
3. the signals per phase;
4. theory beside measurement: the stand's model re-run from the log's own
   commands over the measured traces, with RMS and largest deviation per
   signal and phase; for a bus-in-the-loop run also the bus model's
   prediction against the measurement (:mod:`rig.bus_hil_review`);
5. the energy flow (input, stored change, dissipated per component) as a
   table and stacked bars — the stand's own account if it gives one, else
   the log's model energy account, else the re-run model's;
6. KPIs: the stand's tables, then the KPIs of :mod:`rig.kpis`;
7. timing: the lateness histogram, late ticks, the wire's statistics.

Sections 3, 4 and 6 and the account of 5 come from the log's stand, its
``report`` part (:class:`StandSections`, e.g. ``stands/a7v_zm44_kes/report.py``:
the full and simplified models like Fig. 8, the energy moved and the HST's
efficiency per regime); a bus run's from the bus model.

A section the log has no data for says so rather than vanish.
"""
from __future__ import annotations

import html
import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from rig import report_figures as F
from rig.mcap_log import ChannelData, LogData
from rig.report_html import fmt, img, table

__all__ = ["StandSections", "write_report"]

RPM = 30.0 / math.pi
_CSS = """body{font-family:system-ui,sans-serif;max-width:1060px;margin:1em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}td,th{border:1px solid #ddd;padding:2px 6px;
text-align:right}th{background:#f3f3f3}td.l,th.l{text-align:left}.warn{color:#b9770e}.bad{color:#c0392b}
img{display:block;margin:0.5em 0;border:1px solid #eee}.note{color:#666;font-size:0.85em}"""


@dataclass
class StandSections:
    """What a stand's ``report`` part (foundation/stand_registry.py) puts into its run's report.

    Attributes:
        traces: Section 3, the signals per phase (HTML).
        theory: Section 4, the stand's model beside the measurement (HTML parts; empty: no model).
        model: The re-run model (with an ``energy`` account), for section 5 when the log has no account.
        energy: Section 5's account (``input``, ``stored``, ``dissipated``, ``residual_fraction``); None: the
            log's own.
        energy_source: Where ``energy`` comes from, said above its table.
        kpis: Section 6's stand tables (HTML parts), before the KPIs of rig/kpis.py.
    """

    traces: str
    theory: list[str] = field(default_factory=list)
    model: Any = None
    energy: dict | None = None
    energy_source: str | None = None
    kpis: list[str] = field(default_factory=list)


def _phases(summary: dict) -> list[tuple[str, float, float]]:
    return [(p["name"], float(p["t_start"]), float(p["t_end"])) for p in summary.get("phases") or []]


def _energy_from_theory(theory) -> dict | None:
    from rig.review import _energy

    names = list(theory.energy)
    if not names:
        return None
    ch = ChannelData("/model/energy", names, {n: "J" for n in names}, theory.t,
                     np.column_stack([theory.energy[n] for n in names]))
    return _energy(ch)


def write_report(log: LogData, summary: dict, out_dir: str | Path) -> Path:
    """Write ``out_dir/index.html`` and ``out_dir/summary.json``; return the HTML's path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=1, allow_nan=False), encoding="utf-8")
    run, prov = summary.get("run") or {}, summary.get("provenance") or {}
    phases = _phases(summary)
    bus = run.get("kind") == "bus"
    stand = None if bus else _stand_sections(log, summary, phases)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>rig review: "
             f"{html.escape(str(run.get('cyclogram') or run.get('scenario') or log.path.name))}</title>"
             f"<style>{_CSS}</style></head><body>"]
    name = run.get("cyclogram") or run.get("scenario") or log.path.stem
    parts.append(f"<h1>{html.escape(str(name))} — {html.escape(log.path.name)}</h1>")
    status = ("completed" if summary.get("completed") else "<span class='bad'>did not finish</span>")
    if summary.get("truncated"):
        status += " — <span class='bad'>log truncated</span>"
    parts.append(f"<p>{status}; {fmt(summary.get('duration_s'), '{:.2f}')} s, {summary.get('ticks')} ticks, "
                 f"dt {fmt((summary.get('dt_s') or 0) * 1e3, '{:.4g}')} ms</p>")
    events = summary.get("events") or []
    parts.append(_at_a_glance(summary, events))
    # 1 identity and provenance
    parts.append("<h2>Run and provenance</h2>")
    rows = [[html.escape(k), html.escape(str(v))] for k, v in sorted(run.items())]
    parts.append(table(["run", "value"], rows, left=2))
    rows = [[html.escape(k), html.escape(str(v)[:160])] for k, v in sorted(prov.items())]
    parts.append("<details><summary>provenance (git revision, file hashes, packages, host)</summary>"
                 + table(["provenance", "value"], rows, left=2) + "</details>")
    # 2 timeline and events
    parts.append("<h2>Phases and events</h2>")
    parts.append(img(F.timeline(phases, events), "timeline of phases and events"))
    parts.append(table(["phase", "start [s]", "end [s]", "duration [s]"],
                        [[html.escape(n), fmt(a, "{:.3f}"), fmt(b, "{:.3f}"), fmt(b - a, "{:.3f}")]
                         for n, a, b in phases]))
    shown = [e for e in events if e.get("kind") not in ("step_start", "step_end")]
    if shown:
        def cls(e):
            return "bad" if e["kind"] in ("trip", "safe_stop_timeout", "safe_unconfirmed", "controller_lost") \
                else "warn" if e["kind"] == "supervisor" else ""
        parts.append(table(["t [s]", "kind", "message", "values"],
                            [[fmt(e.get("t"), "{:.3f}"), f"<span class='{cls(e)}'>{html.escape(e['kind'])}</span>",
                              html.escape(e.get("message", "")),
                              html.escape(", ".join(f"{k}={fmt(v)}" for k, v in (e.get("values") or {}).items()))]
                             for e in shown[:200]], left=3))
    # 3 signals
    parts.append("<h2>Signals</h2>")
    parts.append(stand.traces if stand is not None else img(F.bus_traces(log, phases), "signals per phase"))
    # 4 theory
    parts.append("<h2>Theory beside measurement</h2>")
    theory = None if stand is None else stand.model
    parts += [] if stand is None else stand.theory
    hil = summary.get("bus_in_the_loop")
    if hil:
        from rig.bus_hil_review import format_comparison

        parts.append("<pre>" + html.escape("\n".join(format_comparison(hil))) + "</pre>")
    if theory is None and not hil:
        parts.append("<p class='note'>no model to compare with for this log.</p>")
    # 5 energy
    parts.append("<h2>Energy flow</h2>")
    energy, source = summary.get("energy"), "the log's model energy account"
    if stand is not None and stand.energy is not None:
        energy, source = stand.energy, stand.energy_source
    if not energy and theory is not None:
        energy, source = _energy_from_theory(theory), "the re-run model's energy account on the log's commands"
    if energy:
        res = energy.get("residual_fraction")
        parts.append(f"<p class='note'>from {source}; " + (
            f"balance residual {fmt(res * 100, '{:.3g}')} % of the largest term.</p>" if res is not None else
            "the losses are the balance's rest (no model to check them against).</p>"))
        rows = [[kind, html.escape(k), fmt((v or 0) / 1e3, "{:.3f}")]
                for kind in ("input", "stored", "dissipated") for k, v in energy.get(kind, {}).items()]
        parts.append(table(["kind", "component", "energy [kJ]"], rows, left=2))
        parts.append(img(F.energy_bars(energy), "energy flow"))
    else:
        parts.append("<p class='note'>the log has no energy account.</p>")
    # 6 KPIs
    parts.append("<h2>KPIs</h2>")
    parts += [] if stand is None else stand.kpis
    parts += _extra_kpis(log)
    # 7 timing
    parts.append("<h2>Timing</h2>")
    timing = summary.get("timing") or {}
    lat = timing.get("lateness_us") or {}
    parts.append(f"<p>clock {html.escape(str(timing.get('clock')))}, {timing.get('ticks', 0)} ticks, "
                 f"{timing.get('late_ticks', 0)} late; lateness p50 {fmt(lat.get('p50'))} µs, p99 "
                 f"{fmt(lat.get('p99'))} µs, max {fmt(lat.get('max'))} µs. "
                 f"{html.escape(str(run.get('timing_reference') or 'No host reference (cyclictest) was measured with this run; make bench measures one.'))}</p>")
    tch = next((ch for ch in log.channels.values() if "timing/lateness_us" in ch.signals), None)
    if tch is not None and timing.get("clock") == "wall" and len(tch):
        parts.append(img(F.lateness_histogram(tch["timing/lateness_us"], float(summary.get("dt_s") or 1e-3)),
                          "lateness histogram"))
    end = next((e for e in events if e.get("kind") == "run_end"), None)
    if end and end.get("values"):
        parts.append(table(["statistic", "value"], [[html.escape(k), fmt(v)] for k, v in end["values"].items()]))
    parts.append(_SIZES_JS + "</body></html>")
    path = out / "index.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


#: after load, every plot records its decoded and its laid-out size (read by the headless-browser test)
_SIZES_JS = ("<script>addEventListener('load',()=>{for(const i of document.images){i.dataset.rendered="
             "i.naturalWidth+'x'+i.naturalHeight+'/'+Math.round(i.getBoundingClientRect().width)}"
             "document.body.dataset.loaded='1'})</script>")


def _stand_sections(log: LogData, summary: dict, phases) -> StandSections:
    """The sections the log's stand puts in (its ``report`` part); a stand without one: its traces alone."""
    from foundation.stand_registry import stand_of_log

    kind = stand_of_log(log.metadata)
    if kind is not None and kind.has("report"):
        return kind.part("report")(log, summary, phases)
    return StandSections(img(F.traces(log, phases), "signals per phase"))


def _at_a_glance(summary: dict, events: list[dict]) -> str:
    """One paragraph: how the run ended, what the supervisor did, the largest values."""
    trips = [e for e in events if e.get("kind") == "trip"]
    sup = [e for e in events if e.get("kind") == "supervisor"]
    end = next((e for e in events if e.get("kind") == "run_end"), None)
    sig = summary.get("signals") or {}
    peaks = []
    for name, scale, unit in (("em/speed", RPM, "rpm"), ("kes1/speed", RPM, "rpm"), ("hst/pressure", 1e-5, "bar"),
                              ("vehicle/speed", 3.6, "km/h"), ("kes/speed", RPM, "rpm")):
        mx = (sig.get(name) or {}).get("max")
        if mx is not None:
            peaks.append(f"{name} max {mx * scale:.4g} {unit}")
    text = [f"<b>{html.escape(end['message']) if end else 'no run_end event: the run did not finish'}</b>"]
    if trips:
        text.append(f"<span class='bad'>safe stop: {html.escape(trips[0]['message'])} at "
                    f"{fmt(trips[0].get('t'), '{:.3f}')} s</span>")
    text.append(f"{len(sup)} supervisor level change(s)")
    return "<p>" + "; ".join(text + peaks) + ".</p>"


def _extra_kpis(log: LogData) -> list[str]:
    """The run's KPIs of :mod:`rig.kpis` (stand and bus), when that module is there."""
    try:
        from rig.kpis import kpis
    except ImportError:
        return []
    try:
        values = kpis(log)
    except Exception as exc:                            # noqa: BLE001 - the report says why, and goes on
        return [f"<p class='note'>KPIs not computed: {html.escape(str(exc))}</p>"]
    if not values:
        return []
    return [table(["KPI", "value"], [[html.escape(k), fmt(v)] for k, v in values.items()])]
