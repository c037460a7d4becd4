"""The KES stand's signal table (its ``signals`` part): canonical names, SI units and kinds."""
from __future__ import annotations

from drivers.signals import SignalSpec

__all__ = ["KES_STAND_SIGNALS", "KES_FAST_MEASUREMENTS"]

#: The KES flywheel characterisation stand (config/stands/kes.yaml, stands/kes/model.py).
#: Fast measurements and the status frame on CAN (config/can/kes.dbc), slow I/O on Modbus
#: (config/modbus/kes.yaml).  Units SI; the wire carries rpm, degC, mm/s (DBC scaling).
KES_STAND_SIGNALS: tuple[SignalSpec, ...] = (
    # fast (CAN)
    SignalSpec("kes/speed", "rad/s", "measured", "rotor speed (encoder)"),
    SignalSpec("kes/shaft_torque", "N·m", "measured", "torque the rotor receives from the drive (transducer between gear and rotor)"),
    SignalSpec("kes/housing_pressure", "Pa", "measured", "vacuum housing pressure (absolute, Pirani gauge)"),
    SignalSpec("kes/bearing_temp_de", "K", "measured", "drive-end bearing temperature"),
    SignalSpec("kes/bearing_temp_nde", "K", "measured", "non-drive-end bearing temperature"),
    SignalSpec("kes/vibration", "m/s", "measured", "rms vibration velocity of the housing"),
    SignalSpec("drive/speed", "rad/s", "measured", "servo motor speed (i_drive x kes/speed)"),
    SignalSpec("drive/power", "W", "measured", "drive electrical power, + motoring"),
    SignalSpec("brake/torque", "N·m", "measured", "brake torque on the rotor shaft (opposes rotation)"),
    SignalSpec("brake/power", "W", "measured", "power the brake absorbs, M_b w"),
    # slow (Modbus)
    SignalSpec("kes/containment_closed", "-", "measured", "containment interlock: closed and locked (1)"),
    SignalSpec("io/estop", "-", "measured", "e-stop pressed (1)"),
    SignalSpec("drive/fault_code", "-", "measured", "servo drive fault code (0 = none)"),
    SignalSpec("drive/current", "A", "measured", "servo drive output current (an estimate in the emulator)"),
    SignalSpec("vacuum/pump_on", "-", "measured", "vacuum pump running (1)"),
    # the stand controller's status frame (CAN)
    SignalSpec("stand/state", "-", "measured", "stand I/O controller state: 0 init, 1 standby, 2 active, 3 safe stop, 4 fault"),
    SignalSpec("stand/fault_overspeed", "-", "measured", "fault flag: rotor above its overspeed trip"),
    SignalSpec("stand/fault_estop", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_heartbeat_lost", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_sensor", "-", "measured", "fault flag"),
    SignalSpec("stand/fault_containment", "-", "measured", "fault flag: containment opened"),
    # commands
    SignalSpec("drive/enable", "-", "command", "servo drive on (1) / off (0) (Modbus coil, like em/enable)"),
    SignalSpec("drive/torque_setpoint", "N·m", "command", "drive torque on the rotor shaft, + accelerates (CAN, every tick)"),
    SignalSpec("brake/torque_setpoint", "N·m", "command", "brake torque, >= 0 (CAN, every tick)"),
    SignalSpec("vacuum/pressure_setpoint", "Pa", "command", "housing pressure setpoint (Modbus)"),
    SignalSpec("rig/heartbeat", "-", "command", "controller heartbeat counter"),
    # the emulator's test-harness frames (CAN), never sent to or by a real stand
    SignalSpec("test/fault_id", "-", "test", "fault switch to set"),
    SignalSpec("test/fault_target", "-", "test", "signal the fault acts on"),
    SignalSpec("test/fault_on", "-", "test", "switch on (1) or off (0)"),
    SignalSpec("test/fault_value", "-", "test", "fault parameter, SI"),
    SignalSpec("test/echo_token", "-", "test", "echo request token (TEST_Echo)"),
    SignalSpec("stand/echo_token", "-", "test", "the emulator's echo of it (STAND_Echo)"),
)
#: the fast measurements of the KES stand (CAN)
KES_FAST_MEASUREMENTS: tuple[str, ...] = tuple(s.name for s in KES_STAND_SIGNALS[:10])
