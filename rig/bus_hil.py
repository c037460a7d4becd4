"""The bus in the loop: the city bus model in real time against the stand (seed 000, Sections 4.4 and 5.1).

A stand cyclogram with a ``bus_in_the_loop:`` section runs with ``rig run``
(over the wire against the emulator or a lab stand, or ``--fast`` on the
in-process model) and carries the bus model along, tick by tick::

    bus_in_the_loop:
      vehicle: city_bus                   # config/vehicles/city_bus.yaml
      v_ref: 40 km/h                      # reference stop of the equivalence (rig scale)
      a_ref: 1.0 m/s^2
      initial: {ice: on, ice_speed: 600 rpm}
      steps:                              # stand step name -> the bus mode it executes
        spin_up_kes2: {mode: idle}
        regime_a: {mode: I}
        regime_b: {mode: III, a_demand: -1.0 m/s^2, kes_speed: 2000 rpm}

Regime A executes bus mode I, regime B bus mode III (the pairs of
:mod:`models.dynamic_equivalence`; ``idle`` may accompany a stand step that
prepares a regime).  Each tick of a mapped step:

* **scaling, stand -> bus** (one energy scale per regime, so that every
  kinetic energy maps by the same factor and power balances carry over):
  regime A: KES1 is the bus KES, ``w_KES = w_KES1 w_KES,max / w_KES1,ref``
  (``E_KES = E_KES1 / energy_scale_A``) and the EM is the ICE,
  ``w_ICE = w_EM / sigma_ICE``; regime B: KES1 is the bus,
  ``v = w_KES1 v_ref / w_KES1,ref`` (``E_kin = E_KES1 / energy_scale_B``), the
  EM shaft with KES2 is the bus KES, its energy gain since the step started
  divided by ``energy_scale_B`` added to the bus KES's energy at ``kes_speed``;
  both: ``dp = p_A dp_bus / p`` and the bus time ``t_bus = t_stand / lambda``;
  ``k_hat`` is logged beside the bus's displacements;
* **the coupled model**: the bus model's speeds are set to the scaled
  measurement, its control law is evaluated there and its own ICE state is
  integrated; in a mode I step the EM follows that ICE through the drive's
  speed command ``em/speed_setpoint = sigma_ICE w_ICE`` (in every regime A
  step) with
  ``sigma_ICE = w_EM,sync / w_ICE,best`` (the ICE at its best point is the
  drive at its nominal frequency); in a mode I step relief valve 13 is set
  to the pressure at which the ZM44 gives KES1 the bus KES's torque at stand
  scale, ``p = |M_KES| (energy_scale_A sigma_KES / lambda_A) i_gm /
  (D_M eta_m)``: while the bus's PF is at full stroke this is above the
  A7V compensator's setting (which then holds the pressure: constant
  torque, as on the bus), once the ICE's power limits the bus it falls as
  1/w and the relief valve dumps the A7V's excess flow, so KES1 is charged
  at the ICE's power at stand scale rather than at the EM's.  (The A7V's
  stroke limiter cannot do this: with the fixed-volume ZM44 it caps the
  speed ratio, not the power.)  When the step ends, the commands go back to
  the cyclogram's values unless the next step sets them;
* **the prediction**: a second bus model runs open loop in the same mode from
  the scaled state at the start of each regime — what the bus would do.

Logged: ``/bus/measured`` (the stand in bus units), ``/bus/predicted`` and
``/bus/coupled``; :func:`rig.review.review_summary` compares prediction and
measurement per mapped step.  Checked before the run (exit code 2 with the
line): every mapped step exists; mode I runs with PX10 normal and the model's
ICE running, mode III with PX10 reversed, the EM disabled and a negative
``a_demand``; a mapped step does not itself set the commands the coupling
drives.  Not modelled: mode II/IV/V/conventional have no stand regime
(refused); the model's ICE cannot be started or stopped from the section
(it runs, or not, from ``initial``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BeforeValidator, Field

from models import bus_driveline as kern
from models.bus_params import BusConfig, load_bus_config
from models.bus_params import P_W_KES_MIN, to_vector
from models.dynamic_equivalence import RPM, Equivalence, equivalence
from models.stand_a7v import em_sync_speed
from models.stand_params import StandConfig
from models.stand_params import to_vector as stand_vector
from rig.bus_scenario import Acceleration, AngularSpeed, OnOff, Speed, _Strict, _resolve
from foundation.config_loader import format_path, load_model, load_yaml
from rig.cyclogram import Cyclogram, Step
from foundation.errors import ConfigError
from foundation.units import parse_quantity

__all__ = ["SECTION", "BusHilSpec", "BusCoupling", "load_bus_hil", "has_bus_in_the_loop", "Scales"]

SECTION = "bus_in_the_loop"
#: smallest speed command while the model's ICE is stopped [rad/s] (0 would mean "nominal frequency")
W_SET_MIN = 1.0
#: lowest relief valve setting the coupling commands [Pa]
P_RELIEF_MIN = 1e5
#: longest step of the bus models [s of bus time]: the bus scenarios' own tick (config/cyclograms/bus_*.yaml,
#: dt 10 ms), at which the midpoint integration of models/bus_driveline.py is run and checked; a longer
#: gap between stand ticks (skipped deadlines) is integrated in equal substeps no longer than this
BUS_STEP_MAX_S = 0.01
_MODES = {"idle": kern.MODE_IDLE, "I": kern.MODE_I, "III": kern.MODE_III}
def _driven(mode: int, regime: int) -> tuple[str, ...]:
    """The commands the coupling drives in a step (a mapped step must not set them itself): the EM
    follows the model's ICE in regime A, the relief valve's setting the KES torque in mode I."""
    if regime != 1:
        return ()
    return ("em/speed_setpoint", "valve/relief_setpoint") if mode == kern.MODE_I else ("em/speed_setpoint",)
_O = {n: i for i, n in enumerate(kern.OUTPUT_NAMES)}


def _pressure(value: Any) -> float:
    if value is None:
        raise ValueError("a pressure is empty")
    return parse_quantity(value, "Pa")


Pressure = Annotated[float, BeforeValidator(_pressure)]


class _Phase(_Strict):
    mode: Literal["idle", "I", "III"] = Field(description="bus mode the stand step executes: idle, I or III")
    a_demand: Acceleration = Field(0.0, description="demanded acceleration (mode III: negative)",
                                   json_schema_extra={"unit": "m/s^2"})
    kes_speed: AngularSpeed | None = Field(None, ge=0.0, description="bus KES speed when a regime B "
                                           "step starts (default n_KES,min)", json_schema_extra={"unit": "rpm"})


class _HilInitial(_Strict):
    ice: OnOff = Field(True, description="the model's ICE running at the start")
    ice_speed: AngularSpeed | None = Field(None, gt=0.0, description="its speed (default: best point)",
                                           json_schema_extra={"unit": "rpm"})


class _Section(_Strict):
    vehicle: str = Field(min_length=1, description="vehicle config: a name in config/vehicles/ or a path")
    v_ref: Speed = Field(40 / 3.6, gt=0.0, description="reference stop speed", json_schema_extra={"unit": "km/h"})
    a_ref: Acceleration = Field(1.0, gt=0.0, description="reference deceleration",
                                json_schema_extra={"unit": "m/s^2"})
    pressure: Pressure | None = Field(None, gt=0.0, description="stand working pressure for the scaling "
                                      "(default: the A7V compensator's setting)", json_schema_extra={"unit": "bar"})
    initial: _HilInitial = _HilInitial()
    steps: dict[str, _Phase] = Field(min_length=1, description="stand step name -> bus mode")


@dataclass(frozen=True)
class Scales:
    """Stand -> bus factors (SI).  See the module docstring."""

    sigma_ice: float          #: w_EM per w_ICE [-]
    sigma_kes_A: float        #: w_KES(bus) per w_KES1, regime A [-]
    sigma_v_B: float          #: v(bus) per w_KES1, regime B [m/rad]
    energy_scale_A: float     #: E_stand / E_bus, regime A [-]
    energy_scale_B: float     #: E_stand / E_bus, regime B [-]
    pressure_ratio: float     #: dp_bus / p_stand [-]
    lambda_A: float           #: t_stand / t_bus, regime A [-]
    lambda_B: float           #: t_stand / t_bus, regime B [-]
    J_em_shaft: float         #: EM shaft with KES2 [kg m^2]
    J_kes_bus: float          #: bus KES rotor [kg m^2]
    torque_scale_A: float     #: M_KES1 per M_KES(bus), regime A: energy_scale_A sigma_kes_A / lambda_A [-]
    zm44_torque_per_Pa: float  #: torque of the ZM44 on KES1 per Pa, motoring: D_M eta_m / i_gm [N m/Pa]

    @classmethod
    def build(cls, bus: BusConfig, stand: StandConfig, eq: Equivalence) -> "Scales":
        w0 = em_sync_speed(stand_vector(stand))
        sigma_k = bus.kes.max_speed_rpm * RPM / eq.kes1_ref_speed_rad_s
        return cls(sigma_ice=w0 / (bus.ice.best_consumption_speed_rpm * RPM),
                   sigma_kes_A=sigma_k,
                   sigma_v_B=eq.v_ref_m_s / eq.kes1_ref_speed_rad_s,
                   energy_scale_A=eq.energy_scale_A, energy_scale_B=eq.energy_scale_B,
                   pressure_ratio=bus.hst.working_pressure_bar * 1e5 / eq.stand_pressure_Pa,
                   lambda_A=eq.lambda_A, lambda_B=eq.lambda_B,
                   J_em_shaft=stand.em.shaft_inertia_kgm2, J_kes_bus=bus.kes.inertia_kgm2,
                   torque_scale_A=eq.energy_scale_A * sigma_k / eq.lambda_A,
                   zm44_torque_per_Pa=stand.zm44.displacement_cm3 * 1e-6 / (2.0 * math.pi)
                   * stand.zm44.mechanical_efficiency / stand.gears.i_gm)


@dataclass(frozen=True)
class BusHilSpec:
    """A loaded ``bus_in_the_loop`` section."""

    path: Path
    vehicle_path: Path
    bus: BusConfig
    eq: Equivalence
    scales: Scales
    phases: dict[str, tuple[int, float, float | None, int]]   #: step -> (mode, a_demand, kes_speed, regime)
    ice_on: bool
    ice_speed: float | None
    relief_max_Pa: float                                  #: relief valve 13's highest setting [Pa]


def has_bus_in_the_loop(path: str | Path) -> bool:
    """True when the cyclogram file has a ``bus_in_the_loop:`` section."""
    try:
        data, _ = load_yaml(path)
    except ConfigError:
        return False
    return SECTION in data


def _commands_per_step(cyc: Cyclogram) -> dict[str, dict[str, float]]:
    """The command values each step runs with (initial, then every step's targets in order)."""
    cmds = dict(cyc.initial)
    out = {}
    for s in cyc.steps:
        cmds.update(s.targets)
        out[s.name] = dict(cmds)
    return out


def load_bus_hil(cyc: Cyclogram, stand: StandConfig) -> BusHilSpec:
    """Load and check the section of a loaded cyclogram (ConfigError with file, line and field)."""
    path = Path(cyc.path)
    _, lines = load_yaml(path)
    sec = load_model(path, _Section, section=SECTION)
    vpath = _resolve(sec.vehicle, path, "vehicle", lines.line((SECTION, "vehicle")), f"{SECTION}.vehicle")
    bus = load_bus_config(vpath)
    try:
        eq = equivalence(bus, stand, v_ref_kmh=sec.v_ref * 3.6, a_ref_m_s2=sec.a_ref,
                         stand_pressure_Pa=sec.pressure)
    except ValueError as exc:
        raise ConfigError(str(path), lines.line((SECTION, "a_ref")), f"{SECTION}.a_ref", str(exc)) from None
    names = {s.name: s for s in cyc.steps}
    state = _commands_per_step(cyc)
    phases = {}
    for name, ph in sec.steps.items():
        loc = (SECTION, "steps", name)
        where = (str(path), lines.line(loc), format_path(loc))
        if name not in names:
            raise ConfigError(*where, f"no step named {name!r} in the cyclogram",
                              "steps: " + ", ".join(names))
        mode = _MODES[ph.mode]
        cmds = state[name]
        reversed_ = cmds.get("valve/px10_reverse", 0.0) > 0.5
        regime = 2 if (mode == kern.MODE_III or (mode == kern.MODE_IDLE and reversed_)) else 1
        driven = [n for n in _driven(mode, regime) if n in names[name].targets]
        if driven:
            raise ConfigError(*where, f"step {name!r} sets {', '.join(driven)}, which the bus model drives "
                                      f"in mode {ph.mode}", "remove the target from the step")
        if mode == kern.MODE_I and reversed_:
            raise ConfigError(*where, "mode I is regime A: the step runs with valve/px10_reverse 1 (regime B)",
                              "map regime B steps to mode III")
        if mode == kern.MODE_I and not sec.initial.ice:
            raise ConfigError(str(path), lines.line((SECTION, "initial")), f"{SECTION}.initial.ice",
                              f"step {name!r} is mode I (the ICE charges the KES) but the model's ICE is off",
                              "set initial: {ice: on}")
        if mode == kern.MODE_III:
            if not reversed_:
                raise ConfigError(*where, "mode III is regime B: the step runs with valve/px10_reverse 0",
                                  "reverse PX10 (and PX06) in an earlier step, as stand_regimes_ab.yaml does")
            if not ph.a_demand < 0.0:
                raise ConfigError(*where, f"mode III needs a negative a_demand, got {ph.a_demand:g} m/s^2")
            if cmds.get("em/enable", 0.0) > 0.5:
                raise ConfigError(*where, "mode III is regime B: the step runs with em/enable 1, and the EM's "
                                          "work would count as recovered energy", "disable the EM before it")
        kes = ph.kes_speed
        if kes is not None and kes > bus.kes.max_speed_rpm * RPM:
            raise ConfigError(str(path), lines.line(loc + ("kes_speed",)), format_path(loc + ("kes_speed",)),
                              f"{kes / RPM:.0f} rpm is above the KES maximum {bus.kes.max_speed_rpm:g} rpm")
        phases[name] = (mode, float(ph.a_demand), kes, regime)
    return BusHilSpec(path, vpath, bus, eq, Scales.build(bus, stand, eq), phases,
                      bool(sec.initial.ice), sec.initial.ice_speed,
                      stand.relief_valve.setpoint_max_bar * 1e5)


_SIGS_MEAS = (("vehicle/speed", "m/s"), ("kes/speed", "rad/s"), ("kes/energy", "J"), ("hst/dp", "Pa"),
              ("ice/speed", "rad/s"), ("a7v/k_hat", "-"), ("bus/time", "s"), ("bus/regime", "-"))
_SIGS_MODEL = (("vehicle/speed", "m/s"), ("kes/speed", "rad/s"), ("kes/energy", "J"), ("hst/dp", "Pa"),
               ("ice/speed", "rad/s"), ("hst/k_alpha", "-"), ("hst/k_beta", "-"), ("hst/k_gamma", "-"),
               ("brake/power", "W"), ("bus/mode", "-"))
_FROM_OUT = ("v", "w_KES", "E_KES", "dp", "w_ICE", "k_alpha", "k_beta", "k_gamma", "P_brake", "mode")


class BusCoupling:
    """The per-tick hook of :func:`rig.run.run_cyclogram` for the bus in the loop."""

    channels = [("/bus/measured", _SIGS_MEAS), ("/bus/predicted", _SIGS_MODEL), ("/bus/coupled", _SIGS_MODEL)]

    def __init__(self, spec: BusHilSpec, dt: float):
        self.spec, self.s, self.dt = spec, spec.scales, float(dt)
        self.params = to_vector(spec.bus)
        self.w_kes_min = float(self.params[P_W_KES_MIN])
        self.pred = np.zeros(kern.N_STATES)
        self.coup = np.zeros(kern.N_STATES)
        self.pred_out = np.full(kern.N_OUT, np.nan)
        self.coup_out = np.full(kern.N_OUT, np.nan)
        self.inp = np.zeros(kern.N_INPUTS)
        w_ice = spec.ice_speed if spec.ice_speed is not None else spec.bus.ice.best_consumption_speed_rpm * RPM
        if spec.ice_on:
            self.coup[kern.S_ICE_ON], self.coup[kern.S_W_ICE] = 1.0, w_ice
        self.phase: tuple[int, float, float | None, int] | None = None
        self._pending_regime = 0
        self.regime = 0
        self.p_relief_max = spec.relief_max_Pa
        self._saved: dict[str, float] = {}        # the cyclogram's values of the commands the coupling drives
        self._t_prev: float | None = None
        self.t_bus = 0.0
        self.e_em0 = 0.0
        self.w_kes0_B = 0.0

    def metadata(self) -> dict[str, str]:
        s, eq = self.s, self.spec.eq
        md = {k: repr(float(v)) for k, v in vars(s).items()}
        body = self.spec.bus.body
        md.update(vehicle=str(self.spec.vehicle_path), stand_pressure_Pa=repr(eq.stand_pressure_Pa),
                  bus_mass_eff_kg=repr(body.mass_kg * body.rotating_mass_factor),
                  kes1_ref_speed_rad_s=repr(eq.kes1_ref_speed_rad_s), v_ref_m_s=repr(eq.v_ref_m_s),
                  steps=", ".join(f"{n}: {kern.MODE_NAMES[ph[0]]}" for n, ph in self.spec.phases.items()))
        return md

    # ---- stand -> bus ---------------------------------------------------------------
    def _lam(self) -> float:
        return self.s.lambda_B if self.regime == 2 else self.s.lambda_A

    def scaled(self, m) -> tuple[float, float, float, float]:
        """``(v, w_KES, dp, w_ICE)`` of the bus from the stand's measurements (SI)."""
        s = self.s
        w_k1, w_em, p_a = m["kes1/speed"], m["em/speed"], m["hst/pressure"]
        dp = p_a * s.pressure_ratio
        if self.regime == 2:
            e_gain = 0.5 * s.J_em_shaft * (w_em * w_em) - self.e_em0
            w2 = self.w_kes0_B ** 2 + 2.0 * e_gain / (s.energy_scale_B * s.J_kes_bus)
            return w_k1 * s.sigma_v_B, math.sqrt(max(w2, 0.0)), dp, math.nan
        return 0.0, w_k1 * s.sigma_kes_A, dp, w_em / s.sigma_ice

    def step_start(self, step: Step, t: float, commands: dict[str, float]) -> None:
        """A cyclogram step begins (its targets applied): its bus mode; a new regime, or the same one after
        a step without the bus, restarts the prediction on the next tick; the commands the coupling drove
        go back to the cyclogram's values unless this step drives them too or sets them."""
        ph = self.spec.phases.get(step.name)
        was_mapped = self.phase is not None
        self.phase = ph
        keep = _driven(ph[0], ph[3]) if ph is not None else ()
        for name in [n for n in self._saved if n not in keep]:
            value = self._saved.pop(name)
            if name not in step.targets:
                commands[name] = value
        if ph is None:
            return
        if ph[3] != self.regime or not was_mapped or (ph[3] == 2 and ph[2] is not None):
            self._pending_regime = ph[3]

    def _enter(self, regime: int, m) -> None:
        """A new regime: the prediction restarts from the scaled stand state."""
        self.regime = regime
        if regime == 2:
            self.e_em0 = 0.5 * self.s.J_em_shaft * m["em/speed"] ** 2
            kes = self.phase[2]
            self.w_kes0_B = self.w_kes_min if kes is None else kes
        v, wk, _dp, _wi = self.scaled(m)
        ice_on, w_ice = self.coup[kern.S_ICE_ON], self.coup[kern.S_W_ICE]
        for st in (self.pred, self.coup):
            t_model = st[kern.S_T]
            st[:] = 0.0                        # energy accounts restart with the regime
            st[kern.S_T], st[kern.S_V], st[kern.S_W_KES] = t_model, v, wk
            st[kern.S_ICE_ON], st[kern.S_W_ICE] = ice_on, w_ice

    def tick(self, t: float, m, commands: dict[str, float], out: np.ndarray) -> None:
        """One stand tick: scale the measurement, step both bus models, command the EM, fill ``out``.

        The bus models advance by the stand time since the previous tick, ``t - t_prev`` (the run's time:
        on the wall clock deadlines, skipped ones included), scaled to bus time, in substeps of at most
        :data:`BUS_STEP_MAX_S`; the coupled model starts it from the measured state."""
        if self.phase is None:
            out[:] = np.nan
            out[len(_SIGS_MEAS) - 1] = 0.0
            self._t_prev = None
            return
        if self._pending_regime:
            self._enter(self._pending_regime, m)
            self._pending_regime = 0
        mode, a_dem, _kes, _regime = self.phase
        dt_stand = self.dt
        if self._t_prev is not None and t - self._t_prev > 0.0:
            dt_stand = t - self._t_prev            # the time since the last tick: skipped deadlines too
        self._t_prev = t
        n_sub = max(1, math.ceil(dt_stand / self._lam() / BUS_STEP_MAX_S - 1e-9))
        dt_bus = dt_stand / self._lam() / n_sub    # (one step, as before, on every 1 ms tick)
        v, wk, dp, wi = self.scaled(m)
        self.inp[kern.U_MODE], self.inp[kern.U_A_DEM] = mode, a_dem
        self.inp[kern.U_ICE_REQUEST] = 1.0 if self.coup[kern.S_ICE_ON] > 0.5 or mode == kern.MODE_I else 0.0
        self.coup[kern.S_V], self.coup[kern.S_W_KES] = v, wk
        for _ in range(n_sub):
            kern.bus_tick(self.pred, self.inp, self.params, dt_bus, self.pred_out)
            kern.bus_tick(self.coup, self.inp, self.params, dt_bus, self.coup_out)
            self.t_bus += dt_bus
        driven = _driven(mode, self.regime)
        for name in driven:
            self._saved.setdefault(name, commands.get(name, 0.0))
        if driven:
            commands["em/speed_setpoint"] = max(self.s.sigma_ice * self.coup[kern.S_W_ICE], W_SET_MIN)
        if mode == kern.MODE_I:
            m_k1 = abs(self.coup_out[_O["M_KES"]]) * self.s.torque_scale_A
            p_cmd = m_k1 / self.s.zm44_torque_per_Pa
            commands["valve/relief_setpoint"] = min(max(p_cmd, P_RELIEF_MIN), self.p_relief_max)
        e_kes = 0.5 * self.s.J_kes_bus * wk * wk
        n = len(_SIGS_MEAS)
        out[:n] = (v, wk, e_kes, dp, wi, m["a7v/displacement"], self.t_bus, float(self.regime))
        k = len(_SIGS_MODEL)
        for j, name in enumerate(_FROM_OUT):
            out[n + j] = self.pred_out[_O[name]]
            out[n + k + j] = self.coup_out[_O[name]]
