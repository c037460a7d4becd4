"""The KES stand on the stepped clock, in process: the KES emulator's plant and I/O controller without the wire.

:class:`KesSteppedStand` is a :class:`drivers.stand.Stand` for ``rig run --fast``
with KES cyclograms and for the characterisation round trip.  It is what
:class:`stands.kes.emulator.KesEmulator` runs, minus the wire and the wall
clock:

* the plant: :class:`stands.kes.model.KesStandModel`, advanced by
  ``period`` in one compiled ``advance`` per :meth:`read`;
* the measurement path of :mod:`stands.kes.emulator_io` (the emulator's: seeded
  sensor noise, resolution, sensor faults, DBC saturation), once per read,
  then rounded to the DBC's bit as the CAN encoding would; the slow signals
  (``drive/current``, ``vacuum/pump_on``, ``io/estop``,
  ``kes/containment_closed`` ...) and ``STAND_Status`` every read too;
  the model's ticks and all of this are one compiled call per read
  (:func:`stands.kes.tick.stepped_tick`; the Python definition, bit for bit
  the same, is :class:`stands.kes.reference.KesSteppedStandReference`);
* the own supervision of the emulator (e-stop, containment open, reported
  overspeed, heartbeat lost after the DBC's timeout -> drive off, torque 0,
  the rotor coasts, latched; drive commands refused while latched; the brake
  stays commanded by the controller, :meth:`~drivers.stand.Stand.hold_safe`).
  The heartbeat is the writes of an active stand; after the safe state it
  stops, so the watchdog trips 50 ms later as on the wire.
  :meth:`operator_reset` clears the latch;
* the fault switches of :class:`stands.kes.faults.KesFaultSwitches`, scheduled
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
from stands.kes.profile import KES_SAFE_COMMANDS, kes_codec
from drivers.signals import SignalTable
from stands.kes.signals import KES_STAND_SIGNALS
from drivers.stand import Measurements, Stand
from stands.kes.model import COL, COLUMNS, KesStandModel
from stands.kes.params import KesStandConfig
from foundation.errors import DriverError
from stands.kes import emulator_io as kes_io
from stands.kes import tick as kes_tick
from sim_hw.emulator_core import heartbeat_timeout_s
from stands.kes.faults import KES_SENSORS, KesFaultSwitches
from sim_hw.stepped_stand import FaultSchedule

__all__ = ["KesSteppedStand", "EXTRA_FAULTS"]

#: faults that are not switches of the emulator
EXTRA_FAULTS = ("heartbeat_loss", "killed")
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
        last_row: The model's newest log row.
    """

    safe_commands = KES_SAFE_COMMANDS

    def __init__(self, cfg: KesStandConfig, dt: float = 1e-3, seed: int = 1, codec: CanCodec | None = None):
        super().__init__(KES_STAND_SIGNALS)
        self.cfg = cfg
        self.dt = float(dt)
        self.codec = codec if codec is not None else kes_codec()
        self.faults = KesFaultSwitches(seed=seed)
        self.hb_timeout_s = heartbeat_timeout_s(self.codec)
        self.model: KesStandModel | None = None
        self._table = SignalTable(self.measured)
        self._ages = np.zeros(len(self.measured))
        self._k = kes_tick.TickTables(cfg, self.codec, self._table.index, seed, stepped=True,
                                      hb_timeout_s=self.hb_timeout_s)
        self._rng = random.Random(seed)
        self._u01 = np.zeros(len(KES_SENSORS))
        self._buf = np.zeros((1, len(COLUMNS)))
        self.last_row = np.zeros(len(COLUMNS))
        self._schedule: list[tuple[float, str, str | None, float]] = []
        self._fault_version = -1
        self.killed = False
        self.hb_lost = False
        self._hb_last: float | None = None
        self._hb_on = False
        self._bits = 0
        self.t_fault: float | None = None
        self._true_cols = np.array([COL[n] for n in TRUE], dtype=np.int64)
        self._true_max = np.full(len(TRUE), -math.inf)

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
    def flags(self) -> dict[str, bool]:
        """The latched STAND_Status flags."""
        return kes_io.flag_dict(self._bits)

    @property
    def tripped(self) -> bool:
        """Whether the stand's own safe state is latched."""
        return bool(self._bits & kes_io.TRIP_BITS)

    @property
    def true_max(self) -> dict[str, float]:
        """Maximum true value of :data:`TRUE` since the first fault."""
        return dict(zip(TRUE, self._true_max.tolist()))

    def operator_reset(self) -> None:
        """Clear the latched flags and every fault switch (the emulator's TEST FaultId 255)."""
        self._bits = 0
        self.faults.set("clear_all", True)
        self._hb_last = None
        self._switch(-math.inf)

    # ------------------------------------------------------------------ the Stand
    def _on_configure(self) -> None:
        self.model = KesStandModel(self.cfg, self.dt)
        self.model.warm_up()
        self._fault_version = -1
        self._switch(-math.inf)
        self.last_row[:] = self.model.initial_row()
        self._bind()
        self._tick(0.0, 0, 0.0, track=False, killed=False)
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
        if len(self._buf) < n:
            self._buf = np.zeros((n, len(COLUMNS)))
            self._bind()
        self._tick(t, n, period, self.t_fault is not None, self.killed)
        return Measurements(self._table, self._ages)

    def _bind(self) -> None:
        """The arrays of every :func:`~stands.kes.tick.stepped_tick` call (again when one is replaced)."""
        m, f, k = self.model, self.faults, self._k
        self._args = (m.dt, m.substeps, m.y, m.u, m.params, m.acc, self._buf, self.last_row,
                      k.sens, k.sint, k.noise, k.mst, k.v, f.sensor_state, f.switches, f.history, f.history_pos,
                      self._u01, k.io, k.safe_idx, k.safe_val, k.odst, self._table.values, self._ages,
                      self._true_cols, self._true_max)

    def _tick(self, t: float, n: int, period: float, track: bool, killed: bool) -> None:
        """``n`` model ticks, then the report at ``t`` unless ``killed``: one compiled call (stands/kes/tick.py)."""
        m, f = self.model, self.faults
        if 0.0 < f.can_drop < 1.0 and not killed:
            u01 = self._u01
            for i in range(len(u01)):
                u01[i] = self._rng.random()
        code = kes_tick.stepped_tick(n, m.tick_index, t, period, killed, track,
                                     math.nan if self._hb_last is None else self._hb_last, self._bits, *self._args)
        m.tick_index += n
        self._bits = code & kes_tick.LOW
        if code > kes_tick.LOW:
            self._k.rare(code, f)
            self._bind()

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
