"""The cyclogram against the stand's envelope, before the stand leaves INACTIVE.

:func:`check_envelope` walks the steps with the command values they set and
refuses (:class:`foundation.errors.CyclogramError`, exit code 2, with the step's
file and line) a step that would command

* a value outside the limits: ``valve/relief_setpoint`` above the stand's
  ``limits.pressure_max_bar`` or the valve's ``setpoint_max_bar``;
  ``a7v/displacement_setpoint`` outside the A7V's ``k_min .. k_max``;
  ``em/speed_setpoint`` above ``limits.em_speed_max_rpm``; an on/off command
  other than 0 or 1;
* for the KES stand: ``drive/torque_setpoint`` beyond +- ``drive.max_torque_Nm``,
  ``brake/torque_setpoint`` outside 0 .. ``brake.max_torque_Nm``,
  ``vacuum/pressure_setpoint`` outside the pump's ultimate pressure .. atmosphere;
* a ramp faster than the actuator follows: ``a7v/displacement_setpoint``
  faster than the stroke limiter (``a7v.stroke_limiter_rate_per_s``),
  ``em/speed_setpoint`` faster than the drive accelerates the EM shaft at its
  current limit (``mu M_N / J_EM``).

A ``set`` step is a step change: the actuators follow it at their own rate,
which is what they are for; only ramps state a rate.
"""
from __future__ import annotations

import math

from models.stand_params import StandConfig
from rig.cyclogram import Cyclogram, Step
from foundation.errors import CyclogramError

__all__ = ["check_envelope", "command_ranges", "ramp_rates"]

RPM = math.pi / 30.0
_ON_OFF = ("em/enable", "valve/relief_active", "valve/px10_reverse", "valve/px06", "drive/enable")


def _kes_ranges(cfg) -> dict[str, tuple[float, float, str]]:
    """The KES stand's bounded commands: drive torque within its maximum (both signs), brake torque
    within its maximum, housing pressure setpoint between the pump's ultimate pressure and atmosphere."""
    m_d, m_b, va = cfg.drive.max_torque_Nm, cfg.brake.max_torque_Nm, cfg.vacuum
    return {"drive/torque_setpoint": (-m_d, m_d, "drive.max_torque_Nm"),
            "brake/torque_setpoint": (0.0, m_b, "brake.max_torque_Nm"),
            "vacuum/pressure_setpoint": (va.ultimate_pressure_Pa, va.atmospheric_pressure_Pa,
                                         "vacuum.ultimate_pressure_Pa .. vacuum.atmospheric_pressure_Pa"),
            "drive/enable": (0.0, 1.0, "on/off: 0 or 1")}


def command_ranges(cfg: StandConfig) -> dict[str, tuple[float, float, str]]:
    """Allowed range of each bounded command (SI) and where the bound comes from."""
    if getattr(cfg, "stand", "") == "kes":
        return _kes_ranges(cfg)
    p_max = min(cfg.limits.pressure_max_bar, cfg.relief_valve.setpoint_max_bar) * 1e5
    out = {"valve/relief_setpoint": (0.0, p_max, "limits.pressure_max_bar / relief_valve.setpoint_max_bar"),
           "a7v/displacement_setpoint": (cfg.a7v.k_min, cfg.a7v.k_max, "a7v.k_min .. a7v.k_max"),
           "em/speed_setpoint": (0.0, cfg.limits.em_speed_max_rpm * RPM, "limits.em_speed_max_rpm")}
    for name in _ON_OFF:
        out[name] = (0.0, 1.0, "on/off: 0 or 1")
    return out


def ramp_rates(cfg: StandConfig) -> dict[str, tuple[float, str]]:
    """The fastest ramp each actuator follows [unit/s] and why."""
    if getattr(cfg, "stand", "") == "kes":
        return {}                 # the drive and brake follow any ramp within their 5/50 ms lags
    a_em = cfg.em.poly_mu * cfg.em.nominal_torque_Nm / cfg.em.shaft_inertia_kgm2
    return {"a7v/displacement_setpoint": (cfg.a7v.stroke_limiter_rate_per_s, "a7v.stroke_limiter_rate_per_s"),
            "em/speed_setpoint": (a_em, "mu M_N / J_EM (the drive at its current limit)")}


def _refuse(cyc: Cyclogram, step: Step | None, field: str, message: str, hint: str = "") -> CyclogramError:
    line = step.line if step is not None else None
    return CyclogramError(str(cyc.path), line or None, field, message, hint)


def _check_value(cyc: Cyclogram, step: Step | None, field: str, name: str, value: float,
                 ranges: dict[str, tuple[float, float, str]]) -> None:
    if name not in ranges:
        return
    lo, hi, why = ranges[name]
    if name in _ON_OFF:
        if value not in (0.0, 1.0):
            raise _refuse(cyc, step, field, f"{name} is on/off: 0 or 1, got {value:g}")
        return
    if not (lo - 1e-12 * max(1.0, abs(hi)) <= value <= hi * (1 + 1e-12)):
        raise _refuse(cyc, step, field, f"{name} = {value:g} is outside the stand's envelope "
                                        f"{lo:g} .. {hi:g} (SI; {why})",
                      "lower the target, or change the limit in the stand file if the stand allows it")


def check_envelope(cyc: Cyclogram, cfg: StandConfig) -> None:
    """Raise :class:`CyclogramError` at the first step outside the envelope (see the module docstring)."""
    ranges, rates = command_ranges(cfg), ramp_rates(cfg)
    commands: dict[str, float] = {} if getattr(cfg, "stand", "") == "kes" else {
        "a7v/displacement_setpoint": cfg.a7v.k_max}
    for name, value in cyc.initial.items():
        _check_value(cyc, None, f"initial.{name}", name, value, ranges)
        commands[name] = value
    for step in cyc.steps:
        base = f"steps[{step.index}]"
        for name, value in step.targets.items():
            _check_value(cyc, step, f"{base}.targets.{name}", name, value, ranges)
            if step.action == "ramp" and name in rates and step.duration_s:
                rate = abs(value - commands.get(name, 0.0)) / step.duration_s
                limit, why = rates[name]
                if rate > limit * (1 + 1e-9):
                    raise _refuse(cyc, step, f"{base}.duration",
                                  f"the ramp of {name} runs at {rate:.4g}/s, faster than the actuator follows "
                                  f"({limit:.4g}/s: {why})",
                                  f"make the ramp last at least {abs(value - commands.get(name, 0.0)) / limit:.3g} s")
        commands.update(step.targets)
