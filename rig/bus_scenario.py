"""Bus scenarios: cyclograms for the city bus driveline model (seed 000, Section 3).

A bus scenario is a YAML file in ``config/cyclograms/`` with a top-level
``vehicle:`` key (that key is what tells it from a stand cyclogram, see
:func:`is_bus_scenario`).  It runs on the model alone, on the stepped clock
(``rig simulate``, :mod:`rig.bus_simulate`).  Two forms::

    scenario: bus_fig4_single_cycle
    vehicle: city_bus                 # config/vehicles/city_bus.yaml
    dt: 10 ms
    initial: {speed: 0 km/h, kes_speed: 4000 rpm, ice: on}
    steps:
      - {name: charge, mode: I, duration: 20 s}
      - name: launch
        mode: II
        a_demand: 1.0 m/s^2
        until: vehicle/speed >= 40 km/h
        timeout: 30 s

    scenario: bus_udds
    vehicle: city_bus
    dt: 10 ms
    initial: {kes_speed: 6000 rpm, ice: on}
    drive_cycle: drive_cycles/udds.csv     # .csv trace or trapezoid .yaml
    mode: auto

``vehicle`` is a name (``city_bus`` -> ``<config>/vehicles/city_bus.yaml``) or
a path relative to ``<config>`` (the scenario file's ``..`` directory, then
the repository's ``config/``); ``drive_cycle`` is a path relative to
``<config>`` the same way.  Absolute paths are taken as they are.

A step has a ``mode`` (``idle``, ``I`` .. ``V``, ``conventional``,
``ice_start`` or ``auto``: the supervisory selector), the driver's demanded
acceleration ``a_demand`` (signed, default 0: hold the speed), ``ice`` (on/off
request, default: leave as is), and ends after ``duration``, or when its
``until`` condition holds (then a ``timeout`` after which the step fails, or
with ``on_timeout: next`` goes on; or a ``duration`` after which it ends
anyway; not both), as in :mod:`rig.cyclogram`.  ``min_duration`` delays the
first check of the condition.  Conditions use the grammar of
:mod:`rig.conditions` over the bus log's signals (:data:`SIGNAL_NAMES`), e.g.
``vehicle/speed >= 40 km/h``, ``kes/speed >= 7000 rpm``,
``vehicle/speed < 0.01 km/h for 1 s``.

In the drive-cycle form the demand follows the trace with the speed-trace
driver of ``models/bus_driveline.driver_demand`` and ``mode`` applies to the
whole cycle (default ``auto``).

Quantities are written with units (``40 km/h``, ``1.0 m/s^2``, ``7000 rpm``,
``10 ms``; :mod:`foundation.units`); plain numbers are SI.  Every error is a
:class:`~foundation.errors.ConfigError` ``file:line: field: message`` (exit code 2).
"""
from __future__ import annotations

import re
from dataclasses import dataclass
from os import PathLike
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, model_validator

from drivers.signals import SignalSpec
from rig.conditions import Condition, parse_condition
from foundation.config_loader import format_path, load_model, load_yaml
from foundation.errors import ConfigError, CyclogramError
from foundation.units import from_si, parse_quantity

__all__ = [
    "BusScenario", "BusStep", "BusInitial", "load_bus_scenario", "is_bus_scenario",
    "LOG_LAYOUT", "SIGNAL_NAMES", "bus_signals", "MODE_VALUES",
]

REPO_CONFIG = Path(__file__).resolve().parent.parent / "config"

#: mode name in a scenario -> MODE_* of models/bus_control_law (auto = -1, the selector)
MODE_VALUES = {"idle": 0, "I": 1, "II": 2, "III": 3, "IV": 4, "V": 5, "conventional": 6,
               "ice_start": 7, "auto": -1}
ModeName = Literal["idle", "I", "II", "III", "IV", "V", "conventional", "ice_start", "auto"]

# --------------------------------------------------------------------------- the log row
# (topic, signal, SI unit, source) -- source is "out:<OUTPUT_NAME>", "state:<STATE_NAME>",
# "kinetic" (1/2 delta m v^2) or "input:<INPUT_NAME>".  Shared by the runner (rig/bus_simulate.py)
# and the conditions (any logged signal may be tested).
LOG_LAYOUT: tuple[tuple[str, str, str, str], ...] = (
    ("/measurements", "vehicle/speed", "m/s", "out:v"),
    ("/measurements", "vehicle/acceleration", "m/s^2", "out:a"),
    ("/measurements", "vehicle/distance", "m", "state:x"),
    ("/measurements", "hst/k_alpha", "-", "out:k_alpha"),
    ("/measurements", "hst/k_beta", "-", "out:k_beta"),
    ("/measurements", "hst/k_gamma", "-", "out:k_gamma"),
    ("/measurements", "hst/dp", "Pa", "out:dp"),
    ("/measurements", "kes/speed", "rad/s", "out:w_KES"),
    ("/measurements", "kes/energy", "J", "out:E_KES"),
    ("/measurements", "ice/speed", "rad/s", "out:w_ICE"),
    ("/measurements", "ice/torque", "N·m", "out:M_ICE"),
    ("/measurements", "ice/power", "W", "out:P_ICE"),
    ("/measurements", "ice/on", "-", "out:ice_on"),
    ("/measurements", "clutch/c1", "-", "out:C1"),
    ("/measurements", "clutch/c2", "-", "out:C2"),
    ("/measurements", "clutch/c3", "-", "out:C3"),
    ("/measurements", "bus/mode", "-", "out:mode"),
    ("/measurements", "brake/power", "W", "out:P_brake"),
    ("/measurements", "bus/flags", "-", "out:flags"),
    ("/commands", "vehicle/acceleration_demand", "m/s^2", "out:a_demand"),
    ("/commands", "bus/mode_request", "-", "input:mode"),
    ("/commands", "ice/request", "-", "input:ice_request"),
    ("/model/flows", "hst/q_pd", "m^3/s", "out:Q_PD"),
    ("/model/flows", "hst/q_d", "m^3/s", "out:Q_D"),
    ("/model/flows", "hst/q_pf", "m^3/s", "out:Q_PF"),
    ("/model/flows", "hst/q_residual", "m^3/s", "out:Q_residual"),
    ("/model/flows", "pd/torque", "N·m", "out:T_PD"),
    ("/model/flows", "d/torque", "N·m", "out:T_D"),
    ("/model/flows", "pf/torque", "N·m", "out:T_PF"),
    ("/model/flows", "pd/speed", "rad/s", "out:w_PD"),
    ("/model/flows", "d/speed", "rad/s", "out:w_D"),
    ("/model/flows", "pf/speed", "rad/s", "out:w_PF"),
    ("/model/flows", "kes/torque", "N·m", "out:M_KES"),
    ("/model/flows", "kes/loss_torque", "N·m", "out:M_KES_loss"),
    ("/model/flows", "vehicle/force_demand", "N", "out:F_demand"),
    ("/model/flows", "vehicle/force_driveline", "N", "out:F_driveline"),
    ("/model/flows", "vehicle/force_brake", "N", "out:F_brake"),
    ("/model/flows", "vehicle/force_road", "N", "out:F_road"),
    ("/model/power", "power/hydraulic_loss", "W", "out:P_hyd_loss"),
    ("/model/power", "power/gear_loss", "W", "out:P_gear_loss"),
    ("/model/power", "power/clutch_loss", "W", "out:P_clutch_loss"),
    ("/model/power", "power/kes_loss", "W", "out:P_KES_loss"),
    ("/model/power", "power/road", "W", "out:P_road"),
    ("/model/power", "power/wheel", "W", "out:P_wheel"),
    ("/model/power", "power/kes", "W", "out:P_KES"),
    # cumulative energies, named for rig/review.py's balance: input - stored change - dissipated
    ("/model/energy", "energy/input/ice", "J", "state:E_ICE"),
    ("/model/energy", "energy/stored/kinetic", "J", "kinetic"),
    ("/model/energy", "energy/stored/kes", "J", "out:E_KES"),
    ("/model/energy", "energy/dissipated/kes_loss", "J", "state:E_KES_loss"),
    ("/model/energy", "energy/dissipated/brake", "J", "state:E_brake"),
    ("/model/energy", "energy/dissipated/road", "J", "state:E_road"),
    ("/model/energy", "energy/dissipated/hydraulic", "J", "state:E_hyd"),
    ("/model/energy", "energy/dissipated/gears", "J", "state:E_gear"),
    ("/model/energy", "energy/dissipated/clutch", "J", "state:E_clutch"),
    ("/model/energy", "energy/dissipated/kes_limit", "J", "state:E_limit"),
    ("/model/energy", "kes/energy_in", "J", "state:E_KES_in"),
    ("/model/energy", "kes/energy_out", "J", "state:E_KES_out"),
    ("/model/energy", "wheel/energy_drive", "J", "state:E_wheel_drive"),
    ("/model/energy", "wheel/energy_recup", "J", "state:E_wheel_recup"),
)
SIGNAL_NAMES: tuple[str, ...] = tuple(name for _t, name, _u, _s in LOG_LAYOUT)
#: shown with every condition parse error
CONDITION_EXAMPLES = (
    "vehicle/speed >= 40 km/h",
    "kes/speed >= 7000 rpm",
    "vehicle/speed < 0.01 km/h for 1 s",
    "kes/speed < 2500 rpm or vehicle/distance > 500 m",
)


def bus_signals() -> dict[str, SignalSpec]:
    """The bus log's signals as a signal index (for :func:`rig.conditions.parse_condition`)."""
    return {name: SignalSpec(name, unit, "measured" if topic == "/measurements" else "model")
            for topic, name, unit, _src in LOG_LAYOUT}


# --------------------------------------------------------------------------- schema
def _quantity(unit: str, what: str, limit: float, shown: str):
    """A quantity in SI ``unit``; its magnitude at most ``limit`` (SI), shown in ``shown`` in errors."""
    def parse(value: Any) -> float:
        if value is None:
            raise ValueError(f"{what} is empty")
        si = parse_quantity(value, unit)
        if abs(si) > limit:
            raise ValueError(f"{value!r} is out of range for {what}: at most "
                             f"{from_si(limit, shown, unit):g} {shown} in magnitude")
        return si
    return BeforeValidator(parse)


#: the longest step or timeout (as for stand cyclograms: one week)
MAX_DURATION_S = 7 * 24 * 3600.0
Seconds = Annotated[float, _quantity("s", "a duration", MAX_DURATION_S, "s")]
Speed = Annotated[float, _quantity("m/s", "a speed", 200 / 3.6, "km/h")]
AngularSpeed = Annotated[float, _quantity("rad/s", "an angular speed", 100_000 * 3.141592653589793 / 30, "rpm")]
Acceleration = Annotated[float, _quantity("m/s^2", "an acceleration", 10.0, "m/s^2")]


def _on_off(value: Any) -> bool:
    if isinstance(value, bool):
        return value
    if isinstance(value, str) and value.strip().lower() in ("on", "off", "running", "stopped"):
        return value.strip().lower() in ("on", "running")
    if value in (0, 1):
        return bool(value)
    raise ValueError(f"expected on or off (or true/false), got {value!r}")


OnOff = Annotated[bool, BeforeValidator(_on_off)]


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class _Initial(_Strict):
    speed: Speed = Field(0.0, ge=0.0, description="bus speed at the start", json_schema_extra={"unit": "km/h"})
    kes_speed: AngularSpeed = Field(0.0, ge=0.0, description="KES rotor speed at the start",
                                    json_schema_extra={"unit": "rpm"})
    ice: OnOff = Field(True, description="ICE running at the start (on/off)")
    ice_speed: AngularSpeed | None = Field(None, gt=0.0, description="ICE speed at the start "
                                           "(default: its best-consumption speed)",
                                           json_schema_extra={"unit": "rpm"})


class _Step(_Strict):
    name: str | None = Field(None, min_length=1)
    description: str = ""
    mode: ModeName = Field(description="I, II, III, IV, V, conventional, ice_start, idle or auto")
    a_demand: Acceleration = Field(0.0, description="demanded acceleration (signed)",
                                   json_schema_extra={"unit": "m/s^2"})
    ice: OnOff | None = Field(None, description="ICE request (on/off); default: as before")
    duration: Seconds | None = Field(None, gt=0.0, description="step duration", json_schema_extra={"unit": "s"})
    until: str | None = Field(None, min_length=1, description="condition that ends the step, "
                              "e.g. 'vehicle/speed >= 40 km/h'")
    min_duration: Seconds = Field(0.0, ge=0.0, description="the condition is not checked before this",
                                  json_schema_extra={"unit": "s"})
    timeout: Seconds | None = Field(None, gt=0.0, description="the step fails after this",
                                    json_schema_extra={"unit": "s"})
    on_timeout: Literal["fail", "next"] = "fail"

    @model_validator(mode="after")
    def _combination(self):
        if self.until is None:
            if self.duration is None:
                raise ValueError("a step needs a duration or an until-condition (with a timeout)")
            if self.timeout is not None:
                raise ValueError("timeout only applies to a step with an 'until' condition")
        else:
            if self.duration is None and self.timeout is None:
                raise ValueError("an until-condition needs a timeout (the step fails after it) "
                                 "or a duration (the step ends after it anyway)")
            if self.duration is not None and self.timeout is not None:
                raise ValueError("give either a duration (the step ends after it) or a timeout "
                                 "(the step fails after it), not both")
            limit = self.timeout if self.timeout is not None else self.duration
            if self.min_duration > limit:
                raise ValueError(f"min_duration ({self.min_duration:g} s) is longer than the step "
                                 f"can last ({limit:g} s)")
        if self.mode == "III" and not self.a_demand < 0.0:
            raise ValueError(f"mode III is recuperative braking: a_demand must be negative, "
                             f"e.g. -1.0 m/s^2 (got {self.a_demand:g} m/s^2)")
        return self


class _Scenario(_Strict):
    scenario: str = Field(min_length=1, description="the scenario's name")
    description: str = ""
    vehicle: str = Field(min_length=1, description="vehicle config: a name in config/vehicles/ or a path")
    dt: Seconds = Field(0.01, ge=1e-4, le=0.1, description="model tick", json_schema_extra={"unit": "s"})
    initial: _Initial = _Initial()
    steps: list[_Step] | None = Field(None, min_length=1)
    drive_cycle: str | None = Field(None, min_length=1, description="drive-cycle file (.csv or trapezoid .yaml)")
    mode: ModeName = Field("auto", description="mode for the whole drive cycle")
    driver_gain: float | None = Field(None, ge=0.0, le=100.0, description="speed-trace driver gain [1/s] "
                                      "(default: the vehicle's control.driver_speed_gain_per_s)")
    # 'steps' or 'drive_cycle', exactly one: checked in load_bus_scenario (with the key's line)


# --------------------------------------------------------------------------- loaded form
@dataclass(frozen=True)
class BusInitial:
    """Initial state (SI): speed [m/s], KES speed [rad/s], ICE running, ICE speed [rad/s] or None."""

    v_mps: float
    w_kes: float
    ice_on: bool
    w_ice: float | None


@dataclass(frozen=True)
class BusStep:
    """One step (SI). ``mode`` is the MODE_* number (-1 auto), ``mode_name`` as written;
    ``ice_request`` None leaves the ICE request as it was."""

    index: int
    name: str
    line: int
    mode: int
    mode_name: str
    a_demand: float
    ice_request: float | None
    duration_s: float | None
    until: Condition | None
    min_duration_s: float
    timeout_s: float | None
    on_timeout: str
    description: str


@dataclass(frozen=True)
class BusScenario:
    """A loaded, checked bus scenario.

    ``steps`` is empty for the drive-cycle form; then ``drive_cycle`` (a
    :class:`rig.drive_cycles.DriveCycle`), ``drive_cycle_path`` and ``cycle_mode``
    are set.
    """

    name: str
    path: Path
    description: str
    vehicle_path: Path
    dt_s: float
    initial: BusInitial
    steps: tuple[BusStep, ...]
    drive_cycle: Any = None
    drive_cycle_path: Path | None = None
    cycle_mode: int = -1
    cycle_mode_name: str = "auto"
    driver_gain: float | None = None

    @property
    def horizon_s(self) -> float:
        """Upper bound of the run's duration [s] (for progress bars)."""
        if self.drive_cycle is not None:
            return float(self.drive_cycle.duration_s)
        return float(sum(s.duration_s if s.duration_s is not None else (s.timeout_s or 0.0)
                         for s in self.steps))


_VEHICLE_KEY = re.compile(r"^vehicle\s*:", re.M)


def is_bus_scenario(path: str | PathLike[str]) -> bool:
    """True if the file has a top-level ``vehicle:`` key (cheap: the first 64 kB, no YAML parse)."""
    try:
        with open(path, encoding="utf-8", errors="replace") as fh:
            text = fh.read(65536)
    except OSError:
        return False
    return _VEHICLE_KEY.search(text) is not None


def _config_dirs(scenario: Path) -> list[Path]:
    dirs = [scenario.resolve().parent.parent, REPO_CONFIG]
    return list(dict.fromkeys(dirs))


def _resolve(value: str, scenario: Path, kind: str, line: int, field: str) -> Path:
    """A config-relative (or absolute) path; for vehicles a bare name means vehicles/<name>.yaml."""
    p = Path(value)
    candidates: list[Path] = []
    if p.is_absolute():
        candidates = [p]
    else:
        for base in _config_dirs(scenario):
            if kind == "vehicle" and p.suffix == "" and len(p.parts) == 1:
                candidates.append(base / "vehicles" / f"{value}.yaml")
            candidates.append(base / p)
    for c in candidates:
        if c.is_file():
            return c
    tried = ", ".join(str(c) for c in candidates)
    hint = ("e.g. 'vehicle: city_bus' (config/vehicles/city_bus.yaml)" if kind == "vehicle"
            else "e.g. 'drive_cycle: drive_cycles/udds.csv'")
    raise ConfigError(str(scenario), line, field, f"no {kind} file for {value!r} (tried {tried})", hint)


def load_bus_scenario(path: str | PathLike[str]) -> BusScenario:
    """Load and check a bus scenario (ConfigError with file, line and field on any problem).

    The vehicle config and the drive-cycle file are loaded too, so a run that
    starts does not fail on its inputs later.
    """
    from models.bus_params import load_bus_config
    from rig.drive_cycles import load_drive_cycle

    path = Path(path)
    data, lines = load_yaml(path)
    if "vehicle" not in data:
        raise ConfigError(str(path), lines.root_line, "vehicle",
                          "missing required key 'vehicle' (the vehicle config this scenario runs on)",
                          "e.g. 'vehicle: city_bus' (config/vehicles/city_bus.yaml); a file without "
                          "'vehicle:' is a stand cyclogram")
    model = load_model(path, _Scenario)
    if (model.steps is None) == (model.drive_cycle is None):
        key = "drive_cycle" if model.steps is not None else "steps"
        raise ConfigError(str(path), lines.line((key,)), key,
                          "give either 'steps' (a list of steps) or 'drive_cycle' (a trace file), "
                          "exactly one of them")
    vehicle_path = _resolve(model.vehicle, path, "vehicle", lines.line(("vehicle",)), "vehicle")
    cfg = load_bus_config(vehicle_path)        # ConfigError names the vehicle file
    init = model.initial
    w_max = cfg.kes.max_speed_rpm * 3.141592653589793 / 30.0
    if init.kes_speed > w_max * (1.0 + 1e-12):
        raise ConfigError(str(path), lines.line(("initial", "kes_speed")), "initial.kes_speed",
                          f"{init.kes_speed * 30 / 3.141592653589793:.0f} rpm is above the KES "
                          f"maximum {cfg.kes.max_speed_rpm:g} rpm of {vehicle_path.name}")
    w_cut = cfg.ice.cutoff_speed_rpm * 3.141592653589793 / 30.0
    if init.ice_speed is not None and init.ice_speed > w_cut * (1.0 + 1e-12):
        raise ConfigError(str(path), lines.line(("initial", "ice_speed")), "initial.ice_speed",
                          f"{init.ice_speed * 30 / 3.141592653589793:.0f} rpm is above the ICE cut-off "
                          f"{cfg.ice.cutoff_speed_rpm:g} rpm of {vehicle_path.name}")
    initial = BusInitial(init.speed, init.kes_speed, init.ice, init.ice_speed)
    sigs = bus_signals()
    steps: list[BusStep] = []
    seen: dict[str, int] = {}
    for i, s in enumerate(model.steps or ()):
        loc = ("steps", i)
        name = s.name or f"step{i}"
        if name in seen:
            raise ConfigError(str(path), lines.line(loc + ("name",)), format_path(loc + ("name",)),
                              f"duplicate step name {name!r} (also steps[{seen[name]}])")
        seen[name] = i
        cond = None
        if s.until is not None:
            uloc = loc + ("until",)
            try:
                cond = parse_condition(s.until, sigs, line=lines.line(uloc), path=str(path),
                                       field=format_path(uloc))
            except CyclogramError as exc:     # the stand's examples -> the bus's
                hint = exc.hint.split("valid examples:")[0] + "valid examples:\n" + "\n".join(
                    f"  {e}" for e in CONDITION_EXAMPLES)
                raise CyclogramError(exc.path, exc.line, exc.field, exc.message, hint) from None
        ice = None if s.ice is None else (1.0 if s.ice else 0.0)
        steps.append(BusStep(i, name, lines.line(loc), MODE_VALUES[s.mode], s.mode, s.a_demand, ice,
                             s.duration, cond, s.min_duration, s.timeout, s.on_timeout,
                             s.description or f"mode {s.mode}, a_demand {s.a_demand:g} m/s^2"))
    cycle = cycle_path = None
    if model.drive_cycle is not None:
        cycle_path = _resolve(model.drive_cycle, path, "drive cycle", lines.line(("drive_cycle",)),
                              "drive_cycle")
        cycle = load_drive_cycle(cycle_path)   # ConfigError names the cycle file
    return BusScenario(model.scenario, path, model.description, vehicle_path, model.dt, initial,
                       tuple(steps), cycle, cycle_path, MODE_VALUES[model.mode], model.mode,
                       model.driver_gain)
