"""``rig review LOG --report DIR``: a self-contained HTML report of a run, beside its JSON summary.

``DIR/index.html`` opens from the file (no server, no network): the plots are
PNGs embedded as data URIs, the style is inline.  ``DIR/summary.json`` is
what ``rig review --json`` prints.  Sections:

1. run identity and provenance;
2. the cyclogram's phases on a timeline, with supervisor levels, trips and
   other events marked, and the event list;
3. the signals per phase (stand: speeds, pressures, displacement, torques;
   bus: speeds, displacements, pressure, powers);
4. theory beside measurement: the stand's full and simplified models re-run
   from the log's own commands (:mod:`rig.report_theory`) over the measured
   traces like Fig. 8, with RMS and largest deviation per signal and phase;
   for a bus-in-the-loop run also the bus model's prediction against the
   measurement (:mod:`rig.bus_hil_review`);
5. the energy flow (input, stored change, dissipated per component) as a
   table and stacked bars — from the log's model energy account if it has
   one, else from the re-run model's account on the log's commands;
6. KPIs: energy transferred and HST efficiency per regime (stand);
7. timing: the lateness histogram, late ticks, the wire's statistics.

A section the log has no data for says so rather than vanish.
"""
from __future__ import annotations

import base64
import html
import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from rig import report_figures as F
from rig.mcap_log import ChannelData, LogData

__all__ = ["write_report", "stand_kpis"]

RPM = 30.0 / math.pi
_CSS = """body{font-family:system-ui,sans-serif;max-width:1060px;margin:1em auto;padding:0 1em;color:#222}
h1{font-size:1.5em}h2{font-size:1.15em;border-bottom:1px solid #ccc;margin-top:1.6em}
table{border-collapse:collapse;font-size:0.85em;margin:0.5em 0}td,th{border:1px solid #ddd;padding:2px 6px;
text-align:right}th{background:#f3f3f3}td.l,th.l{text-align:left}.warn{color:#b9770e}.bad{color:#c0392b}
img{display:block;margin:0.5em 0;border:1px solid #eee}.note{color:#666;font-size:0.85em}"""


def _img(png: bytes, alt: str) -> str:
    import struct

    w, h = struct.unpack(">II", png[16:24])          # the PNG's IHDR: its true pixel size
    data = base64.b64encode(png).decode()
    return f'<img class="plot" alt="{html.escape(alt)}" width="{w}" height="{h}" src="data:image/png;base64,{data}">'


def _table(header: list[str], rows: list[list[Any]], left: int = 1) -> str:
    th = "".join(f'<th class="{"l" if i < left else ""}">{html.escape(str(h))}</th>' for i, h in enumerate(header))
    body = []
    for r in rows:
        body.append("<tr>" + "".join(f'<td class="{"l" if i < left else ""}">{c}</td>' for i, c in enumerate(r))
                    + "</tr>")
    return f"<table><tr>{th}</tr>{''.join(body)}</table>"


def _f(x: Any, fmt: str = "{:.4g}") -> str:
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    return fmt.format(x) if isinstance(x, (int, float)) else html.escape(str(x))


def _phases(summary: dict) -> list[tuple[str, float, float]]:
    return [(p["name"], float(p["t_start"]), float(p["t_end"])) for p in summary.get("phases") or []]


def _work(ch: ChannelData, torque: str, speed: str, rows) -> float | None:
    if torque not in ch.signals or speed not in ch.signals:
        return None
    t, p = ch.t[rows], ch[torque][rows] * ch[speed][rows]
    ok = np.isfinite(p)
    if ok.sum() < 2:
        return None
    return float(np.trapezoid(p[ok], t[ok]))


def stand_kpis(log: LogData, phases: list[tuple[str, float, float]]) -> list[dict[str, Any]]:
    """Per regime phase: the energy it moved and the HST's efficiency (from the measured torques and speeds).

    Regime A (PX10 normal): the A7V's shaft work ``W_P = int M_A7V w_EM dt`` (i_iEM = 1) goes to KES1 as
    the ZM44's shaft work ``W_M = int M_ZM44 w_KES1 dt``: efficiency ``|W_M| / |W_P|``, and KES1 gains
    ``1/2 J (w1^2 - w0^2)``.  Regime B reverses it: ``|W_P| / |W_M|``, the EM shaft gains.
    """
    m, c = log.channels.get("/measurements"), log.channels.get("/commands")
    if m is None or "kes1/speed" not in m.signals:
        return []
    from rig.report_theory import _stand_config
    from rig.simulate import load_stand

    try:
        cfg = load_stand(_stand_config(log))
        j_k1 = cfg.kes1.shaft_inertia_kgm2 or cfg.kes1.inertia_kgm2
        j_em, i_em, i_gm = cfg.em.shaft_inertia_kgm2, cfg.gears.i_em, cfg.gears.i_gm
    except Exception:                                   # noqa: BLE001 - no stand file: no KPIs, said below
        return []
    out = []
    for name, t0, t1 in phases:
        rows = (m.t >= t0) & (m.t <= t1)
        if rows.sum() < 2 or "regime" not in name:
            continue
        rev = c is not None and "valve/px10_reverse" in c.signals and \
            float(np.nanmedian(c["valve/px10_reverse"][(c.t >= t0) & (c.t <= t1)])) > 0.5
        w_p = _work(m, "a7v/torque", "em/speed", rows)
        w_m = _work(m, "zm44/torque", "kes1/speed", rows)
        wk, we = m["kes1/speed"][rows], m["em/speed"][rows]
        e_k1 = 0.5 * j_k1 * (wk[-1] ** 2 - wk[0] ** 2)
        e_em = 0.5 * j_em * (we[-1] ** 2 - we[0] ** 2)
        if w_p is not None:
            w_p /= i_em
        if w_m is not None:
            w_m /= i_gm
        eff = None
        if w_p and w_m:
            eff = abs(w_m) / abs(w_p) if not rev else abs(w_p) / abs(w_m)
        out.append({"phase": name, "regime": "B" if rev else "A", "kes1_energy_change_J": e_k1,
                    "em_shaft_energy_change_J": e_em, "a7v_shaft_work_J": w_p, "zm44_shaft_work_J": w_m,
                    "hst_efficiency": eff})
    return out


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
    from rig.kes_review import is_kes_log

    kes = not bus and is_kes_log(log)
    parts = [f"<!doctype html><html><head><meta charset='utf-8'><title>rig review: "
             f"{html.escape(str(run.get('cyclogram') or run.get('scenario') or log.path.name))}</title>"
             f"<style>{_CSS}</style></head><body>"]
    name = run.get("cyclogram") or run.get("scenario") or log.path.stem
    parts.append(f"<h1>{html.escape(str(name))} — {html.escape(log.path.name)}</h1>")
    status = ("completed" if summary.get("completed") else "<span class='bad'>did not finish</span>")
    if summary.get("truncated"):
        status += " — <span class='bad'>log truncated</span>"
    parts.append(f"<p>{status}; {_f(summary.get('duration_s'), '{:.2f}')} s, {summary.get('ticks')} ticks, "
                 f"dt {_f((summary.get('dt_s') or 0) * 1e3, '{:.4g}')} ms</p>")
    events = summary.get("events") or []
    parts.append(_at_a_glance(summary, events))
    # 1 identity and provenance
    parts.append("<h2>Run and provenance</h2>")
    rows = [[html.escape(k), html.escape(str(v))] for k, v in sorted(run.items())]
    parts.append(_table(["run", "value"], rows, left=2))
    rows = [[html.escape(k), html.escape(str(v)[:160])] for k, v in sorted(prov.items())]
    parts.append("<details><summary>provenance (git revision, file hashes, packages, host)</summary>"
                 + _table(["provenance", "value"], rows, left=2) + "</details>")
    # 2 timeline and events
    parts.append("<h2>Phases and events</h2>")
    parts.append(_img(F.timeline(phases, events), "timeline of phases and events"))
    parts.append(_table(["phase", "start [s]", "end [s]", "duration [s]"],
                        [[html.escape(n), _f(a, "{:.3f}"), _f(b, "{:.3f}"), _f(b - a, "{:.3f}")]
                         for n, a, b in phases]))
    shown = [e for e in events if e.get("kind") not in ("step_start", "step_end")]
    if shown:
        def cls(e):
            return "bad" if e["kind"] in ("trip", "safe_stop_timeout", "safe_unconfirmed", "controller_lost") \
                else "warn" if e["kind"] == "supervisor" else ""
        parts.append(_table(["t [s]", "kind", "message", "values"],
                            [[_f(e.get("t"), "{:.3f}"), f"<span class='{cls(e)}'>{html.escape(e['kind'])}</span>",
                              html.escape(e.get("message", "")),
                              html.escape(", ".join(f"{k}={_f(v)}" for k, v in (e.get("values") or {}).items()))]
                             for e in shown[:200]], left=3))
    # 3 signals
    parts.append("<h2>Signals</h2>")
    if kes:
        from rig.kes_review import kes_traces

        parts.append(_img(kes_traces(log, phases), "signals per phase"))
    else:
        parts.append(_img((F.bus_traces if bus else F.traces)(log, phases), "signals per phase"))
    # 4 theory
    parts.append("<h2>Theory beside measurement</h2>")
    theory = None
    if kes:
        theory = _kes_theory(log, phases, parts)
    elif not bus:
        from rig.report_theory import deviations, rerun_stand_models

        try:
            theory = rerun_stand_models(log)
        except Exception as exc:                        # noqa: BLE001 - the report says why, and goes on
            parts.append(f"<p class='note'>models not re-run: {html.escape(str(exc))}</p>")
        if theory is not None:
            parts.append(f"<p class='note'>full and simplified stand models ({html.escape(str(theory.stand_config))}) "
                         "re-run on the stepped clock from the log's first measured speeds with the log's own "
                         "commands.</p>")
            parts.append(_img(F.theory_overlay(log, theory, phases), "measured against the models"))
            dev = deviations(log, theory, phases)
            parts.append(_table(["phase", "signal", "unit", "full RMS", "full max", "simplified RMS",
                                 "simplified max"],
                                [[html.escape(d["phase"]), d["signal"], d["unit"], _f(d.get("full_rms")),
                                  _f(d.get("full_max")), _f(d.get("simplified_rms")), _f(d.get("simplified_max"))]
                                 for d in dev], left=3))
    hil = summary.get("bus_in_the_loop")
    if hil:
        from rig.bus_hil_review import format_comparison

        parts.append("<pre>" + html.escape("\n".join(format_comparison(hil))) + "</pre>")
    if theory is None and not hil:
        parts.append("<p class='note'>no model to compare with for this log.</p>")
    # 5 energy
    parts.append("<h2>Energy flow</h2>")
    energy, source = summary.get("energy"), "the log's model energy account"
    if kes:
        from rig.kes_review import kes_energy

        energy = kes_energy(log, theory)
        source = ("the measured shaft torque, speed and brake power; losses split by the model re-run"
                  if theory is not None else "the measured shaft torque, speed and brake power")
    if not energy and theory is not None:
        energy, source = _energy_from_theory(theory), "the re-run model's energy account on the log's commands"
    if energy:
        res = energy.get("residual_fraction")
        parts.append(f"<p class='note'>from {source}; " + (
            f"balance residual {_f(res * 100, '{:.3g}')} % of the largest term.</p>" if res is not None else
            "the losses are the balance's rest (no model to check them against).</p>"))
        rows = [[kind, html.escape(k), _f((v or 0) / 1e3, "{:.3f}")]
                for kind in ("input", "stored", "dissipated") for k, v in energy.get(kind, {}).items()]
        parts.append(_table(["kind", "component", "energy [kJ]"], rows, left=2))
        parts.append(_img(F.energy_bars(energy), "energy flow"))
    else:
        parts.append("<p class='note'>the log has no energy account.</p>")
    # 6 KPIs
    parts.append("<h2>KPIs</h2>")
    kp = stand_kpis(log, phases) if not bus and not kes else []
    if kes:
        parts += _kes_kpi_table(log, phases)
    if kp:
        parts.append(_table(["phase", "regime", "ΔE KES1 [kJ]", "ΔE EM shaft [kJ]", "A7V shaft work [kJ]",
                             "ZM44 shaft work [kJ]", "HST efficiency"],
                            [[html.escape(k["phase"]), k["regime"], _f(k["kes1_energy_change_J"] / 1e3),
                              _f(k["em_shaft_energy_change_J"] / 1e3),
                              _f(None if k["a7v_shaft_work_J"] is None else k["a7v_shaft_work_J"] / 1e3),
                              _f(None if k["zm44_shaft_work_J"] is None else k["zm44_shaft_work_J"] / 1e3),
                              _f(k["hst_efficiency"], "{:.3f}")] for k in kp], left=2))
    parts += _extra_kpis(log)
    # 7 timing
    parts.append("<h2>Timing</h2>")
    timing = summary.get("timing") or {}
    lat = timing.get("lateness_us") or {}
    parts.append(f"<p>clock {html.escape(str(timing.get('clock')))}, {timing.get('ticks', 0)} ticks, "
                 f"{timing.get('late_ticks', 0)} late; lateness p50 {_f(lat.get('p50'))} µs, p99 "
                 f"{_f(lat.get('p99'))} µs, max {_f(lat.get('max'))} µs. "
                 f"{html.escape(str(run.get('timing_reference') or 'No host reference (cyclictest) was measured with this run; make bench measures one.'))}</p>")
    tch = next((ch for ch in log.channels.values() if "timing/lateness_us" in ch.signals), None)
    if tch is not None and timing.get("clock") == "wall" and len(tch):
        parts.append(_img(F.lateness_histogram(tch["timing/lateness_us"], float(summary.get("dt_s") or 1e-3)),
                          "lateness histogram"))
    end = next((e for e in events if e.get("kind") == "run_end"), None)
    if end and end.get("values"):
        parts.append(_table(["statistic", "value"], [[html.escape(k), _f(v)] for k, v in end["values"].items()]))
    parts.append(_SIZES_JS + "</body></html>")
    path = out / "index.html"
    path.write_text("\n".join(parts), encoding="utf-8")
    return path


#: after load, every plot records its decoded and its laid-out size (read by the headless-browser test)
_SIZES_JS = ("<script>addEventListener('load',()=>{for(const i of document.images){i.dataset.rendered="
             "i.naturalWidth+'x'+i.naturalHeight+'/'+Math.round(i.getBoundingClientRect().width)}"
             "document.body.dataset.loaded='1'})</script>")


def _kes_theory(log: LogData, phases, parts: list[str]):
    """The KES model re-run beside the measurement (section 4 of a KES run's report); the theory or None."""
    from rig.kes_review import kes_deviations, kes_theory_overlay, rerun_kes_model

    try:
        theory = rerun_kes_model(log)
    except Exception as exc:                            # noqa: BLE001 - the report says why, and goes on
        parts.append(f"<p class='note'>model not re-run: {html.escape(str(exc))}</p>")
        return None
    if theory is None:
        return None
    parts.append(f"<p class='note'>the KES stand model ({html.escape(str(theory.stand_config))}: bearings and "
                 "windage by housing pressure, Eq. 6) re-run on the stepped clock from the log's first measured "
                 "speed, pressure and bearing temperatures with the log's own commands, without sensor noise.</p>")
    parts.append(_img(kes_theory_overlay(log, theory, phases), "measured against the model"))
    dev = kes_deviations(log, theory, phases)
    parts.append(_table(["phase", "signal", "unit", "RMS", "max"],
                        [[html.escape(d["phase"]), d["signal"], d["unit"], _f(d["rms"]), _f(d["max"])]
                         for d in dev], left=3))
    return theory


def _kes_kpi_table(log: LogData, phases) -> list[str]:
    from rig.kes_review import kes_phase_kpis

    rows = kes_phase_kpis(log, phases)
    if not rows:
        return []
    return ["<p class='note'>per phase, from the measured speed and shaft torque (J of the stand file): the "
            "flywheel's efficiency dE/W charging and W/dE discharging (eta_KES of Eq. 6 as measured), the mean "
            "loss power coasting.</p>",
            _table(["phase", "kind", "n start [rpm]", "n end [rpm]", "mean M [N·m]", "shaft work [kJ]", "ΔE [kJ]",
                    "loss [kJ]", "eta_KES", "loss power [W]"],
                   [[html.escape(r["phase"]), r["kind"], _f(r["speed_start_rad_s"] * RPM, "{:.0f}"),
                     _f(r["speed_end_rad_s"] * RPM, "{:.0f}"), _f(r["torque_mean_Nm"], "{:.1f}"),
                     _f(r["shaft_work_J"] / 1e3), _f(r["energy_change_J"] / 1e3), _f(r["loss_J"] / 1e3),
                     _f(r["efficiency"], "{:.4f}"), _f(r["loss_power_W"], "{:.0f}")] for r in rows], left=2)]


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
                    f"{_f(trips[0].get('t'), '{:.3f}')} s</span>")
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
    return [_table(["KPI", "value"], [[html.escape(k), _f(v)] for k, v in values.items()])]
