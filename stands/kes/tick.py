"""One tick of the KES stand's I/O controller as one compiled call: the emulator's iteration, the stepped read.

What :mod:`stands.kes.emulator_io` describes, for one tick, in numba kernels:

* :func:`emulator_tick` (:class:`stands.kes.emulator.KesEmulator`, every loop
  iteration): the model's ticks of the iteration
  (:func:`stands.kes.model_kernels.run_ticks`), the sensor path (:func:`measure_into`),
  the reported overspeed trip, the values of the STAND frames (sensors and
  ``STAND_Status``), which frames are due now with their rolling counters
  (the schedule of :meth:`sim_hw.emulator_can.CanSide._publish`: a frame's
  next due time is its last plus its cycle time, or now plus its cycle time
  after a stall) and the due frames packed as ``rig_unix`` records
  (:func:`drivers.can_records.pack_records`).
* :func:`stepped_tick` (:class:`stands.kes.stepped_stand.KesSteppedStand`,
  every read): the model's ticks of the read period, the largest true values
  after a fault, the ages, the sensor path rounded to the DBC's bit, the
  stand's own supervision (reported overspeed, e-stop, containment open,
  heartbeat lost) and the signal table's values: the fast signals (each lost
  with the can_drop probability), ``STAND_Status``, the Modbus registers.

The sensor path per sensor ``i``, in the order of the Python reference
(:class:`stands.kes.reference.KesMeasurementReference`)::

    x = row[col] + std z                   z: the next row of the noise buffer (numpy's Generator)
    x = g0 + rint((x - g0) / res) res      (res > 0: the sensor's resolution on the DBC's grid from g0)
    latency, freeze, bias, forced reading  (sim_hw.faults.FaultSwitches.filter; the arrays of KesFaultSwitches)
    saturation at [lo, hi] (NaN -> lo)     the stand's sensor flag (the emulator counts it)
    x = g0 + rint((x - g0) / bit) bit      (bit > 0: the stepped stand rounds to the DBC's bit)

The same operations in the same order on the same doubles as the reference
(numba compiles without fast-math, so ``a + b c`` is not fused, and numpy's
``round`` is ``rint``): the values are equal bit for bit.  The noise is
numpy's: :class:`TickTables` draws rows of standard normals from the seeded
Generator into a buffer, the stream the reference draws ten at a time (numba's
own Generator support draws the same numbers, but unboxing one costs ~10 µs a
call).  What stays in Python is rare and returned as ``R_*`` bits: refilling
the buffer, growing a latency ring, the emulator's bookkeeping of a trip, and
the draws of a can_drop share strictly between 0 and 1 (Python's ``random``,
as the reference).

Layouts: the sensor table ``sens`` (rows ``M_*``, a column per sensor) and
``sint`` (rows ``L_*``), the int state ``mst`` (``I_*``), the constants ``io``
(``IO_*``), the destinations ``odst`` (:data:`STATUS`, then :data:`MODBUS`),
the flags as the bits of :data:`stands.kes.emulator_io.FLAG_BIT`, the emulator's frame
table ``frames`` (a row per STAND frame, columns ``FR_*``).
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from numba import njit

from drivers.can_codec import CanCodec
from drivers.can_plan import PACK_OK
from drivers.can_records import RECORD_SIZE, pack_records
from stands.kes import model_kernels as kern
from stands.kes.model import INPUTS
from stands.kes.params import RPM, KesStandConfig, sensor_noise
from stands.kes import emulator_io as kes_io
from sim_hw.emulator_core import STATE
from sim_hw.emulator_tick import (  # noqa: F401  (the frame table's layout, re-exported)
    FR_COUNTER, FR_DUE, FR_K, FR_MODULUS, FR_PERIOD, FRAME_COLUMNS, due_frames, sensor_faults)
from stands.kes.faults import (KES_SENSORS, SW_CAN_DROP, SW_CONTAINMENT_OPEN, SW_ESTOP, SW_MODBUS_EXCEPTION,
                               SW_MODBUS_SILENCE, SW_NAMES, KesFaultSwitches)

__all__ = ["emulator_tick", "stepped_tick", "TickTables", "STATUS", "MODBUS", "FRAME_COLUMNS", "LOW",
           "DROPPED_SHIFT", "ERRORS_SHIFT", "R_NOISE", "R_HISTORY", "R_SATURATED", "R_TRIP", "R_DROP"]

#: rows of ``sens``: noise std, resolution, SI value of raw 0 (the DBC's grid), DBC range, the bit rounded
#: to (0: none), the forced reading of the sensor's forcing fault, the trip level (inf: none); SI units
SENS_ROWS = ("std", "res", "grid0", "lo", "hi", "bit", "forced", "trip")
M_STD, M_RES, M_GRID0, M_LO, M_HI, M_BIT, M_FORCED, M_TRIP = range(len(SENS_ROWS))
#: rows of ``sint``: the model row's column, the switch (SW_*) forcing the reading (-1: none), the destination
SINT_ROWS = ("col", "forced_switch", "dest")
L_COL, L_FORCED, L_DEST = range(len(SINT_ROWS))
#: ``mst``: the next noise row, a latency ring is half full (grow it)
I_NOISE, I_GROW = range(2)
#: ``io``: atmospheric pressure [Pa], the drive's no-load current [A], sqrt(3) U PF [V] (the current
#: estimate), the heartbeat timeout [s]
IO_NAMES = ("p_atm", "i_idle", "current_den", "hb_timeout")
IO_P_ATM, IO_I_IDLE, IO_CURRENT_DEN, IO_HB_TIMEOUT = range(len(IO_NAMES))
#: STAND_Status's signals: the state, then a flag per bit of kes_io.FLAG_BIT
STATUS = ("stand/state",) + tuple("stand/fault_" + name for name in kes_io.FLAGS)
#: the measured Modbus registers (kes_io.modbus_values), after STATUS in ``odst``
MODBUS = ("drive/current", "drive/fault_code", "vacuum/pump_on", "io/estop", "kes/containment_closed")
#: the result: the low byte (records packed; with R_DROP the frames due; the stepped stand: its flags),
#: frames lost to can_drop >= 1 and frames that did not pack above it, then what the caller has to do
LOW = 0xFF
DROPPED_SHIFT, ERRORS_SHIFT = 8, 16
R_NOISE = 1 << 24        # the noise buffer is used up: refill it
R_HISTORY = 1 << 25      # a latency ring is half full: grow it
R_SATURATED = 1 << 26    # a value was outside its DBC range
R_TRIP = 1 << 27         # the emulator tripped on the reported overspeed (its bookkeeping follows)
R_DROP = 1 << 28         # 0 < can_drop < 1: the caller draws which due frames are lost, then packs
NOISE_ROWS = 1024        # rows of the noise buffer (one per measurement)

B_OVERSPEED, B_ESTOP = kes_io.FLAG_BIT["overspeed"], kes_io.FLAG_BIT["estop"]
B_HEARTBEAT, B_CONTAINMENT = kes_io.FLAG_BIT["heartbeat_lost"], kes_io.FLAG_BIT["containment"]
B_SENSOR, TRIP_BITS = kes_io.FLAG_BIT["sensor"], kes_io.TRIP_BITS
N_STATUS = len(STATUS)
_SAFE_STOP, _ACTIVE, _STANDBY = STATE["SafeStop"], STATE["Active"], STATE["Standby"]
_ENABLE, _PRESSURE_SET = kern.U_DRIVE_ENABLE, kern.U_PRESSURE_SET
_POWER = kern.COL["drive/power"]


# ---- the sensor path ------------------------------------------------------------------------
@njit(cache=True, inline="always", error_model="numpy")
def measure_into(row, t, sens, sint, noise, mst, fz, sw, hist, hpos, v):
    """The reported values of model row ``row`` at time ``t`` [s] into ``v`` (module docstring).

    Takes the next noise row (``mst[I_NOISE]`` advances) and returns how many values were outside their
    DBC range.
    """
    z = noise[mst[I_NOISE]]
    mst[I_NOISE] += 1
    bad = 0
    for i in range(v.shape[0]):
        x = row[sint[L_COL, i]] + sens[M_STD, i] * z[i]
        res = sens[M_RES, i]
        if res > 0.0:
            g = sens[M_GRID0, i]
            x = g + np.rint((x - g) / res) * res
        x = sensor_faults(i, t, x, fz, sw, sint[L_FORCED, i], sens[M_FORCED, i], hist, hpos, mst, I_GROW)
        lo, hi = sens[M_LO, i], sens[M_HI, i]
        if not (x >= lo and x <= hi):                 # also NaN
            bad += 1
            x = lo if math.isnan(x) else min(max(x, lo), hi)
        b = sens[M_BIT, i]
        if b > 0.0:
            g = sens[M_GRID0, i]
            x = g + np.rint((x - g) / b) * b
        v[i] = x
    return bad


@njit(cache=True, inline="always", error_model="numpy")
def _over_trip(v, sens):
    """Whether a reported value is above its trip level (the rotor's overspeed trip)."""
    for i in range(v.shape[0]):
        if v[i] > sens[M_TRIP, i]:
            return True
    return False


@njit(cache=True, inline="always", error_model="numpy")
def _trip(flags, bit, u, safe_idx, safe_val):
    """Latch ``bit``; the first trip puts the stand's safe state into the model inputs (kes_io.STAND_SAFE_STATE)."""
    if flags & bit:
        return flags
    if not flags & TRIP_BITS:
        for k in range(safe_idx.shape[0]):
            u[safe_idx[k]] = safe_val[k]
    return flags | bit


@njit(cache=True, inline="always", error_model="numpy")
def _buffers(mst, noise):
    """R_NOISE and R_HISTORY as the buffers say after a measurement."""
    code = R_NOISE if mst[I_NOISE] >= noise.shape[0] else 0
    return code | (R_HISTORY if mst[I_GROW] else 0)


@njit(cache=True, inline="always", error_model="numpy")
def status_fill(state, flags, odst, dest):
    """STAND_Status's values (kes_io.status_values): the state and a 0/1 per flag into ``dest[odst[:N_STATUS]]``."""
    dest[odst[0]] = float(state)
    for b in range(N_STATUS - 1):
        dest[odst[1 + b]] = 1.0 if flags & (1 << b) else 0.0


@njit(cache=True, inline="always", error_model="numpy")
def modbus_fill(row, u, sw, io, odst, dest):
    """The measured Modbus registers (kes_io.modbus_values) into ``dest[odst[N_STATUS:]]``."""
    on = 1.0 if u[_ENABLE] >= 0.5 else 0.0
    o = N_STATUS
    dest[odst[o]] = on * (io[IO_I_IDLE] + abs(row[_POWER]) / io[IO_CURRENT_DEN])
    dest[odst[o + 1]] = 0.0
    dest[odst[o + 2]] = 1.0 if u[_PRESSURE_SET] < io[IO_P_ATM] else 0.0
    dest[odst[o + 3]] = 1.0 if sw[SW_ESTOP] != 0.0 else 0.0
    dest[odst[o + 4]] = 0.0 if sw[SW_CONTAINMENT_OPEN] != 0.0 else 1.0


@njit(cache=True, inline="always", error_model="numpy")
def _model(n, tick0, dt, substeps, y, u, p, acc, out, row):
    """``n`` model ticks into ``out[:n]``, the last row copied to ``row`` (n = 0: ``row`` stays)."""
    if n > 0:
        kern.run_ticks(n, tick0, dt, substeps, y, u, p, acc, out)
        for j in range(row.shape[0]):
            row[j] = out[n - 1, j]


# ---- the two ticks ----------------------------------------------------------------------------
@njit(cache=True, error_model="numpy")
def emulator_tick(n, tick0, state, flags, now, stamp, dt, substeps, y, u, p, acc, out, row,
                  sens, sint, noise, mst, v, fz, sw, hist, hpos, safe_idx, safe_val, odst, vec,
                  frames, ks, counters, rows, plan_frames, plan_int, plan_real, buf, codes):
    """The KES emulator's iteration: ``n`` model ticks, the reported values, the due frames packed.

    The arguments after ``stamp`` are the same arrays every call (the caller keeps them in a tuple).

    Args:
        n, tick0: Ticks to run and the first one's index (:func:`stands.kes.model_kernels.run_ticks`).
        state, flags: STAND_State and the flag bits before this iteration.
        now, stamp: The iteration's time [ns, perf_counter_ns] (the schedule) and the records' stamp [s].
        dt, substeps, y, u, p, acc, out: :func:`stands.kes.model_kernels.run_ticks`'s other arguments.
        row: The newest model row (updated when ``n > 0``).
        sens, sint, noise, mst, v, fz, sw, hist, hpos: The sensor path (:func:`measure_into`).
        safe_idx, safe_val: The safe state's input indices and values.
        odst, vec: The STAND frames' values (``CanSide._tx_vec``): sensors at ``sint[L_DEST]``, status at ``odst``.
        frames, ks, counters, rows: The frame table (:mod:`sim_hw.emulator_tick`; due times and counters
            advance); the due frames' plan indices, counters and table rows.
        plan_frames, plan_int, plan_real, buf, codes: :func:`drivers.can_records.pack_records`'s tables,
            the records' buffer and a pack code per due frame.

    Returns:
        The records packed (low byte), frames dropped and frames not packed above it, plus ``R_*`` bits.
    """
    _model(n, tick0, dt, substeps, y, u, p, acc, out, row)
    code = 0
    if measure_into(row, (tick0 + n) * dt, sens, sint, noise, mst, fz, sw, hist, hpos, v):
        flags |= B_SENSOR
        code |= R_SATURATED
    if _over_trip(v, sens) and not flags & B_OVERSPEED:
        flags = _trip(flags, B_OVERSPEED, u, safe_idx, safe_val)
        state = _SAFE_STOP
        code |= R_TRIP
    for i in range(v.shape[0]):
        vec[sint[L_DEST, i]] = v[i]
    status_fill(state, flags, odst, vec)
    code |= _buffers(mst, noise)
    nf = due_frames(frames, now, ks, counters, rows)
    drop = sw[SW_CAN_DROP]
    if nf == 0:
        return code
    if drop >= 1.0:
        return code | (nf << DROPPED_SHIFT)
    if drop > 0.0:
        return code | R_DROP | nf
    size = pack_records(plan_frames, plan_int, plan_real, ks[:nf], vec, counters[:nf], stamp, buf, codes[:nf])
    errors = 0
    for m in range(nf):
        if codes[m] != PACK_OK:
            errors += 1
    return code | (size // RECORD_SIZE) | (errors << ERRORS_SHIFT)


@njit(cache=True, error_model="numpy")
def stepped_tick(n, tick0, t, period, killed, track, hb_last, flags, dt, substeps, y, u, p, acc, out, row,
                 sens, sint, noise, mst, v, fz, sw, hist, hpos, u01, io, safe_idx, safe_val, odst,
                 vals, ages, true_cols, true_max):
    """The stepped KES stand's read: ``n`` model ticks, then what the stand reports at ``t`` [s].

    The arguments after ``flags`` are the same arrays every call (the caller keeps them in a tuple).

    Args:
        n, tick0: As :func:`emulator_tick`.
        t, period: The read's time and period [s] (the ages grow by ``period``).
        killed: The emulator is gone: the model runs, nothing is refreshed.
        track: Record the largest true values (a fault has been switched).
        hb_last: Time of the last heartbeat [s] (NaN: none, the watchdog is not armed).
        flags: The latched flag bits before the read.
        dt ... row: As :func:`emulator_tick`.
        sens ... hpos: The sensor path; ``sint[L_DEST]`` are the fast signals' table indices.
        u01: A uniform draw per sensor (used while 0 < can_drop < 1).
        io: Constants (``IO_*``).
        safe_idx, safe_val: The safe state's input indices and values.
        odst: Table indices of STATUS, then MODBUS.
        vals, ages: The signal table's values and ages [s].
        true_cols, true_max: Model row columns and their largest true value.

    Returns:
        The flag bits after the read (low byte), plus ``R_NOISE``/``R_HISTORY``.
    """
    _model(n, tick0, dt, substeps, y, u, p, acc, out, row)
    if track:
        for k in range(true_cols.shape[0]):
            x = row[true_cols[k]]
            if x > true_max[k]:
                true_max[k] = x
    for j in range(ages.shape[0]):
        ages[j] += period
    if killed:
        return flags
    if measure_into(row, t, sens, sint, noise, mst, fz, sw, hist, hpos, v):
        flags |= B_SENSOR
    if _over_trip(v, sens):
        flags = _trip(flags, B_OVERSPEED, u, safe_idx, safe_val)
    if sw[SW_ESTOP] != 0.0:
        flags = _trip(flags, B_ESTOP, u, safe_idx, safe_val)
    if sw[SW_CONTAINMENT_OPEN] != 0.0:
        flags = _trip(flags, B_CONTAINMENT, u, safe_idx, safe_val)
    if not math.isnan(hb_last) and t - hb_last > io[IO_HB_TIMEOUT] + 1e-9:
        flags = _trip(flags, B_HEARTBEAT, u, safe_idx, safe_val)
    drop = sw[SW_CAN_DROP]
    for i in range(v.shape[0]):
        if drop > 0.0 and (drop >= 1.0 or u01[i] < drop):
            continue
        d = sint[L_DEST, i]
        vals[d] = v[i]
        ages[d] = 0.0
    if not drop >= 1.0:
        state = _SAFE_STOP if flags & TRIP_BITS else (_ACTIVE if u[_ENABLE] >= 0.5 else _STANDBY)
        status_fill(state, flags, odst, vals)
        for k in range(N_STATUS):
            ages[odst[k]] = 0.0
    if not (sw[SW_MODBUS_SILENCE] != 0.0 or sw[SW_MODBUS_EXCEPTION] != 0.0):
        modbus_fill(row, u, sw, io, odst, vals)
        for k in range(N_STATUS, odst.shape[0]):
            ages[odst[k]] = 0.0
    return flags | _buffers(mst, noise)


# ---- the arrays -------------------------------------------------------------------------------
class TickTables:
    """The arrays of the compiled tick for one stand: the sensor table, the noise buffer, constants.

    Args:
        cfg: The validated KES stand config (noise, resolutions, overspeed trip, atmospheric pressure).
        codec: The KES DBC codec (signal ranges, bits and grids).
        dest: Where each sensor's value goes (name -> index of the caller's vector), and STATUS's values
            (and MODBUS's with ``stepped``).
        seed: Seed of the noise generator (the same seed, the same draws as the reference).
        stepped: For the stepped stand: round to the DBC's bit as well (the emulator's CAN encoding does
            it), the Modbus registers into ``dest`` too.
        hb_timeout_s: The heartbeat timeout [s] (the stepped stand's watchdog).
    """

    def __init__(self, cfg: KesStandConfig, codec: CanCodec, dest: Mapping[str, int], seed: int = 1,
                 stepped: bool = False, hb_timeout_s: float = math.inf) -> None:
        names = KES_SENSORS
        noise = sensor_noise(cfg)
        speed_trip = cfg.rotor.overspeed_trip_rpm * RPM
        limits = {"speed_limit": speed_trip, "pressure_limit": math.inf}      # FaultSwitches.filter's
        self.sens = np.zeros((len(SENS_ROWS), len(names)))
        self.sint = np.zeros((len(SINT_ROWS), len(names)), dtype=np.int64)
        for i, name in enumerate(names):
            s = codec.signal(name)
            std, res = noise.get(name, (0.0, 0.0))
            self.sens[:, i] = (std, res, kes_io.dbc_grid0(codec, name), s.minimum_si, s.maximum_si,
                               s.resolution_si if stepped else 0.0, 0.0,
                               speed_trip if name == "kes/speed" else math.inf)
            self.sint[:, i] = (kern.COL[name], -1, dest[name])
        for flag, (sensor, limit, factor) in KesFaultSwitches.FORCED.items():
            i = names.index(sensor)
            self.sens[M_FORCED, i] = factor * limits[limit]
            self.sint[L_FORCED, i] = SW_NAMES.index(flag)
        self.odst = np.array([dest[k] for k in STATUS + (MODBUS if stepped else ())], dtype=np.int64)
        self.io = np.array([cfg.vacuum.atmospheric_pressure_Pa, kes_io.I_IDLE_A,
                            math.sqrt(3.0) * kes_io.U_LINE_V * kes_io.POWER_FACTOR, hb_timeout_s])
        safe = kes_io.STAND_SAFE_STATE
        self.safe_idx = np.array([INPUTS.index(k) for k in safe], dtype=np.int64)
        self.safe_val = np.array(list(safe.values()), dtype=np.float64)
        self.rng = np.random.default_rng(seed)
        self.noise = np.empty((NOISE_ROWS, len(names)))
        self.mst = np.zeros(2, dtype=np.int64)
        self.v = np.zeros(len(names))
        self.refill()

    def refill(self) -> None:
        """The next rows of the noise stream into the buffer (R_NOISE)."""
        self.rng.standard_normal(out=self.noise)
        self.mst[I_NOISE] = 0

    def rare(self, code: int, faults: KesFaultSwitches) -> None:
        """Refill the noise buffer and grow the latency rings as ``code`` says."""
        if code & R_NOISE:
            self.refill()
        if code & R_HISTORY:
            faults.grow_history()
            self.mst[I_GROW] = 0
