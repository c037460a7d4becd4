"""The A7V/ZM44 + KES stand emulator's iteration as one compiled call.

:func:`emulator_tick` (called by :meth:`sim_hw.emulator.Emulator._step`, every
loop iteration) does in one numba call what the Python iteration
(:class:`sim_hw.a7v_reference.EmulatorReference`: ``_advance``, then
:meth:`sim_hw.emulator_can.CanSide._publish`) does:

* the model's ``n`` ticks (:func:`models.stand_tick.run_ticks`, no stop
  condition), the newest row copied into the emulator's row;
* per sensor (:data:`sim_hw.faults.SENSORS`): the row's value, its faults
  (:func:`sim_hw.emulator_tick.sensor_faults`: latency, freeze, bias, the
  forced overpressure / overspeed readings of the stand's limits);
* the stand's own supervision of the reported values: ``hst/pressure`` above
  ``limits.pressure_max_bar`` -> overpressure, ``em/speed`` above
  ``limits.em_speed_max_rpm`` or ``kes1/speed`` above
  ``limits.kes1_speed_max_rpm`` -> overspeed (a new trip sets STAND_State
  SafeStop in the frames of this iteration; the safe state itself and the
  bookkeeping are left to Python: the model does not run again before);
* the STAND frames' values (the sensors, then ``STAND_Status``: the state and
  a 0/1 per flag of :data:`FLAGS`), a value outside its DBC range saturated
  (NaN to the low end) and counted per frame;
* the due frames with their rolling counters (:func:`sim_hw.emulator_tick.due_frames`),
  the frames of a ``can_drop`` of 1 lost, the others packed as ``rig_unix``
  records (:func:`drivers.can_records.pack_records`); the values outside
  their range in the frames packed are counted (``sensor_saturated``, the
  sensor flag of the next STAND_Status, as the reference).

What stays in Python is rare and returned as bits of the result: a trip's
bookkeeping (``_trip``: counters, the safe state, the log), growing a latency
ring, and the draws of a ``can_drop`` share strictly between 0 and 1
(Python's ``random``, as the reference), after which Python packs.

Layouts: ``sens`` (rows ``M_*``) and ``sint`` (rows ``L_*``) a column per
sensor; ``odst`` the indices of :data:`STATUS` in the frame vector; the flags
as the bits of :data:`FLAG_BIT`; the frame table's columns
:data:`A7V_FRAME_COLUMNS`.
"""
from __future__ import annotations

import math
from typing import Mapping

import numpy as np
from numba import njit

from drivers.can_plan import PACK_OK
from drivers.can_records import RECORD_SIZE, pack_records
from models import stand_tick as tk
from sim_hw.emulator_core import STATE
from sim_hw.emulator_tick import FRAME_COLUMNS, due_frames, sensor_faults
from sim_hw.faults import FaultSwitches

__all__ = ["emulator_tick", "TickTables", "TRIPS", "FLAGS", "FLAG_BIT", "STATUS", "A7V_FRAME_COLUMNS", "LOW",
           "DROPPED_SHIFT", "ERRORS_SHIFT", "TRIP_SHIFT", "SAT_SHIFT", "R_HISTORY", "R_DROP", "flag_bits"]

#: causes that put the stand in its safe state; every flag of STAND_Status (the sensor flag does not trip)
TRIPS = ("overpressure", "overspeed", "estop", "heartbeat_lost")
FLAGS = TRIPS + ("sensor",)
#: the flags as the bits of one int (the compiled iteration's form): bit k is FLAGS[k]
FLAG_BIT = {name: 1 << k for k, name in enumerate(FLAGS)}
TRIP_BITS = sum(FLAG_BIT[name] for name in TRIPS)
#: STAND_Status's signals: the state, then a flag per bit
STATUS = ("stand/state",) + tuple("stand/fault_" + name for name in FLAGS)
#: rows of ``sens``: the forced reading of the sensor's forcing fault, the trip level (inf: none); SI units
SENS_ROWS = ("forced", "trip")
M_FORCED, M_TRIP = range(len(SENS_ROWS))
#: rows of ``sint``: the model row's column, the switch forcing the reading (-1: none), the index in the
#: frame vector, the flag bit a value above the trip level sets (0: none)
SINT_ROWS = ("col", "forced_switch", "dest", "trip_bit")
L_COL, L_FORCED, L_DEST, L_TRIP = range(len(SINT_ROWS))
#: ``mst``: a latency ring is half full (grow it)
I_GROW = 0
#: the frame table: the generic columns, then the frame's signals as a slice of the frame vector
A7V_FRAME_COLUMNS = FRAME_COLUMNS + ("first", "end")
FR_FIRST, FR_END = len(FRAME_COLUMNS), len(FRAME_COLUMNS) + 1
#: the result: records packed (low byte; with R_DROP the frames due), frames lost to can_drop >= 1 and
#: frames that did not pack above it, then what Python has to do, the new trips' flag bits, and the
#: values outside their range in the frames packed
LOW = 0xFF
DROPPED_SHIFT, ERRORS_SHIFT = 8, 16
R_HISTORY = 1 << 24      # a latency ring is half full: grow it
R_DROP = 1 << 25         # 0 < can_drop < 1: Python draws which due frames are lost, then packs
TRIP_SHIFT = 26          # (code >> TRIP_SHIFT) & TRIP_BITS: trips new in this iteration
SAT_SHIFT = 32           # (code >> SAT_SHIFT) & LOW: values saturated in the frames packed

SW_CAN_DROP = FaultSwitches.SWITCHES.index("can_drop")
_SAFE_STOP = STATE["SafeStop"]
N_STATUS = len(STATUS)


def flag_bits(flags: Mapping[str, bool]) -> int:
    """The flags ``{name: latched}`` as bits (:data:`FLAG_BIT`)."""
    bits = 0
    for name, bit in FLAG_BIT.items():
        if flags[name]:
            bits |= bit
    return bits


@njit(cache=True, inline="always", error_model="numpy")
def _model(n, tick0, dt, substeps, jac_every, y, ws, u, du, ramp_left, p, acc, work, scratch, out, row, ei, ef):
    """``n`` model ticks into ``out[:n]`` (StandModel.advance without a condition), the last row into ``row``."""
    if n > 0:
        tk.run_ticks(n, tick0, dt, substeps, jac_every, y, ws, u, du, ramp_left, p, acc, work, scratch, out,
                     False, ei, ei, ei, ef, ei, False, ei, ef, ef, ei)
        for j in range(row.shape[0]):
            row[j] = out[n - 1, j]


@njit(cache=True, inline="always", error_model="numpy")
def _sensors(row, t, flags, sens, sint, mst, fz, sw, hist, hpos, vec):
    """The reported values into the frame vector; returns the flag bits of trips that are new."""
    new = 0
    for i in range(sint.shape[1]):
        x = sensor_faults(i, t, row[sint[L_COL, i]], fz, sw, sint[L_FORCED, i], sens[M_FORCED, i],
                          hist, hpos, mst, I_GROW)
        vec[sint[L_DEST, i]] = x
        b = sint[L_TRIP, i]
        if b != 0 and x > sens[M_TRIP, i] and not flags & b:
            new |= b
    return new


@njit(cache=True, inline="always", error_model="numpy")
def _saturate(frames, vec, lo, hi, rowbad):
    """Values outside ``[lo, hi]`` to the range's end (NaN to ``lo``), counted per frame into ``rowbad``."""
    for f in range(frames.shape[0]):
        c = 0
        for j in range(frames[f, FR_FIRST], frames[f, FR_END]):
            x = vec[j]
            if not (x >= lo[j] and x <= hi[j]):
                c += 1
                vec[j] = hi[j] if x > hi[j] else lo[j]
        rowbad[f] = c


@njit(cache=True, error_model="numpy")
def emulator_tick(n, tick0, state, flags, now, stamp, dt, substeps, jac_every, y, ws, u, du, ramp_left, p, acc,
                  work, scratch, out, row, ei, ef, sens, sint, mst, fz, sw, hist, hpos, odst, vec, lo, hi, rowbad,
                  frames, ks, counters, rows, plan_frames, plan_int, plan_real, buf, codes):
    """The A7V emulator's iteration: ``n`` model ticks, the reported values, the due frames packed.

    The arguments after ``stamp`` are the same arrays every call (the caller keeps them in a tuple).

    Args:
        n, tick0: Ticks to run and the first one's index.
        state, flags: STAND_State and the flag bits before this iteration.
        now, stamp: The iteration's time [ns, perf_counter_ns] (the schedule) and the records' stamp [s].
        dt ... out: :func:`models.stand_tick.run_ticks`'s arguments (the model's arrays).
        row: The newest model row (updated when ``n > 0``).
        ei, ef: Empty int and float arrays (no stop condition).
        sens, sint, mst: The sensor table and the latency ring's grow flag.
        fz, sw, hist, hpos: The fault switches' arrays (:class:`sim_hw.faults.FaultSwitches`).
        odst, vec, lo, hi, rowbad: STATUS's indices, the frame vector (``CanSide._tx_vec``), its DBC
            range, the values saturated per frame.
        frames, ks, counters, rows: The frame table; the due frames' plan indices, counters and rows.
        plan_frames, plan_int, plan_real, buf, codes: :func:`drivers.can_records.pack_records`'s tables,
            the records' buffer and a pack code per due frame.

    Returns:
        The fields and bits of the module docstring.
    """
    _model(n, tick0, dt, substeps, jac_every, y, ws, u, du, ramp_left, p, acc, work, scratch, out, row, ei, ef)
    new = _sensors(row, (tick0 + n) * dt, flags, sens, sint, mst, fz, sw, hist, hpos, vec)
    if new:
        flags |= new
        state = _SAFE_STOP
    vec[odst[0]] = float(state)
    for b in range(N_STATUS - 1):
        vec[odst[1 + b]] = 1.0 if flags & (1 << b) else 0.0
    _saturate(frames, vec, lo, hi, rowbad)
    code = (new << TRIP_SHIFT) | (R_HISTORY if mst[I_GROW] else 0)
    nf = due_frames(frames, now, ks, counters, rows)
    if nf == 0:
        return code
    drop = sw[SW_CAN_DROP]
    if drop >= 1.0:
        return code | (nf << DROPPED_SHIFT)
    if drop > 0.0:
        return code | R_DROP | nf
    sat = 0
    for m in range(nf):
        sat += rowbad[rows[m]]
    size = pack_records(plan_frames, plan_int, plan_real, ks[:nf], vec, counters[:nf], stamp, buf, codes[:nf])
    errors = 0
    for m in range(nf):
        if codes[m] != PACK_OK:
            errors += 1
    return code | (size // RECORD_SIZE) | (errors << ERRORS_SHIFT) | (sat << SAT_SHIFT)


class TickTables:
    """The sensor table of the compiled iteration for one stand config.

    Args:
        dest: Index of each STAND frame signal in the frame vector (sensors and STATUS).
        cols: The model row's column of each sensor (``models.stand_model.COL``).
        pressure_limit: The stand's pressure limit [Pa] (overpressure trip, forced overpressure).
        em_speed_limit: The EM's speed limit [rad/s] (overspeed trip, forced overspeed).
        kes1_speed_limit: KES1's speed limit [rad/s] (overspeed trip).
        faults: The fault switches' class (its SENSORS, FORCED and SWITCHES).
    """

    def __init__(self, dest: Mapping[str, int], cols: Mapping[str, int], pressure_limit: float,
                 em_speed_limit: float, kes1_speed_limit: float,
                 faults: type[FaultSwitches] = FaultSwitches) -> None:
        if faults.SWITCHES.index("can_drop") != SW_CAN_DROP:
            raise ValueError(f"{faults.__name__}.SWITCHES must keep can_drop at index {SW_CAN_DROP}")
        names = faults.SENSORS
        trip = {"hst/pressure": (pressure_limit, FLAG_BIT["overpressure"]),
                "em/speed": (em_speed_limit, FLAG_BIT["overspeed"]),
                "kes1/speed": (kes1_speed_limit, FLAG_BIT["overspeed"])}
        limits = {"pressure_limit": pressure_limit, "speed_limit": em_speed_limit}   # Emulator's filter call
        self.sens = np.zeros((len(SENS_ROWS), len(names)))
        self.sint = np.zeros((len(SINT_ROWS), len(names)), dtype=np.int64)
        for i, name in enumerate(names):
            level, bit = trip.get(name, (math.inf, 0))
            self.sens[:, i] = (0.0, level)
            self.sint[:, i] = (cols[name], -1, dest[name], bit)
        for flag, (sensor, limit, factor) in faults.FORCED.items():
            i = names.index(sensor)
            self.sens[M_FORCED, i] = factor * limits[limit]
            self.sint[L_FORCED, i] = faults.SWITCHES.index(flag)
        self.odst = np.array([dest[k] for k in STATUS], dtype=np.int64)
        self.mst = np.zeros(1, dtype=np.int64)
        self.ei = np.zeros(0, dtype=np.int64)
        self.ef = np.zeros(0)
