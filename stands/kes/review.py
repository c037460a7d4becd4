"""Review of a KES stand run: its signals, the model beside the measurement, the energy account, KPIs.

Used by ``rig review --report`` (:mod:`rig.report`) and ``rig compare``
(:mod:`rig.kpis`) for logs of the flywheel characterisation stand
(``/measurements`` with ``kes/speed`` and ``kes/shaft_torque``).  Conventions
(SI; seed 000, Eq. 6): ``kes/shaft_torque`` M is the torque the rotor receives
(+ accelerates it), the rotor's kinetic energy is ``E = 1/2 J w^2`` with J of
the stand file the log names, and

    J dw/dt = M - M_brake - M_loss(w, p)

so over a phase the shaft work ``W = int M w dt`` and the brake work
``W_b = int P_brake dt`` leave ``W_loss = W - W_b - dE`` (bearings and windage
together; the measured speed and torque carry sensor noise, so a short phase's
loss is uncertain by about ``J w sigma_w``).

* :func:`rerun_kes_model`: :class:`stands.kes.model.KesStandModel`
  driven by the log's own commands from the log's first measured speed,
  housing pressure and bearing temperatures (the model without sensor noise);
  its ``kes/speed``, ``kes/housing_pressure`` and bearing temperatures beside
  the measured ones, RMS and max deviation per phase; its energy account splits
  the losses into bearings and windage.
* :func:`kes_energy`: the measured energy account of the whole run, in the
  ``input``/``stored``/``dissipated`` form of ``rig review``.
* :func:`kes_phase_kpis`: per phase, what it was (charge, discharge, coast),
  its speeds, shaft work, kinetic-energy change, loss and, for charge and
  discharge, the flywheel's efficiency (``dE / W`` charging, ``W / dE``
  discharging: eta_KES of Eq. 6 as measured); for a coast the mean loss power.
* :func:`kes_kpis`: the run's KPIs for ``rig compare`` (names end in their unit).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rig.mcap_reader import ChannelData, LogData

__all__ = ["is_kes_log", "kes_inertia", "KesTheory", "rerun_kes_model", "kes_deviations", "kes_energy",
           "kes_phase_kpis", "kes_kpis", "kes_traces", "kes_theory_overlay"]

RPM = math.pi / 30.0
ROOT = Path(__file__).resolve().parents[2]
#: measured signals the model is compared on (name, model column, display scale, unit)
COMPARED = (("kes/speed", RPM, "rpm"), ("kes/housing_pressure", 1.0, "Pa"),
            ("kes/bearing_temp_de", 1.0, "K"), ("kes/bearing_temp_nde", 1.0, "K"))
#: a phase whose |mean shaft torque| is below this is a coast [N·m]
COAST_TORQUE_NM = 2.0


def is_kes_log(log: LogData) -> bool:
    """True for a log of the KES stand (its measurements have the rotor speed and shaft torque)."""
    m = log.channels.get("/measurements")
    return m is not None and "kes/speed" in m.signals and "kes/shaft_torque" in m.signals


def _stand_file(log: LogData) -> Path:
    prov = log.metadata.get("provenance", {})
    p = Path(prov.get("stand_config_path", ROOT / "config" / "stands" / "kes.yaml"))
    return p if p.is_file() else ROOT / "config" / "stands" / "kes.yaml"


def _cfg(log: LogData):
    from stands.kes.params import load_kes_stand_config

    return load_kes_stand_config(_stand_file(log))


def kes_inertia(log: LogData) -> float:
    """The rotor's J [kg·m²] of the stand file the log names (else config/stands/kes.yaml)."""
    return float(_cfg(log).rotor.inertia_kgm2)


@dataclass
class KesTheory:
    """The model re-run on the log's commands: time, traces by measured name, energy account."""

    t: np.ndarray
    traces: dict[str, np.ndarray]
    energy: dict[str, np.ndarray]
    stand_config: Path


def _first(ch: ChannelData, name: str, default: float) -> float:
    if name not in ch.signals or not len(ch):
        return default
    v = ch[name]
    ok = v[np.isfinite(v)]
    return float(ok[0]) if ok.size else default


def rerun_kes_model(log: LogData) -> KesTheory | None:
    """The KES model on the log's commands (see the module docstring); None without KES commands."""
    from stands.kes.model import COL, COMMANDS, KesStandModel

    m, c = log.channels.get("/measurements"), log.channels.get("/commands")
    if m is None or c is None or not len(c) or "drive/torque_setpoint" not in c.signals:
        return None
    path = _stand_file(log)
    cfg = _cfg(log)
    dt = float(log.metadata.get("run", {}).get("dt_s", "0.001"))
    model = KesStandModel(cfg, dt)
    model.reset(max(_first(m, "kes/speed", 0.0), 0.0), _first(m, "kes/housing_pressure", None) if
                "kes/housing_pressure" in m.signals else None,
                (_first(m, "kes/bearing_temp_de", cfg.bearings.ambient_temperature_K),
                 _first(m, "kes/bearing_temp_nde", cfg.bearings.ambient_temperature_K)))
    names = [n for n in COMMANDS if n in c.signals]
    u = np.column_stack([c[n] for n in names])
    u = np.where(np.isfinite(u), u, 0.0)
    # a row's commands go out after its measurement was read: the stand applies them from the next tick
    u0 = np.array([model.input(n) for n in names])
    u = np.vstack([u0[None, :], u[:-1]])
    n = len(c)
    change = np.flatnonzero(np.any(u[1:] != u[:-1], axis=1)) + 1
    bounds = np.concatenate(([0], change, [n]))
    out = np.zeros((n, len(COL)))
    for a, b in zip(bounds[:-1], bounds[1:]):
        model.advance(int(b - a), dict(zip(names, u[a].tolist())), out[a:b])
    t = c.t[0] + dt * np.arange(n)
    traces = {name: m.as_stored(out[:, COL[name]]) for name, _s, _u in COMPARED if name in COL}
    energy = {k: out[:, COL[k]] for k in COL if k.startswith("energy/")}
    return KesTheory(t, traces, energy, path)


def kes_deviations(log: LogData, theory: KesTheory, phases: list[tuple[str, float, float]]) -> list[dict]:
    """Per phase and compared signal: RMS and max |measured - model| (SI)."""
    m = log.channels["/measurements"]
    rows = []
    for name, t0, t1 in phases:
        sel = (m.t >= t0) & (m.t <= t1)
        if sel.sum() < 2:
            continue
        for sig, _s, _u in COMPARED:
            if sig not in m.signals or sig not in theory.traces:
                continue
            d = np.interp(m.t[sel], theory.t, theory.traces[sig]) - m[sig][sel]
            d = d[np.isfinite(d)]
            if d.size:
                rows.append({"phase": name, "signal": sig, "unit": m.units.get(sig, ""),
                             "rms": float(np.sqrt(np.mean(d * d))), "max": float(np.max(np.abs(d)))})
    return rows


def _integral(t: np.ndarray, y: np.ndarray) -> float:
    ok = np.isfinite(y)
    return float(np.trapezoid(y[ok], t[ok])) if ok.sum() > 1 else 0.0


def kes_energy(log: LogData, theory: KesTheory | None = None) -> dict | None:
    """The measured energy account [J] of the run (``input``/``stored``/``dissipated``, ``residual_fraction``).

    ``input``: the shaft work into the rotor (``drive``) and out of it (``drive_regenerated``, negative);
    ``stored``: the rotor's kinetic-energy change; ``dissipated``: the brake's work and, with the model
    re-run, the bearings' and the windage's work as the model has them (``residual_fraction``: what the
    measured balance leaves beyond them, over the largest term), else the losses as the balance's rest
    (``residual_fraction`` None: nothing to check it against).
    """
    m = log.channels.get("/measurements")
    if m is None or not is_kes_log(log) or len(m) < 2:
        return None
    j = kes_inertia(log)
    t, w, mt = m.t, m["kes/speed"], m["kes/shaft_torque"]
    p = mt * w
    w_in = _integral(t, np.where(p > 0, p, 0.0))
    w_out = _integral(t, np.where(p < 0, p, 0.0))
    brake = _integral(t, m["brake/power"]) if "brake/power" in m.signals else 0.0
    ok = np.flatnonzero(np.isfinite(w))
    de = 0.5 * j * (w[ok[-1]] ** 2 - w[ok[0]] ** 2) if ok.size else 0.0
    loss = w_in + w_out - brake - de
    largest = max(abs(w_in), abs(w_out), abs(de), abs(brake), 1e-9)
    out = {"input": {"drive": w_in, "drive_regenerated": w_out}, "stored": {"rotor_kinetic": de},
           "dissipated": {"brake": brake}}
    if theory is not None and "energy/bearing_J" in theory.energy:
        # the losses as the model has them on the same commands: what the balance leaves unexplained is
        # the residual (sensor noise, and the model's loss law against the rotor's)
        bearings, windage = theory.energy["energy/bearing_J"][-1], theory.energy["energy/windage_J"][-1]
        out["dissipated"].update({"bearings (model)": float(bearings), "windage (model)": float(windage)})
        out["residual_fraction"] = float((loss - bearings - windage) / largest)
        out["losses_measured_J"] = float(loss)
    else:
        out["dissipated"]["losses (balance)"] = float(loss)
        out["residual_fraction"] = None
    return out


def kes_phase_kpis(log: LogData, phases: list[tuple[str, float, float]]) -> list[dict]:
    """Per phase: kind, speeds, mean torque, shaft work, dE, loss, efficiency or mean loss power (SI)."""
    m = log.channels.get("/measurements")
    if m is None or not is_kes_log(log):
        return []
    j = kes_inertia(log)
    out = []
    for name, t0, t1 in phases:
        sel = (m.t >= t0) & (m.t <= t1) & np.isfinite(m["kes/speed"])
        if sel.sum() < 10:
            continue
        t, w, mt = m.t[sel], m["kes/speed"][sel], m["kes/shaft_torque"][sel]
        k = max(1, min(len(w) // 20, 200))              # speeds averaged over the phase's ends (noise)
        w0, w1 = float(np.mean(w[:k])), float(np.mean(w[-k:]))
        t0e, t1e = float(np.mean(t[:k])), float(np.mean(t[-k:]))
        inner = (t >= t0e) & (t <= t1e)
        work = _integral(t[inner], (mt * w)[inner])
        brake = _integral(t[inner], m["brake/power"][sel][inner]) if "brake/power" in m.signals else 0.0
        de = 0.5 * j * (w1 * w1 - w0 * w0)
        mean_m = float(np.mean(mt))
        kind = "coast" if abs(mean_m) < COAST_TORQUE_NM else ("charge" if mean_m > 0 else "discharge")
        row = {"phase": name, "kind": kind, "speed_start_rad_s": w0, "speed_end_rad_s": w1,
               "torque_mean_Nm": mean_m, "shaft_work_J": work, "energy_change_J": de,
               "loss_J": work - brake - de, "efficiency": None, "loss_power_W": None}
        dur = t1e - t0e
        if kind == "charge" and work > 0 and brake == 0.0:
            row["efficiency"] = de / work
        elif kind == "discharge" and de < 0 and brake == 0.0:
            row["efficiency"] = work / de
        if kind == "coast" and dur > 0 and w0 > 1.0:
            row["loss_power_W"] = (work - brake - de) / dur
        out.append(row)
    return out


def kes_kpis(log: LogData, out: dict[str, float]) -> None:
    """Add the KES run's KPIs to ``out`` (``kes/...``; see :mod:`rig.kpis` for the naming)."""
    m = log.channels.get("/measurements")
    if m is None or not is_kes_log(log):
        return
    w = m["kes/speed"]
    if np.isfinite(w).any():
        out["kes/speed_max_rad_s"] = float(np.nanmax(w))
    for name, key in (("kes/bearing_temp_de", "kes/bearing_temp_de_max_K"),
                      ("kes/bearing_temp_nde", "kes/bearing_temp_nde_max_K"),
                      ("kes/vibration", "kes/vibration_max_m_s"), ("kes/housing_pressure", "kes/housing_pressure_max_Pa")):
        if name in m.signals and np.isfinite(m[name]).any():
            out[key] = float(np.nanmax(m[name]))
    e = kes_energy(log)
    if e:
        out["kes/energy_in_J"] = e["input"]["drive"]
        out["kes/energy_out_J"] = -e["input"]["drive_regenerated"]
        if e["input"]["drive"] > 0:
            out["kes/round_trip_ratio"] = -e["input"]["drive_regenerated"] / e["input"]["drive"]
        out["kes/losses_J"] = e["dissipated"]["losses (balance)"]


# --------------------------------------------------------------------------- figures
def kes_traces(log: LogData, phases) -> bytes:
    """Speed, torques, housing pressure, bearing temperatures, vibration and power of a KES run."""
    from rig.report_figures import _fig, _finish, _plot

    m, c = log.channels.get("/measurements"), log.channels.get("/commands")
    fig, axes = _fig(10, 12, rows=6)
    _plot(axes[0], m, "kes/speed", 1 / RPM)
    _plot(axes[0], m, "drive/speed", 1 / RPM, label="drive/speed (motor side)")
    axes[0].set_ylabel("speed [rpm]")
    for n in ("kes/shaft_torque", "brake/torque"):
        _plot(axes[1], m, n)
    for n in ("drive/torque_setpoint", "brake/torque_setpoint"):
        _plot(axes[1], c, n, ls="--")
    axes[1].set_ylabel("torque [N·m]")
    _plot(axes[2], m, "kes/housing_pressure")
    _plot(axes[2], c, "vacuum/pressure_setpoint", ls="--")
    axes[2].set_yscale("log")
    axes[2].set_ylabel("housing [Pa]")
    for n in ("kes/bearing_temp_de", "kes/bearing_temp_nde"):
        if m is not None and n in m.signals:
            axes[3].plot(m.t, m[n] - 273.15, lw=0.9, label=n)
    axes[3].set_ylabel("bearing [°C]")
    _plot(axes[4], m, "kes/vibration", 1e3)
    axes[4].set_ylabel("vibration [mm/s]")
    for n in ("drive/power", "brake/power"):
        _plot(axes[5], m, n, 1e-3)
    axes[5].set_ylabel("power [kW]")
    axes[5].set_xlabel("t [s]")
    return _finish(fig, axes, phases)


def kes_theory_overlay(log: LogData, theory: KesTheory, phases) -> bytes:
    """Measured speed, housing pressure and bearing temperature against the model re-run."""
    from rig.report_figures import _fig, _finish

    m = log.channels["/measurements"]
    fig, axes = _fig(10, 7, rows=3)
    for ax, sig, scale, unit, off in ((axes[0], "kes/speed", 1 / RPM, "rpm", 0.0),
                                      (axes[1], "kes/housing_pressure", 1.0, "Pa", 0.0),
                                      (axes[2], "kes/bearing_temp_de", 1.0, "°C", -273.15)):
        if sig in m.signals:
            ax.plot(m.t, m[sig] * scale + off, lw=0.9, label=f"{sig} measured")
        if sig in theory.traces:
            ax.plot(theory.t, theory.traces[sig] * scale + off, lw=0.9, ls="--", label="model")
        ax.set_ylabel(f"{sig.split('/')[-1]} [{unit}]")
    axes[2].set_xlabel("t [s]")
    return _finish(fig, axes, phases)
