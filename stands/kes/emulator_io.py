"""The KES stand's I/O controller behaviour, shared by its emulator and its stepped twin.

One set of rules, so that the KES emulator behind the wire
(:mod:`stands.kes.emulator`) and the in-process stepped stand
(:mod:`stands.kes.stepped_stand`) report the same numbers for the same plant
and the same random draws.  Their measurement path -- the true values of the
model's row, then per signal Gaussian sensor noise (std from
:func:`stands.kes.params.sensor_noise`, a seeded ``numpy`` generator),
quantisation to the sensor's resolution on the DBC's grid (e.g. 0.1 degC
steps from 0 degC, :func:`dbc_grid0`), the sensor faults of
:class:`stands.kes.faults.KesFaultSwitches` (latency, freeze, bias, forced
overspeed) and saturation at the DBC range (``stand/fault_sensor``) -- runs
compiled, in one call per tick with the model (:mod:`stands.kes.tick`); its
Python definition is :class:`stands.kes.reference.KesMeasurementReference`.
The rest is here:

* the own supervision (:func:`input_trips`, :data:`TRIPS`): the e-stop, the
  containment interlock open, a *reported* rotor speed above the config's
  overspeed trip, and (clocked by the caller) a lost heartbeat put the stand
  in its safe state :data:`STAND_SAFE_STATE` (drive disabled, drive torque 0;
  the rotor coasts, the brake keeps its command: the controller's safe-stop
  sequence brakes within the brake's rating).  While latched the stand
  refuses :data:`LATCHED_COMMANDS`; an operator reset clears it.
* the slow signals (:func:`modbus_values`) and the command limits
  (:func:`clamp_command`).

``drive/current`` is an estimate: ``drive/enable * (I_IDLE_A + |drive/power| /
(sqrt(3) U_LINE_V POWER_FACTOR))`` (a 400 V servo drive); ``drive/fault_code`` is
0; ``vacuum/pump_on`` is 1 while the pressure setpoint is below atmospheric
pressure (the pump holds it), 0 when the housing is vented.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from drivers.can_codec import CanCodec
from stands.kes.model import COL
from stands.kes.params import KesStandConfig
from stands.kes.faults import KesFaultSwitches

__all__ = ["TRIPS", "FLAGS", "FLAG_BIT", "TRIP_BITS", "LATCHED_COMMANDS", "STAND_SAFE_STATE", "input_trips",
           "modbus_values", "clamp_command", "status_values", "flag_bits", "flag_dict", "dbc_grid0",
           "I_IDLE_A", "U_LINE_V", "POWER_FACTOR"]

#: causes that put the stand in its safe state
TRIPS = ("overspeed", "estop", "heartbeat_lost", "containment")
#: every flag of STAND_Status (the sensor flag does not trip)
FLAGS = TRIPS + ("sensor",)
#: the flags as the bits of one int (the compiled tick's form): bit k is FLAGS[k]
FLAG_BIT = {name: 1 << k for k, name in enumerate(FLAGS)}
TRIP_BITS = sum(FLAG_BIT[name] for name in TRIPS)
#: what the stand's own safe state applies to the plant (the brake is left to the controller)
STAND_SAFE_STATE: dict[str, float] = {"drive/enable": 0.0, "drive/torque_setpoint": 0.0}
#: commands refused while the safe state is latched
LATCHED_COMMANDS = tuple(STAND_SAFE_STATE)
I_IDLE_A = 2.0           # assumed no-load current of the servo drive [A]
U_LINE_V = 400.0         # assumed line voltage [V]
POWER_FACTOR = 0.9       # assumed power factor of the drive's input


def flag_bits(flags: Mapping[str, bool]) -> int:
    """The flags ``{name: latched}`` as bits (:data:`FLAG_BIT`)."""
    bits = 0
    for name, bit in FLAG_BIT.items():
        if flags[name]:
            bits |= bit
    return bits


def flag_dict(bits: int) -> dict[str, bool]:
    """The flags of a bit word as ``{name: latched}``."""
    return {name: bool(bits & bit) for name, bit in FLAG_BIT.items()}


def dbc_grid0(codec: CanCodec, name: str) -> float:
    """The SI value of raw 0 of signal ``name``: the origin of its DBC grid (a sensor quantises on it)."""
    s = codec.signal(name)
    dbc = codec.db.get_message_by_name(s.frame).get_signal_by_name(s.dbc_name)
    return float(dbc.offset) * s.scale_si + s.offset_si


def input_trips(faults: KesFaultSwitches) -> list[str]:
    """Trip causes of the stand's inputs now: the e-stop and the containment interlock."""
    out = []
    if faults.estop:
        out.append("estop")
    if getattr(faults, "containment_open", False):
        out.append("containment")
    return out


def status_values(state: int, flags: Mapping[str, bool]) -> dict[str, float]:
    """The STAND_Status frame's values."""
    return {"stand/state": float(state),
            "stand/fault_overspeed": float(flags["overspeed"]), "stand/fault_estop": float(flags["estop"]),
            "stand/fault_heartbeat_lost": float(flags["heartbeat_lost"]),
            "stand/fault_sensor": float(flags["sensor"]), "stand/fault_containment": float(flags["containment"])}


def modbus_values(row: np.ndarray, enable: float, pressure_setpoint: float, faults: KesFaultSwitches,
                  p_atm: float) -> dict[str, float]:
    """The measured Modbus registers (SI) for a model row and the commands the stand holds."""
    power = abs(float(row[COL["drive/power"]]))
    current = (1.0 if enable >= 0.5 else 0.0) * (I_IDLE_A + power / (math.sqrt(3.0) * U_LINE_V * POWER_FACTOR))
    return {"drive/current": current, "drive/fault_code": 0.0,
            "vacuum/pump_on": 1.0 if pressure_setpoint < p_atm else 0.0,
            "io/estop": float(faults.estop),
            "kes/containment_closed": 0.0 if getattr(faults, "containment_open", False) else 1.0}


def clamp_command(cfg: KesStandConfig, name: str, value: float) -> float:
    """A received command limited to what the stand's actuators take (the config's limits)."""
    if name == "drive/torque_setpoint":
        m = cfg.drive.max_torque_Nm
        return min(max(value, -m), m)
    if name == "brake/torque_setpoint":
        return min(max(value, 0.0), cfg.brake.max_torque_Nm)
    if name == "vacuum/pressure_setpoint":
        return min(max(value, cfg.vacuum.ultimate_pressure_Pa), cfg.vacuum.atmospheric_pressure_Pa)
    if name == "drive/enable":
        return 1.0 if value >= 0.5 else 0.0
    return value
