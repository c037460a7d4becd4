"""What makes one stand differ from another on the wire: a small profile per stand kind.

:class:`~drivers.wire_stand.WireStand` is one class for every stand; the
profile chosen from the stand config's ``stand:`` key tells it the signal
table, the CAN command frame and the commands it carries (and their values
before the first write), the Modbus commands, the safe-state commands and
the heartbeat frame.  Everything else (frames, registers, ranges, cycle
times) comes from the DBC and the register map.

>>> profile_for("kes").command_frame
'RIG_Command'
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

from drivers.signals import SignalSpec

__all__ = ["StandProfile", "profile_for"]


@dataclass(frozen=True)
class StandProfile:
    """The stand-specific part of the wire stand.

    Attributes:
        name: The stand config's ``stand:`` key.
        signals: The stand's signal table (drivers/signals.py).
        command_frame: The CAN frame sent every :meth:`~drivers.stand.Stand.write`.
        can_commands: Its signals, with their values before the first write (SI).
        modbus_commands: Commands written over Modbus when they change.
        safe_commands: The safe state (SI); ``Stand.safe_commands``.
        safe_can_defaults: CAN commands the safe state always sets, to this value if the call does not
            name them (the other CAN commands change only when named, e.g. a brake torque held by
            ``hold_safe``).
        heartbeat_frame: The heartbeat frame (10 ms, see the DBC).
    """

    name: str
    signals: tuple[SignalSpec, ...]
    command_frame: str
    can_commands: Mapping[str, float]
    modbus_commands: tuple[str, ...]
    safe_commands: Mapping[str, float]
    safe_can_defaults: Mapping[str, float] = field(default_factory=dict)
    heartbeat_frame: str = "RIG_Heartbeat"


def profile_for(stand: str | None) -> StandProfile:
    """The profile of a stand config's ``stand:`` key: the registered stand's ``profile`` part
    (:func:`foundation.stand_registry.stand_kind`: a name no stand has is the default stand)."""
    from foundation.stand_registry import stand_kind

    return stand_kind(stand or "").part("profile")
