"""Theory beside measurement: the stand's models re-run from a log's own commands.

:func:`rerun_stand_models` takes a stand run's log (``rig run``: the
emulated or a lab stand, or ``--fast``; ``rig simulate``), loads the stand
file named in its provenance, starts the full model (Eq. 11) at the log's
first measured speeds, and drives it on the stepped clock with the log's
``/commands`` exactly as they were written, tick by tick — a row's commands
act in the following tick, as they did on the stand (the loop reads, then
writes) — advancing a whole segment per call where they are constant.  On a
``--fast`` log the re-run reproduces the measurement bit for bit (a test
checks it); on the wire it differs by the wire's latency and the DBC's
quantisation; against a lab stand by the model's error.  The
model's simplified companion (the last two equations of Eq. 11, driven by
the full model's p_A and k_hat) comes with it.  The result is the "theory"
of Fig. 8, for any log.

:func:`deviations` compares measured signals with a model's, per phase:
RMS and largest absolute deviation, on the measured rows (the model is
interpolated onto the measured times).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foundation.errors import ConfigError
from rig.mcap_log import LogData

__all__ = ["TheoryRun", "rerun_stand_models", "deviations", "COMPARED"]

#: signals compared with the measurement: (measured name, full-model column, simplified column or None)
COMPARED = (("em/speed", "em/speed", "simplified/em/speed"), ("kes1/speed", "kes1/speed", "simplified/kes1/speed"),
            ("hst/pressure", "hst/pressure", None), ("a7v/displacement", "a7v/displacement", None))


@dataclass
class TheoryRun:
    """The models' traces on the log's command sequence."""

    t: np.ndarray
    full: dict[str, np.ndarray]
    simplified: dict[str, np.ndarray]
    energy: dict[str, np.ndarray]
    stand_config: Path


def _stand_config(log: LogData) -> Path:
    prov = log.metadata.get("provenance", {})
    path = prov.get("stand_config_path")
    if not path:
        raise ConfigError(str(log.path), None, "provenance.stand_config_path",
                          "the log does not name its stand file: no model to re-run")
    p = Path(path)
    if not p.is_absolute() and not p.exists():
        p = Path(__file__).resolve().parent.parent / p
    if not p.exists():
        raise ConfigError(str(log.path), None, "provenance.stand_config_path", f"stand file {path} not found")
    return p


def rerun_stand_models(log: LogData) -> TheoryRun | None:
    """The full and simplified models on the log's commands, or None for a log without stand commands."""
    from models.stand_model import COL, COLUMNS, COMMANDS, StandModel
    from rig.simulate import load_stand

    cmd_ch = log.channels.get("/commands")
    meas = log.channels.get("/measurements")
    if cmd_ch is None or meas is None or not len(cmd_ch) or "em/enable" not in cmd_ch.signals:
        return None
    path = _stand_config(log)
    cfg = load_stand(path)
    dt = float(log.metadata.get("run", {}).get("dt_s", "0.001"))
    model = StandModel(cfg, dt)
    speeds = {n: float(meas[n][0]) for n in ("em/speed", "kes1/speed") if n in meas.signals
              and np.isfinite(meas[n][0])}
    model.reset(speeds)
    names = [n for n in COMMANDS if n in cmd_ch.signals]
    u = np.column_stack([cmd_ch[n] for n in names]) if names else np.zeros((len(cmd_ch), 0))
    u = np.where(np.isfinite(u), u, 0.0)
    # a row's commands go out after its measurement was read: the stand applies them in the next tick;
    # the first tick runs on the stand's state before any write (the model's reset commands)
    u0 = np.array([model.command(nm) for nm in names])
    u = np.vstack([u0[None, :], u[:-1]])
    n = len(cmd_ch)
    change = np.flatnonzero(np.any(u[1:] != u[:-1], axis=1)) + 1
    bounds = np.concatenate(([0], change, [n]))
    out = np.zeros((n, len(COLUMNS)))
    for a, b in zip(bounds[:-1], bounds[1:]):
        for j, name in enumerate(names):
            model.set_command(name, u[a, j])
        k, _ = model.advance(int(b - a), out[a:b])
        if k < b - a:                           # the model stopped early (it does not without a condition)
            out = out[:a + k]
            break
    t = cmd_ch.t[0] + dt * np.arange(1, len(out) + 1) - dt
    # rounded as the log stores its measurements (float32 by default), so that a --fast log compares bit for bit
    full = {m: meas.as_stored(out[:, COL[c]]) for m, c, _s in COMPARED}
    simp = {m: meas.as_stored(out[:, COL[s]]) for m, _c, s in COMPARED if s is not None}
    stored = log.channels.get("/model/energy", meas)
    energy = {name: stored.as_stored(out[:, COL[name]]) for name, _u, topic in COLUMNS if topic == "/model/energy"}
    return TheoryRun(t, full, simp, energy, path)


def deviations(log: LogData, theory: TheoryRun, phases: list[tuple[str, float, float]]) -> list[dict]:
    """Per phase and signal: RMS and max |measured - model| for the full and the simplified model (SI)."""
    meas = log.channels["/measurements"]
    rows = []
    for name, t0, t1 in phases:
        sel = (meas.t >= t0) & (meas.t <= t1)
        if sel.sum() < 2:
            continue
        tm = meas.t[sel]
        for sig, _c, s in COMPARED:
            if sig not in meas.signals:
                continue
            m = meas[sig][sel]
            item = {"phase": name, "signal": sig, "unit": meas.units.get(sig, "")}
            for label, trace in (("full", theory.full.get(sig)), ("simplified", theory.simplified.get(sig))):
                if trace is None:
                    continue
                model = np.interp(tm, theory.t, trace)
                d = (model - m)[np.isfinite(m)]
                item[f"{label}_rms"] = float(np.sqrt(np.mean(d * d))) if d.size else None
                item[f"{label}_max"] = float(np.max(np.abs(d))) if d.size else None
            rows.append(item)
    return rows
