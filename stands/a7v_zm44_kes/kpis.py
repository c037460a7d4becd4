"""The A7V/ZM44 + KES stand's KPIs (its ``kpis`` part; the names and definitions: :mod:`rig.kpis`) and the
inertias its energies use (its ``inertias`` part, which ``rig compare`` shows)."""
from __future__ import annotations

from functools import lru_cache
from pathlib import Path
from typing import Any

import numpy as np

from foundation.config_loader import sha256_file
from rig.bus_hil_review import bus_hil_comparison
from rig.kpis import finite, intervals, put, value_at
from rig.mcap_log import LogData

_ROOT = Path(__file__).resolve().parents[2]
DEFAULT_STAND = _ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"


def a7v_kpis(log: LogData, out: dict[str, float]) -> None:
    """Add the stand run's KPIs to ``out``: speeds, the two regimes, and for a bus-in-the-loop run the
    recovery measured and predicted per mapped step."""
    _regimes(log, out)
    _hil(log, out)


def compare_inertias(log: LogData) -> dict[str, Any] | None:
    """The inertias behind the run's energies, with where they come from (None without KES1's speed)."""
    if "kes1/speed" not in log.signal_names():
        return None
    j_k1, j_em, src = stand_inertias(log)
    return {"kes1_shaft_kgm2": j_k1, "em_shaft_kgm2": j_em, "source": src}


def _inertias(path: str) -> tuple[float, float]:
    st = Path(path).stat()
    return _inertias_of(path, st.st_mtime_ns, st.st_size)


@lru_cache(maxsize=16)
def _inertias_of(path: str, _mtime_ns: int, _size: int) -> tuple[float, float]:
    from rig.simulate import load_stand

    cfg = load_stand(path)
    return float(cfg.kes1.shaft_inertia_kgm2 or cfg.kes1.inertia_kgm2), float(cfg.em.shaft_inertia_kgm2)


def stand_inertias(log: LogData) -> tuple[float, float, str]:
    """``(J_KES1^Sigma, J_EM^Sigma, source)`` [kg·m²] for the energies of a stand run.

    ``source`` names the file and whether it is the log's own stand file (and, if so, whether
    its sha256 still matches the one recorded at the run) or the default stand file.
    """
    prov = log.metadata.get("provenance", {})
    named = prov.get("stand_config_path")
    if named:
        p = Path(named)
        if not p.is_absolute() and not p.exists():
            p = _ROOT / p
        if p.is_file():
            try:
                j_k1, j_em = _inertias(str(p))
            except Exception:  # noqa: BLE001 - an unreadable stand file: the default, said in the source
                pass
            else:
                same = prov.get("stand_config_sha256") in (None, sha256_file(p))
                return j_k1, j_em, f"log's stand config {p.resolve()}" + ("" if same else " (changed since the run)")
    j_k1, j_em = _inertias(str(DEFAULT_STAND))
    why = f"{named} not usable" if named else "the log names no stand config"
    return j_k1, j_em, f"default stand config {DEFAULT_STAND} ({why})"


def _regimes(log: LogData, out: dict[str, float]) -> None:
    m, c = log.channels.get("/measurements"), log.channels.get("/commands")
    if m is None or not len(m) or "kes1/speed" not in m.signals:
        return
    for name in ("kes1/speed", "em/speed"):
        if name in m.signals and finite(m[name]).size:
            put(out, f"{name}_max_rad_s", finite(m[name]).max())
    if finite(m["kes1/speed"]).size:
        put(out, "kes1/speed_final_rad_s", finite(m["kes1/speed"])[-1])
    if c is None or not len(c) or not {"valve/relief_active", "valve/px10_reverse"} <= set(c.signals):
        return
    j_k1, j_em, _src = stand_inertias(log)
    dt = float(np.median(np.diff(c.t))) if len(c) > 1 else 0.0
    relief, rev = c["valve/relief_active"] > 0.5, c["valve/px10_reverse"] > 0.5
    for regime, mask, speed, j, what in (("regime_a", relief & ~rev, "kes1/speed", j_k1, "kes1_energy_gained_J"),
                                         ("regime_b", relief & rev, "em/speed", j_em, "em_shaft_energy_returned_J")):
        spans = [(max(float(c.t[i0]) - dt, float(c.t[0])), float(c.t[i1])) for i0, i1 in intervals(mask)]
        if not spans:
            continue
        out[f"{regime}/duration_s"] = float(sum(t1 - t0 for t0, t1 in spans))
        rows = np.zeros(len(m), bool)
        for t0, t1 in spans:
            rows |= (m.t > t0 + 1e-9) & (m.t <= t1 + 1e-9)
        if "hst/pressure" in m.signals and finite(m["hst/pressure"][rows]).size:
            p = finite(m["hst/pressure"][rows])
            out[f"{regime}/pressure_max_Pa"], out[f"{regime}/pressure_mean_Pa"] = float(p.max()), float(p.mean())
        if speed in m.signals:
            put(out, f"{regime}/{what}",
                 sum(0.5 * j * (value_at(m, speed, t1) ** 2 - value_at(m, speed, t0) ** 2) for t0, t1 in spans))
    gained, returned = out.get("regime_a/kes1_energy_gained_J"), out.get("regime_b/em_shaft_energy_returned_J")
    if gained and returned is not None and gained > 0:
        out["energy/return_ratio"] = returned / gained


def _hil(log: LogData, out: dict[str, float]) -> None:
    cmp = bus_hil_comparison(log)
    for st in (cmp or {}).get("steps", []):
        for key in ("recovery_measured", "recovery_predicted"):
            put(out, f"hil/{st['step']}/{key}_ratio", st.get(key))
