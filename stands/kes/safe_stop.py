"""The KES stand's safe stop: the brake within its rated power and energy, else the rotor coasts in vacuum.

After a trip the drive is disabled (torque cut at once, no more charging) and
the vacuum is kept (the pump keeps pumping: a coasting rotor in vacuum loses
~1.7 kW at 8400 rpm and little heat).  Every tick of the wait for the rotor,
:func:`kes_safe_stop_commands` gives the brake torque:

* **braking within P_rated** — ``M = min(M_max, P_rated / w)``: from 8000 rpm
  20 kW / 837.8 rad/s = 23.9 N·m, rising as the rotor slows, M_max (400 N·m)
  below ``P_rated / M_max`` (50 rad/s, 477 rpm).  The command uses this
  tick's measured speed; as the rotor slows during the tick and the caliper
  lags (50 ms) the brake's power stays below the rating.  Only while

      E_absorbed + 1/2 J w^2 <= E_rated per stop

  (the energy the brake has absorbed in this stop, the integral of the
  measured ``brake/power``, plus all the rotor still holds) and the brake is
  not failing;
* **coasting: brake energy rating** — ``M = 0`` while that sum exceeds the
  rating (a stop from above ~8490 rpm with the stand file's 4 MJ).  Braking
  resumes once the losses have brought the sum below the rating by
  :data:`ENERGY_RESUME_MARGIN` (2 %): from then on the sum can only fall
  (braking moves energy from the rotor to the brake, the losses take some),
  so the brake never absorbs more than its rating;
* **coasting: brake failure** — ``M = 0`` for the rest of the stop when the
  measured ``brake/torque`` has stayed below :data:`BRAKE_FAIL_RATIO` of the
  torque the brake should show (the command through the caliper's
  first-order lag, ``brake.torque_time_constant_ms``) for longer than
  :data:`BRAKE_FAIL_PERSIST_S`, while that torque is above
  :data:`BRAKE_FAIL_MIN_NM` and the rotor above the safe speed (a rotor at
  rest shows no brake torque: the brake only holds);
* **coasting: speed unknown** — ``M = 0`` while ``kes/speed`` is not a number.

The state (:class:`KesSafeStopState`) carries the absorbed energy, the
expected brake torque, the decisions and a human-readable ``reason`` for the
log (``changed`` is True on the tick it changes).  :class:`KesSafeStopPolicy`
wraps it as the ``safe_policy`` object of :func:`rig.run.run_cyclogram`
(``commands(m, dt)``, ``reason``).  Below :func:`kes_safe_speed_rad_s` the
rotor counts as safe.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from drivers.stand import Measurements
from stands.kes.params import RPM, KesStandConfig
from rig.safe_stop import SAFE_SPEED_RPM

__all__ = ["KesSafeStopState", "KesSafeStopPolicy", "kes_safe_stop_commands", "kes_safe_speed_rad_s",
           "kes_safe_state_commands", "BRAKE_FAIL_RATIO", "BRAKE_FAIL_MIN_NM", "BRAKE_FAIL_PERSIST_S",
           "ENERGY_RESUME_MARGIN"]

#: brake failure: the measured torque below this share of the expected one ...
BRAKE_FAIL_RATIO = 0.5
#: ... while the expected torque is above this [N·m] (10 x the torque transducer's noise) ...
BRAKE_FAIL_MIN_NM = 2.0
#: ... for longer than this [s] (4 x the caliper's time constant; counted in ticks)
BRAKE_FAIL_PERSIST_S = 0.2
#: braking resumes after an energy-rating coast when the sum is this far below the rating (relative)
ENERGY_RESUME_MARGIN = 0.02

BRAKING, COASTING = "braking", "coasting"


def kes_safe_speed_rad_s(cfg: KesStandConfig) -> float:
    """Below this rotor speed [rad/s] the KES stand counts as safe: the stand file's ``safe_speed_rpm``
    (under ``limits`` or ``rotor``) when it has one, else :data:`rig.safe_stop.SAFE_SPEED_RPM` (100 rpm)."""
    for part in ("limits", "rotor"):
        rpm = getattr(getattr(cfg, part, None), "safe_speed_rpm", None)
        if rpm is not None:
            return float(rpm) * RPM
    return SAFE_SPEED_RPM * RPM


def kes_safe_state_commands(cfg: KesStandConfig) -> dict[str, float]:
    """The KES stand's safe state at the trip (SI): drive disabled with zero torque, brake released until
    the policy commands it, the vacuum held at the run's starting pressure, heartbeat stopped."""
    return {"drive/enable": 0.0, "drive/torque_setpoint": 0.0, "brake/torque_setpoint": 0.0,
            "vacuum/pressure_setpoint": cfg.vacuum.initial_pressure_Pa, "rig/heartbeat": 0.0}


@dataclass
class KesSafeStopState:
    """What the safe stop has done so far (one object per stop)."""

    dt: float = 1e-3                  #: the tick [s] (the integration step of the absorbed energy)
    absorbed_J: float = 0.0           #: energy the brake has absorbed in this stop (measured power, integrated)
    expected_Nm: float = 0.0          #: the commanded torque through the caliper's lag: what the brake should show
    command_Nm: float = 0.0           #: the last command
    low_ticks: int = 0                #: ticks the measured torque has been far below the expected one
    brake_failed: bool = False        #: latched for the rest of the stop
    mode: str = BRAKING               #: "braking" or "coasting"
    reason: str = ""                  #: for the log event
    changed: bool = False             #: ``reason`` changed on the last call
    ticks: int = 0


def kes_safe_stop_commands(m: Measurements, cfg: KesStandConfig, state: KesSafeStopState) -> dict[str, float]:
    """The brake torque for this tick of the safe stop (see the module docstring).

    Args:
        m: This tick's measurements (``kes/speed``, ``brake/torque``, ``brake/power``).
        cfg: The KES stand configuration (``brake``, ``rotor``).
        state: The stop's state, updated.

    Returns:
        ``{"brake/torque_setpoint": M}`` [N·m].
    """
    br = cfg.brake
    dt = state.dt
    p_rated, m_max = br.rated_power_kW * 1e3, br.max_torque_Nm
    e_rated = br.rated_energy_per_stop_MJ * 1e6
    w = _get(m, "kes/speed")
    # 1. the energy the brake absorbed over the last tick (its measured power)
    pb = _get(m, "brake/power")
    if pb == pb:
        state.absorbed_J += max(pb, 0.0) * dt
    # 2. brake failure: the measured torque against the last command through the caliper's lag
    tau = br.torque_time_constant_ms * 1e-3
    a = 1.0 - math.exp(-dt / tau) if tau > 0.0 else 1.0
    state.expected_Nm += (state.command_Nm - state.expected_Nm) * a
    mb = _get(m, "brake/torque")
    if (not state.brake_failed and state.expected_Nm > BRAKE_FAIL_MIN_NM and w > kes_safe_speed_rad_s(cfg)
            and not mb >= BRAKE_FAIL_RATIO * state.expected_Nm):          # also NaN: no torque seen
        state.low_ticks += 1
        if state.low_ticks > round(BRAKE_FAIL_PERSIST_S / dt):
            state.brake_failed = True
    else:
        state.low_ticks = 0
    # 3. the decision
    if state.brake_failed:
        torque, mode, reason = 0.0, COASTING, "coasting: brake failure"
    elif not w == w:
        torque, mode, reason = 0.0, COASTING, "coasting: speed unknown"
    else:
        need = state.absorbed_J + 0.5 * cfg.rotor.inertia_kgm2 * w * w
        allowed = e_rated if state.mode == BRAKING else e_rated * (1.0 - ENERGY_RESUME_MARGIN)
        if need > allowed:
            torque, mode, reason = 0.0, COASTING, "coasting: brake energy rating"
        else:
            torque = m_max if not w > p_rated / m_max else p_rated / w
            mode, reason = BRAKING, f"braking within {br.rated_power_kW:g} kW"
    state.changed = reason != state.reason
    state.mode, state.reason, state.command_Nm = mode, reason, torque
    state.ticks += 1
    return {"brake/torque_setpoint": torque}


def _get(m: Measurements, name: str) -> float:
    return m[name] if name in m.table else math.nan


class KesSafeStopPolicy:
    """:func:`kes_safe_stop_commands` as the ``safe_policy`` of :func:`rig.run.run_cyclogram`:
    ``commands(m, dt)`` every tick of the wait, ``reason`` for its log event."""

    def __init__(self, cfg: KesStandConfig):
        self.cfg = cfg
        self.state = KesSafeStopState()

    @property
    def reason(self) -> str:
        return self.state.reason

    def commands(self, m: Measurements, dt: float) -> dict[str, float]:
        self.state.dt = float(dt)
        return kes_safe_stop_commands(m, self.cfg, self.state)
