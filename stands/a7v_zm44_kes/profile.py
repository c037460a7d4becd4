"""The A7V/ZM44 + KES stand's wire profile (its ``profile`` part; drivers/stand_profile.py)."""
from __future__ import annotations

from drivers.signals import A7V_ZM44_KES_SIGNALS
from drivers.stand import SAFE_COMMANDS
from drivers.stand_profile import StandProfile

__all__ = ["A7V_PROFILE"]

#: the A7V/ZM44 + KES stand (the behaviour WireStand always had)
A7V_PROFILE = StandProfile(
    name="a7v_zm44_kes", signals=A7V_ZM44_KES_SIGNALS, command_frame="RIG_Command",
    can_commands={"a7v/displacement_setpoint": SAFE_COMMANDS["a7v/displacement_setpoint"],
                  "valve/relief_active": 0.0, "valve/relief_setpoint": 0.0},
    modbus_commands=("em/enable", "em/speed_setpoint", "valve/px10_reverse", "valve/px06"),
    safe_commands=SAFE_COMMANDS,
    safe_can_defaults={"a7v/displacement_setpoint": SAFE_COMMANDS["a7v/displacement_setpoint"],
                       "valve/relief_active": 0.0},
)
