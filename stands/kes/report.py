"""The KES stand's sections of a run's report (its ``report`` part, rig/report.py): the traces, the KES
model re-run beside the measurement, the energy from the measured shaft work, the flywheel's efficiency
per phase."""
from __future__ import annotations

import html
import math

from rig.mcap_log import LogData
from rig.report import StandSections
from rig.report_html import fmt, img, table

__all__ = ["kes_report"]

RPM = 30.0 / math.pi                 # rpm per rad/s


def kes_report(log: LogData, summary: dict, phases) -> StandSections:
    """Sections 3 to 6 of a KES stand run's report."""
    from stands.kes.review import kes_energy, kes_traces

    sections = StandSections(img(kes_traces(log, phases), "signals per phase"))
    sections.model = _kes_theory(log, phases, sections.theory)
    sections.energy = kes_energy(log, sections.model)
    sections.energy_source = ("the measured shaft torque, speed and brake power; losses split by the model re-run"
                              if sections.model is not None else "the measured shaft torque, speed and brake power")
    sections.kpis = _kes_kpi_table(log, phases)
    return sections


def _kes_theory(log: LogData, phases, parts: list[str]):
    """The KES model re-run beside the measurement (section 4 of a KES run's report); the theory or None."""
    from stands.kes.review import kes_deviations, kes_theory_overlay, rerun_kes_model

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
    parts.append(img(kes_theory_overlay(log, theory, phases), "measured against the model"))
    dev = kes_deviations(log, theory, phases)
    parts.append(table(["phase", "signal", "unit", "RMS", "max"],
                        [[html.escape(d["phase"]), d["signal"], d["unit"], fmt(d["rms"]), fmt(d["max"])]
                         for d in dev], left=3))
    return theory


def _kes_kpi_table(log: LogData, phases) -> list[str]:
    from stands.kes.review import kes_phase_kpis

    rows = kes_phase_kpis(log, phases)
    if not rows:
        return []
    return ["<p class='note'>per phase, from the measured speed and shaft torque (J of the stand file): the "
            "flywheel's efficiency dE/W charging and W/dE discharging (eta_KES of Eq. 6 as measured), the mean "
            "loss power coasting.</p>",
            table(["phase", "kind", "n start [rpm]", "n end [rpm]", "mean M [N·m]", "shaft work [kJ]", "ΔE [kJ]",
                    "loss [kJ]", "eta_KES", "loss power [W]"],
                   [[html.escape(r["phase"]), r["kind"], fmt(r["speed_start_rad_s"] * RPM, "{:.0f}"),
                     fmt(r["speed_end_rad_s"] * RPM, "{:.0f}"), fmt(r["torque_mean_Nm"], "{:.1f}"),
                     fmt(r["shaft_work_J"] / 1e3), fmt(r["energy_change_J"] / 1e3), fmt(r["loss_J"] / 1e3),
                     fmt(r["efficiency"], "{:.4f}"), fmt(r["loss_power_W"], "{:.0f}")] for r in rows], left=2)]
