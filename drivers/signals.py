"""The signal table: canonical ``node/quantity`` names, SI units and kinds.

One flat float64 array plus a name index, built from a list of
:class:`SignalSpec`.  Names follow DESIGN.md ("extend, don't rename").
Units are SI inside the program; engineering units appear only in config
files, DBC scaling and the UI.

Kinds:
    ``measured``  a state of the stand (anyone may read it);
    ``command``   has exactly one owner at a time (cyclogram step, controller
                  or supervisor);
    ``model``     internal model quantities that are logged but do not exist
                  on the real stand's wire;
    ``test``      the emulator's fault-injection harness (never on a real stand).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np


@dataclass(frozen=True)
class SignalSpec:
    """One signal: canonical name, SI unit (``-`` for dimensionless) and kind."""

    name: str
    unit: str
    kind: str
    description: str = ""


class SignalTable:
    """A flat float64 array with a name index.

    >>> t = SignalTable([SignalSpec("em/speed", "rad/s", "measured")])
    >>> t["em/speed"] = 3.0
    >>> float(t.values[t.index["em/speed"]])
    3.0
    """

    def __init__(self, specs: Iterable[SignalSpec]):
        self.specs: tuple[SignalSpec, ...] = tuple(specs)
        self.index: dict[str, int] = {}
        for i, s in enumerate(self.specs):
            if s.name in self.index:
                raise ValueError(f"signal {s.name!r} declared twice")
            self.index[s.name] = i
        self.values = np.zeros(len(self.specs))

    def __getitem__(self, name: str) -> float:
        return float(self.values[self.index[name]])

    def __setitem__(self, name: str, value: float) -> None:
        self.values[self.index[name]] = value

    def __contains__(self, name: str) -> bool:
        return name in self.index

    @property
    def names(self) -> list[str]:
        return [s.name for s in self.specs]

    def spec(self, name: str) -> SignalSpec:
        return self.specs[self.index[name]]

    def of_kind(self, kind: str) -> list[SignalSpec]:
        return [s for s in self.specs if s.kind == kind]


#: The A7V/ZM44 + KES1/KES2 stand of seed 000 (DESIGN.md signal table).
A7V_ZM44_KES_SIGNALS: tuple[SignalSpec, ...] = (
    SignalSpec("em/speed", "rad/s", "measured", "EM / A7V common shaft speed"),
    SignalSpec("kes1/speed", "rad/s", "measured", "main flywheel KES1 (on the ZM44 shaft)"),
    SignalSpec("kes2/speed", "rad/s", "measured", "secondary flywheel KES2 (V-belt, em/speed / i_iKES)"),
    SignalSpec("hst/pressure", "Pa", "measured", "circuit pressure p_A (gauge)"),
    SignalSpec("a7v/control_pressure", "Pa", "measured", "control pressure p_0 (gauge)"),
    SignalSpec("a7v/displacement", "-", "measured", "dimensionless displacement k_hat, 0.2..1.0"),
    SignalSpec("a7v/spool_position", "m", "measured", "control valve spool position x_pl"),
    SignalSpec("a7v/torque", "N·m", "measured", "A7V load torque on its shaft, + when it pumps (takes shaft power)"),
    SignalSpec("zm44/torque", "N·m", "measured", "ZM44 load torque on its shaft, + when it pumps (regime B)"),
    SignalSpec("oil/temperature", "K", "measured", "oil temperature"),
    SignalSpec("em/enable", "-", "command", "EM drive on (1) / off (0)"),
    SignalSpec("em/speed_setpoint", "rad/s", "command", "EM drive speed command (synchronous speed; 0: the drive's nominal frequency)"),
    SignalSpec("a7v/displacement_setpoint", "-", "command", "A7V stroke limiter: maximum k_hat, 0.2..1.0"),
    SignalSpec("valve/relief_active", "-", "command", "relief valve 13 set (1) or fully open / vented (0)"),
    SignalSpec("valve/relief_setpoint", "Pa", "command", "relief valve 13 cracking pressure p_A^max"),
    SignalSpec("valve/px10_reverse", "-", "command", "directional valve PX10 (9) reversed: regime B"),
    SignalSpec("valve/px06", "-", "command", "directional valve PX06 (8): control valve 7 in its regime-B connection (k4/k5 swapped)"),
    SignalSpec("rig/heartbeat", "-", "command", "controller heartbeat counter"),
    # slow signals (Modbus register map)
    SignalSpec("em/drive_speed", "rad/s", "measured", "EM drive's own speed estimate (Modbus)"),
    SignalSpec("em/current", "A", "measured", "EM drive output current"),
    SignalSpec("em/fault_code", "-", "measured", "EM drive fault code (0 = none)"),
    SignalSpec("em/winding_temperature", "K", "measured", "EM winding temperature"),
    SignalSpec("io/estop", "-", "measured", "e-stop pressed (1)"),
    SignalSpec("io/guard_closed", "-", "measured", "guard closed (1)"),
    SignalSpec("valve/relief_active_fb", "-", "measured", "relief valve 13 solenoid as applied by the I/O module"),
    SignalSpec("valve/relief_setpoint_fb", "Pa", "measured", "relief valve 13 pilot setting as applied"),
    SignalSpec("oil/tank_temperature", "K", "measured", "oil temperature in the tank (Modbus)"),
    # the stand controller's status frame (CAN)
    SignalSpec("stand/state", "-", "measured", "stand I/O controller state: 0 init, 1 standby, 2 active, 3 safe stop, 4 fault"),
    SignalSpec("stand/fault_overpressure", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_overspeed", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_estop", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_heartbeat_lost", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_sensor", "-", "measured", "fault flag"),
    # the emulator's test-harness frames (CAN), never sent to or by a real stand
    SignalSpec("test/fault_id", "-", "test", "fault switch to set"),
    SignalSpec("test/fault_target", "-", "test", "signal the fault acts on"),
    SignalSpec("test/fault_on", "-", "test", "switch on (1) or off (0)"),
    SignalSpec("test/fault_value", "-", "test", "fault parameter, SI"),
    SignalSpec("test/echo_token", "-", "test", "echo request token (TEST_Echo)"),
    SignalSpec("stand/echo_token", "-", "test", "the emulator's echo of it (STAND_Echo)"),
)



#: the fast measurements of the A7V/ZM44 + KES stand (CAN at 1 kHz and 10 Hz)
FAST_MEASUREMENTS: tuple[str, ...] = tuple(s.name for s in A7V_ZM44_KES_SIGNALS[:10])
