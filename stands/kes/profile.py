"""The KES stand's wire contract in one place: safe state, CAN and Modbus contract, default files.

The KES flywheel characterisation stand (``config/stands/kes.yaml``) talks
over the same kind of wire as the A7V stand: fast signals on CAN
(``config/can/kes.dbc``), slow ones on Modbus TCP (``config/modbus/kes.yaml``),
mapped to the canonical names of :data:`drivers.signals.KES_STAND_SIGNALS`.

Command routing (one owner per command, DESIGN.md):

=========================== ============================== =========================
command                     carried by                     like on the A7V stand
=========================== ============================== =========================
``drive/torque_setpoint``   CAN ``RIG_Command``, every tick ``a7v/displacement_setpoint``
``brake/torque_setpoint``   CAN ``RIG_Command``, every tick ``valve/relief_setpoint``
``drive/enable``            Modbus coil (servo_drive)      ``em/enable``
``vacuum/pressure_setpoint`` Modbus holding float32         ``em/speed_setpoint``
``rig/heartbeat``           CAN ``RIG_Heartbeat``, 10 ms   the same
=========================== ============================== =========================

>>> codec = kes_codec()                                    # doctest: +SKIP
>>> rmap = load_kes_register_map()                         # doctest: +SKIP
"""
from __future__ import annotations

from pathlib import Path

from stands.kes.signals import KES_STAND_SIGNALS
from drivers.stand_profile import StandProfile

__all__ = ["KES_SAFE_COMMANDS", "KES_CAN_SIGNALS", "KES_CAN_COMMANDS", "KES_MODBUS_COMMANDS",
           "KES_MODBUS_SIGNALS", "KES_DBC", "KES_REGISTER_MAP", "KES_NOMINAL_PRESSURE_PA", "kes_codec",
           "load_kes_register_map", "KES_PROFILE"]

_CONFIG = Path(__file__).resolve().parents[2] / "config"
#: default contract files of the KES stand
KES_DBC = _CONFIG / "can" / "kes.dbc"
KES_REGISTER_MAP = _CONFIG / "modbus" / "kes.yaml"

#: the housing pressure the stand is characterised at (losses.reference_pressure_Pa of kes.yaml) [Pa]
KES_NOMINAL_PRESSURE_PA = 100.0

#: commands of the KES stand's safe state (SI): drive off, no drive torque, the brake released (the
#: controller's safe-stop sequence then brakes within the rating through Stand.hold_safe), the
#: vacuum held at its nominal pressure; the heartbeat is stopped by not sending it
KES_SAFE_COMMANDS: dict[str, float] = {
    "drive/enable": 0.0,
    "drive/torque_setpoint": 0.0,
    "brake/torque_setpoint": 0.0,
    "vacuum/pressure_setpoint": KES_NOMINAL_PRESSURE_PA,
}

#: commands carried by RIG_Command (CAN, every tick)
KES_CAN_COMMANDS: tuple[str, ...] = ("drive/torque_setpoint", "brake/torque_setpoint")
#: commands written over Modbus when they change
KES_MODBUS_COMMANDS: tuple[str, ...] = ("drive/enable", "vacuum/pressure_setpoint")

#: The KES stand's CAN contract: canonical signal -> (frame, sending node), checked by CanCodec
KES_CAN_SIGNALS: dict[str, tuple[str, str]] = {
    **{n: ("STAND_KES_Speeds", "STAND") for n in ("kes/speed", "drive/speed")},
    **{n: ("STAND_KES_Torques", "STAND") for n in ("kes/shaft_torque", "brake/torque")},
    **{n: ("STAND_KES_Powers", "STAND") for n in ("drive/power", "brake/power")},
    **{n: ("STAND_KES_Housing", "STAND") for n in ("kes/housing_pressure", "kes/vibration")},
    **{n: ("STAND_KES_Temperatures", "STAND") for n in ("kes/bearing_temp_de", "kes/bearing_temp_nde")},
    **{n: ("STAND_Status", "STAND") for n in (
        "stand/state", "stand/fault_overspeed", "stand/fault_estop", "stand/fault_heartbeat_lost",
        "stand/fault_sensor", "stand/fault_containment")},
    **{n: ("RIG_Command", "RIG") for n in KES_CAN_COMMANDS},
    "rig/heartbeat": ("RIG_Heartbeat", "RIG"),
    **{n: ("TEST_FaultInjection", "TEST") for n in (
        "test/fault_id", "test/fault_target", "test/fault_on", "test/fault_value")},
}
#: The KES stand's Modbus contract: the Modbus commands and the safety inputs
KES_MODBUS_SIGNALS: tuple[str, ...] = KES_MODBUS_COMMANDS + ("io/estop", "kes/containment_closed")


def kes_codec(path: str | Path | None = None):
    """The KES stand's DBC codec (:class:`drivers.can_codec.CanCodec`), contract checked.

    Args:
        path: The DBC file; default ``config/can/kes.dbc``.

    Raises:
        foundation.errors.ConfigError: Not a valid DBC, or the KES contract (:data:`KES_CAN_SIGNALS`) is not met.
    """
    from drivers.can_codec import CanCodec

    return CanCodec(KES_DBC if path is None else path, KES_STAND_SIGNALS, required=KES_CAN_SIGNALS)


def load_kes_register_map(path: str | Path | None = None):
    """The KES stand's Modbus register map, contract (:data:`KES_MODBUS_SIGNALS`) checked.

    Args:
        path: The YAML file; default ``config/modbus/kes.yaml``.

    Raises:
        foundation.errors.ConfigError: Naming the file, line and field (see :func:`drivers.modbus_map.load_register_map`).
    """
    from drivers.modbus_map import load_register_map

    return load_register_map(KES_REGISTER_MAP if path is None else path, required=KES_MODBUS_SIGNALS)


#: the KES flywheel characterisation stand
KES_PROFILE = StandProfile(
    name="kes", signals=KES_STAND_SIGNALS, command_frame="RIG_Command",
    can_commands={n: 0.0 for n in KES_CAN_COMMANDS}, modbus_commands=KES_MODBUS_COMMANDS,
    safe_commands=KES_SAFE_COMMANDS, safe_can_defaults={"drive/torque_setpoint": 0.0},
)
