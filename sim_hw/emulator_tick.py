"""The stand-independent pieces of an emulator's compiled iteration: sensor faults, frame schedule, frame table.

A stand's compiled iteration (its ``*_tick`` module in sim_hw) is one numba
call per loop iteration; what every stand's does alike is here:

* :func:`sensor_faults`: the sensor faults of
  :meth:`sim_hw.faults.FaultSwitches.filter` on one value, in its order --
  latency (:func:`delayed`: the value of ``delay`` seconds ago from a ring of
  samples), freeze (the first value seen after switching on), bias, the
  forced reading -- on the arrays of :class:`sim_hw.faults.FaultSwitches`
  (``sensor_state``, ``switches``, ``history``, ``history_pos``);
* :func:`due_frames`: which STAND frames are due at ``now`` with their
  rolling counters, the schedule of :meth:`sim_hw.emulator_can.CanSide._publish`
  (a frame's next due time is its last plus its cycle time, or now plus its
  cycle time after a stall: no burst), on a frame table (a row per frame,
  columns :data:`FRAME_COLUMNS`);
* :class:`FrameColumn`: a column of that table by frame name, what
  :class:`sim_hw.emulator_core.EmulatorCore` keeps as dicts (``_tx_due``,
  ``_tx_counter``).

The operations are the reference's on the same doubles (numba compiles
without fast-math): the values are equal bit for bit.
"""
from __future__ import annotations

from typing import Iterator, MutableMapping

import numpy as np
from numba import njit

from sim_hw.faults import FS_BIAS, FS_BIAS_ON, FS_DELAY, FS_FREEZE_ON, FS_FROZEN, FS_FROZEN_SET, FS_LATENCY_ON

__all__ = ["delayed", "sensor_faults", "due_frames", "FrameColumn", "FRAME_COLUMNS", "FR_PERIOD", "FR_DUE",
           "FR_COUNTER", "FR_MODULUS", "FR_K"]

#: the frame table: cycle time [ns], next due [ns], rolling counter, its modulus, plan index (a stand may
#: add columns after these)
FRAME_COLUMNS = ("period_ns", "due_ns", "counter", "modulus", "plan_k")
FR_PERIOD, FR_DUE, FR_COUNTER, FR_MODULUS, FR_K = range(len(FRAME_COLUMNS))


@njit(cache=True, inline="always", error_model="numpy")
def delayed(i, t, x, delay, hist, hpos, mst, grow_at):
    """The latency fault: ``x`` at ``t`` [s] into sensor ``i``'s ring, out the value of ``delay`` [s] ago
    (FaultSwitches.filter: the oldest sample kept once the next is at most ``delay`` + 1 ns old).

    Sets ``mst[grow_at]`` to 1 when the ring is more than half full (the caller grows it).
    """
    cap = hist.shape[2]
    h, c = hpos[0, i], hpos[1, i]
    if c == cap:                        # (never: the caller grows a ring that is half full)
        h = (h + 1) % cap
        c -= 1
    j = (h + c) % cap
    hist[0, i, j] = t
    hist[1, i, j] = x
    c += 1
    while c > 1 and hist[0, i, (h + 1) % cap] <= t - delay + 1e-9:
        h = (h + 1) % cap
        c -= 1
    hpos[0, i], hpos[1, i] = h, c
    if 2 * c > cap:
        mst[grow_at] = 1
    return hist[1, i, h]


@njit(cache=True, inline="always", error_model="numpy")
def sensor_faults(i, t, x, fz, sw, forced_switch, forced_x, hist, hpos, mst, grow_at):
    """Sensor ``i``'s value ``x`` at ``t`` [s] after its faults: latency, freeze, bias, then the forced
    reading ``forced_x`` while switch ``forced_switch`` (an index of ``sw``; -1: none) is on."""
    if fz[FS_LATENCY_ON, i] != 0.0:
        x = delayed(i, t, x, fz[FS_DELAY, i], hist, hpos, mst, grow_at)
    if fz[FS_FREEZE_ON, i] != 0.0:
        if fz[FS_FROZEN_SET, i] == 0.0:
            fz[FS_FROZEN, i] = x
            fz[FS_FROZEN_SET, i] = 1.0
        else:
            x = fz[FS_FROZEN, i]
    if fz[FS_BIAS_ON, i] != 0.0:
        x += fz[FS_BIAS, i]
    if forced_switch >= 0 and sw[forced_switch] != 0.0:
        x = forced_x
    return x


@njit(cache=True, inline="always", error_model="numpy")
def due_frames(frames, now, ks, counters, rows):
    """The frames due at ``now`` [ns]: their plan indices, counters and table rows into ``ks``, ``counters``,
    ``rows`` (due times and counters advance); returns how many."""
    nf = 0
    for f in range(frames.shape[0]):
        due = frames[f, FR_DUE]
        if now < due:
            continue
        period = frames[f, FR_PERIOD]
        nxt = due + period
        frames[f, FR_DUE] = nxt if nxt > now else now + period        # no burst after a stall
        c = frames[f, FR_COUNTER]
        frames[f, FR_COUNTER] = (c + 1) % frames[f, FR_MODULUS]
        ks[nf] = frames[f, FR_K]
        counters[nf] = c
        rows[nf] = f
        nf += 1
    return nf


class FrameColumn(MutableMapping):
    """One column of the frame table by frame name: what EmulatorCore keeps in dicts (due times, counters)."""

    def __init__(self, table: np.ndarray, col: int, names: tuple[str, ...]) -> None:
        self._table, self._col = table, col
        self._row = {name: i for i, name in enumerate(names)}

    def __getitem__(self, name: str) -> int:
        return int(self._table[self._row[name], self._col])

    def __setitem__(self, name: str, value: int) -> None:
        self._table[self._row[name], self._col] = value

    def __delitem__(self, name: str) -> None:
        raise TypeError("the frame table keeps a row per frame")

    def __iter__(self) -> Iterator[str]:
        return iter(self._row)

    def __len__(self) -> int:
        return len(self._row)
