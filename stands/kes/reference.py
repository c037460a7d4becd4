"""The KES stand's sensor path in Python: the definition the compiled tick (stands/kes/tick.py) is held to.

This is the code the KES emulator and its stepped twin ran before their
tick was compiled, kept as the reference that tests and the benchmark run
beside the compiled path (same seed, same faults, same commands: the same
values bit for bit, ``tests/unit/sim_hw/test_kes_tick.py``;
``tests/bench/test_bench_kes_tick.py`` times both):

* :class:`KesMeasurementReference` -- per sample, the true values of the
  model's row, then per signal Gaussian noise (a seeded ``numpy`` Generator,
  ten draws per sample), quantisation to the sensor's resolution on the DBC's
  grid, the sensor faults of :meth:`sim_hw.faults.FaultSwitches.filter`
  (latency, freeze, bias, forced overspeed), saturation at the DBC range,
  and with ``wire_quantise`` rounding to the DBC's bit;
* :class:`KesSteppedStandReference` -- :class:`stands.kes.stepped_stand.KesSteppedStand`
  with its read done by the model's ``advance`` and the measurement above,
  the supervision, the drops and the slow signals in Python;
* :class:`KesEmulatorReference` -- :class:`stands.kes.emulator.KesEmulator`
  with an iteration of the model's ``advance``, the measurement above and
  the generic publishing of :meth:`sim_hw.emulator_can.CanSide._publish`
  (the frame schedule in dicts, a draw per due frame for can_drop).

:func:`start_offline` starts an emulator without a bus or a Modbus server
(:class:`RecordingBus` keeps the datagrams), for the tests and the benchmark
(sim_hw/emulator_offline.py, re-exported here).
Nothing here runs in a rig.
"""
from __future__ import annotations

from typing import Mapping

import numpy as np

from drivers.can_codec import CanCodec
from stands.kes.model import COL
from stands.kes.params import RPM, KesStandConfig, sensor_noise
from stands.kes import emulator_io as kes_io
from sim_hw.emulator_can import CanSide
from sim_hw.emulator_core import STATE, EmulatorCore
from sim_hw.emulator_offline import RecordingBus, start_offline  # noqa: F401  (re-exported: tests use them here)
from stands.kes.emulator import KesEmulator
from stands.kes.faults import KES_SENSORS, KesFaultSwitches
from stands.kes.stepped_stand import TRUE, KesSteppedStand

__all__ = ["KesMeasurementReference", "KesSteppedStandReference", "KesEmulatorReference", "RecordingBus",
           "start_offline"]


class KesMeasurementReference:
    """What the KES stand's sensors and transmitters report for a model row (see the module docstring).

    Args:
        cfg: The validated KES stand config (noise, resolutions, overspeed trip).
        codec: The KES DBC codec (signal ranges and bits).
        faults: The fault switches whose sensor faults apply.
        seed: Seed of the noise generator (the same seed, the same draws).
        wire_quantise: Also round to the DBC's bit (the stepped stand; the emulator's CAN encoding does it).
    """

    def __init__(self, cfg: KesStandConfig, codec: CanCodec, faults: KesFaultSwitches, seed: int = 1,
                 wire_quantise: bool = False) -> None:
        self.faults = faults
        self.names: tuple[str, ...] = KES_SENSORS
        self.cols = np.array([COL[n] for n in self.names], dtype=np.int64)
        noise = sensor_noise(cfg)
        self.std = np.array([noise.get(n, (0.0, 0.0))[0] for n in self.names])
        self.res = np.array([noise.get(n, (0.0, 0.0))[1] for n in self.names])
        sig = [codec.signal(n) for n in self.names]
        self.lo = np.array([s.minimum_si for s in sig])
        self.hi = np.array([s.maximum_si for s in sig])
        self.bit = np.array([s.resolution_si for s in sig])
        self.grid0 = np.array([kes_io.dbc_grid0(codec, n) for n in self.names])      # SI value of raw 0
        self.rng = np.random.default_rng(seed)
        self.wire_quantise = bool(wire_quantise)
        self.speed_trip = cfg.rotor.overspeed_trip_rpm * RPM
        self.saturations = 0

    def measure(self, row: np.ndarray, t: float) -> tuple[dict[str, float], bool]:
        """The reported values of one sample.

        Args:
            row: The model's log row (``stands.kes.model.COLUMNS``).
            t: Its time [s] (monotonic; the sensor latency fault's clock).

        Returns:
            ``({signal: SI value}, saturated)``; ``saturated``: a value was at the DBC range's end.
        """
        v = row[self.cols] + self.std * self.rng.standard_normal(len(self.names))
        q = self.res > 0.0
        v[q] = self.grid0[q] + np.round((v[q] - self.grid0[q]) / self.res[q]) * self.res[q]
        values = dict(zip(self.names, v.tolist()))
        self.faults.filter(t, values, speed_limit=self.speed_trip)
        v = np.fromiter((values[n] for n in self.names), float, len(self.names))
        bad = ~((v >= self.lo) & (v <= self.hi))                          # also NaN
        saturated = bool(bad.any())
        if saturated:
            self.saturations += int(bad.sum())
            v = np.where(np.isnan(v), self.lo, np.clip(v, self.lo, self.hi))
        if self.wire_quantise:
            b = self.bit > 0.0
            v[b] = self.grid0[b] + np.round((v[b] - self.grid0[b]) / self.bit[b]) * self.bit[b]
        return dict(zip(self.names, v.tolist())), saturated

    def overspeed(self, values: Mapping[str, float]) -> bool:
        """Whether the reported rotor speed is above the overspeed trip."""
        return values["kes/speed"] > self.speed_trip


class KesSteppedStandReference(KesSteppedStand):
    """:class:`~stands.kes.stepped_stand.KesSteppedStand` with the Python read (the module docstring)."""

    def __init__(self, cfg: KesStandConfig, dt: float = 1e-3, seed: int = 1, codec: CanCodec | None = None):
        super().__init__(cfg, dt, seed, codec)
        self.meas = KesMeasurementReference(cfg, self.codec, self.faults, seed, wire_quantise=True)
        self._fast = np.array([self._table.index[n] for n in self.meas.names], dtype=np.int64)

    def _tick(self, t: float, n: int, period: float, track: bool, killed: bool) -> None:
        if n > 0:
            self.model.advance(n, out=self._buf)
            self.last_row[:] = self._buf[n - 1]
        row = self.last_row
        if track:
            for k, name in enumerate(TRUE):
                self._true_max[k] = max(self._true_max[k], float(row[COL[name]]))
        self._ages += period
        if not killed:
            self._report(t, row)

    def _trip(self, flags: dict[str, bool], cause: str) -> None:
        if not flags[cause]:
            first = not any(flags[k] for k in kes_io.TRIPS)
            flags[cause] = True
            if first:
                self.model.set_inputs(kes_io.STAND_SAFE_STATE)

    def _report(self, t: float, row: np.ndarray) -> None:
        flags = self.flags
        values, saturated = self.meas.measure(row, t)
        if saturated:
            flags["sensor"] = True
        if self.meas.overspeed(values):
            self._trip(flags, "overspeed")
        for cause in kes_io.input_trips(self.faults):
            self._trip(flags, cause)
        if self._hb_last is not None and t - self._hb_last > self.hb_timeout_s + 1e-9:
            self._trip(flags, "heartbeat_lost")
        self._bits = kes_io.flag_bits(flags)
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
            self._set(kes_io.status_values(state, flags))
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


class KesEmulatorReference(KesEmulator):
    """:class:`~stands.kes.emulator.KesEmulator` with the Python iteration (the module docstring)."""

    def __init__(self, *args, seed: int = 1, **kwargs) -> None:
        super().__init__(*args, seed=seed, **kwargs)
        self.meas = KesMeasurementReference(self.cfg, self.codec, self.faults, seed)

    _tx_setup = CanSide._tx_setup              # the schedule in EmulatorCore's dicts
    _step = EmulatorCore._step                 # _advance, then CanSide._publish

    def _advance(self, n: int) -> int:
        self.model.advance(n, out=self._out)
        self._row = self._out[n - 1]
        return n

    def _measurements(self) -> dict[str, float]:
        values, saturated = self.meas.measure(self._row, self.model.t)
        if saturated:
            self._n["sensor_saturated"] += 1
            self._flags["sensor"] = True
        if self.meas.overspeed(values):
            self._trip("overspeed")
        return values
