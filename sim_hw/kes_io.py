"""The KES stand's I/O controller behaviour, shared by its emulator and its stepped twin.

One measurement path and one set of rules, so that the KES emulator behind
the wire (:mod:`sim_hw.kes_emulator`) and the in-process stepped stand
(:mod:`sim_hw.kes_stepped_stand`) report the same numbers for the same
plant and the same random draws:

* :class:`KesMeasurement` — the true values of the model's row, then per
  signal: Gaussian sensor noise (std from :func:`models.kes_stand_params.sensor_noise`,
  a seeded ``numpy`` generator), quantisation to the sensor's resolution (on
  the DBC's grid, e.g. 0.1 degC steps from 0 degC), the sensor faults of
  :class:`sim_hw.kes_faults.KesFaultSwitches` (latency, freeze, bias, forced
  overspeed), and saturation at the DBC range (a transducer at its end of
  scale: ``stand/fault_sensor``).  ``drive/power`` and ``brake/power`` have no
  noise of their own (the config gives none); the DBC quantises them (1 W).
  With ``wire_quantise`` (the stepped stand) the value is also rounded to the
  DBC's bit, as the CAN encoding does for the emulator.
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
from models.kes_stand_model import COL
from models.kes_stand_params import RPM, KesStandConfig, sensor_noise
from sim_hw.kes_faults import KES_SENSORS, KesFaultSwitches

__all__ = ["KesMeasurement", "TRIPS", "FLAGS", "LATCHED_COMMANDS", "STAND_SAFE_STATE", "input_trips",
           "modbus_values", "clamp_command", "status_values", "I_IDLE_A", "U_LINE_V", "POWER_FACTOR"]

#: causes that put the stand in its safe state
TRIPS = ("overspeed", "estop", "heartbeat_lost", "containment")
#: every flag of STAND_Status (the sensor flag does not trip)
FLAGS = TRIPS + ("sensor",)
#: what the stand's own safe state applies to the plant (the brake is left to the controller)
STAND_SAFE_STATE: dict[str, float] = {"drive/enable": 0.0, "drive/torque_setpoint": 0.0}
#: commands refused while the safe state is latched
LATCHED_COMMANDS = tuple(STAND_SAFE_STATE)
I_IDLE_A = 2.0           # assumed no-load current of the servo drive [A]
U_LINE_V = 400.0         # assumed line voltage [V]
POWER_FACTOR = 0.9       # assumed power factor of the drive's input


class KesMeasurement:
    """What the KES stand's sensors and transmitters report for a model row (see the module docstring).

    Args:
        cfg: The validated KES stand config (noise, resolutions, overspeed trip).
        codec: The KES DBC codec (signal ranges and bits).
        faults: The fault switches whose sensor faults apply.
        seed: Seed of the noise generator (the same seed, the same draws).
        wire_quantise: Also round to the DBC's bit (the stepped stand; the emulator's CAN encoding does it).
    """

    def __init__(self, cfg: KesStandConfig, codec: CanCodec, faults: KesFaultSwitches, seed: int = 1,
                 wire_quantise: bool = False) -> None:
        self.faults = faults
        self.names: tuple[str, ...] = KES_SENSORS
        self.cols = np.array([COL[n] for n in self.names], dtype=np.int64)
        noise = sensor_noise(cfg)
        self.std = np.array([noise.get(n, (0.0, 0.0))[0] for n in self.names])
        self.res = np.array([noise.get(n, (0.0, 0.0))[1] for n in self.names])
        sig = [codec.signal(n) for n in self.names]
        self.lo = np.array([s.minimum_si for s in sig])
        self.hi = np.array([s.maximum_si for s in sig])
        self.bit = np.array([s.resolution_si for s in sig])
        self.grid0 = np.array([self._raw0(codec, s) for s in sig])      # SI value of raw 0
        self.rng = np.random.default_rng(seed)
        self.wire_quantise = bool(wire_quantise)
        self.speed_trip = cfg.rotor.overspeed_trip_rpm * RPM
        self.saturations = 0

    @staticmethod
    def _raw0(codec: CanCodec, s) -> float:
        dbc = codec.db.get_message_by_name(s.frame).get_signal_by_name(s.dbc_name)
        return float(dbc.offset) * s.scale_si + s.offset_si

    def true_values(self, row: np.ndarray) -> dict[str, float]:
        """The plant's values of the measured signals (no noise, no faults)."""
        return dict(zip(self.names, row[self.cols].tolist()))

    def measure(self, row: np.ndarray, t: float) -> tuple[dict[str, float], bool]:
        """The reported values of one sample.

        Args:
            row: The model's log row (``models.kes_stand_model.COLUMNS``).
            t: Its time [s] (monotonic; the sensor latency fault's clock).

        Returns:
            ``({signal: SI value}, saturated)``; ``saturated``: a value was at the DBC range's end.
        """
        v = row[self.cols] + self.std * self.rng.standard_normal(len(self.names))
        q = self.res > 0.0
        v[q] = self.grid0[q] + np.round((v[q] - self.grid0[q]) / self.res[q]) * self.res[q]
        values = dict(zip(self.names, v.tolist()))
        self.faults.filter(t, values, speed_limit=self.speed_trip)
        v = np.fromiter((values[n] for n in self.names), float, len(self.names))
        bad = ~((v >= self.lo) & (v <= self.hi))                          # also NaN
        saturated = bool(bad.any())
        if saturated:
            self.saturations += int(bad.sum())
            v = np.where(np.isnan(v), self.lo, np.clip(v, self.lo, self.hi))
        if self.wire_quantise:
            b = self.bit > 0.0
            v[b] = self.grid0[b] + np.round((v[b] - self.grid0[b]) / self.bit[b]) * self.bit[b]
        return dict(zip(self.names, v.tolist())), saturated

    def overspeed(self, values: Mapping[str, float]) -> bool:
        """Whether the reported rotor speed is above the overspeed trip."""
        return values["kes/speed"] > self.speed_trip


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
