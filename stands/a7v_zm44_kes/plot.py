"""Plots of run logs (matplotlib, headless).

:func:`plot_stand_run` draws a stand run the way Fig. 8 of seed 000 does —
speeds of the EM shaft and KES1 over the whole sequence, the full model (or
the measurement) as solid lines and the simplified "theory" model dashed —
with the circuit and control pressures and the A7V displacement below, and
the cyclogram's phases shaded and named.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from rig.mcap_log import LogData

_RPM = 60.0 / (2.0 * math.pi)


def _phases(log: LogData) -> list[tuple[str, float, float]]:
    starts = [(e["t"], e["message"]) for e in log.events if e["kind"] == "step_start"]
    t_end = max(float(c.t[-1]) for c in log.channels.values() if len(c.t))
    out = []
    for i, (t0, name) in enumerate(starts):
        t1 = starts[i + 1][0] if i + 1 < len(starts) else t_end
        out.append((name, t0, t1))
    return out


def plot_stand_run(log: LogData, out: str | Path, *, title: str | None = None) -> Path:
    """Write a PNG of a stand run (A7V/ZM44 + KES signals) and return its path."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(3, 1, figsize=(11, 8.5), sharex=True,
                             gridspec_kw={"height_ratios": [2.2, 1.4, 1.0]})
    ax_w, ax_p, ax_k = axes
    measured = log.metadata.get("run", {}).get("clock") == "wall"
    kind = "measured (over the wire)" if measured else "full model"
    for name, label, color in (("em/speed", "EM shaft (A7V)", "tab:blue"),
                               ("kes1/speed", "KES1 (ZM44)", "tab:red"),
                               ("kes2/speed", "KES2 (V-belt)", "tab:green")):
        if log.has(name):
            t, v, _u = log.signal(name)
            ax_w.plot(t, v * _RPM, color=color, lw=1.4, label=f"{label}, {kind}")
    for name, color in (("simplified/em/speed", "tab:blue"), ("simplified/kes1/speed", "tab:red")):
        if log.has(name):
            t, v, _u = log.signal(name)
            ax_w.plot(t, v * _RPM, color=color, lw=1.0, ls="--",
                      label="simplified model (Eq. 11, last two)" if color == "tab:blue" else None)
    ax_w.set_ylabel("speed [rpm]")
    ax_w.legend(loc="upper left", fontsize=8, ncol=2)
    for name, label, color in (("hst/pressure", "p_A circuit", "tab:purple"),
                               ("a7v/control_pressure", "p_0 control", "tab:orange")):
        if log.has(name):
            t, v, _u = log.signal(name)
            ax_p.plot(t, v * 1e-5, color=color, lw=1.0, label=label)
    if log.has("valve/relief_setpoint") and log.has("valve/relief_active"):
        t, sp, _u = log.signal("valve/relief_setpoint")
        _t, act, _u = log.signal("valve/relief_active")
        ax_p.plot(t, np.where(act > 0.5, sp * 1e-5, np.nan), color="grey", lw=0.8, ls=":",
                  label="relief valve setpoint")
    ax_p.set_ylabel("pressure [bar]")
    ax_p.legend(loc="upper left", fontsize=8)
    if log.has("a7v/displacement"):
        t, v, _u = log.signal("a7v/displacement")
        ax_k.plot(t, v, color="black", lw=1.0, label="A7V k̂")
    ax_k.set_ylabel("k̂ [-]")
    ax_k.set_ylim(0.0, 1.1)
    ax_k.set_xlabel("time [s]")
    for i, (name, t0, t1) in enumerate(_phases(log)):
        for ax in axes:
            if i % 2 == 0:
                ax.axvspan(t0, t1, color="0.93", zorder=0)
        ax_w.text(0.5 * (t0 + t1), 1.0, name, transform=ax_w.get_xaxis_transform(),
                  ha="center", va="bottom", fontsize=7, rotation=0)
    for ax in axes:
        ax.grid(True, lw=0.3)
    run = log.metadata.get("run", {})
    fig.suptitle(title or f"{run.get('cyclogram', log.path.stem)} — {run.get('stand', '')}"
                 f" ({run.get('clock', '')} clock)" + ("  [TRUNCATED LOG]" if log.truncated else ""),
                 fontsize=11)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
