"""The energy-recovery map of seed 000, Fig. 5: trapezoidal cycles over |a| and v_max.

Each cell is one cycle of ``rig.drive_cycles.trapezoid_cycle`` (Fig. 5a):
from rest accelerate at ``|a|`` to ``v_max``, cruise, brake at the same
``|a|`` to rest, the distance per cycle constant (``FIG5_DISTANCE_M``,
500 m).  The city bus of ``config/vehicles/city_bus.yaml`` drives it in
the compiled loop ``models.bus_driveline.run_cycle_kernel`` (speed-trace
driver, one mode per call), called once per phase with that phase's mode
and, where a phase ends on the bus's state rather than on the clock, in
0.25 s chunks (a cell costs ~2 ms).  A compiled loop of our own around
``bus_tick`` would be a second numba cache entry that numba does not
invalidate when models/ change (it only checks the caller's file).

Assumptions (Section 3, end; the paper's own list, and what we chose)
-------------------------------------------------------------------
* Start: bus at rest, ICE running at idle, KES at ``n_KES,max`` = 8000 rpm
  (the paper's single cycle starts with "an initial period of KES charge by
  ICE"; full is the one start state that needs no further choice, and the
  most launches of the grid can be made from it: the KES holds 3.33 MJ
  usable).  The ratio does NOT come out independent of it: from 7000 rpm
  the recovery of the feasible cells is 1.9-2.4 percentage points higher,
  from 6000 rpm 4.5-4.9 points higher (checked on an 11 x 11 grid).  The PF
  turns with the KES (i_III = 4) and its friction loss (viscous and
  pressure friction torque times speed) and the rotor's own losses grow with
  the speed, in the launch and in the braking alike.  8000 rpm is the
  conservative end.  The tests pin the sign and a bound of this.
* Launch: mode II, the KES alone through PF -> D.  The launch phase ends
  when the bus reaches the profile's peak speed (within 0.05 m/s), at the
  reference braking start at the latest; if the KES reaches n_KES,min first
  the rest of the launch is conventional and ``launch_from_kes`` is false.
* Cruise: mode ``conventional`` (ICE through clutch C2 and the cardan shaft,
  HST isolated) up to the reference braking start.  The paper says only
  "the ICE covers energy demands at constant speed".  Mode IV would do that
  too, but it also recharges the KES from the ICE while cruising, which
  mixes ICE energy into the KES account and can fill the KES before the
  braking (then the recuperation is cut at n_KES,max for a reason that has
  nothing to do with |a|).  With the HST isolated the KES only coasts (its
  self-discharge) between launch and braking.
* Braking: mode III from the reference braking start; D recuperates into
  the KES and the friction ("conventional") brake takes whatever D cannot:
  all of it when D would need k_alpha < k_min = 0.2 (Table 2) or below the
  recuperation speed limit (3 km/h), the rest when D is at full stroke or
  the PF cannot absorb D's flow.  The cell ends when the bus is at rest
  (v <= 0.1 m/s, the selector's standstill speed).
* Tick 0.05 s (RK2): the recovery moves by < 0.2 percentage points against
  0.01 s on the cells checked.

Definitions (energies from the model's cumulative accounts, ``S_E_*``)
--------------------------------------------------------------------
* ``E_launch`` = E_KES_out over the launch phase: the work the PF gear takes
  from the KES rotor (the rotor's own losses, E_KES_loss, are not in it).
* ``E_recovered`` = E_KES_in - E_KES_out over the braking phase: the net
  work the PF gear puts into the rotor.  Net, because in mode III at low
  speed D's displacement flow falls below the leakage of D and PF at the
  constant 350 bar and the PF then pumps from the KES to hold the pressure.
* ``recovery`` = max(E_recovered, 0) / E_launch (the paper's "ratio between
  recovered energy in KES [during braking] and energy demands for
  acceleration"); ``recovery_net`` (may be < 0) and ``recovery_gross``
  (E_KES_in alone) are in the cell's diagnostics.
* ``brake_share`` = E_brake / (E_brake + E_wheel_recup) over the braking
  phase: friction-brake work over the total braking work at the wheels
  (E_wheel_recup = the work the wheels do on the driveline).
* ``feasible``: the launch was made from the KES alone and on the profile
  (peak speed reached in mode II, KES not empty, mean launch acceleration
  >= 95 % of |a|).  Other cells are computed (the bus accelerates as fast as
  the driveline allows) but flagged: '*' in the table, hatched in the plot,
  left out of the reported maximum.

What the model gives (default grid, 21 x 21), and the paper
-------------------------------------------------------------
Agreement with Section 3 / Fig. 5b:

* no recuperation at low deceleration: up to |a| = 0.65 m/s^2 every cell
  has ``brake_share`` = 1.  The braking force demand (delta m |a| less the
  road load, which helps braking) is below what D gives at k_min = 0.2 and
  350 bar (~6.9 kN at the wheel), so the control law refuses the
  recuperation and the friction brake does it all;
* recovery rising with v_max at fixed |a| and with |a| at fixed v_max,
  inside the feasible region;
* a limit at high |a| set by D's displacement at the working pressure: D at
  full stroke gives 23.9 kN at 350 bar, a = 1.40 m/s^2 on the flat; every
  cell above (|a| >= 1.46 on the grid) is infeasible;
* the level: the feasible maximum is 21.3 % at |a| = 1.37 m/s^2, v_max =
  32.5 km/h; at |a| = 1.0-1.2 m/s^2, v_max = 35-37.5 km/h the model gives
  12-18 % (feasible cells), the paper 20-25 % at |a| = 1.0-1.2 m/s^2 and 35-45 km/h.

Discrepancies, and the assumption behind each:

1. Threshold and the band above it.  Net recovery appears only from
   |a| ~ 0.74 m/s^2, and there only from 35 km/h (from 17.5 km/h at
   1.2 m/s^2, 15 km/h at 1.37 m/s^2): just above the k_min
   threshold D brakes at small stroke, and its flow minus the leakage of D
   and PF at a constant 350 bar hardly exceeds zero (at low speed it is
   negative: the KES pays the HST's standby loss during the braking,
   ``recovery_net`` < 0, recorded as 0).  The constant-pressure hypothesis
   (a) and our leakage/friction coefficients (chosen, YAML) set this; the
   paper's isolines start at lower |a|.
2. Where the maximum sits.  Our feasible region is closed at the top by a
   second limit the paper does not name: the PF's flow.  Above v_max =
   37.5 km/h at |a| = 1.0, 35 km/h at 1.1, 32.5 km/h at 1.3-1.4, D's flow at full traction exceeds what the PF can deliver
   at the KES speed reached during the launch (PF at 2000 rpm at n_KES,max,
   i_III = 4), D yields and the launch falls off the profile.  So the
   maximum sits in the corner of the two limits (|a| ~ 1.4, 32-35 km/h), a
   little above the paper's |a| and a little below its v_max.  At 300 bar
   the |a| limit would be 1.16 m/s^2 (the config's note), the paper's range.
3. Rise beyond the limits.  Computed anyway (flagged), the recovery keeps
   rising with |a| at moderate v_max (to ~29 % at 2 m/s^2, 40 km/h) because
   the HST's standby loss (~35-45 kW for D and PF at 350 bar, whatever their
   stroke) is paid over a shorter launch and braking.  That part of the map
   is not a cycle the bus drives.
"""
from __future__ import annotations

import argparse
import functools
import json
import math
import os
import sys
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from foundation.errors import ConfigError

# The model (numba, pydantic) is imported on first use, so that building the
# ``rig`` parser (add_sweep_parser) costs nothing: see _load().
kern = bp = trapezoid_cycle = None
F_KES_EMPTY = F_NO_RECUPERATION = F_RECUP_CLAMPED = F_TRACTION_CLAMPED = O_FLAGS = 0


def _load() -> None:
    global kern, bp, trapezoid_cycle, O_FLAGS
    global F_KES_EMPTY, F_NO_RECUPERATION, F_RECUP_CLAMPED, F_TRACTION_CLAMPED
    if kern is not None:
        return
    from models import bus_control_law as cl
    from models import bus_driveline as _kern
    from models import bus_params as _bp
    from rig.drive_cycles import FIG5_DISTANCE_M as _d
    from rig.drive_cycles import trapezoid_cycle as _tc

    assert _d == FIG5_DISTANCE_M, "rig.drive_cycles.FIG5_DISTANCE_M changed: update it here"
    F_KES_EMPTY, F_NO_RECUPERATION = cl.F_KES_EMPTY, cl.F_NO_RECUPERATION
    F_RECUP_CLAMPED, F_TRACTION_CLAMPED, O_FLAGS = cl.F_RECUP_CLAMPED, cl.F_TRACTION_CLAMPED, cl.O_FLAGS
    kern, bp, trapezoid_cycle = _kern, _bp, _tc

__all__ = [
    "DEFAULT_CONFIG",
    "DEFAULT_DT_S",
    "N_KES_START_RPM",
    "recovery_cell",
    "sweep_recovery",
    "recovery_table",
    "recovery_plot",
    "add_sweep_parser",
    "run_sweep_command",
    "parse_grid",
]

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = str(ROOT / "config" / "vehicles" / "city_bus.yaml")
#: Bus tick [s] of the sweep.  RK2 on a non-stiff system: 0.05 s moves the
#: recovery by < 0.3 percentage points against 0.01 s (checked on 4 cells).
DEFAULT_DT_S = 0.05
#: Distance per cycle [m]: ``rig.drive_cycles.FIG5_DISTANCE_M`` (checked on first use).
FIG5_DISTANCE_M = 500.0
#: KES speed at the start of every cycle [rpm]: n_KES,max (see the docstring).
N_KES_START_RPM = 8000.0
DEFAULT_GRID = (0.2, 2.0, 21, 10.0, 60.0, 21)
DEFAULT_PLOT = "out/recovery.png"
_V_TOL = 0.05          # launch done within this of the peak speed [m/s]
_TAIL_S = 30.0         # time allowed past the reference end to come to rest [s]
_A_TOL = 0.95          # on the profile: mean launch acceleration >= this fraction of |a|

_CHUNK_S = 0.25        # past the profile's phase end, advance in steps of this [s]


class _Phase:
    """A phase run with ``run_cycle_kernel``: the OR of its flags and its peak speed."""

    __slots__ = ("flags", "v_peak", "rows")

    def __init__(self) -> None:
        self.flags = 0
        self.v_peak = 0.0
        self.rows = np.zeros((0, kern.N_OUT))


def _advance(bus, t_ref, v_ref, mode: int, n: int, ph: _Phase) -> None:
    """``n`` ticks of ``mode`` along the trace (the kernel reads the trace at the model time)."""
    if n <= 0:
        return
    if ph.rows.shape[0] < n:
        ph.rows = np.zeros((n, kern.N_OUT))
    k = kern.run_cycle_kernel(bus.state, t_ref, v_ref, bus.params, bus.dt, n, mode,
                              bus.params[bp.P_KP_DRIVER], 1.0, ph.rows, 1)
    if k:
        ph.flags |= int(np.bitwise_or.reduce(ph.rows[:k, O_FLAGS].astype(np.int64)))
        ph.v_peak = max(ph.v_peak, float(ph.rows[:k, kern.O_V].max()))


# --------------------------------------------------------------------------- one cell

_MODELS: dict[tuple[str, float], Any] = {}


def _model(config_path: str, dt_s: float):
    """The BusModel of ``config_path``, loaded once per process (and per tick)."""
    _load()
    key = (str(config_path), float(dt_s))
    bus = _MODELS.get(key)
    if bus is None:
        from models.bus_model import BusModel

        bus = BusModel.from_config(config_path, dt=dt_s)
        _MODELS[key] = bus
    return bus


def recovery_cell(a_mps2: float, vmax_kmh: float, *, config_path: str = DEFAULT_CONFIG,
                  distance_m: float = FIG5_DISTANCE_M, dt_s: float = DEFAULT_DT_S,
                  n_kes_start_rpm: float = N_KES_START_RPM) -> dict[str, Any]:
    """Recovery potential of one Fig. 5a cycle (|a| = ``a_mps2``, ``vmax_kmh``).

    Module-level and picklable (``functools.partial`` of it too), for
    :func:`rig.sweep_runner.run_grid`.  Definitions and assumptions: the
    module docstring.

    Returns:
        A dict of plain floats/bools: ``recovery`` [-], ``brake_share`` [-],
        ``feasible`` (the launch was made from the KES alone and on the
        profile: peak speed reached in mode II, KES not empty, mean launch
        acceleration >= 95 % of |a|), ``launch_from_kes`` (the first two),
        ``launch_accel_mps2``, ``traction_clamped`` (D or PF at a limit at
        some tick of the launch),
        ``triangular``, ``peak_speed_kmh`` (achieved), ``profile_peak_kmh``,
        energies [J] ``e_launch_J``, ``e_recovered_J``, ``e_kin_peak_J``,
        ``e_brake_friction_J``, ``e_brake_wheel_recup_J``, ``e_hyd_launch_J``,
        ``e_hyd_brake_J``, ``e_kes_loss_J``, times ``launch_s`` /
        ``launch_profile_s``, ``distance_m`` (achieved), ``n_kes_start_rpm``,
        ``n_kes_end_rpm``, ``recuperation`` (D recuperated at all),
        ``recup_clamped`` (D at full stroke or the PF limit in braking).
    """
    bus = _model(config_path, dt_s)
    cyc = trapezoid_cycle(float(a_mps2), float(vmax_kmh), distance_m, dt_s=0.1, stop_s=0.0)
    p = bus.params
    bus.reset(0.0, n_kes_start_rpm, ice_on=True)
    dt = float(dt_s)
    t_brake = cyc.accel_time_s + cyc.cruise_time_s
    t_ref = np.append(cyc.time_s, cyc.time_s[-1] + _TAIL_S + 10.0)
    v_ref = np.append(cyc.speed_mps, 0.0)
    chunk = max(1, int(round(_CHUNK_S / dt)))
    s0 = bus.state.copy()
    S = bus.state
    # launch, mode II: the profile's ramp, then on until the peak speed is reached
    launch, cruise, brake = _Phase(), _Phase(), _Phase()
    n_brake = int(round(t_brake / dt))
    _advance(bus, t_ref, v_ref, kern.MODE_II, min(int(round(cyc.accel_time_s / dt)), n_brake), launch)
    empty = False
    while S[kern.S_V] < cyc.peak_speed_mps - _V_TOL and S[kern.S_T] < t_brake - 1e-9:
        if S[kern.S_W_KES] <= p[bp.P_W_KES_MIN]:
            empty = True
            break
        left = n_brake - int(round(S[kern.S_T] / dt))
        if left <= 0:
            break
        _advance(bus, t_ref, v_ref, kern.MODE_II, min(chunk, left), launch)
    empty = empty or bool(launch.flags & F_KES_EMPTY)
    m0 = S.copy()
    t_launch = float(S[kern.S_T])
    # cruise: conventional (ICE via the cardan shaft, HST isolated) up to the reference braking start
    _advance(bus, t_ref, v_ref, kern.MODE_CONV, n_brake - int(round(S[kern.S_T] / dt)), cruise)
    m1 = S.copy()
    # braking, mode III: the profile's ramp, then on until the bus is at rest (v <= the
    # selector's standstill speed, 0.1 m/s: below 3 km/h the friction brake has it anyway)
    _advance(bus, t_ref, v_ref, kern.MODE_III, int(round(cyc.decel_time_s / dt)), brake)
    t_end = S[kern.S_T] + _TAIL_S
    while S[kern.S_V] > p[bp.P_V_STOP] and S[kern.S_T] < t_end:
        _advance(bus, t_ref, v_ref, kern.MODE_III, chunk, brake)
    m2 = S.copy()
    vpk = max(launch.v_peak, cruise.v_peak, brake.v_peak)
    e_launch = m0[kern.S_E_KES_OUT] - s0[kern.S_E_KES_OUT]
    e_in_brake = m2[kern.S_E_KES_IN] - m1[kern.S_E_KES_IN]
    e_out_brake = m2[kern.S_E_KES_OUT] - m1[kern.S_E_KES_OUT]
    e_net = e_in_brake - e_out_brake
    e_rec = max(e_net, 0.0)
    e_fric = m2[kern.S_E_BRAKE] - m1[kern.S_E_BRAKE]
    e_wrec = m2[kern.S_E_WHEEL_RECUP] - m1[kern.S_E_WHEEL_RECUP]
    reached = m0[kern.S_V] >= cyc.peak_speed_mps - _V_TOL
    launch_from_kes = not empty and reached
    a_launch = m0[kern.S_V] / t_launch if t_launch > 0 else 0.0
    on_profile = a_launch >= _A_TOL * a_mps2
    dm = p[bp.P_DELTA] * p[bp.P_M]
    return {
        "a_mps2": float(a_mps2),
        "vmax_kmh": float(vmax_kmh),
        "recovery": float(e_rec / e_launch) if e_launch > 0 else 0.0,
        "recovery_net": float(e_net / e_launch) if e_launch > 0 else 0.0,
        "recovery_gross": float(e_in_brake / e_launch) if e_launch > 0 else 0.0,
        "brake_share": float(e_fric / (e_fric + e_wrec)) if e_fric + e_wrec > 0 else 1.0,
        "feasible": bool(launch_from_kes and on_profile),
        "launch_from_kes": bool(launch_from_kes),
        "triangular": bool(cyc.triangular),
        "profile_peak_kmh": float(cyc.peak_speed_mps * 3.6),
        "peak_speed_kmh": float(vpk * 3.6),
        "launch_s": t_launch,
        "launch_accel_mps2": float(a_launch),
        "traction_clamped": bool(launch.flags & F_TRACTION_CLAMPED),
        "launch_profile_s": float(cyc.accel_time_s),
        "e_launch_J": float(e_launch),
        "e_recovered_J": float(e_rec),
        "e_kes_in_brake_J": float(e_in_brake),
        "e_kes_out_brake_J": float(e_out_brake),
        "e_kin_peak_J": float(0.5 * dm * m0[kern.S_V] ** 2),
        "e_brake_friction_J": float(e_fric),
        "e_brake_wheel_recup_J": float(e_wrec),
        "e_hyd_launch_J": float(m0[kern.S_E_HYD] - s0[kern.S_E_HYD]),
        "e_hyd_brake_J": float(m2[kern.S_E_HYD] - m1[kern.S_E_HYD]),
        "e_kes_loss_J": float(m2[kern.S_E_KES_LOSS] - s0[kern.S_E_KES_LOSS]),
        "recuperation": bool(e_wrec > 0.0),
        "recup_clamped": bool(brake.flags & F_RECUP_CLAMPED),
        "no_recuperation_flag": bool(brake.flags & F_NO_RECUPERATION),
        "distance_m": float(m2[kern.S_X]),
        "n_kes_start_rpm": float(n_kes_start_rpm),
        "n_kes_end_rpm": float(m2[kern.S_W_KES] / bp.RPM),
    }


# --------------------------------------------------------------------------- the sweep

def sweep_recovery(a_values: Sequence[float], vmax_values: Sequence[float], *,
                   workers: int | None = None, scheduler: str | None = None, progress: bool = True,
                   config_path: str = DEFAULT_CONFIG, dt_s: float = DEFAULT_DT_S,
                   distance_m: float = FIG5_DISTANCE_M) -> dict[str, Any]:
    """The Fig. 5b map over ``a_values`` x ``vmax_values`` with :func:`rig.sweep_runner.run_grid`.

    Returns:
        ``{"a_mps2", "vmax_kmh", "recovery", "brake_share"}`` with
        ``recovery[i][j]`` for ``a_mps2[i]``, ``vmax_kmh[j]``; also
        ``feasible`` and ``peak_speed_kmh`` (same shape), ``max`` (the largest
        feasible recovery and where), ``elapsed_s``, ``workers``,
        ``scheduler``, ``dt_s``, ``distance_m``, ``n_kes_start_rpm``,
        ``config``.

    Raises:
        ConfigError: a bad vehicle config (before any worker starts), bad
            workers/scheduler; SweepCellError: a cell failed.
    """
    from rig.sweep_runner import run_grid

    a_values = [float(a) for a in a_values]
    vmax_values = [float(v) for v in vmax_values]
    config_path = str(config_path)
    _model(config_path, dt_s)   # validate the config here: a ConfigError, not a cell error
    cell = functools.partial(recovery_cell, config_path=config_path, dt_s=dt_s,
                             distance_m=distance_m)
    t0 = time.perf_counter()
    grid = run_grid(cell, a_values, vmax_values, workers=workers, scheduler=scheduler,
                    progress=progress)
    elapsed = time.perf_counter() - t0
    rec = [[c["recovery"] for c in row] for row in grid]
    best = None
    for i, row in enumerate(grid):
        for j, c in enumerate(row):
            if c["feasible"] and (best is None or c["recovery"] > best["recovery"]):
                best = {"recovery": c["recovery"], "a_mps2": a_values[i], "vmax_kmh": vmax_values[j]}
    return {
        "a_mps2": a_values,
        "vmax_kmh": vmax_values,
        "recovery": rec,
        "brake_share": [[c["brake_share"] for c in row] for row in grid],
        "feasible": [[c["feasible"] for c in row] for row in grid],
        "peak_speed_kmh": [[c["peak_speed_kmh"] for c in row] for row in grid],
        "max": best,
        "elapsed_s": elapsed,
        "workers": workers if workers is not None else (os.cpu_count() or 1),
        "scheduler": scheduler,
        "dt_s": dt_s,
        "distance_m": distance_m,
        "n_kes_start_rpm": N_KES_START_RPM,
        "config": config_path,
    }


# --------------------------------------------------------------------------- output

def recovery_table(result: dict[str, Any]) -> str:
    """Fixed-width table of the recovery [%]: one row per |a|, one column per v_max.

    ``-`` marks cells without net recovery (friction brake only, or the HST's
    losses took all that D recuperated), ``*``
    cells whose launch could not follow the profile from the KES alone.
    """
    a, v, rec = result["a_mps2"], result["vmax_kmh"], result["recovery"]
    feas = result.get("feasible")
    lines = ["energy recovered into the KES in braking / energy drawn from it for the launch [%]",
             "rows |a| [m/s^2], columns v_max [km/h]; '-' no net recovery (friction brake only, or "
             "the HST's losses ate what D recuperated), "
             "'*' launch not possible on the profile from the KES",
             f"{'|a|':>6} |" + "".join(f"{x:>6.1f}" for x in v),
             "-" * 8 + "-" * (6 * len(v))]
    for i, ai in enumerate(a):
        cells = []
        for j in range(len(v)):
            r = rec[i][j]
            mark = "*" if feas is not None and not feas[i][j] else " "
            cells.append(f"{'-':>5}{mark}" if r <= 0.0 else f"{100 * r:>5.1f}{mark}")
        lines.append(f"{ai:>6.2f} |" + "".join(cells))
    best = result.get("max")
    if best:
        lines.append(f"max {100 * best['recovery']:.1f} % at |a| = {best['a_mps2']:g} m/s^2, "
                     f"v_max = {best['vmax_kmh']:g} km/h (feasible cells)")
    return "\n".join(lines)


def recovery_plot(result: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Contour map of the recovery [%] over |a| and v_max with labelled isolines (Fig. 5b); PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.asarray(result["a_mps2"], dtype=float)
    v = np.asarray(result["vmax_kmh"], dtype=float)
    z = 100.0 * np.asarray(result["recovery"], dtype=float).T          # [v, a]
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(figsize=(7.5, 6.0), dpi=120)
    top = max(float(np.nanmax(z)), 1.0)
    levels = np.arange(0.0, math.ceil(top / 5.0) * 5.0 + 5.0, 5.0)
    if len(a) < 2 or len(v) < 2:          # a line or a point: no contours, coloured markers
        aa, vv = np.meshgrid(a, v)
        sc = ax.scatter(aa.ravel(), vv.ravel(), c=z.ravel(), cmap="viridis", vmin=0.0,
                        vmax=levels[-1], s=60)
        fig.colorbar(sc, ax=ax, label="recovery [%]")
        for x, y, val in zip(aa.ravel(), vv.ravel(), z.ravel()):
            ax.annotate(f"{val:.1f} %", (x, y), textcoords="offset points", xytext=(6, 4), fontsize=8)
    else:
        cf = ax.contourf(a, v, z, levels=levels, cmap="viridis")
        fig.colorbar(cf, ax=ax, label="recovery [%]")
    if len(a) > 1 and len(v) > 1:
        iso = [lv for lv in levels[1:] if lv < top]
        if iso:
            cs = ax.contour(a, v, z, levels=iso, colors="white", linewidths=0.8)
            ax.clabel(cs, fmt="%g %%", fontsize=8)
        feas = result.get("feasible")
        if feas is not None:
            bad = ~np.asarray(feas, dtype=bool).T
            if bad.any():
                ax.contourf(a, v, bad.astype(float), levels=[0.5, 1.5], colors="none",
                            hatches=["//"])
                ax.plot([], [], " ", label="hatched: launch not possible on the profile from the KES")
        share = np.asarray(result["brake_share"], dtype=float).T
        if (share >= 1.0 - 1e-9).any() and (share < 1.0 - 1e-9).any():
            ax.contour(a, v, (share >= 1.0 - 1e-9).astype(float), levels=[0.5], colors="red",
                       linewidths=1.2, linestyles="--")
            ax.plot([], [], "r--", label="left of it: friction brake only")
    best = result.get("max")
    if best:
        ax.plot(best["a_mps2"], best["vmax_kmh"], "r*", ms=12,
                label=f"max {100 * best['recovery']:.1f} % ({best['a_mps2']:g} m/s², "
                      f"{best['vmax_kmh']:g} km/h)")
    ax.set_xlabel("|a| [m/s²]")
    ax.set_ylabel("v_max [km/h]")
    ax.set_title(f"Energy recovery potential, trapezoid cycles of {result.get('distance_m', 500):g} m "
                 "(seed 000, Fig. 5b)", fontsize=10)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.11), ncol=2, fontsize=7,
                  frameon=False)
    fig.tight_layout()
    fig.savefig(path, format="png")
    plt.close(fig)
    return path


# --------------------------------------------------------------------------- command line

def _parse_range(text: str, what: str, lo_min: float) -> list[float]:
    parts = text.split(":")
    if len(parts) != 3:
        raise ValueError(f"{what}: expected MIN:MAX:N, got {text!r}")
    try:
        lo, hi, n = float(parts[0]), float(parts[1]), int(parts[2])
    except ValueError:
        raise ValueError(f"{what}: expected numbers MIN:MAX:N (N an integer), got {text!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi)) or lo <= lo_min or hi < lo:
        raise ValueError(f"{what}: need {lo_min:g} < MIN <= MAX, got {text!r}")
    if n < 1 or n > 1000 or (n == 1 and hi != lo) or (n > 1 and hi == lo):
        raise ValueError(f"{what}: N must be 1..1000 (1 only when MIN == MAX), got {text!r}")
    return [float(x) for x in np.round(np.linspace(lo, hi, n), 10)]


def parse_grid(text: str) -> tuple[list[float], list[float]]:
    """``"A0:A1:N,V0:V1:M"`` -> (|a| values [m/s^2], v_max values [km/h]), each linspace.

    Raises:
        ConfigError: malformed text, non-positive values, |a| > 10 m/s^2 or
            v_max > 200 km/h (exit code 2).
    """
    halves = text.split(",")
    try:
        if len(halves) != 2:
            raise ValueError(f"expected A_MIN:A_MAX:N,VMAX_MIN:VMAX_MAX:N, got {text!r}")
        a = _parse_range(halves[0].strip(), "|a| [m/s^2]", 0.0)
        v = _parse_range(halves[1].strip(), "v_max [km/h]", 0.0)
        if a[-1] > 10.0:
            raise ValueError(f"|a| [m/s^2]: at most 10, got {a[-1]:g}")
        if v[-1] > 200.0:
            raise ValueError(f"v_max [km/h]: at most 200, got {v[-1]:g}")
    except ValueError as exc:
        raise ConfigError("<args>", None, "--grid", str(exc),
                          "e.g. --grid 0.2:2.0:21,10:60:21 (|a| from 0.2 to 2.0 m/s^2 in 21 "
                          "steps, v_max from 10 to 60 km/h in 21 steps)") from None
    return a, v


def add_sweep_parser(subparsers) -> argparse.ArgumentParser:
    """Add ``sweep`` (with ``sweep recovery``) to the ``rig`` subparsers object."""
    sw = subparsers.add_parser("sweep", help="parameter sweeps of the bus model (Fig. 5 of seed 000)")
    kinds = sw.add_subparsers(dest="sweep", required=True)
    r = kinds.add_parser("recovery", help="energy-recovery map over |a| and v_max (trapezoid cycles, Fig. 5b)")
    a0, a1, an, v0, v1, vn = DEFAULT_GRID
    r.add_argument("--grid", default=f"{a0:g}:{a1:g}:{an},{v0:g}:{v1:g}:{vn}", metavar="A0:A1:N,V0:V1:M",
                   help="|a| [m/s^2] and v_max [km/h] ranges, linearly spaced "
                        f"(default {a0:g}:{a1:g}:{an},{v0:g}:{v1:g}:{vn})")
    r.add_argument("--json", action="store_true", help="one JSON object on stdout, nothing else")
    r.add_argument("--plot", metavar="PATH",
                   help=f"PNG to write (default {DEFAULT_PLOT}; with --json only if given)")
    r.add_argument("--workers", type=int, default=None, metavar="N",
                   help="worker processes (default: the CPU count; 1 = in this process)")
    r.add_argument("--scheduler", default=None, metavar="ADDRESS|local-dask",
                   help="a Dask scheduler address (tcp://host:8786) or local-dask for a private LocalCluster")
    r.add_argument("--vehicle-config", default=DEFAULT_CONFIG, metavar="PATH",
                   help="bus YAML (default config/vehicles/city_bus.yaml)")
    r.add_argument("--dt", type=float, default=DEFAULT_DT_S, help=f"bus model tick [s] (default {DEFAULT_DT_S:g})")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=run_sweep_command)
    return sw


def _json_safe(result: dict[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(result, allow_nan=False))


def run_sweep_command(args: argparse.Namespace) -> int:
    """``rig sweep recovery``: the map as a table + PNG, or as one JSON object (``--json``).

    Raises:
        ConfigError: bad arguments or vehicle config (exit code 2).
    """
    if getattr(args, "sweep", "recovery") != "recovery":
        raise ConfigError("<args>", None, "sweep", f"unknown sweep {args.sweep!r}; available: recovery")
    a, v = parse_grid(args.grid)
    if args.workers is not None and args.workers < 1:
        raise ConfigError("<args>", None, "--workers", f"must be >= 1, got {args.workers}")
    if not (math.isfinite(args.dt) and 1e-4 <= args.dt <= 0.5):
        raise ConfigError("<args>", None, "--dt", f"must be 0.0001..0.5 s, got {args.dt:g}")
    if not Path(args.vehicle_config).is_file():
        raise ConfigError(args.vehicle_config, None, "--vehicle-config", "no such file")
    result = sweep_recovery(a, v, workers=args.workers, scheduler=args.scheduler,
                            progress=not args.quiet and not args.json,
                            config_path=args.vehicle_config, dt_s=args.dt)
    if args.json:
        if args.plot:
            path = recovery_plot(result, args.plot)
            print(f"wrote {path}", file=sys.stderr)
        print(json.dumps(_json_safe(result)))
        return 0
    print(recovery_table(result))
    path = recovery_plot(result, args.plot or DEFAULT_PLOT)
    where = result["scheduler"] or f"{result['workers']} local process(es)"
    print(f"{len(a)} x {len(v)} cells in {result['elapsed_s']:.2f} s ({where}); wrote {path}")
    return 0
