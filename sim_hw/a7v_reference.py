"""The A7V emulator's iteration in Python: the definition the compiled iteration (sim_hw/a7v_tick.py) is held to.

:class:`EmulatorReference` is :class:`sim_hw.emulator.Emulator` as it ran
before its iteration was compiled, kept as the reference that the tests and
the benchmark run beside the compiled path (same faults and seed, same
commands and iteration times: the same datagrams bit for bit,
``tests/unit/sim_hw/test_a7v_tick.py``; ``tests/bench/test_bench_a7v_tick.py``
times both): an iteration is the model's ``advance``
(:meth:`models.stand_model.StandModel.advance`), then the generic publishing
of :meth:`sim_hw.emulator_can.CanSide._publish` -- :meth:`_measurements`
(a dict of the sensors from the newest row, the sensor faults of
:meth:`sim_hw.faults.FaultSwitches.filter`, the overpressure / overspeed
checks), the status values, the frame schedule in dicts with a draw per due
frame for can_drop, saturation, ``pack_records`` and the send.

Nothing here runs in a rig; start one offline with
:func:`sim_hw.emulator_offline.start_offline`.
"""
from __future__ import annotations

from models.stand_model import COL
from sim_hw.emulator import Emulator
from sim_hw.emulator_can import CanSide
from sim_hw.emulator_core import EmulatorCore

__all__ = ["EmulatorReference"]


class EmulatorReference(Emulator):
    """:class:`~sim_hw.emulator.Emulator` with the Python iteration (the module docstring)."""

    _tx_setup = CanSide._tx_setup              # the schedule in EmulatorCore's dicts
    _step = EmulatorCore._step                 # _advance, then CanSide._publish

    def _advance(self, n: int) -> int:
        k, _ = self.model.advance(n, self._out)
        if k > 0:
            self._row = self._out[k - 1]
        return k

    def _measurements(self) -> dict[str, float]:
        row = self._row
        values = {name: float(row[COL[name]]) for name in self.faults.SENSORS}
        self.faults.filter(self.model.t, values, pressure_limit=self.pressure_limit,
                           speed_limit=self.em_speed_limit)
        if values["hst/pressure"] > self.pressure_limit:
            self._trip("overpressure")
        if values["em/speed"] > self.em_speed_limit or values["kes1/speed"] > self.kes1_speed_limit:
            self._trip("overspeed")
        return values
