"""The A7V/ZM44 + KES stand's sections of a run's report (its ``report`` part, rig/report.py): the traces,
the full and simplified models re-run beside the measurement (like Fig. 8), the energy moved and the HST's
efficiency per regime."""
from __future__ import annotations

import html
from typing import Any

import numpy as np

from rig import report_figures as F
from rig.mcap_log import ChannelData, LogData
from rig.report import StandSections
from rig.report_html import fmt, img, table

__all__ = ["a7v_report", "stand_kpis"]


def a7v_report(log: LogData, summary: dict, phases) -> StandSections:
    """Sections 3, 4 and 6 of an A7V stand run's report."""
    sections = StandSections(img(F.traces(log, phases), "signals per phase"))
    from rig.report_theory import deviations, rerun_stand_models

    try:
        sections.model = rerun_stand_models(log)
    except Exception as exc:                        # noqa: BLE001 - the report says why, and goes on
        sections.theory.append(f"<p class='note'>models not re-run: {html.escape(str(exc))}</p>")
    theory = sections.model
    if theory is not None:
        sections.theory.append(
            f"<p class='note'>full and simplified stand models ({html.escape(str(theory.stand_config))}) "
            "re-run on the stepped clock from the log's first measured speeds with the log's own commands.</p>")
        sections.theory.append(img(F.theory_overlay(log, theory, phases), "measured against the models"))
        dev = deviations(log, theory, phases)
        sections.theory.append(table(["phase", "signal", "unit", "full RMS", "full max", "simplified RMS",
                                      "simplified max"],
                                     [[html.escape(d["phase"]), d["signal"], d["unit"], fmt(d.get("full_rms")),
                                       fmt(d.get("full_max")), fmt(d.get("simplified_rms")),
                                       fmt(d.get("simplified_max"))] for d in dev], left=3))
    kp = stand_kpis(log, phases)
    if kp:
        sections.kpis.append(_kpi_table(kp))
    return sections


def _kpi_table(kp: list[dict[str, Any]]) -> str:
    return table(["phase", "regime", "ΔE KES1 [kJ]", "ΔE EM shaft [kJ]", "A7V shaft work [kJ]",
                  "ZM44 shaft work [kJ]", "HST efficiency"],
                 [[html.escape(k["phase"]), k["regime"], fmt(k["kes1_energy_change_J"] / 1e3),
                   fmt(k["em_shaft_energy_change_J"] / 1e3),
                   fmt(None if k["a7v_shaft_work_J"] is None else k["a7v_shaft_work_J"] / 1e3),
                   fmt(None if k["zm44_shaft_work_J"] is None else k["zm44_shaft_work_J"] / 1e3),
                   fmt(k["hst_efficiency"], "{:.3f}")] for k in kp], left=2)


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
