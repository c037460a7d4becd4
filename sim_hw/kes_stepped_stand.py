"""The KES stand on the stepped clock, in process: the KES emulator's plant and I/O controller without the wire.

:class:`KesSteppedStand` is a :class:`drivers.stand.Stand` for ``rig run --fast``
with KES cyclograms and for the characterisation round trip.  It is what
:class:`sim_hw.kes_emulator.KesEmulator` runs, minus the wire and the wall
clock:

* the plant: :class:`models.kes_stand_model.KesStandModel`, advanced by
  ``period`` in one compiled ``advance`` per :meth:`read`;
* the measurement path of :mod:`sim_hw.kes_io` (the emulator's code: seeded
  sensor noise, resolution, sensor faults, DBC saturation), once per read,
  then rounded to the DBC's bit as the CAN encoding would; the slow signals
  (``drive/current``, ``vacuum/pump_on``, ``io/estop``,
  ``kes/containment_closed`` ...) and ``STAND_Status`` every read too;
* the own supervision of the emulator (e-stop, containment open, reported
  overspeed, heartbeat lost after the DBC's timeout -> drive off, torque 0,
  the rotor coasts, latched; drive commands refused while latched; the brake
  stays commanded by the controller, :meth:`~drivers.stand.Stand.hold_safe`).
  The heartbeat is the writes of an active stand; after the safe state it
  stops, so the watchdog trips 50 ms later as on the wire.
  :meth:`operator_reset` clears the latch;
* the fault switches of :class:`sim_hw.kes_faults.KesFaultSwitches`, scheduled
  with :meth:`inject` at a run time, plus ``heartbeat_loss`` (the heartbeat no
  longer reaches the stand) and ``killed`` (nothing is refreshed, commands
  are not taken).

Ages are 0 except where a fault makes a signal stale: ``can_drop`` (each
fast signal's update lost with that probability, seeded; each signal counts
as its own frame), ``modbus_silence``/``modbus_exception`` (the slow signals
are not refreshed), ``killed`` (none is).  Deterministic for a seed.
"""
from __future__ import annotations

import math
import random
from typing import Mapping

import numpy as np

from drivers.can_codec import CanCodec
from drivers.kes_stand_profile import KES_SAFE_COMMANDS, kes_codec
from drivers.signals import KES_STAND_SIGNALS, SignalTable
from drivers.stand import Measurements, Stand
from models.kes_stand_model import COL, COLUMNS, KesStandModel
from models.kes_stand_params import KesStandConfig
from rig.errors import DriverError
from sim_hw import kes_io
from sim_hw.emulator_core import STATE, heartbeat_timeout_s
from sim_hw.kes_faults import KesFaultSwitches
from sim_hw.stepped_stand import FaultSchedule

__all__ = ["KesSteppedStand", "EXTRA_FAULTS"]

#: faults that are not switches of the emulator
EXTRA_FAULTS = ("heartbeat_loss", "killed")
_STATUS = ("stand/state", "stand/fault_overspeed", "stand/fault_estop", "stand/fault_heartbeat_lost",
           "stand/fault_sensor", "stand/fault_containment")
_SLOW = ("drive/current", "drive/fault_code", "vacuum/pump_on", "io/estop", "kes/containment_closed")
#: true plant quantities whose maximum after the first fault is recorded
TRUE = ("kes/speed", "kes/bearing_temp_de", "kes/bearing_temp_nde", "kes/housing_pressure", "kes/vibration")


class KesSteppedStand(FaultSchedule, Stand):
    """The KES stand with the emulator's I/O behaviour and fault switches, on the stepped clock.

    Args:
        cfg: Validated KES stand config.
        dt: The plant's tick [s]; ``period`` of :meth:`read` is rounded to whole ticks.
        seed: Seed of the sensor noise and of the frame-loss draws.
        codec: The KES DBC codec (ranges and bits); default ``config/can/kes.dbc``.

    Attributes:
        model: The plant (after :meth:`configure`).
        faults: The fault switches.
        flags: The latched STAND_Status flags.
        true_max: Maximum true value of :data:`TRUE` since the first fault.
    """

    safe_commands = KES_SAFE_COMMANDS

    def __init__(self, cfg: KesStandConfig, dt: float = 1e-3, seed: int = 1, codec: CanCodec | None = None):
        super().__init__(KES_STAND_SIGNALS)
        self.cfg = cfg
        self.dt = float(dt)
        self.codec = codec if codec is not None else kes_codec()
        self.faults = KesFaultSwitches(seed=seed)
        self.meas = kes_io.KesMeasurement(cfg, self.codec, self.faults, seed, wire_quantise=True)
        self.hb_timeout_s = heartbeat_timeout_s(self.codec)
        self.model: KesStandModel | None = None
        self._table = SignalTable(self.measured)
        self._ages = np.zeros(len(self.measured))
        idx = self._table.index
        self._fast = np.array([idx[n] for n in self.meas.names], dtype=np.int64)
        self._rng = random.Random(seed)
        self._buf = np.zeros((1, len(COLUMNS)))
        self.last_row = np.zeros(len(COLUMNS))
        self._schedule: list[tuple[float, str, str | None, float]] = []
        self._fault_version = -1
        self.killed = False
        self.hb_lost = False
        self._hb_last: float | None = None
        self._hb_on = False
        self.flags = dict.fromkeys(kes_io.FLAGS, False)
        self.t_fault: float | None = None
        self.true_max = {n: -math.inf for n in TRUE}

    # ------------------------------------------------------------------ faults
    def inject(self, t: float, kind: str, target: str | None = None, value: float = 1.0) -> None:
        """Switch fault ``kind`` (a KesFaultSwitches kind or one of :data:`EXTRA_FAULTS`) on at run time ``t``.

        Raises:
            ValueError: Unknown kind, or a sensor fault without a known target.
        """
        if kind not in EXTRA_FAULTS:
            KesFaultSwitches().set(kind, True, target, value)        # validate now, not mid-run
        FaultSchedule.inject(self, t, kind, target, value)

    def _switch(self, t: float) -> None:
        self._switch_due(t)
        if self.faults.version != self._fault_version and self.model is not None and not self.killed:
            self._fault_version = self.faults.version
            self.model.set_inputs(self.faults.model_inputs())

    @property
    def tripped(self) -> bool:
        """Whether the stand's own safe state is latched."""
        return any(self.flags[k] for k in kes_io.TRIPS)

    def _trip(self, cause: str) -> None:
        if not self.flags[cause]:
            first = not self.tripped
            self.flags[cause] = True
            if first:
                self.model.set_inputs(kes_io.STAND_SAFE_STATE)

    def operator_reset(self) -> None:
        """Clear the latched flags and every fault switch (the emulator's TEST FaultId 255)."""
        self.flags = dict.fromkeys(kes_io.FLAGS, False)
        self.faults.set("clear_all", True)
        self._hb_last = None
        self._switch(-math.inf)

    # ------------------------------------------------------------------ the Stand
    def _on_configure(self) -> None:
        self.model = KesStandModel(self.cfg, self.dt)
        self.model.warm_up()
        self._fault_version = -1
        self._switch(-math.inf)
        self.last_row = self.model.initial_row()
        self._report(0.0, self.last_row)
        self._ages[:] = 0.0

    def _on_activate(self) -> None:
        if self.tripped:
            raise DriverError("activate() refused: the stand reports SafeStop (latched until an operator reset)")
        self._hb_on, self._hb_last = True, None

    def _on_shutdown(self) -> None:
        self.model = None

    def _read(self, t: float, period: float) -> Measurements:
        self._switch(t)
        n = int(round(period / self.dt))
        if n > 0:
            if len(self._buf) < n:
                self._buf = np.zeros((n, len(COLUMNS)))
            self.model.advance(n, out=self._buf)
            self.last_row = self._buf[n - 1].copy()
        row = self.last_row
        if self.t_fault is not None:
            for name in TRUE:
                self.true_max[name] = max(self.true_max[name], float(row[COL[name]]))
        self._ages += period
        if not self.killed:
            self._report(t, row)
        return Measurements(self._table, self._ages)

    def _report(self, t: float, row: np.ndarray) -> None:
        values, saturated = self.meas.measure(row, t)
        if saturated:
            self.flags["sensor"] = True
        if self.meas.overspeed(values):
            self._trip("overspeed")
        for cause in kes_io.input_trips(self.faults):
            self._trip(cause)
        if self._hb_last is not None and t - self._hb_last > self.hb_timeout_s + 1e-9:
            self._trip("heartbeat_lost")
        vals, ages = self._table.values, self._ages
        drop = self.faults.can_drop
        for i, name in zip(self._fast, self.meas.names):
            if drop > 0.0 and (drop >= 1.0 or self._rng.random() < drop):
                continue
            vals[i] = values[name]
            ages[i] = 0.0
        if not drop >= 1.0:
            state = STATE["SafeStop"] if self.tripped else (
                STATE["Active"] if self.model.input("drive/enable") >= 0.5 else STATE["Standby"])
            self._set(kes_io.status_values(state, self.flags))
        if not (self.faults.modbus_silence or self.faults.modbus_exception):
            m = self.model
            self._set(kes_io.modbus_values(row, m.input("drive/enable"), m.input("vacuum/pressure_setpoint"),
                                           self.faults, self.cfg.vacuum.atmospheric_pressure_Pa))

    def _set(self, values: Mapping[str, float]) -> None:
        idx = self._table.index
        for name, value in values.items():
            i = idx[name]
            self._table.values[i] = value
            self._ages[i] = 0.0

    def _write(self, t: float, period: float, commands: Mapping[str, float]) -> None:
        if self.killed:
            return
        if self._hb_on and not self.hb_lost:
            self._hb_last = t                          # an active stand's writes carry the heartbeat
        tripped = self.tripped
        for name, value in commands.items():
            if name == "rig/heartbeat" or (tripped and name in kes_io.LATCHED_COMMANDS):
                continue                               # the driver owns the count; latched: refused
            self.model.set_input(name, kes_io.clamp_command(self.cfg, name, float(value)))

    def _safe_state(self, commands: Mapping[str, float]) -> None:
        if self.killed:
            return
        self._hb_on = False                            # the heartbeat stops: the watchdog trips 50 ms later
        for name, value in commands.items():
            self.model.set_input(name, kes_io.clamp_command(self.cfg, name, float(value)))
