"""Key performance indicators of one run log, defined in one place (:func:`kpis`), for ``rig compare``.

Every KPI is a plain float under a name that ends in its unit: ``_s``,
``_rad_s``, ``_Pa``, ``_J``, ``_m``, ``_m_s``, ``_us``; ``_count`` for a
number of events or ticks, ``_ratio`` for a dimensionless fraction (1 = 100 %).
A KPI the log has no data for (no regime B, no launch, no ``/timing``) is left
out, not NaN.

Every run:

* ``duration_s``, ``phase/<step>/duration_s`` (each cyclogram step, from its
  ``step_start`` event to the next one or ``run_end``, as ``rig review``; a
  repeated step name gets ``#2``, ``#3``);
* ``events/supervisor_count`` (supervisor level changes, kind ``supervisor``),
  ``events/trips_count`` (kind ``trip``), ``events/step_timeouts_count``;
* ``timing/late_ticks_count``, ``timing/lateness_p99_us`` if the log has ``/timing``.

A run on a registered stand: the stand's own ``kpis`` part (foundation/stand_registry.py).  On the
A7V/ZM44 + KES stand (``stands/a7v_zm44_kes/kpis.py``; ``/measurements`` with ``kes1/speed``,
``/commands`` with the valves):

* ``kes1/speed_max_rad_s``, ``kes1/speed_final_rad_s``, ``em/speed_max_rad_s``;
* per regime ``regime_a/...``, ``regime_b/...``: ``duration_s``,
  ``pressure_max_Pa``, ``pressure_mean_Pa`` (``hst/pressure``).  The regimes
  are told by the commands, not by the step names (so ``stand_smoke``'s
  ``charge`` is regime A too): regime A while the relief valve is set
  (``valve/relief_active``) with PX10 in its normal position, regime B while it
  is set with PX10 reversed (``valve/px10_reverse``).  A command row holds the
  command of the tick that ends at its time, so a regime spans
  ``[t_first - dt, t_last]``: the same window as its cyclogram step;
* ``regime_a/kes1_energy_gained_J`` = 1/2 J_KES1^Sigma (w1^2 - w0^2) of KES1 over
  regime A, ``regime_b/em_shaft_energy_returned_J`` = 1/2 J_EM^Sigma (w1^2 - w0^2)
  of the EM shaft over regime B (summed over the intervals if a regime recurs), and
  ``energy/return_ratio`` = returned / gained.  The inertias (``kes1.shaft_inertia_kgm2``,
  ``em.shaft_inertia_kgm2``) come from the stand file the log's provenance names
  (``stand_config_path``), else from ``config/stands/a7v_zm44_kes.yaml``:
  :func:`stands.a7v_zm44_kes.kpis.stand_inertias` says which;
* a bus-in-the-loop log (``/bus/measured``, ``/bus/predicted``) adds, per
  regime B step, ``hil/<step>/recovery_measured_ratio`` and
  ``hil/<step>/recovery_predicted_ratio`` (dE_KES / -dE_kin of
  :func:`rig.bus_hil_review.bus_hil_comparison`).

On the KES stand (``/measurements`` with ``kes/speed`` and ``kes/shaft_torque``,
:func:`stands.kes.review.kes_kpis`): ``kes/speed_max_rad_s``; the maxima of the bearing
temperatures (``_K``), the vibration (``_m_s``) and the housing pressure
(``_Pa``); ``kes/energy_in_J`` and ``kes/energy_out_J`` (the measured shaft
work into and out of the rotor), ``kes/round_trip_ratio`` = out / in, and
``kes/losses_J`` (the shaft work the kinetic-energy change and the brake leave).

A bus run (metadata ``run.kind == "bus"``, :data:`rig.bus_scenario.LOG_LAYOUT`), with the
definitions of :mod:`rig.recovery_sweep` applied to the log's cumulative energy accounts:

* ``bus/distance_m``, ``bus/vehicle_speed_max_m_s``, ``bus/ice_energy_J`` (``energy/input/ice``);
* ``bus/kes_energy_launch_J`` = the KES's output (``kes/energy_out``) over the
  mode II rows, ``bus/kes_energy_recovered_J`` = its net input
  (``kes/energy_in - kes/energy_out``) over the mode III rows, and
  ``bus/recovery_ratio`` = max(recovered, 0) / launch (the recovery of ``rig sweep recovery``);
* ``bus/brake_share_ratio`` = friction-brake work / (friction-brake work + the
  wheels' work on the driveline, ``wheel/energy_recup``) over the whole run.
  (An increment from row i to i+1 counts for the mode of row i+1, the mode the tick ran in.)
"""
from __future__ import annotations

import math

import numpy as np

from rig.mcap_log import ChannelData, LogData
from rig.review import review_summary

__all__ = ["kpis", "is_bus_log", "finite", "put", "intervals", "value_at"]
_MODE_II, _MODE_III = 2, 3          # models.bus_control_law.MODE_II / MODE_III


def is_bus_log(log: LogData) -> bool:
    """True for a log of ``rig simulate`` on a bus scenario."""
    return log.metadata.get("run", {}).get("kind") == "bus"


def finite(x: np.ndarray) -> np.ndarray:
    return x[np.isfinite(x)]


def put(out: dict[str, float], name: str, value: float | None) -> None:
    if value is not None and math.isfinite(float(value)):
        out[name] = float(value)


def _common(log: LogData, summary: dict, out: dict[str, float]) -> None:
    put(out, "duration_s", summary["duration_s"])
    seen: dict[str, int] = {}
    for ph in summary["phases"]:
        n = seen[ph["name"]] = seen.get(ph["name"], 0) + 1
        put(out, f"phase/{ph['name']}{'' if n == 1 else f'#{n}'}/duration_s", ph["duration_s"])
    kinds = [e["kind"] for e in log.events]
    out["events/supervisor_count"] = float(kinds.count("supervisor"))
    out["events/trips_count"] = float(kinds.count("trip"))
    out["events/step_timeouts_count"] = float(kinds.count("step_timeout"))
    timing = summary["timing"]
    if timing.get("ticks"):
        out["timing/late_ticks_count"] = float(timing["late_ticks"])
        put(out, "timing/lateness_p99_us", timing["lateness_us"]["p99"])


def intervals(mask: np.ndarray) -> list[tuple[int, int]]:
    """``(first, last)`` row of each run of True in ``mask``."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(idx) > 1)
    firsts = np.concatenate(([idx[0]], idx[breaks + 1]))
    lasts = np.concatenate((idx[breaks], [idx[-1]]))
    return list(zip(firsts.tolist(), lasts.tolist()))


def value_at(ch: ChannelData, name: str, t: float) -> float:
    """The value of ``name`` at the last row with time <= ``t`` (the first row before the log starts)."""
    i = max(int(np.searchsorted(ch.t, t + 1e-9, side="right")) - 1, 0)
    return float(ch[name][i])


def _channel_of(log: LogData, name: str) -> ChannelData | None:
    return next((ch for ch in log.channels.values() if name in ch.signals and len(ch)), None)


def _increments(log: LogData, name: str, mode_ch: ChannelData | None, modes: tuple[int, ...] | None) -> float | None:
    """Sum of the increments of the cumulative ``name`` over the rows in ``modes`` (None: all rows)."""
    ch = _channel_of(log, name)
    if ch is None or len(ch) < 2:
        return None
    d = np.diff(ch[name])
    if modes is not None:
        if mode_ch is None:
            return None
        j = np.clip(np.searchsorted(mode_ch.t, ch.t[1:] + 1e-9, side="right") - 1, 0, len(mode_ch) - 1)
        d = d[np.isin(np.rint(mode_ch["bus/mode"][j]), modes)]
    d = finite(d)
    return float(d.sum())


def _bus(log: LogData, out: dict[str, float]) -> None:
    m = _channel_of(log, "vehicle/speed")
    if m is not None:
        put(out, "bus/vehicle_speed_max_m_s", finite(m["vehicle/speed"]).max(initial=0.0))
    dist = _channel_of(log, "vehicle/distance")
    if dist is not None and finite(dist["vehicle/distance"]).size:
        x = finite(dist["vehicle/distance"])
        out["bus/distance_m"] = float(x[-1] - x[0])
    put(out, "bus/ice_energy_J", _increments(log, "energy/input/ice", None, None))
    mode_ch = _channel_of(log, "bus/mode")
    launch = _increments(log, "kes/energy_out", mode_ch, (_MODE_II,))
    e_in = _increments(log, "kes/energy_in", mode_ch, (_MODE_III,))
    e_out = _increments(log, "kes/energy_out", mode_ch, (_MODE_III,))
    put(out, "bus/kes_energy_launch_J", launch)
    if e_in is not None and e_out is not None:
        out["bus/kes_energy_recovered_J"] = e_in - e_out
        if launch and launch > 0:
            out["bus/recovery_ratio"] = max(e_in - e_out, 0.0) / launch
    fric = _increments(log, "energy/dissipated/brake", None, None)
    recup = _increments(log, "wheel/energy_recup", None, None)
    if fric is not None and recup is not None and fric + recup > 0:
        out["bus/brake_share_ratio"] = fric / (fric + recup)


def kpis(log: LogData) -> dict[str, float]:
    """The KPIs of one run (names and definitions: the module docstring), in a fixed order."""
    summary = review_summary(log)
    out: dict[str, float] = {}
    _common(log, summary, out)
    if is_bus_log(log):
        _bus(log, out)
        return out
    from foundation.stand_registry import stand_of_log

    kind = stand_of_log(log.metadata)
    if kind is not None and kind.has("kpis"):
        kind.part("kpis")(log, out)        # the stand's own KPIs
    return out
