"""The emulated stand on the stepped clock, in process: the model, its I/O controller and the faults.

:class:`SteppedFaultStand` is the in-process model stand (:class:`drivers.model_stand.ModelStand`)
with what the emulator adds between the physics and the wire, so that the
fault campaign (``rig faults``) runs every fault switch of the emulator on
the stepped clock, deterministically, in CI:

* the slow signals the emulator serves over Modbus (``em/current``,
  ``io/estop``, ``io/guard_closed``; refreshed every :data:`MODBUS_PERIOD_S`)
  and its status report (``stand/state``, ``stand/fault_heartbeat_lost``;
  every :data:`STATUS_PERIOD_S`);
* the sensor faults of :class:`sim_hw.faults.FaultSwitches` (freeze, bias,
  latency, forced overpressure and overspeed), applied to the reported
  values exactly as the emulator applies them;
* transport faults as the controller sees them: ``can_drop`` — each fast
  signal's update is lost with that probability (every signal counts as its
  own frame: a simplification of the DBC's grouping), its age grows;
  ``modbus_silence`` and ``modbus_exception`` — the slow signals are not
  refreshed;
* the I/O controller's own supervision (sim_hw/emulator.py): the e-stop, a
  reported pressure or speed above the limits, or no heartbeat for
  :data:`HEARTBEAT_TIMEOUT_S` -> its safe state (EM off, relief vented,
  displacement minimum), latched, ``stand/state`` = 3 with the cause's flag;
* two faults that are not switches of the emulator: ``heartbeat_loss`` (the
  controller's heartbeat no longer reaches the stand) and ``killed`` (the
  emulator process is gone: no signal is refreshed any more, commands are
  not taken, the plant keeps the last commands — the worst case for a
  flywheel).

Faults are scheduled with :meth:`SteppedFaultStand.inject` at a run time.
The stand also records the *true* plant values after the fault (not the
faulted readings): :attr:`SteppedFaultStand.true_max` — what the campaign's
overshoot is judged on.
"""
from __future__ import annotations

import math
import random
from typing import Mapping

import numpy as np

from drivers.model_stand import ModelStand
from drivers.signals import A7V_ZM44_KES_SIGNALS, SignalTable
from drivers.stand import SAFE_COMMANDS, Measurements
from models.stand_model import COL
from models.stand_params import StandConfig
from sim_hw.emulator import I_MAG_A, I_RATED_A, STATE
from sim_hw.faults import SENSORS, FaultSwitches

__all__ = ["SteppedFaultStand", "MODBUS_PERIOD_S", "STATUS_PERIOD_S", "HEARTBEAT_TIMEOUT_S", "EXTRA_FAULTS"]

MODBUS_PERIOD_S = 0.05
STATUS_PERIOD_S = 0.1
HEARTBEAT_TIMEOUT_S = 0.05
RPM = math.pi / 30.0
SLOW = ("em/current", "io/estop", "io/guard_closed")
STATUS = ("stand/state", "stand/fault_heartbeat_lost")
EXTRA_FAULTS = ("heartbeat_loss", "killed")
#: true plant quantities whose maximum after the fault is recorded
TRUE = ("hst/pressure", "em/speed", "kes1/speed")


class FaultSchedule:
    """Faults switched on at given run times, for a stepped stand: ``killed`` (nothing refreshed,
    commands not taken), ``heartbeat_loss`` (the heartbeat no longer reaches the stand) or a switch of
    ``self.faults``.  The stand sets ``_schedule = []``, ``killed``, ``hb_lost``, ``t_fault`` and ``faults``."""

    def inject(self, t: float, kind: str, target: str | None = None, value: float = 1.0) -> None:
        """Switch fault ``kind`` (a fault switch or one of :data:`EXTRA_FAULTS`) on at run time ``t``."""
        self._schedule.append((t, kind, target, value))
        self._schedule.sort(key=lambda x: x[0])

    def _switch_due(self, t: float) -> None:
        """Switch on every fault due at run time ``t``."""
        while self._schedule and self._schedule[0][0] <= t + 1e-12:
            _t, kind, target, value = self._schedule.pop(0)
            self.t_fault = t if self.t_fault is None else self.t_fault
            if kind == "killed":
                self.killed = True
            elif kind == "heartbeat_loss":
                self.hb_lost = True
            else:
                self.faults.set(kind, True, target, value)


class SteppedFaultStand(FaultSchedule, ModelStand):
    """The in-process stand with the emulator's I/O behaviour and fault switches (stepped clock).

    Args:
        cfg: validated stand configuration.
        dt: the plant's tick [s].
        seed: seed of the frame-loss draws (reproducible cases).
    """

    def __init__(self, cfg: StandConfig, dt: float = 1e-3, seed: int = 1):
        super().__init__(cfg, dt)
        extra = tuple(s for s in A7V_ZM44_KES_SIGNALS if s.name in SLOW + STATUS)
        self.measured = self.measured + extra
        self._table = SignalTable(self.measured)
        self._ages = np.zeros(len(self.measured))
        self._fast = [i for i, s in enumerate(self.measured) if s.name in COL]
        self._names = [s.name for s in self.measured]
        self._idx = {n: i for i, n in enumerate(self._names)}
        self.faults = FaultSwitches(seed=seed)
        self._rng = random.Random(seed)
        self._schedule: list[tuple[float, str, str | None, float]] = []
        self.killed = False
        self.hb_lost = False                  # the heartbeat no longer reaches the stand
        self._hb_last = None
        self.flags = {"overpressure": False, "overspeed": False, "estop": False, "heartbeat_lost": False}
        self.t_fault: float | None = None
        self.true_max = {n: -math.inf for n in TRUE}
        lim = cfg.limits
        self.p_lim, self.w_em_lim, self.w_k1_lim = (lim.pressure_max_bar * 1e5, lim.em_speed_max_rpm * RPM,
                                                    lim.kes1_speed_max_rpm * RPM)
        self._t_modbus = self._t_status = -math.inf

    # ------------------------------------------------------------------ faults
    def _switch(self, t: float) -> None:
        self._switch_due(t)

    @property
    def tripped(self) -> bool:
        return any(self.flags.values())

    def _trip(self, cause: str) -> None:
        if not self.flags[cause]:
            first = not self.tripped
            self.flags[cause] = True
            if first:
                for name, value in SAFE_COMMANDS.items():
                    self.model.set_command(name, value)

    # ------------------------------------------------------------------ the Stand
    def _on_configure(self) -> None:
        from models.stand_model import StandModel

        self.model = StandModel(self.cfg, self.dt)
        self.model.warm_up()
        self.last_row = self.model.initial_row()
        self._table.values[:] = np.nan
        self._ages[:] = math.inf                       # nothing received yet

    def _advance(self, period: float) -> None:
        n = int(round(period / self.dt))
        if n > 0:
            if len(self._buf) < n:
                self._buf = np.zeros((n, len(COL)))
            k, _ = self.model.advance(n, self._buf)
            self.last_row = self._buf[k - 1].copy()

    def _read(self, t: float, period: float) -> Measurements:
        self._switch(t)
        self._advance(period)                          # the plant; its true values in last_row
        row = self.last_row
        if self.t_fault is not None:
            for n in TRUE:
                self.true_max[n] = max(self.true_max[n], float(row[COL[n]]))
        self._ages += period
        if self.killed:
            return Measurements(self._table, self._ages)
        values = {n: float(row[COL[n]]) for n in SENSORS}
        self.faults.filter(t, values, pressure_limit=self.p_lim, speed_limit=self.w_em_lim)
        self._supervise(t, values)
        drop = self.faults.can_drop
        for i in self._fast:
            name = self._names[i]
            if drop > 0.0 and (drop >= 1.0 or self._rng.random() < drop):
                continue
            self._table.values[i] = values.get(name, float(row[COL[name]]))
            self._ages[i] = 0.0
        if t - self._t_status >= STATUS_PERIOD_S - 1e-9 and not drop >= 1.0:
            self._t_status = t
            self._set("stand/state", float(STATE["SafeStop"] if self.tripped else STATE["Active"]))
            self._set("stand/fault_heartbeat_lost", float(self.flags["heartbeat_lost"]))
        silent = self.faults.modbus_silence or self.faults.modbus_exception
        if t - self._t_modbus >= MODBUS_PERIOD_S - 1e-9 and not silent:
            self._t_modbus = t
            enable = self.model.command("em/enable")
            torque = abs(float(row[COL["a7v/torque"]]))
            self._set("em/current", enable * max(I_MAG_A, I_RATED_A * torque / self.cfg.em.nominal_torque_Nm))
            self._set("io/estop", float(self.faults.estop))
            self._set("io/guard_closed", 1.0)
        return Measurements(self._table, self._ages)

    def _set(self, name: str, value: float) -> None:
        i = self._idx[name]
        self._table.values[i] = value
        self._ages[i] = 0.0

    def _supervise(self, t: float, values: Mapping[str, float]) -> None:
        if self.faults.estop:
            self._trip("estop")
        if values["hst/pressure"] > self.p_lim:
            self._trip("overpressure")
        if values["em/speed"] > self.w_em_lim or values["kes1/speed"] > self.w_k1_lim:
            self._trip("overspeed")
        if self._hb_last is not None and t - self._hb_last > HEARTBEAT_TIMEOUT_S:
            self._trip("heartbeat_lost")

    def _write(self, t: float, period: float, commands: Mapping[str, float]) -> None:
        if self.killed:
            return
        if not self.hb_lost:
            self._hb_last = t                          # an active stand's writes carry the heartbeat
        for name, value in commands.items():
            if self.tripped and name in SAFE_COMMANDS:
                continue                               # latched: the safe-state signals are refused
            self.model.set_command(name, value)

    def _safe_state(self, commands: Mapping[str, float]) -> None:
        if self.killed:
            return
        super()._safe_state(commands)
        self._hb_last = None                           # the heartbeat stops: the stand's watchdog disarms
