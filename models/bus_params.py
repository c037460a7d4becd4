"""Parameters of the city bus hybrid driveline (seed 000, Table 1, Section 3).

The schema is the contract of ``config/vehicles/city_bus.yaml``: every key
carries its unit in its name, every field has a physical range, unknown keys
are refused.  :func:`to_vector` converts a validated config into the flat SI
parameter vector of the kernels (``models/bus_control_law.py``,
``models/bus_driveline.py``); the index names are the ``P_*`` constants.

Conventions (SI inside):
    * gear ratio ``i = omega_input / omega_output`` with the first-named shaft
      the input: ``i_0 = w_prop / w_wheel``, ``i_I = w_ICE / w_PD``,
      ``i_II = w_D / w_prop``, ``i_III = w_KES / w_PF``,
      ``i_cardan = w_ICE / w_prop`` (Table 1 labels; see the YAML header);
    * displacement per radian and unit ``D = V / (2 pi)`` [m^3/rad]:
      ideal flow ``Q = D k omega``, ideal torque ``M = D k dp``;
    * rpm -> rad/s (``pi / 30``), bar -> Pa (1e5), km/h -> m/s (1 / 3.6),
      kW -> W (1e3).
    * ``lossless`` switches set the loss coefficients of the vector to 0, so
      the kernels see an exactly lossless unit / KES.
"""
from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

RPM = math.pi / 30.0
BAR = 1e5
KMH = 1.0 / 3.6


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)


def _f(lo, hi, desc, unit, *, gt=True, lt=False, default=None):
    kw = {"gt" if gt else "ge": lo, "lt" if lt else "le": hi,
          "description": desc, "json_schema_extra": {"unit": unit}}
    if default is not None:
        kw["default"] = default
    return Field(**kw)


class BodyParams(_Strict):
    """Longitudinal dynamics (Table 1)."""

    mass_kg: float = _f(1000, 60000, "bus mass m_A", "kg")
    rotating_mass_factor: float = _f(1.0, 2.0, "delta, rotating masses [-]", "-", gt=False)
    drag_coefficient: float = _f(0.1, 2.0, "c_x [-]", "-")
    frontal_area_m2: float = _f(1.0, 20.0, "A_A", "m^2")
    air_density_kg_m3: float = _f(0.5, 1.5, "rho_air", "kg/m^3")
    rolling_resistance: float = _f(0.0, 0.1, "f [-]", "-", gt=False)
    road_grade: float = _f(-0.3, 0.3, "i = tan(slope) [-], + uphill", "-", gt=False)
    gravity_m_s2: float = _f(9.0, 10.0, "g", "m/s^2")
    tyre_dynamic_radius_m: float = _f(0.2, 1.0, "R_T", "m")


class GearParams(_Strict):
    """Ratios i = omega_in / omega_out (first-named shaft = input) and efficiencies."""

    i_0: float = _f(1.0, 20.0, "final drive w_prop / w_wheel", "-")
    eta_0: float = _f(0.5, 1.0, "final drive efficiency", "-")
    i_I: float = _f(0.1, 10.0, "w_ICE / w_PD", "-")
    eta_I: float = _f(0.5, 1.0, "ICE-PD gear efficiency", "-")
    i_II: float = _f(0.1, 10.0, "w_D / w_prop (Table 1: axle - D)", "-")
    eta_II: float = _f(0.5, 1.0, "D-axle gear efficiency", "-")
    i_III: float = _f(0.1, 20.0, "w_KES / w_PF (Table 1: KES - PF)", "-")
    eta_III: float = _f(0.5, 1.0, "KES-PF gear efficiency", "-")
    i_cardan: float = _f(0.1, 10.0, "w_ICE / w_prop through the cardan shaft", "-")
    eta_cardan: float = _f(0.5, 1.0, "cardan shaft efficiency", "-")


class UnitParams(_Strict):
    """One hydraulic unit: ``count`` identical machines of ``displacement_cm3`` each."""

    displacement_cm3: float = _f(1.0, 2000.0, "maximum displacement of one machine", "cm^3/rev")
    count: int = Field(ge=1, le=8, description="machines in the unit z [-]")
    k_min: float = _f(0.0, 0.9, "lowest admissible |k| when active [-]", "-", gt=False)
    max_speed_rpm: float = _f(100, 10000, "shaft speed limit (documented, not enforced)", "rpm")


class UnitsParams(_Strict):
    pd: UnitParams
    d: UnitParams
    pf: UnitParams


class HSTParams(_Strict):
    working_pressure_bar: float = _f(10.0, 450.0, "constant working pressure Delta p", "bar")
    max_pressure_bar: float = _f(10.0, 500.0, "Delta p_max (relief)", "bar")


class HydraulicLossParams(_Strict):
    """Wilson / McCandlish-Dorey coefficients shared by all machines (they scale with D)."""

    lossless: bool = False
    oil_dynamic_viscosity_Pa_s: float = _f(1e-3, 1.0, "mu", "Pa s")
    leakage_coefficient: float = _f(0.0, 1e-6, "C_s [-], Q_s = C_s D dp / mu", "-", gt=False)
    viscous_friction_coefficient: float = _f(0.0, 1e7, "C_v [-], T = C_v mu D w", "-", gt=False)
    pressure_friction_coefficient: float = _f(0.0, 0.5, "C_f [-], T = C_f D dp", "-", gt=False)
    constant_friction_bar: float = _f(0.0, 50.0, "C_0, T = C_0 D", "bar", gt=False)


class KESParams(_Strict):
    inertia_kgm2: float = _f(0.01, 1000.0, "J_KES", "kg m^2")
    max_speed_rpm: float = _f(100, 100000, "n_KES,max", "rpm")
    min_speed_rpm: float = _f(0, 100000, "n_KES,min, lowest speed for discharging", "rpm", gt=False)
    lossless: bool = False
    loss_torque_constant_Nm: float = _f(0.0, 100.0, "a of M_loss = a + b w + c w^2", "N m", gt=False)
    loss_torque_viscous_Nms: float = _f(0.0, 1.0, "b", "N m s", gt=False)
    loss_torque_windage_Nms2: float = _f(0.0, 1e-2, "c", "N m s^2", gt=False)
    #: a measured loss map (``rig characterise kes --out``): its three loss coefficients (and
    #: ``inertia_kgm2`` if it has one) replace the ones above; the path is relative to the
    #: vehicle file.  After :func:`load_bus_config` it holds the resolved absolute path.
    losses_file: str | None = Field(default=None, min_length=1, description=(
        "KES loss parameter file (rig characterise kes --out), relative to the vehicle file"))


# the fields a losses file may set, with the ranges of KESParams
_LOSS_KEYS = ("loss_torque_constant_Nm", "loss_torque_viscous_Nms", "loss_torque_windage_Nms2")


class KESLossValues(_Strict):
    """The ``kes:`` mapping of a KES loss parameter file (same keys and ranges as :class:`KESParams`)."""

    loss_torque_constant_Nm: float = KESParams.model_fields["loss_torque_constant_Nm"]
    loss_torque_viscous_Nms: float = KESParams.model_fields["loss_torque_viscous_Nms"]
    loss_torque_windage_Nms2: float = KESParams.model_fields["loss_torque_windage_Nms2"]
    inertia_kgm2: float | None = Field(default=None, gt=0.01, le=1000.0, description="J_KES (fitted)",
                                       json_schema_extra={"unit": "kg m^2"})


class KESLossesFile(_Strict):
    """A KES loss parameter file, as written by ``stands.kes.characterise.write_kes_parameters``.

    ``kes:`` is checked like the vehicle file; ``fit:`` is the free-form provenance of the
    fit (sources and their sha256, residuals, standard errors, the pressure law).
    """

    description: str = ""
    kes: KESLossValues
    fit: dict = Field(default_factory=dict, description="provenance of the fit (free form)")


class ICEParams(_Strict):
    max_power_kW: float = _f(10, 1000, "P_max", "kW")
    max_torque_Nm: float = _f(10, 10000, "M_ICE,max", "N m")
    speed_at_max_torque_rpm: float = _f(300, 5000, "n at M_max", "rpm")
    best_consumption_speed_rpm: float = _f(300, 5000, "n of the best-consumption point", "rpm")
    best_consumption_torque_Nm: float = _f(1, 10000, "M of the best-consumption point", "N m")
    idle_speed_rpm: float = _f(100, 2000, "idle speed", "rpm")
    idle_torque_Nm: float = _f(0, 10000, "full-load torque at idle", "N m", gt=False)
    rated_speed_rpm: float = _f(300, 6000, "speed of P_max", "rpm")
    cutoff_speed_rpm: float = _f(300, 7000, "governor cut-off (full-load torque 0)", "rpm")
    speed_rate_rpm_s: float = _f(1, 1e5, "governor ramp between set speeds", "rpm/s")
    inertia_kgm2: float = _f(0.01, 100, "crank + flywheel (start by KES)", "kg m^2")
    cranking_drag_Nm: float = _f(0, 5000, "drag torque while motored", "N m", gt=False)
    start_torque_Nm: float = _f(1, 5000, "torque PD applies to the crank in a start", "N m")
    firing_speed_rpm: float = _f(50, 2000, "the ICE fires at this speed", "rpm")


class ControlParams(_Strict):
    recuperation_min_speed_kmh: float = _f(0, 50, "no recuperation below", "km/h", gt=False)
    standstill_speed_kmh: float = _f(0, 10, "at rest below (mode selector)", "km/h", gt=False)
    cruise_band_m_s2: float = _f(0, 1, "|a_demand| below it counts as cruising", "m/s^2", gt=False)
    driver_speed_gain_per_s: float = _f(0, 100, "speed-trace driver P gain", "1/s", gt=False)


class BusConfig(_Strict):
    """The whole file ``config/vehicles/city_bus.yaml``."""

    vehicle: str = Field(min_length=1)
    description: str = ""
    body: BodyParams
    gears: GearParams
    units: UnitsParams
    hst: HSTParams
    hydraulic_losses: HydraulicLossParams
    kes: KESParams
    ice: ICEParams
    control: ControlParams

    @model_validator(mode="after")
    def _consistent(self):
        # each message starts with the field it is reported at (foundation/config_loader.py)
        if self.hst.working_pressure_bar > self.hst.max_pressure_bar:
            raise ValueError("hst.working_pressure_bar must not exceed hst.max_pressure_bar "
                             f"({self.hst.max_pressure_bar:g} bar)")
        if self.kes.min_speed_rpm >= self.kes.max_speed_rpm:
            raise ValueError("kes.min_speed_rpm must be below kes.max_speed_rpm "
                             f"({self.kes.max_speed_rpm:g} rpm)")
        ice = self.ice
        order = (("idle_speed_rpm", ice.idle_speed_rpm), ("speed_at_max_torque_rpm", ice.speed_at_max_torque_rpm),
                 ("rated_speed_rpm", ice.rated_speed_rpm), ("cutoff_speed_rpm", ice.cutoff_speed_rpm))
        for (lo_name, lo), (hi_name, hi) in zip(order, order[1:]):
            if not lo < hi:
                raise ValueError(f"ice.{hi_name} must be above ice.{lo_name} ({lo:g} rpm): need idle < "
                                 "speed_at_max_torque < rated < cutoff speed")
        if ice.best_consumption_torque_Nm > ice.max_torque_Nm:
            raise ValueError("ice.best_consumption_torque_Nm exceeds ice.max_torque_Nm "
                             f"({ice.max_torque_Nm:g} N·m)")
        if ice.max_power_kW * 1e3 > ice.max_torque_Nm * ice.rated_speed_rpm * RPM * 1.0001:
            raise ValueError("ice.max_power_kW needs more than max_torque_Nm at rated_speed_rpm "
                             f"({ice.max_torque_Nm * ice.rated_speed_rpm * RPM / 1e3:.4g} kW)")
        return self


# ---- the SI parameter vector of the kernels ---------------------------------
_NAMES = (
    # body
    "m", "delta", "cx", "A", "rho", "f", "grade", "g", "R_T",
    # gears
    "i0", "eta0", "iI", "etaI", "iII", "etaII", "iIII", "etaIII", "iC", "etaC",
    # units: count, displacement per radian and machine [m^3/rad], k_min
    "z_PD", "D_PD", "kmin_PD", "z_D", "D_D", "kmin_D", "z_PF", "D_PF", "kmin_PF",
    # HST and losses
    "dp", "dp_max", "mu", "Cs", "Cv", "Cf", "C0",
    # KES
    "J_KES", "w_KES_max", "w_KES_min", "kes_a", "kes_b", "kes_c",
    # ICE
    "w_opt", "M_opt", "w_idle", "M_idle", "w_Mmax", "M_max", "w_rated", "P_max", "w_cut",
    "ice_rate", "J_ICE", "M_drag_ICE", "M_start", "w_fire",
    # control
    "v_regen_min", "v_stop", "a_cruise", "kp_driver",
)
for _i, _n in enumerate(_NAMES):
    globals()["P_" + _n.upper()] = _i
N_PARAMS = len(_NAMES)
PARAM_NAMES: tuple[str, ...] = _NAMES


def to_vector(cfg: BusConfig) -> np.ndarray:
    """Convert a validated bus config into the kernels' SI parameter vector."""
    b, g, u, h, hl, k, e, c = (cfg.body, cfg.gears, cfg.units, cfg.hst, cfg.hydraulic_losses,
                               cfg.kes, cfg.ice, cfg.control)
    v = {
        "m": b.mass_kg, "delta": b.rotating_mass_factor, "cx": b.drag_coefficient,
        "A": b.frontal_area_m2, "rho": b.air_density_kg_m3, "f": b.rolling_resistance,
        "grade": b.road_grade, "g": b.gravity_m_s2, "R_T": b.tyre_dynamic_radius_m,
        "i0": g.i_0, "eta0": g.eta_0, "iI": g.i_I, "etaI": g.eta_I, "iII": g.i_II,
        "etaII": g.eta_II, "iIII": g.i_III, "etaIII": g.eta_III, "iC": g.i_cardan, "etaC": g.eta_cardan,
        "dp": h.working_pressure_bar * BAR, "dp_max": h.max_pressure_bar * BAR,
        "mu": hl.oil_dynamic_viscosity_Pa_s,
        "J_KES": k.inertia_kgm2, "w_KES_max": k.max_speed_rpm * RPM, "w_KES_min": k.min_speed_rpm * RPM,
        "w_opt": e.best_consumption_speed_rpm * RPM, "M_opt": e.best_consumption_torque_Nm,
        "w_idle": e.idle_speed_rpm * RPM, "M_idle": e.idle_torque_Nm,
        "w_Mmax": e.speed_at_max_torque_rpm * RPM, "M_max": e.max_torque_Nm,
        "w_rated": e.rated_speed_rpm * RPM, "P_max": e.max_power_kW * 1e3,
        "w_cut": e.cutoff_speed_rpm * RPM, "ice_rate": e.speed_rate_rpm_s * RPM,
        "J_ICE": e.inertia_kgm2, "M_drag_ICE": e.cranking_drag_Nm, "M_start": e.start_torque_Nm,
        "w_fire": e.firing_speed_rpm * RPM,
        "v_regen_min": c.recuperation_min_speed_kmh * KMH, "v_stop": c.standstill_speed_kmh * KMH,
        "a_cruise": c.cruise_band_m_s2, "kp_driver": c.driver_speed_gain_per_s,
    }
    for tag, unit in (("PD", u.pd), ("D", u.d), ("PF", u.pf)):
        v["z_" + tag] = float(unit.count)
        v["D_" + tag] = unit.displacement_cm3 * 1e-6 / (2.0 * math.pi)
        v["kmin_" + tag] = unit.k_min
    lossy = 0.0 if hl.lossless else 1.0
    v["Cs"] = lossy * hl.leakage_coefficient
    v["Cv"] = lossy * hl.viscous_friction_coefficient
    v["Cf"] = lossy * hl.pressure_friction_coefficient
    v["C0"] = lossy * hl.constant_friction_bar * BAR
    kl = 0.0 if k.lossless else 1.0
    v["kes_a"] = kl * k.loss_torque_constant_Nm
    v["kes_b"] = kl * k.loss_torque_viscous_Nms
    v["kes_c"] = kl * k.loss_torque_windage_Nms2
    out = np.empty(N_PARAMS)
    for i, n in enumerate(_NAMES):
        out[i] = v[n]
    return out


def load_bus_config(path) -> BusConfig:
    """Read and validate a bus YAML file (errors name file, line and field; see rig/config_loader).

    With ``kes.losses_file`` the loss coefficients (and the inertia, if the file has one) come
    from that file (:class:`KESLossesFile`, checked with the same ranges; its errors name the
    losses file, line and field), and ``kes.losses_file`` holds the resolved absolute path.
    """
    from pathlib import Path

    import pydantic

    from foundation.config_loader import error_from_validation, load_model, load_yaml
    from foundation.errors import ConfigError

    data, lines = load_yaml(path)
    try:
        cfg = BusConfig.model_validate(data)
    except pydantic.ValidationError as exc:
        raise error_from_validation(exc, data, lines, path, BusConfig) from None
    if cfg.kes.losses_file is None:
        return cfg
    where = ("kes", "losses_file")
    line = lines.line(where)
    lpath = Path(cfg.kes.losses_file).expanduser()
    if not lpath.is_absolute():
        lpath = Path(path).resolve().parent / lpath
    if not lpath.is_file():
        raise ConfigError(str(path), line, "kes.losses_file", f"KES losses file not found: {lpath}")
    try:
        losses = load_model(lpath, KESLossesFile)
    except ConfigError as exc:
        ref = f"(the KES losses file of {path}:{line}: kes.losses_file)"
        raise ConfigError(exc.path, exc.line, exc.field, exc.message,
                          "\n".join(filter(None, [exc.hint, ref]))) from None
    update = {k: getattr(losses.kes, k) for k in _LOSS_KEYS}
    if losses.kes.inertia_kgm2 is not None:
        update["inertia_kgm2"] = losses.kes.inertia_kgm2
    update["losses_file"] = str(lpath.resolve())
    return cfg.model_copy(update={"kes": cfg.kes.model_copy(update=update)})
