"""The safety supervisor of ``rig run``: a limit table with persistence, hysteresis and graded reactions.

Every tick, before the commands go out, :meth:`Supervisor.check` evaluates
the whole table in one compiled call (:mod:`rig.supervisor_kernel`).  Each
limit has up to three thresholds and a reaction per level:

* **warn** — an event in the log, nothing else;
* **derate** — the commands that feed the violation are capped while the
  level holds (e.g. the relief valve's setting for the pressure, the A7V's
  stroke limiter for KES1's energy and the EM's power), an event on entry
  and on exit;
* **safe stop** — the run ends through the safe-stop sequence of
  :mod:`rig.safe_stop` (displacement to minimum, relief valve open, EM
  disabled, heartbeat stopped, then waiting for the flywheels); latched.

A level is entered when its threshold has been reached for longer than its
persistence, and left (one level down) when the quantity has fallen below
the current level's threshold by the hysteresis.  Predictive forms look
ahead along the filtered rate of rise: the circuit pressure ``h_p`` ahead,
KES1's kinetic energy ``h_E`` ahead.  The table (:data:`DEFAULT_ROWS`) is
scaled by the stand file's ``limits``: ``pressure_max_bar``,
``em_speed_max_rpm``, ``kes1_speed_max_rpm`` and, where given,
``kes1_energy_max_kJ``, ``pressure_rate_max_bar_s``,
``displacement_rate_max_per_s``, ``em_power_max_kW``, ``em_current_max_A``,
``signal_age_max_s``; :func:`limit_table` lists it with values in
engineering units (the table in docs/safety.md is generated from it).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

from drivers.stand import Measurements
from models.stand_params import StandConfig
from rig import supervisor_kernel as K
from rig.supervisor_kernel import CHANGED, LEVELS
from rig.run_compiled import run_ticks_body
from rig.safe_stop import Trip

__all__ = ["Supervisor", "Row", "DEFAULT_ROWS", "limit_table", "LEVELS"]

RPM = math.pi / 30.0
#: slow measurements (Modbus) and their oldest accepted age [s]: the e-stop and guard inputs, the drive
SLOW_SIGNALS = ("em/current", "io/estop", "io/guard_closed")
SLOW_AGE_S = 1.0
#: the stand's status reports (10 Hz) and their oldest accepted age [s]
STATUS_SIGNALS = ("stand/state", "stand/fault_heartbeat_lost")
STATUS_AGE_S = 0.5
INF = math.inf


@dataclass(frozen=True)
class Row:
    """One limit: ``quantity`` of :data:`rig.supervisor_kernel.QUANTITIES` against ``limit`` (a key of
    the resolved limits) times the fractions ``(warn, derate, stop)`` (None: level unused)."""

    name: str
    quantity: str
    limit: str
    fractions: tuple[float | None, float | None, float | None]
    persistence_s: tuple[float, float, float]
    hysteresis: float
    caps: tuple[tuple[str, str], ...] = ()        #: derate: (command, cap rule)
    test: str = ""                                #: the test that proves it


#: the limit table; the persistence of each level [s]; derate caps: "k_min" (the A7V's minimum
#: stroke), "relief_85" (0.85 x the pressure limit), "speed_90" (0.9 x the EM speed limit)
DEFAULT_ROWS = (
    Row("circuit pressure p_A", "hst/pressure", "pressure", (0.85, 0.92, 1.0), (0.02, 0.02, 0.01), 0.05,
        (("valve/relief_setpoint", "relief_85"),), "test_supervisor.py::test_pressure_levels"),
    Row("p_A predicted (h_p ahead)", "hst/pressure_predicted", "pressure", (None, 0.95, 1.15),
        (0.0, 0.01, 0.01), 0.05, (("valve/relief_setpoint", "relief_85"), ("a7v/displacement_setpoint", "k_min")),
        "test_supervisor.py::test_predictive_pressure_derates_before_the_limit"),
    Row("p_A rate of rise", "hst/pressure_rate", "pressure_rate", (0.5, None, 1.0), (0.02, 0.0, 0.02), 0.1,
        (), "test_supervisor.py::test_pressure_rate"),
    Row("KES1 kinetic energy", "kes1/energy", "kes1_energy", (0.8, 0.9, 1.0), (0.05, 0.05, 0.02), 0.03,
        (("a7v/displacement_setpoint", "k_min"),), "test_supervisor.py::test_kes1_energy_levels"),
    Row("KES1 energy predicted (h_E ahead)", "kes1/energy_predicted", "kes1_energy", (None, 0.95, None),
        (0.0, 0.05, 0.0), 0.03, (("a7v/displacement_setpoint", "k_min"),),
        "test_supervisor.py::test_predictive_energy_derates_while_charging"),
    Row("EM shaft speed", "em/speed", "em_speed", (0.9, 0.95, 1.0), (0.02, 0.02, 0.01), 0.03,
        (("em/speed_setpoint", "speed_90"), ("a7v/displacement_setpoint", "k_min")),
        "test_supervisor.py::test_each_limit_reaches_its_levels"),
    Row("KES1 speed", "kes1/speed", "kes1_speed", (0.9, 0.95, 1.0), (0.02, 0.02, 0.01), 0.03,
        (("a7v/displacement_setpoint", "k_min"),), "test_supervisor.py::test_each_limit_reaches_its_levels"),
    Row("EM power", "em/power", "em_power", (0.7, 0.8, 1.0), (0.5, 0.5, 0.5), 0.1,
        (("a7v/displacement_setpoint", "k_min"),), "test_supervisor.py::test_each_limit_reaches_its_levels"),
    Row("EM current", "em/current", "em_current", (0.7, 0.8, 1.0), (0.5, 0.5, 0.5), 0.1,
        (("a7v/displacement_setpoint", "k_min"),), "test_supervisor.py::test_each_limit_reaches_its_levels"),
    Row("A7V displacement rate", "a7v/displacement_rate", "displacement_rate", (0.7, None, 1.0),
        (0.05, 0.0, 0.1), 0.1, (), "test_supervisor.py::test_a_displacement_oscillation_stops"),
    Row("signal age (every measurement the loop uses; limit 0.1 s, status 0.5 s, Modbus 1 s)",
        "signal_age", "one", (0.5, None, 1.0),
        (0.0, 0.0, 0.0), 0.2, (), "test_supervisor.py::test_a_stale_signal_stops_and_names_itself; "
                                  "rig faults (can_drop 100 %, Modbus silence/exception, emulator killed)"),
    Row("e-stop", "io/estop", "one", (None, None, 0.5), (0.0, 0.0, 0.0), 0.0, (),
        "test_supervisor.py::test_each_limit_reaches_its_levels; rig faults (e-stop)"),
    Row("guard open", "io/guard_open", "one", (None, None, 0.5), (0.0, 0.0, 0.0), 0.0, (),
        "test_supervisor.py::test_each_limit_reaches_its_levels"),
    Row("heartbeat lost (the stand's report)", "stand/fault_heartbeat_lost", "one", (None, None, 0.5),
        (0.0, 0.0, 0.0), 0.0, (), "test_supervisor.py::test_each_limit_reaches_its_levels; rig faults (heartbeat loss)"),
    Row("stand in its safe stop (its report)", "stand/safe_stop", "one", (None, None, 0.5),
        (0.0, 0.0, 0.0), 0.0, (), "test_supervisor.py::test_each_limit_reaches_its_levels; "
                                  "rig faults (overpressure, overspeed)"),
    Row("KES1 speed vs the flow p_A and k_hat imply", "kes1/plausibility", "one", (0.1, None, 0.2),
        (0.2, 0.0, 0.3), 0.25, (), "test_supervisor.py::test_plausibility_accepts_the_flow_balance_and_"
                                   "stops_a_biased_sensor; rig faults (frozen, biased kes1/speed)"),
)


def _limits(cfg: StandConfig) -> dict[str, tuple[float, str]]:
    """The limits in SI with the unit they are shown in (stand file ``limits``, documented defaults)."""
    lim = cfg.limits
    g = lambda name, default: getattr(lim, name, None) if getattr(lim, name, None) is not None else default
    w_k1 = lim.kes1_speed_max_rpm * RPM
    j_k1 = cfg.kes1.shaft_inertia_kgm2 or cfg.kes1.inertia_kgm2
    p_n = cfg.em.nominal_torque_Nm * cfg.em.nominal_speed_rad_s
    return {
        "pressure": (lim.pressure_max_bar * 1e5, "bar"),
        "pressure_rate": (g("pressure_rate_max_bar_s", 5000.0) * 1e5, "bar/s"),
        "kes1_energy": (g("kes1_energy_max_kJ", 0.5 * j_k1 * w_k1 ** 2 / 1e3) * 1e3, "kJ"),
        "em_speed": (lim.em_speed_max_rpm * RPM, "rpm"),
        "kes1_speed": (w_k1, "rpm"),
        "em_power": (g("em_power_max_kW", 2.0 * p_n / 1e3) * 1e3, "kW"),
        "em_current": (g("em_current_max_A", 2.0 * 6.5), "A"),
        "displacement_rate": (g("displacement_rate_max_per_s", 20.0), "1/s"),
        "one": (1.0, "-"),
    }


def _display(value: float, unit: str) -> str:
    scale = {"bar": 1e-5, "bar/s": 1e-5, "kJ": 1e-3, "rpm": 1 / RPM, "kW": 1e-3}.get(unit, 1.0)
    return f"{value * scale:.4g} {unit}"


def limit_table(cfg: StandConfig) -> list[dict[str, str]]:
    """The table in engineering units: limit, thresholds, persistence, hysteresis, reaction, test."""
    lims = _limits(cfg)
    rows = []
    for r in DEFAULT_ROWS:
        base, unit = lims[r.limit]
        thr = [("-" if f is None else _display(f * base, unit) if unit != "-" else f"{f * base:g}")
               for f in r.fractions]
        pers = [("-" if f is None else f"{p * 1e3:.0f} ms") for f, p in zip(r.fractions, r.persistence_s)]
        cap_text = {"k_min": f"{cfg.a7v.k_min:g}", "relief_85": _display(0.85 * lims["pressure"][0], "bar"),
                    "speed_90": _display(0.9 * lims["em_speed"][0], "rpm")}
        caps = ", ".join(f"{c} <= {cap_text[rule]}" for c, rule in r.caps) or "-"
        rows.append({"limit": r.name, "warn": thr[0], "derate": thr[1], "safe stop": thr[2],
                     "persistence": " / ".join(pers), "hysteresis": f"{r.hysteresis:.0%}",
                     "derate caps": caps, "test": r.test})
    return rows


@dataclass
class Transition:
    """A level change of one limit (the values behind it, SI)."""

    limit: str
    old: int
    new: int
    values: dict[str, float] = field(default_factory=dict)




class LimitSupervisor:
    """What every stand's supervisor shares: level changes as :class:`Transition` objects, the derate caps,
    the trip and the operator's reset.

    A subclass sets ``rows`` (each with ``name``, ``quantity``, ``caps``), the arrays ``level``,
    ``count``, ``_prev``, ``q``, ``thr``, ``watched``, ``watched_names`` and ``age_lim``, ``top`` = 0 and
    ``_m`` = None, and implements :meth:`_evaluate` (the compiled call: returns the highest level),
    :meth:`_values` (the numbers behind a level change) and :meth:`_cap_value` (a cap rule's value now).
    """

    def _watch(self, signals: tuple[str, ...], sig_names: tuple[str, ...], used: tuple[str, ...],
               ages: dict[str, float], age_s: float) -> None:
        """The stand's signals, the kernel's index of ``sig_names`` in them (-1: absent), and the watched
        signals of ``used`` the stand has, each with its age limit (``ages``, else ``age_s``)."""
        idx = {n: i for i, n in enumerate(signals)}
        self.signals = tuple(signals)
        self.sig = np.array([idx.get(n, -1) for n in sig_names], dtype=np.int64)
        names = [n for n in dict.fromkeys(used) if n in idx]
        self.watched = np.array([idx[n] for n in names], dtype=np.int64)
        self.watched_names = names
        self.age_lim = np.array([ages.get(n, age_s) for n in names])

    def _table(self, src: list[int], thresholds: np.ndarray, persistence_s: np.ndarray, hysteresis: list[float]) -> None:
        """The limit table's arrays (thresholds ``inf`` where a level is unused) and fresh levels."""
        n = len(src)
        self.src = np.array(src, dtype=np.int64)
        self.thr = np.asarray(thresholds, dtype=float).reshape(n, 3)
        self.persist = np.array(np.round(np.asarray(persistence_s, dtype=float).reshape(n, 3) / self.dt),
                                dtype=np.int64)
        self.hyst = np.array(hysteresis, dtype=float)
        self.level = np.zeros(n, dtype=np.int64)
        self.count = np.zeros((n, 3), dtype=np.int64)
        self._prev = self.level.copy()
        self.top = 0
        self._m: Measurements | None = None

    def _evaluate(self, m: Measurements, t: float, commands: dict[str, float]) -> int:
        raise NotImplementedError

    def _values(self, i: int, old: int, new: int) -> dict[str, float]:
        raise NotImplementedError

    def _cap_value(self, rule: str) -> float:
        raise NotImplementedError

    # ------------------------------------------------------------------ per tick
    def check(self, m: Measurements, t: float, commands: dict[str, float]) -> list[Transition]:
        """Evaluate the table on this tick's measurements; return the level changes (usually none)."""
        return self.settle(self._evaluate(m, t, commands), m)

    def settle(self, r: int, m: Measurements) -> list[Transition]:
        """After the kernel's evaluation returned ``r`` (the highest level, ``| CHANGED`` when a level
        changed) on the measurements ``m``: the level changes since the last call."""
        self._m = m
        self.top = r & (CHANGED - 1)
        if not r & CHANGED:
            return []
        out = []
        for i in np.flatnonzero(self.level != self._prev):
            out.append(self._transition(int(i), int(self._prev[i]), int(self.level[i]), m))
        self._prev[:] = self.level
        return out

    def _transition(self, i: int, old: int, new: int, m: Measurements) -> Transition:
        r = self.rows[i]
        if r.quantity == "signal_age":
            ratio = {n: float(m.age_s[j]) / lim for n, j, lim in zip(self.watched_names, self.watched, self.age_lim)}
            stalest = max(ratio, key=lambda n: ratio[n] if ratio[n] == ratio[n] else math.inf)
            k = self.watched_names.index(stalest)
            values = {"age_s": float(m.age_s[self.watched[k]]), "limit_s": float(self.age_lim[k])}
            return Transition(f"{r.name}: {stalest}", old, new, values)
        return Transition(f"{r.name} [{r.quantity}]", old, new, self._values(i, old, new))

    def compiled(self, commands: tuple[str, ...]):
        """``(kernel, sup)`` for a compiled run of ticks (:mod:`rig.run_compiled`; ``commands``: the loop's
        command names in its vector's order), or None (the default): the loop calls :meth:`check`."""
        return None

    def _cap_arrays(self, commands: tuple[str, ...]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`apply_caps` as arrays (row, command index, cap) where every cap is a constant."""
        idx = {n: i for i, n in enumerate(commands)}
        rows = [(i, idx[c], self._cap_value(rule)) for i, r in enumerate(self.rows) for c, rule in r.caps if c in idx]
        return (np.array([a for a, _, _ in rows], dtype=np.int64), np.array([b for _, b, _ in rows], dtype=np.int64),
                np.array([v for _, _, v in rows], dtype=float))

    def caps(self) -> dict[str, float]:
        """The command caps of every row at the derate level (or above): command -> highest allowed value."""
        out: dict[str, float] = {}
        for i in np.flatnonzero(self.level >= 2):
            for command, rule in self.rows[i].caps:
                out[command] = min(out.get(command, math.inf), self._cap_value(rule))
        return out

    def apply_caps(self, commands: dict[str, float]) -> dict[str, float]:
        """The commands to write: ``commands`` with the derate caps applied (a copy when any applies)."""
        caps = self.caps() if self.top >= 2 else None
        if not caps:
            return commands
        out = dict(commands)
        for name, cap in caps.items():
            if name in out and out[name] > cap:
                out[name] = cap
        return out

    def trip(self) -> Trip | None:
        """The safe-stop cause when any row is at level 3 (the first such row), else None."""
        if self.top < 3:
            return None
        i = int(np.flatnonzero(self.level >= 3)[0])
        t = self._transition(i, 2, 3, self._m)
        return Trip(f"{t.limit} ({LEVELS[3]})", t.values)

    def reset(self) -> None:
        """Clear every level and counter (an operator's acknowledgement; the filters keep their state)."""
        self.level[:] = 0
        self.count[:] = 0
        self._prev[:] = 0
        self.top = 0


class Supervisor(LimitSupervisor):
    """The limit table of one stand, evaluated tick by tick.

    Args:
        cfg: The stand configuration (``limits``).
        signals: The stand's measured signal names, in its table order.
        watched: Measurements the loop uses (their age is checked).
        dt: The tick [s].
        max_age_s: Oldest accepted measurement [s] (default: ``limits.signal_age_max_s`` or 0.1 s).
        status_grace_s: The stand's status flags are judged only this long after the start [s].
    """

    def __init__(self, cfg: StandConfig, signals: tuple[str, ...], watched: tuple[str, ...], dt: float = 1e-3,
                 max_age_s: float | None = None, status_grace_s: float = 0.3,
                 horizon_pressure_s: float = 0.01, horizon_energy_s: float = 1.0):
        self.cfg, self.dt = cfg, float(dt)
        lim = cfg.limits
        age = max_age_s if max_age_s is not None else (getattr(lim, "signal_age_max_s", None) or 0.1)
        base = ("em/speed", "kes1/speed", "hst/pressure", "a7v/displacement", "a7v/torque")
        self._watch(signals, K.SIG_NAMES, base + tuple(watched) + SLOW_SIGNALS + STATUS_SIGNALS,
                    {**dict.fromkeys(STATUS_SIGNALS, STATUS_AGE_S), **dict.fromkeys(SLOW_SIGNALS, SLOW_AGE_S)}, age)
        self.lims = _limits(cfg)
        D = lambda cm3: cm3 * 1e-6 / (2.0 * math.pi)
        par = np.zeros(K.N_P)
        par[K.P["J_k1"]] = cfg.kes1.shaft_inertia_kgm2 or cfg.kes1.inertia_kgm2
        par[K.P["D_P"]], par[K.P["D_M"]] = D(cfg.a7v.displacement_max_cm3), D(cfg.zm44.displacement_cm3)
        par[K.P["i_em"]], par[K.P["i_gm"]] = cfg.gears.i_em, cfg.gears.i_gm
        par[K.P["eta_vP"]], par[K.P["eta_vM"]] = cfg.a7v.volumetric_efficiency, cfg.zm44.volumetric_efficiency
        par[K.P["C_hyd"]] = cfg.circuit.volume_m3 / (cfg.fluid.bulk_modulus_Pa)
        par[K.P["w_ref"]] = (cfg.em.nominal_speed_rad_s * par[K.P["D_P"]] * cfg.a7v.k_max / cfg.gears.i_em
                             / (par[K.P["D_M"]] / cfg.gears.i_gm))
        par[K.P["tau_rate"]] = 0.02
        par[K.P["h_pressure"]], par[K.P["h_energy"]] = horizon_pressure_s, horizon_energy_s
        par[K.P["gate_p_min"]], par[K.P["gate_margin"]] = 5e5, 3e5
        par[K.P["t_grace"]] = status_grace_s
        self.par = par
        self.rows = DEFAULT_ROWS
        self._table([K.Q[r.quantity] for r in self.rows],
                    [[np.inf if f is None else f * self.lims[r.limit][0] for f in r.fractions] for r in self.rows],
                    [r.persistence_s for r in self.rows], [r.hysteresis for r in self.rows])
        self.k_min = cfg.a7v.k_min
        self._cap_values = {"k_min": cfg.a7v.k_min, "relief_85": 0.85 * self.lims["pressure"][0],
                           "speed_90": 0.9 * self.lims["em_speed"][0]}
        self.state = np.zeros(K.N_STATE)
        self.q = np.zeros(K.N_Q)
        self.cmd = np.zeros(3)
        K.evaluate(np.zeros(len(signals)), np.zeros(len(signals)), self.cmd, 0.0, self.dt, self.sig,
                   self.watched, self.age_lim, self.par, np.zeros(K.N_STATE), np.zeros(K.N_Q), self.src, self.thr, self.hyst,
                   self.persist, self.level.copy(), self.count.copy())      # compile / load now

    # ------------------------------------------------------------------ per tick
    def _evaluate(self, m: Measurements, t: float, commands: dict[str, float]) -> int:
        for j, name in enumerate(_KERNEL_COMMANDS):
            self.cmd[j] = commands.get(name, 0.0)
        return K.evaluate(m.table.values, m.age_s, self.cmd, t, self.dt, self.sig, self.watched, self.age_lim,
                          self.par, self.state, self.q, self.src, self.thr, self.hyst, self.persist, self.level,
                          self.count)

    def compiled(self, commands: tuple[str, ...]):
        idx = {n: i for i, n in enumerate(commands)}
        cmd_idx = np.array([idx.get(n, -1) for n in _KERNEL_COMMANDS], dtype=np.int64)
        args = (self.dt, self.sig, self.watched, self.age_lim, self.par, self.state, self.q, self.src, self.thr,
                self.hyst, self.persist, self.level, self.count)
        return _run_ticks, (True, cmd_idx, self.cmd, self.level, args, *self._cap_arrays(commands))

    def _values(self, i: int, old: int, new: int) -> dict[str, float]:
        r = self.rows[i]
        return {r.quantity: float(self.q[K.Q[r.quantity]]), "threshold": float(self.thr[i, max(new, old) - 1]),
                "limit": float(self.lims[r.limit][0])}

    def _cap_value(self, rule: str) -> float:
        return self._cap_values[rule]


#: the commands the kernel judges (``cmd`` of rig.supervisor_kernel.evaluate), 0 where the stand has none
_KERNEL_COMMANDS = ("valve/relief_active", "valve/relief_setpoint", "valve/px10_reverse")


@njit(cache=True, error_model="numpy")
def _supervise(x, age, cmd, t, args):
    return K.evaluate(x, age, cmd, t, *args)


@njit(cache=True, nogil=True, error_model="numpy")
def _run_ticks(clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int, max_ticks):
    """:func:`rig.run_compiled.run_ticks_body` with this supervisor's kernel."""
    return run_ticks_body(_supervise, clk, dt, rd, wr, hb, wacc, wfacc, sup, stp, ring, row, cmd, out, r_int,
                          max_ticks)
