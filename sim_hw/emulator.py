"""The stand emulator: the stand model of models/ behind the stand's real wire contract.

:class:`Emulator` plays the stand's I/O controller (DBC node ``STAND``) and its
Modbus gateway, in a process of its own (``rig emulate``)::

    emu = Emulator(load_stand(path), CanCodec(dbc), load_register_map(rmap),
                   can_channel="rig0", modbus_port=0, faults=FaultSwitches(["freeze=hst/pressure"]))
    emu.start()          # CAN bus, Modbus server, model warmed up
    emu.run(duration_s)  # the loop, until request_stop() (signal handler) or the duration
    emu.close()          # safe state, bus closed, server stopped; returns the counters

What it does:

* **Physics against wall time.**  A loop with a 1 ms period (absolute deadlines
  on ``time.perf_counter_ns``; it waits for the next one on the CAN receive
  socket, so a frame that arrives between ticks is read and its command applied
  when it arrives) advances :class:`models.stand_model.StandModel`
  by the number of whole ticks the wall clock moved since start.  After a host
  stall it catches up by integrating the elapsed time in its normal, stable
  1 ms ticks (one call of the compiled tick loop); a catch-up longer than
  ``catchup_cap_s`` (5 s) is cut, the rest of the gap is skipped (model time
  then lags wall time) and counted.  Iterations more than 10 ms after the
  previous one are counted as ``stalls``.
* **CAN out.**  Every frame the DBC has the ``STAND`` node send is published
  at its ``GenMsgCycleTime`` (1 ms frames each tick, 100 ms frames every
  100 ms; after a stall one frame each, no burst) with its rolling counter.
  Values are the model's newest row (canonical names, SI) after the sensor
  faults; a value outside the DBC range saturates (like a transducer) and
  raises ``stand/fault_sensor``.
* **CAN in** (read in the loop, every iteration before the watchdog judges, and
  whenever a frame arrives while the loop waits for its next tick): ``RIG_Command`` → displacement setpoint (clamped to
  the A7V's k_min..k_max), relief valve active and setpoint (clamped to the
  valve's ``setpoint_max_bar``); ``RIG_Heartbeat`` → the watchdog;
  ``TEST_FaultInjection`` → :class:`sim_hw.faults.FaultSwitches`; ``TEST_Echo`` →
  answered at once with ``STAND_Echo`` carrying its token (``echoes``).  Counted:
  frames received, decode errors (unknown id, wrong length, other), repeated
  and skipped rolling counters, frames with a value outside the DBC range
  (refused whole: the previous command stays), frames of other STAND nodes
  (ignored); each bad kind is logged (rate-limited WARNING).  A repeated
  counter makes a command or heartbeat stale (not applied); the reaction to
  each kind is in :mod:`sim_hw.emulator_can`.
* **Modbus** (:class:`sim_hw.modbus_server.ModbusServer`, 127.0.0.1): measurements
  pushed at each register's poll period; writes of commands the model knows
  (``em/enable``, ``em/speed_setpoint`` — 0 runs the drive at its nominal
  frequency (the mains curve A22), > 0 moves its synchronous speed there (V/f,
  :func:`models.stand_a7v.em_drive_torque`) —, ``valve/px10_reverse``,
  ``valve/px06``) applied to the model.
  ``em/current`` is an estimate: ``em/enable * max(I_MAG, I_RATED * |a7v/torque| / M_N)``
  with I_RATED = 6.5 A and I_MAG = 2.5 A (a 3 kW, 400 V induction motor;
  the shaft torque the EM delivers is taken as the A7V's load torque).
  ``em/fault_code`` is 0, ``io/guard_closed`` 1, the temperatures are the stand
  config's ``fluid.temperature_K`` (winding: that plus ``WINDING_RISE_K``).
* **Supervision** (the I/O controller's own): once a heartbeat has been seen,
  no heartbeat with an advancing count for the DBC's timeout (parsed from the
  RIG_Heartbeat comment: 50 ms) → safe state; the e-stop (fault ``estop``) and
  a reported pressure or EM/KES1 speed above the stand config's limits
  (really, or forced by the ``overpressure``/``overspeed`` faults) → safe state.
  Safe state = ``em/enable`` 0 (also written back into the coil),
  ``valve/relief_active`` 0 (vented), ``a7v/displacement_setpoint`` k_min; STAND_Status
  says ``SafeStop`` with the cause's flag.  Flags and the safe state latch
  until an operator reset, which the emulator takes as ``TEST_FaultInjection``
  FaultId 255 (clear all); commands of the safe-state signals are refused
  meanwhile (``em/enable`` must be written again after the reset).  The
  watchdog judges what has arrived: every iteration first reads every queued
  frame; after the emulator's own loop stalled (> 10 ms) it also waits
  ``HB_GRACE_S`` (20 ms, two heartbeat periods) before judging, because
  heartbeats sent while it was descheduled may have found its 10-datagram
  queue full.
* **An orphaned emulator exits, safe first.**  Started by
  :class:`sim_hw.launcher.EmulatorProcess` (which sets ``RIG_EMULATE_PARENT_PID``
  to its own PID) the loop checks every ``PARENT_POLL_S`` (0.1 s) whether that
  process is still its parent.  Once it is gone (the controller was killed),
  the watchdog trips as always when the heartbeat stops; then the emulator
  stays in SafeStop for ``ORPHAN_LINGER_S`` (2 s: bus observers see the safe
  state) and stops as on SIGTERM (:meth:`close`: safe state, last status,
  exit 0).  If no heartbeat was ever seen (the controller died before it
  activated the stand) it stops after the linger time too; while another node
  keeps the heartbeat going it keeps running.  A pipe on stdout/stderr (its
  reader is gone with the parent) is pointed at /dev/null first.

What it does NOT model: CAN bus arbitration, bit timing and bus load (see
drivers/can_unix.py); the I/O controller's own latency and jitter (a command
is applied when it arrives and acts from the next tick on; measurements are sampled
at the tick they are sent); Modbus RS-485 timing (see sim_hw/modbus_server.py); the EM drive's
electrical behaviour (current limit, frequency ramps, slip compensation: the
EM is the model's torque polynomial, its synchronous speed shifted by the speed
command, switched by ``em/enable``); sensor noise,
filtering and quantisation other than the DBC's, unless injected as a fault;
the guard switch (always closed); thermal behaviour (temperatures constant);
the rig's heartbeat jitter beyond the timeout; stalls of this process itself
beyond what the catch-up and the grace time absorb.

The stand-independent part (lifecycle, loop, catch-up, commands, watchdog,
orphan handling, Modbus pushes) is :class:`sim_hw.emulator_core.EmulatorCore`,
shared with the KES stand's emulator (stands/kes/emulator.py); this module
holds what is the A7V/ZM44 + KES stand's.

**One compiled call per iteration**: the model's ticks, the sensor faults, the
overpressure / overspeed checks, the frames' values, their schedule and
packing are :func:`sim_hw.a7v_tick.emulator_tick`; Python sends the datagram,
pushes the Modbus registers at their poll periods and does what is rare (a
trip's bookkeeping, the draws of a can_drop share, a latency ring grown).
The Python definition, the same frames bit for bit, is
:class:`sim_hw.a7v_reference.EmulatorReference`.
"""
from __future__ import annotations

import logging
import time
from typing import Callable, Iterable

import numpy as np

from drivers.can_codec import CanCodec
from drivers.can_plan import PACK_OK
from drivers.can_records import RECORD_SIZE, pack_records
from drivers.modbus_map import RegisterMap
from models.stand_model import COL, COLUMNS, COMMANDS, StandModel
from models.stand_params import StandConfig
from foundation.units import to_si
from sim_hw import a7v_tick
from sim_hw.emulator_core import (  # noqa: F401  (re-exported: tests and the launcher use them from here)
    HB_GRACE_S, ORPHAN_LINGER_S, PARENT_ENV, PARENT_POLL_S, STALL_NS, STATE, EmulatorCore, _watched_parent,
    heartbeat_timeout_s,
)
from sim_hw.emulator_tick import FR_COUNTER, FR_DUE, FrameColumn
from sim_hw.faults import FaultSwitches

__all__ = ["Emulator", "STATE", "I_RATED_A", "I_MAG_A", "WINDING_RISE_K"]

log = logging.getLogger(__name__)

I_RATED_A = 6.5          # assumed rated current of the 3 kW EM [A]
I_MAG_A = 2.5            # assumed magnetising (no-load) current [A]
WINDING_RISE_K = 15.0    # assumed winding temperature above the oil [K]
_TRIPS = a7v_tick.TRIPS
_FLAGS = a7v_tick.FLAGS


class Emulator(EmulatorCore):
    """The A7V/ZM44 + KES stand's I/O controller and Modbus gateway around the stand model.

    Args:
        stand_cfg: Validated stand config (:func:`rig.simulate.load_stand`).
        codec: The DBC codec.
        register_map: The Modbus register map.
        can_channel: python-can channel (for ``rig_unix`` a name or an absolute directory).
        modbus_port: TCP port; ``None`` the map's; ``0`` a free one (see :attr:`modbus_address`).
        faults: Fault switches, or a list of fault specs (config); default none on.
        can_interface: python-can interface name (``rig_unix`` here; ``socketcan`` ...).
        dt: Model tick [s].
        catchup_cap_s: Longest gap integrated in one catch-up [s].
        out: Where the ready and stop lines go (one JSON object per line).
    """

    MODEL_COMMANDS = COMMANDS
    LATCHED_COMMANDS = ("em/enable", "valve/relief_active", "a7v/displacement_setpoint")
    ENABLE = "em/enable"
    TRIPS = _TRIPS
    FLAGS = _FLAGS

    def __init__(self, stand_cfg: StandConfig, codec: CanCodec, register_map: RegisterMap,
                 can_channel: str, modbus_port: int | None = None,
                 faults: FaultSwitches | Iterable[str] | None = None,
                 *, can_interface: str = "rig_unix", dt: float = 1e-3, catchup_cap_s: float = 5.0,
                 out: Callable[[str], None] | None = None) -> None:
        lim = stand_cfg.limits
        self.pressure_limit = to_si(lim.pressure_max_bar, "bar", "Pa")
        self.em_speed_limit = to_si(lim.em_speed_max_rpm, "rpm", "rad/s")
        self.kes1_speed_limit = to_si(lim.kes1_speed_max_rpm, "rpm", "rad/s")
        self.k_min, self.k_max = stand_cfg.a7v.k_min, stand_cfg.a7v.k_max
        self.relief_max = to_si(stand_cfg.relief_valve.setpoint_max_bar, "bar", "Pa")
        super().__init__(stand_cfg, codec, register_map, can_channel, modbus_port, faults,
                         can_interface=can_interface, dt=dt, catchup_cap_s=catchup_cap_s, out=out)
        names = tuple(sig for _name, _p, sigs in self._tx for sig, _lo, _hi in sigs)   # CanSide._tx_names
        other = sorted(set(names) - set(self.faults.SENSORS) - set(a7v_tick.STATUS))
        if other:
            raise ValueError(f"STAND frames carry {', '.join(other)}: neither a sensor nor STAND_Status")
        self._k = a7v_tick.TickTables({name: i for i, name in enumerate(names)}, COL, self.pressure_limit,
                                      self.em_speed_limit, self.kes1_speed_limit, type(self.faults))

    # ------------------------------------------------------------------ the model
    def _make_model(self) -> StandModel:
        return StandModel(self.cfg, self.dt)

    def _row_width(self) -> int:
        return len(COLUMNS)

    def _set_model(self, name: str, value: float) -> None:
        self.model.set_command(name, value)

    def _model_command(self, name: str) -> float:
        return self.model.command(name)

    def _clamp_command(self, name: str, value: float) -> float:
        if name == "a7v/displacement_setpoint":
            return min(max(value, self.k_min), self.k_max)
        if name == "valve/relief_setpoint":
            return min(max(value, 0.0), self.relief_max)
        if name in ("em/enable", "valve/relief_active", "valve/px10_reverse", "valve/px06"):
            return 1.0 if value >= 0.5 else 0.0
        return value

    def _apply_safe_state(self) -> None:
        self.model.set_command("em/enable", 0.0)
        self.model.set_command("valve/relief_active", 0.0)
        self.model.set_command("a7v/displacement_setpoint", self.k_min)
        if "em/enable" in self.map.signals and self.server.running:
            self.server.set_measurement("em/enable", 0.0)   # the coil reads back what is applied

    # ------------------------------------------------------------------ the compiled iteration
    def _tx_setup(self) -> None:
        super()._tx_setup()
        rows = [(period, self._tx_due[name], self._tx_counter[name], self._tx_modulus[name], self._tx_k[name],
                 *self._tx_slice[name]) for name, period, _sigs in self._tx]
        self._frames = np.array(rows, dtype=np.int64).reshape(-1, len(a7v_tick.A7V_FRAME_COLUMNS))
        names = tuple(name for name, _p, _s in self._tx)
        self._tx_due = FrameColumn(self._frames, FR_DUE, names)
        self._tx_counter = FrameColumn(self._frames, FR_COUNTER, names)
        self._tx_rows = np.zeros(len(names), dtype=np.int64)
        self._tx_rowbad = np.zeros(len(names), dtype=np.int64)
        self._bind()
        scratch = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in self._args)
        a7v_tick.emulator_tick(0, 0, self._state, 0, -1, 0.0, *scratch)   # loaded now (on copies), not in the loop

    def _bind(self) -> None:
        """The arrays of every :func:`~sim_hw.a7v_tick.emulator_tick` call (again when one is replaced; the
        kernel fills ``self._row`` in place)."""
        m, f, k, plan = self.model, self.faults, self._k, self._tx_plan
        self._args = (m.dt, m.substeps, m.jac_every, m.y, m.ws, m.u, m._du, m._ramp_left, m.params, m.acc, m.work,
                      m._scratch, self._out, self._row, k.ei, k.ef, k.sens, k.sint, k.mst, f.sensor_state,
                      f.switches, f.history, f.history_pos, k.odst, self._tx_vec, self._tx_lo, self._tx_hi,
                      self._tx_rowbad, self._frames, self._tx_ks, self._tx_counters, self._tx_rows,
                      plan.frames, plan.sig_int, plan.sig_real, self._tx_buf, self._tx_codes)

    def _step(self, n: int, now: int) -> int:
        m = self.model
        stamp = time.time()
        with self.faults.lock:
            code = a7v_tick.emulator_tick(n, m.tick_index, self._state, a7v_tick.flag_bits(self._flags), now,
                                          stamp, *self._args)
        m.tick_index += n
        if code > a7v_tick.LOW:
            code = self._rare(code, stamp)
        if code:
            self._send_records(code * RECORD_SIZE)
        self._push_modbus(now=now)
        return n

    def _rare(self, code: int, stamp: float) -> int:
        """What the compiled iteration leaves to Python (its ``R_*`` bits and fields); returns the records
        to send."""
        t = a7v_tick
        if code & t.R_HISTORY:
            self.faults.grow_history()
            self._k.mst[t.I_GROW] = 0
            self._bind()                        # (a grown latency ring is a new array)
        new = (code >> t.TRIP_SHIFT) & t.TRIP_BITS
        for cause in self.TRIPS:                # in the reference's order: overpressure, then overspeed
            if new & t.FLAG_BIT[cause]:
                self._trip(cause)
        low = t.LOW
        dropped, errors = (code >> t.DROPPED_SHIFT) & low, (code >> t.ERRORS_SHIFT) & low
        if dropped:
            self._n["can_tx_dropped_fault"] += dropped
        if errors:
            self._n["can_tx_errors"] += errors
        sat = (code >> t.SAT_SHIFT) & low
        records = code & low
        if code & t.R_DROP:
            records, sat = self._drop_and_pack(records, stamp)
        if sat:
            self._n["sensor_saturated"] += sat
            self._flags["sensor"] = True
        return records

    def _drop_and_pack(self, n: int, stamp: float) -> tuple[int, int]:
        """0 < can_drop < 1: a draw per due frame (FaultSwitches.drop_frame), the rest packed; returns the
        records packed and the values saturated in them."""
        ks, counters, rows, keep, sat = self._tx_ks, self._tx_counters, self._tx_rows, 0, 0
        for i in range(n):
            if self.faults.drop_frame():
                self._n["can_tx_dropped_fault"] += 1
                continue
            ks[keep], counters[keep] = ks[i], counters[i]
            sat += int(self._tx_rowbad[rows[i]])
            keep += 1
        plan = self._tx_plan
        size = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks[:keep], self._tx_vec, counters[:keep],
                            stamp, self._tx_buf, self._tx_codes[:keep])
        bad = int((self._tx_codes[:keep] != PACK_OK).sum())
        if bad:
            self._n["can_tx_errors"] += bad
        return size // RECORD_SIZE, sat

    # ------------------------------------------------------------------ reporting
    def _status_values(self) -> dict[str, float]:
        f = self._flags
        return {"stand/state": float(self._state),
                "stand/fault_overpressure": float(f["overpressure"]),
                "stand/fault_overspeed": float(f["overspeed"]),
                "stand/fault_estop": float(f["estop"]),
                "stand/fault_heartbeat_lost": float(f["heartbeat_lost"]),
                "stand/fault_sensor": float(f["sensor"])}

    def _modbus_values(self) -> dict[str, float]:
        row, m = self._row, self.model
        enable = m.command("em/enable")
        torque = abs(float(row[COL["a7v/torque"]]))
        current = enable * max(I_MAG_A, I_RATED_A * torque / self.cfg.em.nominal_torque_Nm)
        oil = self.cfg.fluid.temperature_K
        return {"em/drive_speed": float(row[COL["em/speed"]]), "em/current": current,
                "em/fault_code": 0.0, "io/estop": float(self.faults.estop), "io/guard_closed": 1.0,
                "valve/relief_active_fb": m.command("valve/relief_active"),
                "valve/relief_setpoint_fb": m.command("valve/relief_setpoint"),
                "oil/tank_temperature": oil, "oil/temperature": oil,
                "em/winding_temperature": oil + WINDING_RISE_K}
