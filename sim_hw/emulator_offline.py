"""An emulator without a wire or a wall clock, for the tests and the benchmarks of a compiled iteration.

:func:`start_offline` does what :meth:`sim_hw.emulator_core.EmulatorCore.start`
and the start of its ``run`` do, without a bus, a Modbus server or a wall
clock; :class:`RecordingBus` keeps the datagrams the emulator sends.  The
caller iterates with ``_apply_commands``, ``_supervise(now)`` and
``_step(n, now)``.  Nothing here runs in a rig.
"""
from __future__ import annotations

from sim_hw.emulator_core import STATE, EmulatorCore

__all__ = ["RecordingBus", "start_offline"]


class RecordingBus:
    """A stand-in for the ``rig_unix`` bus of an emulator: keeps every datagram of records it is sent."""

    def __init__(self) -> None:
        self.datagrams: list[bytes] = []

    def send_records(self, records) -> None:
        self.datagrams.append(bytes(records))


def start_offline(emu: EmulatorCore, t0_ns: int = 0) -> RecordingBus:
    """What :meth:`~sim_hw.emulator_core.EmulatorCore.start` and the start of ``run`` do, without a bus,
    a Modbus server or a wall clock: iterate with ``_apply_commands``, ``_supervise(now)`` and
    ``_step(n, now)`` (times in ns from ``t0_ns``).  Returns the bus."""
    emu.model.warm_up()
    emu._row = emu.model.initial_row()
    emu.bus = RecordingBus()
    emu._push_modbus(force=True, now=t0_ns)
    emu._apply_fault_switches()
    emu._tx_setup()
    for name in emu._tx_due:
        emu._tx_due[name] = t0_ns
    for period in emu._mb_due:
        emu._mb_due[period] = t0_ns
    emu._state = STATE["Standby"]
    return emu.bus
