"""The A7V/ZM44 + KES stand's envelope: what a cyclogram may command (rig/envelope.py checks it).

* ``valve/relief_setpoint`` up to the stand's ``limits.pressure_max_bar`` or the valve's ``setpoint_max_bar``;
* ``a7v/displacement_setpoint`` within the A7V's ``k_min .. k_max``, ramped no faster than the stroke
  limiter (``a7v.stroke_limiter_rate_per_s``);
* ``em/speed_setpoint`` up to ``limits.em_speed_max_rpm``, ramped no faster than the drive accelerates the
  EM shaft at its current limit (``mu M_N / J_EM``);
* the valves and the EM enable on/off.
"""
from __future__ import annotations

import math

from rig.envelope import Envelope

RPM = math.pi / 30.0                 # rad/s per rpm
ON_OFF = ("em/enable", "valve/relief_active", "valve/px10_reverse", "valve/px06")


def a7v_envelope(cfg) -> Envelope:
    """The envelope of a :class:`models.stand_params.StandConfig`; before the cyclogram the A7V is at k_max."""
    p_max = min(cfg.limits.pressure_max_bar, cfg.relief_valve.setpoint_max_bar) * 1e5
    ranges = {"valve/relief_setpoint": (0.0, p_max, "limits.pressure_max_bar / relief_valve.setpoint_max_bar"),
              "a7v/displacement_setpoint": (cfg.a7v.k_min, cfg.a7v.k_max, "a7v.k_min .. a7v.k_max"),
              "em/speed_setpoint": (0.0, cfg.limits.em_speed_max_rpm * RPM, "limits.em_speed_max_rpm")}
    ranges.update({name: (0.0, 1.0, "on/off: 0 or 1") for name in ON_OFF})
    a_em = cfg.em.poly_mu * cfg.em.nominal_torque_Nm / cfg.em.shaft_inertia_kgm2
    rates = {"a7v/displacement_setpoint": (cfg.a7v.stroke_limiter_rate_per_s, "a7v.stroke_limiter_rate_per_s"),
             "em/speed_setpoint": (a_em, "mu M_N / J_EM (the drive at its current limit)")}
    return Envelope(ranges, rates, ON_OFF, {"a7v/displacement_setpoint": cfg.a7v.k_max})
