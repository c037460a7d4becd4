"""The KES stand emulator: the KES stand model behind the KES stand's wire contract.

:class:`KesEmulator` plays the KES stand's I/O controller (DBC node ``STAND``
of ``config/can/kes.dbc``) and its Modbus gateway (``config/modbus/kes.yaml``)
in a process of its own (``rig emulate --stand-config config/stands/kes.yaml``)::

    emu = KesEmulator(load_kes_stand_config(path), kes_codec(), load_kes_register_map(),
                      can_channel="rig0", modbus_port=0, faults=["bearing_overheat=500"])
    emu.start(); emu.run(duration_s); emu.close()

It is :class:`sim_hw.emulator_core.EmulatorCore` — the loop, catch-up,
watchdog, orphan handling, CAN and Modbus sides of the A7V stand's emulator
(sim_hw/emulator.py describes them) — around :class:`stands.kes.model.KesStandModel`:

* **Physics against wall time**: whole 1 ms ticks of the model as the wall
  clock moves (a catch-up capped at 5 s).
* **CAN out**: the STAND frames at their cycle times (speeds, torques,
  powers 1 ms; housing 10 ms; temperatures and status 100 ms), values from
  the measurement path of :mod:`stands.kes.emulator_io` (seeded sensor noise,
  resolution, sensor faults, DBC saturation -> ``stand/fault_sensor``).
* **One compiled call per iteration**: the model's ticks, the measurement,
  the reported overspeed trip, the frames' values, their schedule and
  packing are :func:`stands.kes.tick.emulator_tick`; Python sends the
  datagram, pushes the Modbus registers at their poll periods and does
  what is rare (a trip's bookkeeping, the draws of a can_drop share, buffer
  refills).  The Python definition, the same frames bit for bit, is
  :class:`stands.kes.reference.KesEmulatorReference`.
* **CAN in**: ``RIG_Command`` -> drive and brake torque setpoints (clamped to
  the config's drive and brake maxima); ``RIG_Heartbeat`` -> the watchdog;
  ``TEST_FaultInjection`` -> :class:`stands.kes.faults.KesFaultSwitches`.
* **Modbus**: ``drive/enable`` (coil) and ``vacuum/pressure_setpoint``
  (clamped to ultimate..atmospheric pressure) written by the controller are
  applied; ``drive/current`` (estimate), ``drive/fault_code``,
  ``vacuum/pump_on``, ``io/estop`` and ``kes/containment_closed`` pushed at
  their poll periods.
* **Supervision**: heartbeat lost (the DBC's 50 ms), the e-stop, the
  containment open, a reported rotor speed above ``rotor.overspeed_trip_rpm``
  -> safe state: drive disabled (coil read back 0), drive torque 0; the rotor
  *coasts* (the emulator does not brake: the controller's safe-stop sequence
  brakes within the brake's rating, and the brake command stays accepted).
  Latched, ``STAND_Status`` SafeStop with the cause's flag, until an operator
  reset (``TEST_FaultInjection`` FaultId 255); the drive commands are refused
  meanwhile.
* **Faults** (config ``--faults``, ``--fault``, the test frame; see
  :mod:`stands.kes.faults`): ``vacuum_loss``, ``bearing_overheat=W``,
  ``vibration_rise=m/s``, ``brake_failure=share`` act on the physics (the
  model's fault inputs), the sensor and wire faults as on the A7V stand.

Not modelled (beyond what sim_hw/emulator.py lists): the servo drive's
current loop beyond the model's first-order torque lag, the vacuum pump's
own dynamics beyond the model's first-order pressure law, the e-stop's and
interlock's wiring (they are fault switches).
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
from stands.kes.model import COLUMNS, COMMANDS, KesStandModel
from stands.kes.params import KesStandConfig
from stands.kes import emulator_io as kes_io
from stands.kes import tick as kes_tick
from sim_hw.emulator_core import EmulatorCore
from sim_hw.emulator_tick import FrameColumn
from sim_hw.faults import FaultSwitches
from stands.kes.faults import KES_SENSORS, KesFaultSwitches

__all__ = ["KesEmulator"]

log = logging.getLogger("sim_hw.emulator")


class KesEmulator(EmulatorCore):
    """The KES stand's I/O controller and Modbus gateway around the KES stand model.

    Args:
        stand_cfg: Validated KES stand config (:func:`stands.kes.params.load_kes_stand_config`).
        codec: The KES DBC codec (:func:`stands.kes.profile.kes_codec`).
        register_map: The KES register map (:func:`stands.kes.profile.load_kes_register_map`).
        can_channel: python-can channel (for ``rig_unix`` a name or an absolute directory).
        modbus_port: TCP port; ``None`` the map's; ``0`` a free one.
        faults: :class:`~stands.kes.faults.KesFaultSwitches`, or fault specs; default none on.
        can_interface: python-can interface name.
        dt: Model tick [s].
        catchup_cap_s: Longest gap integrated in one catch-up [s].
        out: Where the ready and stop lines go.
        seed: Seed of the sensor noise.
    """

    MODEL_COMMANDS = COMMANDS
    LATCHED_COMMANDS = kes_io.LATCHED_COMMANDS
    ENABLE = "drive/enable"
    TRIPS = kes_io.TRIPS
    FLAGS = kes_io.FLAGS
    FAULTS_CLASS = KesFaultSwitches

    def __init__(self, stand_cfg: KesStandConfig, codec: CanCodec, register_map: RegisterMap,
                 can_channel: str, modbus_port: int | None = None,
                 faults: FaultSwitches | Iterable[str] | None = None,
                 *, can_interface: str = "rig_unix", dt: float = 1e-3, catchup_cap_s: float = 5.0,
                 out: Callable[[str], None] | None = None, seed: int = 1) -> None:
        if faults is not None and isinstance(faults, FaultSwitches) and not isinstance(faults, KesFaultSwitches):
            raise TypeError("the KES emulator needs KesFaultSwitches (stands/kes/faults.py)")
        super().__init__(stand_cfg, codec, register_map, can_channel, modbus_port, faults,
                         can_interface=can_interface, dt=dt, catchup_cap_s=catchup_cap_s, out=out)
        self.p_atm = stand_cfg.vacuum.atmospheric_pressure_Pa
        names = tuple(sig for _name, _p, sigs in self._tx for sig, _lo, _hi in sigs)   # CanSide._tx_names
        other = sorted(set(names) - set(KES_SENSORS) - set(kes_tick.STATUS))
        if other:
            raise ValueError(f"STAND frames carry {', '.join(other)}: neither a sensor nor STAND_Status")
        self._k = kes_tick.TickTables(stand_cfg, codec, {name: i for i, name in enumerate(names)}, seed)

    # ------------------------------------------------------------------ the model
    def _make_model(self) -> KesStandModel:
        return KesStandModel(self.cfg, self.dt)

    def _row_width(self) -> int:
        return len(COLUMNS)

    def _set_model(self, name: str, value: float) -> None:
        self.model.set_input(name, value)

    def _model_command(self, name: str) -> float:
        return self.model.input(name)

    def _clamp_command(self, name: str, value: float) -> float:
        return kes_io.clamp_command(self.cfg, name, value)

    # ------------------------------------------------------------------ faults and safety
    def _apply_fault_switches(self) -> None:
        self.model.set_inputs(self.faults.model_inputs())      # the physics faults and the interlock
        super()._apply_fault_switches()

    def _apply_safe_state(self) -> None:
        self.model.set_inputs(kes_io.STAND_SAFE_STATE)          # the rotor coasts; the brake is the controller's
        if "drive/enable" in self.map.signals and self.server.running:
            self.server.set_measurement("drive/enable", 0.0)   # the coil reads back what is applied

    def _supervise(self, now: int) -> None:
        super()._supervise(now)                                 # e-stop, heartbeat
        for cause in kes_io.input_trips(self.faults):
            self._trip(cause)

    # ------------------------------------------------------------------ the compiled iteration
    def _tx_setup(self) -> None:
        super()._tx_setup()
        rows = [(period, self._tx_due[name], self._tx_counter[name], self._tx_modulus[name], self._tx_k[name])
                for name, period, _sigs in self._tx]
        self._frames = np.array(rows, dtype=np.int64).reshape(-1, len(kes_tick.FRAME_COLUMNS))
        names = tuple(name for name, _p, _s in self._tx)
        self._tx_due = FrameColumn(self._frames, kes_tick.FR_DUE, names)
        self._tx_counter = FrameColumn(self._frames, kes_tick.FR_COUNTER, names)
        self._tx_rows = np.zeros(len(names), dtype=np.int64)
        self._bind()
        scratch = tuple(a.copy() if isinstance(a, np.ndarray) else a for a in self._args)
        kes_tick.emulator_tick(0, 0, self._state, 0, -1, 0.0, *scratch)   # loaded now (on copies), not in the loop

    def _bind(self) -> None:
        """The arrays of every :func:`~stands.kes.tick.emulator_tick` call (again when one is replaced; the
        kernel fills ``self._row`` in place)."""
        m, f, k, plan = self.model, self.faults, self._k, self._tx_plan
        self._args = (m.dt, m.substeps, m.y, m.u, m.params, m.acc, self._out, self._row,
                      k.sens, k.sint, k.noise, k.mst, k.v, f.sensor_state, f.switches, f.history, f.history_pos,
                      k.safe_idx, k.safe_val, k.odst, self._tx_vec, self._frames, self._tx_ks, self._tx_counters,
                      self._tx_rows, plan.frames, plan.sig_int, plan.sig_real, self._tx_buf, self._tx_codes)

    def _step(self, n: int, now: int) -> int:
        m = self.model
        stamp = time.time()
        with self.faults.lock:
            code = kes_tick.emulator_tick(n, m.tick_index, self._state, kes_io.flag_bits(self._flags), now, stamp,
                                          *self._args)
        m.tick_index += n
        if code > kes_tick.LOW:
            code = self._rare(code, stamp)
        if code:
            self._send_records(code * RECORD_SIZE)
        self._push_modbus(now=now)
        return n

    def _rare(self, code: int, stamp: float) -> int:
        """What the compiled iteration leaves to Python (its ``R_*`` bits); returns the records to send."""
        if code & (kes_tick.R_NOISE | kes_tick.R_HISTORY):
            self._k.rare(code, self.faults)
            self._bind()                        # (a grown latency ring is a new array)
        if code & kes_tick.R_SATURATED:
            self._n["sensor_saturated"] += 1
            self._flags["sensor"] = True
        if code & kes_tick.R_TRIP:
            self._trip("overspeed")             # the model's inputs and the frames have it already
        low = kes_tick.LOW
        dropped, errors = (code >> kes_tick.DROPPED_SHIFT) & low, (code >> kes_tick.ERRORS_SHIFT) & low
        if dropped:
            self._n["can_tx_dropped_fault"] += dropped
        if errors:
            self._n["can_tx_errors"] += errors
        return self._drop_and_pack(code & low, stamp) if code & kes_tick.R_DROP else code & low

    def _drop_and_pack(self, n: int, stamp: float) -> int:
        """0 < can_drop < 1: a draw per due frame (FaultSwitches.drop_frame), the rest packed; records packed."""
        ks, counters, keep = self._tx_ks, self._tx_counters, 0
        for i in range(n):
            if self.faults.drop_frame():
                self._n["can_tx_dropped_fault"] += 1
                continue
            ks[keep], counters[keep] = ks[i], counters[i]
            keep += 1
        plan = self._tx_plan
        size = pack_records(plan.frames, plan.sig_int, plan.sig_real, ks[:keep], self._tx_vec, counters[:keep],
                            stamp, self._tx_buf, self._tx_codes[:keep])
        bad = int((self._tx_codes[:keep] != PACK_OK).sum())
        if bad:
            self._n["can_tx_errors"] += bad
        return size // RECORD_SIZE

    # ------------------------------------------------------------------ reporting
    def _status_values(self) -> dict[str, float]:
        return kes_io.status_values(self._state, self._flags)

    def _modbus_values(self) -> dict[str, float]:
        m = self.model
        return kes_io.modbus_values(self._row, m.input("drive/enable"), m.input("vacuum/pressure_setpoint"),
                                    self.faults, self.p_atm)
