"""The safety supervisor of the KES stand (flywheel characterisation): its limit table, levels and derate caps.

The same machine as the A7V stand's :mod:`rig.supervisor` and the same public
interface (:meth:`KesSupervisor.check`, :meth:`~KesSupervisor.apply_caps`,
:meth:`~KesSupervisor.caps`, :meth:`~KesSupervisor.trip`,
:meth:`~KesSupervisor.reset`; attributes ``top``, ``level``, ``rows``, ``q``;
:class:`rig.supervisor.Transition` and :class:`rig.safe_stop.Trip`), so the
run loop can use either.  Every tick the whole table is evaluated in one
compiled call (:mod:`stands.kes.supervisor_kernel`, whose level machine is the
A7V's :func:`rig.supervisor_kernel.step_levels`):

* **warn** — an event in the log, nothing else;
* **derate** — the commands that feed the violation are capped while the
  level holds, an event on entry and on exit;
* **safe stop** — the run ends through the KES stand's safe stop
  (:mod:`stands.kes.safe_stop`: drive disabled, the brake within its rated power
  and energy, else the rotor coasts in vacuum); latched.

A level is entered when its threshold has been reached for longer than its
persistence (counted in ticks), and left (one level down) when the quantity
has fallen below the current level's threshold by the hysteresis (relative).

The table (:data:`DEFAULT_ROWS`), the reasons for its values:

* **rotor overspeed** — fractions 0.96 / 0.98 / 1.0 of ``rotor.overspeed_trip_rpm``
  (8064 / 8232 / 8400 rpm with the stand file): warn just above the permitted
  speed ``n_max`` (8000 rpm), derate (``drive/torque_setpoint <= 0``: no more
  charging torque; generating torque stays allowed) half-way, stop at the trip
  speed.  Persistence 20 / 20 / 10 ms (the A7V's): at the drive's 75 kW the
  rotor gains < 0.1 rad/s in 10 ms.  Hysteresis 1 % (84 rpm, the encoder's
  noise is 0.5 rpm).
* **predictive kinetic energy** — ``E + max(dE/dt, 0) h_E`` (``h_E`` 2 s,
  rate filtered over 0.5 s) against the energy at the trip speed
  ``E_trip = 1/2 J w_trip^2`` (3.911 MJ): derate at 0.95 ``E_trip`` (caps the
  drive torque at 0) after 50 ms, stop at ``E_trip`` after 50 ms.  Charging
  at the drive's full 75 kW it derates at ~8020 rpm, past ``n_max`` and long
  before the trip speed; with the cap obeyed the rate turns negative (losses)
  and the prediction falls back to ``E``, so the stop acts only when the
  energy keeps rising despite the derate (the drive not obeying its cap).
  Hysteresis 5 %: released below 0.9025 ``E_trip`` (~7980 rpm at rest).
* **housing pressure (vacuum loss)** — 0.2 / 0.5 / 1.0 of
  ``losses.validity_max_pressure_Pa`` (1 / 2.5 / 5 kPa): at 8000 rpm the
  windage is 5.9 / 15 / 30 kW.  Derate caps the drive torque at 0: the
  windage heat goes into the rotor, which in vacuum has no path to cool, so
  no more speed (and windage) is added; stop where the loss law ends (above
  it the numbers are an extrapolation).  Persistence 500 / 200 / 100 ms (the
  gauge is a slow, Modbus-served signal; a broken seal vents from 100 Pa to
  5 kPa in ~0.25 s).  Hysteresis 10 %.  Windage tests at a raised pressure
  up to 1 kPa run without an event; up to 2.5 kPa with a warning.
* **bearing temperature DE / NDE** — warn at ``bearings.alarm_temperature_K``
  after 1 s, derate (drive torque <= 0: the bearing heat (a + b w) w grows
  with speed) when the alarm has held for 5 s, stop at
  ``bearings.trip_temperature_K`` after 1 s (the bearings' R C is 600 s).
  Hysteresis 1 % (~3.5 K).
* **vibration** — warn at ``vibration.alarm_mm_s`` after 1 s (the value is
  an rms over 1 s), stop at ``vibration.trip_mm_s`` after 100 ms; no derate.
  Hysteresis 5 %.
* **brake power** — the measured ``brake/power`` against
  ``brake.rated_power_kW``: warn at 0.9 after 100 ms, derate at 1.0 after
  100 ms (the caliper's pressure build-up is 50 ms); the derate caps
  ``brake/torque_setpoint`` at ``min(M_max, P_rated / w)`` with ``w`` the
  measured rotor speed of this tick.  No stop: a brake at its rating is a
  thermal matter of seconds.  Hysteresis 5 %.
* **signal age** — the largest ratio of a watched measurement's age to its
  limit: fast signals (CAN) ``max_age_s`` (0.1 s), Modbus ones
  (:data:`SLOW_SIGNALS`) 1 s, the status (:data:`STATUS_SIGNALS`) 0.5 s;
  warn at half, stop at the limit, no persistence; the trip names the
  stalest signal.
* **e-stop**, **containment open**, **heartbeat lost** (the stand's report),
  **the stand in its own safe stop** (``stand/state == 3``) — stop on the
  first tick.  The two status flags are judged only ``status_grace_s`` after
  the run starts (the stand's first status frames need the run's first
  heartbeats), as on the A7V stand.

:func:`limit_table` lists it with values in engineering units.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from drivers.stand import Measurements
from stands.kes.params import RPM, KesStandConfig, supervisor_limits
from stands.kes import supervisor_kernel as K
from rig.run_compiled import run_ticks_body
from rig.supervisor import LEVELS, LimitSupervisor, Transition

__all__ = ["KesSupervisor", "KesRow", "DEFAULT_ROWS", "limit_table", "LEVELS", "Transition", "SLOW_SIGNALS",
           "STATUS_SIGNALS", "FAST_AGE_S", "SLOW_AGE_S", "STATUS_AGE_S", "HORIZON_ENERGY_S", "TAU_RATE_S"]

#: oldest accepted age of a fast (CAN) measurement [s] (``max_age_s`` overrides)
FAST_AGE_S = 0.1
#: slow measurements (Modbus, polled) and their oldest accepted age [s]
SLOW_SIGNALS = ("drive/current", "io/estop", "kes/containment_closed", "kes/housing_pressure",
                "kes/bearing_temp_de", "kes/bearing_temp_nde", "kes/vibration")
SLOW_AGE_S = 1.0
#: the stand's status reports (10 Hz) and their oldest accepted age [s]
STATUS_SIGNALS = ("stand/state", "stand/fault_heartbeat_lost")
STATUS_AGE_S = 0.5
#: the predictive energy row's look-ahead [s] and the energy-rate filter's time constant [s]
HORIZON_ENERGY_S = 2.0
TAU_RATE_S = 0.5
#: the measurements the table reads (always age-checked when the stand has them)
BASE_SIGNALS = ("kes/speed", "kes/housing_pressure", "kes/bearing_temp_de", "kes/bearing_temp_nde",
                "kes/vibration", "brake/power")

@dataclass(frozen=True)
class KesRow:
    """One limit: ``quantity`` of :data:`stands.kes.supervisor_kernel.QUANTITIES` against, per level
    (warn, derate, stop), ``(limit, factor)`` — a key of the resolved limits times a factor — or None
    (level unused).  A7V rows have one limit for all levels; here the bearing rows use two (alarm, trip)."""

    name: str
    quantity: str
    levels: tuple[tuple[str, float] | None, tuple[str, float] | None, tuple[str, float] | None]
    persistence_s: tuple[float, float, float]
    hysteresis: float
    caps: tuple[tuple[str, str], ...] = ()        #: derate: (command, cap rule)
    test: str = ""                                #: the test that proves it


_T = "test_kes_supervisor.py::"
_DRIVE0 = (("drive/torque_setpoint", "zero"),)
#: the limit table (see the module docstring for the reasons); cap rules: "zero" (0 N·m),
#: "brake_power" (min(M_max, P_rated / w))
DEFAULT_ROWS = (
    KesRow("rotor overspeed", "kes/speed", (("w_trip", 0.96), ("w_trip", 0.98), ("w_trip", 1.0)),
           (0.02, 0.02, 0.01), 0.01, _DRIVE0, _T + "test_overspeed_levels_persistence_and_hysteresis"),
    KesRow("kinetic energy predicted (h_E ahead)", "kes/energy_predicted", (None, ("E_trip", 0.95), ("E_trip", 1.0)),
           (0.0, 0.05, 0.05), 0.05, _DRIVE0, _T + "test_predictive_energy_derates_while_charging"),
    KesRow("housing pressure (vacuum loss)", "kes/housing_pressure",
           (("p_valid", 0.2), ("p_valid", 0.5), ("p_valid", 1.0)), (0.5, 0.2, 0.1), 0.1, _DRIVE0,
           _T + "test_housing_pressure_levels"),
    KesRow("bearing temperature DE", "kes/bearing_temp_de", (("T_alarm", 1.0), ("T_alarm", 1.0), ("T_trip", 1.0)),
           (1.0, 5.0, 1.0), 0.01, _DRIVE0, _T + "test_bearing_temperature_levels"),
    KesRow("bearing temperature NDE", "kes/bearing_temp_nde", (("T_alarm", 1.0), ("T_alarm", 1.0), ("T_trip", 1.0)),
           (1.0, 5.0, 1.0), 0.01, _DRIVE0, _T + "test_bearing_temperature_levels"),
    KesRow("vibration", "kes/vibration", (("v_alarm", 1.0), None, ("v_trip", 1.0)), (1.0, 0.0, 0.1), 0.05, (),
           _T + "test_vibration_levels"),
    KesRow("brake power", "brake/power", (("Pb_rated", 0.9), ("Pb_rated", 1.0), None), (0.1, 0.1, 0.0), 0.05,
           (("brake/torque_setpoint", "brake_power"),), _T + "test_brake_power_derates_the_brake_torque"),
    KesRow("signal age (every measurement the loop uses; limit 0.1 s, status 0.5 s, Modbus 1 s)", "signal_age",
           (("one", 0.5), None, ("one", 1.0)), (0.0, 0.0, 0.0), 0.2, (),
           _T + "test_a_stale_signal_stops_and_names_itself"),
    KesRow("e-stop", "io/estop", (None, None, ("one", 0.5)), (0.0, 0.0, 0.0), 0.0, (),
           _T + "test_binary_inputs_stop_on_the_first_tick"),
    KesRow("containment open", "kes/containment_open", (None, None, ("one", 0.5)), (0.0, 0.0, 0.0), 0.0, (),
           _T + "test_binary_inputs_stop_on_the_first_tick"),
    KesRow("heartbeat lost (the stand's report)", "stand/fault_heartbeat_lost", (None, None, ("one", 0.5)),
           (0.0, 0.0, 0.0), 0.0, (), _T + "test_binary_inputs_stop_on_the_first_tick"),
    KesRow("stand in its safe stop (its report)", "stand/safe_stop", (None, None, ("one", 0.5)),
           (0.0, 0.0, 0.0), 0.0, (), _T + "test_binary_inputs_stop_on_the_first_tick"),
)


def _limits(cfg: KesStandConfig) -> dict[str, tuple[float, str]]:
    """The limits in SI with the unit they are shown in (from the stand file)."""
    lim = supervisor_limits(cfg)
    w_trip = lim["kes/speed.trip"]
    return {
        "w_trip": (w_trip, "rpm"),
        "E_trip": (0.5 * cfg.rotor.inertia_kgm2 * w_trip ** 2, "MJ"),
        "p_valid": (cfg.losses.validity_max_pressure_Pa, "Pa"),
        "T_alarm": (lim["kes/bearing_temp.alarm"], "degC"),
        "T_trip": (lim["kes/bearing_temp.trip"], "degC"),
        "v_alarm": (lim["kes/vibration.alarm"], "mm/s"),
        "v_trip": (lim["kes/vibration.trip"], "mm/s"),
        "Pb_rated": (lim["brake/power.max"], "kW"),
        "one": (1.0, "-"),
    }


def _display(value: float, unit: str) -> str:
    if unit == "degC":
        return f"{value - 273.15:.4g} °C"
    if unit == "-":
        return f"{value:g}"
    scale = {"MJ": 1e-6, "rpm": 1 / RPM, "kW": 1e-3, "mm/s": 1e3}.get(unit, 1.0)
    return f"{value * scale:.4g} {unit}"


def limit_table(cfg: KesStandConfig) -> list[dict[str, str]]:
    """The table in engineering units: limit, thresholds, persistence, hysteresis, reaction, test."""
    lims = _limits(cfg)
    cap_text = {"zero": "0 N·m",
                "brake_power": f"min({cfg.brake.max_torque_Nm:g} N·m, {cfg.brake.rated_power_kW:g} kW / w)"}
    rows = []
    for r in DEFAULT_ROWS:
        thr = ["-" if lv is None else _display(lv[1] * lims[lv[0]][0], lims[lv[0]][1]) for lv in r.levels]
        pers = ["-" if lv is None else f"{p * 1e3:.0f} ms" for lv, p in zip(r.levels, r.persistence_s)]
        caps = ", ".join(f"{c} <= {cap_text[rule]}" for c, rule in r.caps) or "-"
        rows.append({"limit": r.name, "warn": thr[0], "derate": thr[1], "safe stop": thr[2],
                     "persistence": " / ".join(pers), "hysteresis": f"{r.hysteresis:.0%}",
                     "derate caps": caps, "test": r.test})
    return rows


class KesSupervisor(LimitSupervisor):
    """The limit table of the KES stand, evaluated tick by tick (the interface of
    :class:`rig.supervisor.Supervisor`).

    Args:
        cfg: The KES stand configuration.
        signals: The stand's measured signal names, in its table order.
        watched: Measurements the loop uses (their age is checked, besides the table's own).
        dt: The tick [s].
        max_age_s: Oldest accepted fast measurement [s] (default :data:`FAST_AGE_S`).
        horizon_energy_s: Look-ahead of the predictive energy row [s].
        status_grace_s: The stand's status flags are judged only this long after the start [s].
        tau_rate_s: Time constant of the energy-rate filter [s].
    """

    def __init__(self, cfg: KesStandConfig, signals: tuple[str, ...], watched: tuple[str, ...], dt: float = 1e-3,
                 max_age_s: float | None = None, horizon_energy_s: float = HORIZON_ENERGY_S,
                 status_grace_s: float = 0.3, tau_rate_s: float = TAU_RATE_S):
        self.cfg, self.dt = cfg, float(dt)
        signals = tuple(signals)
        age = FAST_AGE_S if max_age_s is None else float(max_age_s)
        self._watch(signals, K.SIG_NAMES, BASE_SIGNALS + tuple(watched) + SLOW_SIGNALS + STATUS_SIGNALS,
                    {**dict.fromkeys(STATUS_SIGNALS, STATUS_AGE_S), **dict.fromkeys(SLOW_SIGNALS, SLOW_AGE_S)}, age)
        self.lims = _limits(cfg)
        par = np.zeros(K.N_P)
        par[K.P["J"]] = cfg.rotor.inertia_kgm2
        par[K.P["tau_rate"]] = tau_rate_s
        par[K.P["h_energy"]] = horizon_energy_s
        par[K.P["t_grace"]] = status_grace_s
        self.par = par
        self.rows = DEFAULT_ROWS
        self._table([K.Q[r.quantity] for r in self.rows],
                    [[np.inf if lv is None else lv[1] * self.lims[lv[0]][0] for lv in r.levels] for r in self.rows],
                    [r.persistence_s for r in self.rows], [r.hysteresis for r in self.rows])
        #: per row: the limit behind its highest used level [SI]
        self.row_limit = [self.lims[[lv for lv in r.levels if lv is not None][-1][0]][0] for r in self.rows]
        self.m_max = cfg.brake.max_torque_Nm
        self.p_brake = cfg.brake.rated_power_kW * 1e3
        self.state = np.zeros(K.N_STATE)
        self.q = np.zeros(K.N_Q)
        K.evaluate(np.zeros(len(signals)), np.zeros(len(signals)), 0.0, self.dt, self.sig, self.watched,
                   self.age_lim, self.par, np.zeros(K.N_STATE), np.zeros(K.N_Q), self.src, self.thr, self.hyst,
                   self.persist, self.level.copy(), self.count.copy())      # compile / load now

    # ------------------------------------------------------------------ per tick
    def _evaluate(self, m: Measurements, t: float, commands: dict[str, float]) -> int:
        # ``commands`` is part of the interface of rig.supervisor.LimitSupervisor (unused here)
        return K.evaluate(m.table.values, m.age_s, t, self.dt, self.sig, self.watched, self.age_lim, self.par,
                          self.state, self.q, self.src, self.thr, self.hyst, self.persist, self.level, self.count)

    def compiled(self, commands: tuple[str, ...]):
        cap_row, cap_cmd, cap_val = self._cap_arrays(commands)
        brake = np.array([rule == "brake_power" for i, r in enumerate(self.rows) for c, rule in r.caps
                          if c in commands], dtype=np.bool_)
        args = ((self.dt, self.sig, self.watched, self.age_lim, self.par, self.state, self.q, self.src, self.thr,
                 self.hyst, self.persist, self.level, self.count), cap_val, brake, self.q, K.Q["kes/speed"],
                self.m_max, self.p_brake)
        return _run_ticks, (True, np.zeros(0, dtype=np.int64), np.zeros(0), self.level, args, cap_row, cap_cmd,
                            cap_val)

    def _values(self, i: int, old: int, new: int) -> dict[str, float]:
        r = self.rows[i]
        values = {r.quantity: float(self.q[K.Q[r.quantity]]), "threshold": float(self.thr[i, max(new, old) - 1]),
                  "limit": float(self.row_limit[i])}
        if r.quantity == "kes/energy_predicted":
            values.update({"kes/energy": float(self.q[K.Q["kes/energy"]]),
                           "kes/energy_rate": float(self.q[K.Q["kes/energy_rate"]])})
        return values

    def _cap_value(self, rule: str) -> float:
        if rule == "zero":
            return 0.0
        w = float(self.q[K.Q["kes/speed"]])                   # "brake_power": this tick's measured speed
        return self.m_max if not w > self.p_brake / self.m_max else self.p_brake / w


@njit(cache=True, error_model="numpy")
def _supervise(x, age, cmd, t, args):
    """The kernel, then the brake caps of this tick (``_cap_value("brake_power")``: the measured speed)."""
    kargs, cap_val, brake, q, i_speed, m_max, p_brake = args
    r = K.evaluate(x, age, t, *kargs)
    w = q[i_speed]
    cap = m_max if not w > p_brake / m_max else p_brake / w
    for j in range(cap_val.shape[0]):
        if brake[j]:
            cap_val[j] = cap
    return r


@njit(cache=True, nogil=True, error_model="numpy")
def _run_ticks(clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int, max_ticks):
    """:func:`rig.run_compiled.run_ticks_body` with the KES supervisor's kernel."""
    return run_ticks_body(_supervise, clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int,
                          max_ticks)
