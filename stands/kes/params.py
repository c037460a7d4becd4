"""Parameters of the KES stand, a flywheel characterisation stand (``config/stands/kes.yaml``).

The stand spins one bus-scale KES rotor (seed 000, Table 1: J = 10.11 kg·m²,
n_max = 8000 rpm) in its vacuum housing.  An electric servo drive charges it
through a gear, a mechanical brake on the rotor shaft discharges it, a vacuum
pump with a bleed valve holds the housing pressure, and the two rotor
bearings (drive end DE, non-drive end NDE) heat up with their losses.

The schema is the contract of the stand file: every key carries its unit in
its name (``_rpm``, ``_Nm``, ``_Pa``, ``_mm_s`` ...), every field has a
physical range, unknown keys are refused and cross-field rules
(:meth:`KesStandConfig._consistent`) are reported at the field they name.
:func:`to_vector` converts a validated config into the flat SI float64
parameter vector of the kernels in ``stands/kes/model_kernels.py``; its indices are
the ``P_*`` constants of this module.

Loss law (N·m, opposing rotation, w >= 0 rad/s, p housing pressure [Pa])::

    M_loss(w, p) = (a + b w + (c_vac + c_gas p / p_ref) w^2) * min(1, w / w_eps)

With p = p_ref (100 Pa) it is the bus model's ``a + b w + c w^2`` of
``models/kes_efficiency.py`` with c = c_vac + c_gas.  Windage is taken
proportional to gas density (molecular/transition regime), which holds up to
a few kPa; above ``losses.validity_max_pressure_Pa`` the numbers are an
extrapolation (the model flags it).

Gear ratio convention as on the A7V stand: ``i_drive = w_motor / w_rotor``.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

RPM = math.pi / 30.0   # rad/s per rpm
MM_S = 1e-3            # m/s per mm/s


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _f(lo, hi, desc, unit, *, gt=True, lt=False):
    return Field(**{"gt" if gt else "ge": lo, "lt" if lt else "le": hi,
                    "description": desc, "json_schema_extra": {"unit": unit}})


class RotorParams(_Strict):
    """The flywheel rotor."""

    inertia_kgm2: float = _f(0.0, 1000.0, "rotor inertia J (seed 000 Table 1)", "kg·m²")
    max_speed_rpm: float = _f(0.0, 50000.0, "permitted speed n_max (Table 1)", "rpm")
    overspeed_trip_rpm: float = _f(0.0, 60000.0, "supervisor overspeed trip", "rpm")


class LossParams(_Strict):
    """M_loss = (a + b w + (c_vac + c_gas p/p_ref) w^2) ramp(w)."""

    constant_Nm: float = _f(0.0, 100.0, "a, bearings and seals, constant part", "N·m", gt=False)
    viscous_Nms: float = _f(0.0, 1.0, "b, bearings and seals, viscous part", "N·m·s", gt=False)
    windage_vacuum_Nms2: float = _f(0.0, 1e-2, "c_vac, windage at zero pressure", "N·m·s²", gt=False)
    windage_gas_Nms2: float = _f(0.0, 1e-2, "c_gas, windage per p_ref of housing pressure", "N·m·s²",
                                 gt=False)
    reference_pressure_Pa: float = _f(0.0, 1e5, "p_ref of the windage law", "Pa")
    validity_max_pressure_Pa: float = _f(0.0, 2e5, "highest pressure the windage law is valid at", "Pa")


class DriveParams(_Strict):
    """Electric servo drive, gear, torque transducer between gear and rotor."""

    gear_ratio: float = _f(0.0, 20.0, "i_drive = w_motor / w_rotor", "-")
    max_torque_Nm: float = _f(0.0, 5000.0, "torque limit on the rotor shaft", "N·m")
    max_power_kW: float = _f(0.0, 2000.0, "shaft power limit |M w|", "kW")
    torque_time_constant_ms: float = _f(0.0, 1000.0, "first-order torque response (0: instant)", "ms",
                                        gt=False)
    gear_efficiency: float = _f(0.5, 1.0, "gear efficiency, either direction of power", "-")


class BrakeParams(_Strict):
    """Mechanical brake on the rotor shaft."""

    max_torque_Nm: float = _f(0.0, 10000.0, "brake torque limit", "N·m")
    rated_power_kW: float = _f(0.0, 1000.0, "power the brake may absorb, M_b w (supervisor)", "kW")
    rated_energy_per_stop_MJ: float = _f(0.0, 1000.0, "energy the brake may absorb in one stop", "MJ")
    torque_time_constant_ms: float = _f(0.0, 10000.0, "first-order torque response (0: instant)", "ms",
                                        gt=False)


class VacuumParams(_Strict):
    """Housing pressure: vacuum pump and bleed valve controlled to a setpoint."""

    pump_down_time_constant_s: float = _f(0.0, 1e4, "first-order time constant pumping down", "s")
    vent_time_constant_s: float = _f(0.0, 1e4, "first-order time constant venting (bleed valve)", "s")
    ultimate_pressure_Pa: float = _f(0.0, 1e4, "lowest pressure the pump reaches", "Pa", gt=False)
    atmospheric_pressure_Pa: float = _f(5e4, 1.2e5, "ambient pressure", "Pa")
    leak_rate_Pa_s: float = _f(0.0, 1e3, "rate of rise of the closed housing at vacuum", "Pa/s", gt=False)
    fault_vent_time_constant_s: float = _f(0.0, 1e4, "vacuum-loss fault: venting time constant", "s")
    initial_pressure_Pa: float = _f(0.0, 1.2e5, "housing pressure at reset", "Pa", gt=False)


class BearingParams(_Strict):
    """One rotor bearing as a lumped thermal mass."""

    heat_capacity_J_K: float = _f(0.0, 1e7, "heat capacity C", "J/K")
    thermal_resistance_K_W: float = _f(0.0, 100.0, "thermal resistance to ambient R_th", "K/W")


class BearingsParams(_Strict):
    de: BearingParams
    nde: BearingParams
    de_loss_share: float = _f(0.0, 1.0, "share of the bearing loss (a + b w) w heating the DE bearing", "-",
                              gt=False)
    ambient_temperature_K: float = _f(200.0, 350.0, "ambient temperature", "K")
    alarm_temperature_K: float = _f(250.0, 500.0, "supervisor alarm", "K")
    trip_temperature_K: float = _f(250.0, 500.0, "supervisor trip", "K")


class VibrationParams(_Strict):
    """rms vibration velocity v = v0 + k_unb (w / w_max)^2."""

    base_mm_s: float = _f(0.0, 50.0, "v0, at rest", "mm/s", gt=False)
    unbalance_mm_s: float = _f(0.0, 50.0, "k_unb, added at max speed", "mm/s", gt=False)
    alarm_mm_s: float = _f(0.0, 100.0, "supervisor alarm", "mm/s")
    trip_mm_s: float = _f(0.0, 100.0, "supervisor trip", "mm/s")


class SensorParams(_Strict):
    """Noise (standard deviation) and resolution of the measurements (used by the emulator)."""

    speed_noise_rpm: float = _f(0.0, 100.0, "speed noise std", "rpm", gt=False)
    speed_resolution_rpm: float = _f(0.0, 100.0, "speed resolution", "rpm", gt=False)
    torque_noise_Nm: float = _f(0.0, 100.0, "shaft and brake torque noise std", "N·m", gt=False)
    torque_resolution_Nm: float = _f(0.0, 100.0, "torque resolution", "N·m", gt=False)
    pressure_noise_Pa: float = _f(0.0, 1e4, "housing pressure noise std", "Pa", gt=False)
    pressure_resolution_Pa: float = _f(0.0, 1e4, "housing pressure resolution", "Pa", gt=False)
    temperature_noise_K: float = _f(0.0, 10.0, "bearing temperature noise std", "K", gt=False)
    temperature_resolution_K: float = _f(0.0, 10.0, "bearing temperature resolution", "K", gt=False)
    vibration_noise_mm_s: float = _f(0.0, 10.0, "vibration noise std", "mm/s", gt=False)
    vibration_resolution_mm_s: float = _f(0.0, 10.0, "vibration resolution", "mm/s", gt=False)


class NumericsParams(_Strict):
    substeps_per_tick: int = _f(1, 1000, "RK4 substeps per control tick", "-", gt=False)
    loss_ramp_speed_rad_s: float = _f(1e-4, 10.0, "w_eps of the loss ramp min(1, w / w_eps)", "rad/s",
                                      gt=False)


class KesStandConfig(_Strict):
    """The whole stand file ``config/stands/kes.yaml``."""

    stand: Literal["kes"]
    description: str = ""
    rotor: RotorParams
    losses: LossParams
    drive: DriveParams
    brake: BrakeParams
    vacuum: VacuumParams
    bearings: BearingsParams
    vibration: VibrationParams
    sensors: SensorParams
    numerics: NumericsParams

    @model_validator(mode="after")
    def _consistent(self):
        # each message starts with the field it is reported at (foundation/config_loader.py)
        r, v, b, vib, lo = self.rotor, self.vacuum, self.bearings, self.vibration, self.losses
        if r.overspeed_trip_rpm <= r.max_speed_rpm:
            raise ValueError(f"rotor.overspeed_trip_rpm must be above rotor.max_speed_rpm ({r.max_speed_rpm:g} rpm)")
        if v.ultimate_pressure_Pa >= v.atmospheric_pressure_Pa:
            raise ValueError("vacuum.ultimate_pressure_Pa must be below vacuum.atmospheric_pressure_Pa")
        if v.initial_pressure_Pa > v.atmospheric_pressure_Pa:
            raise ValueError("vacuum.initial_pressure_Pa must not exceed vacuum.atmospheric_pressure_Pa")
        if lo.validity_max_pressure_Pa < lo.reference_pressure_Pa:
            raise ValueError("losses.validity_max_pressure_Pa must be at least losses.reference_pressure_Pa")
        if b.alarm_temperature_K <= b.ambient_temperature_K:
            raise ValueError("bearings.alarm_temperature_K must be above bearings.ambient_temperature_K")
        if b.trip_temperature_K <= b.alarm_temperature_K:
            raise ValueError("bearings.trip_temperature_K must be above bearings.alarm_temperature_K "
                             f"({b.alarm_temperature_K:g} K)")
        if vib.trip_mm_s <= vib.alarm_mm_s:
            raise ValueError(f"vibration.trip_mm_s must be above vibration.alarm_mm_s ({vib.alarm_mm_s:g} mm/s)")
        return self


# ---- the SI parameter vector of the kernels ---------------------------------
_NAMES = (
    # rotor
    "J", "w_max", "w_trip",
    # losses
    "a", "b", "c_vac", "c_gas", "p_ref", "p_valid", "w_eps",
    # drive
    "i_drive", "Md_max", "Pd_max", "tau_d", "eta_gear",
    # brake
    "Mb_max", "Pb_rated", "Eb_stop", "tau_b",
    # vacuum
    "tau_pump", "tau_vent", "p_ult", "p_atm", "leak", "tau_fault", "p_init",
    # bearings
    "C_de", "R_de", "C_nde", "R_nde", "share_de", "T_amb", "T_alarm", "T_trip",
    # vibration
    "v0", "k_unb", "v_alarm", "v_trip",
)
for _i, _n in enumerate(_NAMES):
    globals()["P_" + _n.upper()] = _i
N_PARAMS = len(_NAMES)
PARAM_NAMES: tuple[str, ...] = _NAMES


def to_vector(cfg: KesStandConfig) -> np.ndarray:
    """Convert a validated KES stand config into the kernels' SI parameter vector.

    Args:
        cfg: The validated config.

    Returns:
        float64 array of length :data:`N_PARAMS`, indexed by the ``P_*`` constants.
    """
    r, lo, d, br, va, be, vi = (cfg.rotor, cfg.losses, cfg.drive, cfg.brake, cfg.vacuum,
                                cfg.bearings, cfg.vibration)
    v = {
        "J": r.inertia_kgm2, "w_max": r.max_speed_rpm * RPM, "w_trip": r.overspeed_trip_rpm * RPM,
        "a": lo.constant_Nm, "b": lo.viscous_Nms, "c_vac": lo.windage_vacuum_Nms2,
        "c_gas": lo.windage_gas_Nms2, "p_ref": lo.reference_pressure_Pa,
        "p_valid": lo.validity_max_pressure_Pa, "w_eps": cfg.numerics.loss_ramp_speed_rad_s,
        "i_drive": d.gear_ratio, "Md_max": d.max_torque_Nm, "Pd_max": d.max_power_kW * 1e3,
        "tau_d": d.torque_time_constant_ms * 1e-3, "eta_gear": d.gear_efficiency,
        "Mb_max": br.max_torque_Nm, "Pb_rated": br.rated_power_kW * 1e3,
        "Eb_stop": br.rated_energy_per_stop_MJ * 1e6, "tau_b": br.torque_time_constant_ms * 1e-3,
        "tau_pump": va.pump_down_time_constant_s, "tau_vent": va.vent_time_constant_s,
        "p_ult": va.ultimate_pressure_Pa, "p_atm": va.atmospheric_pressure_Pa, "leak": va.leak_rate_Pa_s,
        "tau_fault": va.fault_vent_time_constant_s, "p_init": va.initial_pressure_Pa,
        "C_de": be.de.heat_capacity_J_K, "R_de": be.de.thermal_resistance_K_W,
        "C_nde": be.nde.heat_capacity_J_K, "R_nde": be.nde.thermal_resistance_K_W,
        "share_de": be.de_loss_share, "T_amb": be.ambient_temperature_K,
        "T_alarm": be.alarm_temperature_K, "T_trip": be.trip_temperature_K,
        "v0": vi.base_mm_s * MM_S, "k_unb": vi.unbalance_mm_s * MM_S,
        "v_alarm": vi.alarm_mm_s * MM_S, "v_trip": vi.trip_mm_s * MM_S,
    }
    out = np.empty(N_PARAMS)
    for i, n in enumerate(_NAMES):
        out[i] = v[n]
    return out


def sensor_noise(cfg: KesStandConfig) -> dict[str, tuple[float, float]]:
    """Noise std and resolution of each measurement, SI, for the emulator.

    Args:
        cfg: The validated config.

    Returns:
        ``{signal name: (noise std, resolution)}`` in the signal's SI unit.
    """
    s = cfg.sensors
    speed = (s.speed_noise_rpm * RPM, s.speed_resolution_rpm * RPM)
    torque = (s.torque_noise_Nm, s.torque_resolution_Nm)
    temp = (s.temperature_noise_K, s.temperature_resolution_K)
    return {
        "kes/speed": speed,
        "drive/speed": (speed[0] * cfg.drive.gear_ratio, speed[1] * cfg.drive.gear_ratio),
        "kes/shaft_torque": torque, "brake/torque": torque,
        "kes/housing_pressure": (s.pressure_noise_Pa, s.pressure_resolution_Pa),
        "kes/bearing_temp_de": temp, "kes/bearing_temp_nde": temp,
        "kes/vibration": (s.vibration_noise_mm_s * MM_S, s.vibration_resolution_mm_s * MM_S),
    }


def supervisor_limits(cfg: KesStandConfig) -> dict[str, float]:
    """The stand's alarm and trip levels in SI, named after the signal they watch.

    Returns:
        ``{"kes/speed.max": ..., "kes/speed.trip": ..., "brake/power.max": ...,
        "brake/energy_per_stop.max": ..., "kes/bearing_temp.alarm": ...,
        "kes/bearing_temp.trip": ..., "kes/vibration.alarm": ..., "kes/vibration.trip": ...}``
    """
    return {
        "kes/speed.max": cfg.rotor.max_speed_rpm * RPM,
        "kes/speed.trip": cfg.rotor.overspeed_trip_rpm * RPM,
        "brake/power.max": cfg.brake.rated_power_kW * 1e3,
        "brake/energy_per_stop.max": cfg.brake.rated_energy_per_stop_MJ * 1e6,
        "kes/bearing_temp.alarm": cfg.bearings.alarm_temperature_K,
        "kes/bearing_temp.trip": cfg.bearings.trip_temperature_K,
        "kes/vibration.alarm": cfg.vibration.alarm_mm_s * MM_S,
        "kes/vibration.trip": cfg.vibration.trip_mm_s * MM_S,
    }


def load_kes_stand_config(path: str | Path) -> KesStandConfig:
    """Read and validate a KES stand file.

    Args:
        path: The YAML file, e.g. ``config/stands/kes.yaml``.

    Returns:
        The validated config.

    Raises:
        foundation.errors.ConfigError: Unreadable file, YAML error, unknown key, wrong
            type, value out of range or an inconsistent pair of values; the
            message names the file, the line and the dotted field.
    """
    from foundation.config_loader import load_model

    return load_model(path, KesStandConfig)
