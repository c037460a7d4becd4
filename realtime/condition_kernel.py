"""Evaluation of a cyclogram step's ``until`` condition inside the tick, as a numba kernel.

A parsed :class:`rig.cyclogram.Condition` is lowered by :func:`lower` to flat
arrays (column of the signal row, function, operator, threshold, hold ticks)
and evaluated once per tick by :func:`evaluate` — in the stepped clock's
compiled loop and in the wall clock's Python loop alike, so both clocks decide
a step's end the same way.

Time is reckoned in ticks of the clock's time, not in ticks run: every call
gets ``elapsed``, the ticks of time since the previous call (1 on the stepped
clock; 1 + the skipped deadlines on the wall clock, ``dt_actual = elapsed dt``).

``rate(x)`` is the time derivative estimated by a first-order filtered
difference over the time that passed, ``h = elapsed dt``,
``r += h / (tau + h) * ((x - x_prev) / h - r)`` with tau = :data:`RATE_TAU_S`;
a rate term is false on the first tick of a step (no previous sample yet).

A term with ``for T`` must hold for ``H = max(1, round(T / dt))`` ticks of time:
its hold counter is 1 on the first sample where the comparison is true and
grows by ``elapsed`` on every further true sample (ticks weighted by the time
they stand for, integers, so no rounding drifts), i.e. it is the time since the
first true sample plus that sample's tick; a false sample resets it.  With
``elapsed`` 1 this is ``H`` consecutive true ticks, bit for bit the counting of
the stepped loops.  A gap counts as held only between two true samples.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Mapping

import numpy as np
from numba import njit

RATE_TAU_S = 0.05

FN_VALUE, FN_ABS, FN_RATE, FN_ABS_RATE = 0, 1, 2, 3
OP_LT, OP_LE, OP_GT, OP_GE = 0, 1, 2, 3
_FN = {"value": FN_VALUE, "abs": FN_ABS, "rate": FN_RATE, "abs_rate": FN_ABS_RATE}
_OP = {"<": OP_LT, "<=": OP_LE, ">": OP_GT, ">=": OP_GE}


@dataclass
class LoweredCondition:
    """Flat arrays of one condition plus its evaluation state (reset per step)."""

    col: np.ndarray       # int64, column of the signal in the row
    fn: np.ndarray        # int64, FN_*
    op: np.ndarray        # int64, OP_*
    thr: np.ndarray       # float64, SI threshold
    hold: np.ndarray      # int64, ticks of time the comparison must hold
    join_or: bool
    held: np.ndarray      # int64 state: ticks of time held (see the module docstring)
    rate: np.ndarray      # float64 state
    prev: np.ndarray      # float64 state
    seen: np.ndarray      # int64 state: samples seen

    @property
    def n_terms(self) -> int:
        return int(self.col.shape[0])

    def reset(self) -> None:
        self.held[:] = 0
        self.rate[:] = 0.0
        self.prev[:] = 0.0
        self.seen[:] = 0


def lower(condition, columns: Mapping[str, int], dt: float) -> LoweredCondition:
    """Lower a parsed condition (or ``None``: never true) to arrays for :func:`evaluate`."""
    terms = condition.terms if condition is not None else ()
    n = len(terms)
    lc = LoweredCondition(
        col=np.array([columns[t.signal] for t in terms], dtype=np.int64),
        fn=np.array([_FN[t.fn] for t in terms], dtype=np.int64),
        op=np.array([_OP[t.op] for t in terms], dtype=np.int64),
        thr=np.array([t.threshold for t in terms], dtype=np.float64),
        hold=np.array([max(1, int(round(t.hold_s / dt))) for t in terms], dtype=np.int64),
        join_or=bool(condition is not None and condition.join == "or"),
        held=np.zeros(n, dtype=np.int64), rate=np.zeros(n), prev=np.zeros(n),
        seen=np.zeros(n, dtype=np.int64),
    )
    return lc


@njit(cache=True, error_model="numpy")
def evaluate(row, dt, col, fn, op, thr, hold, join_or, held, rate, prev, seen, elapsed=1):
    """Update the condition state with one tick's ``row`` and return whether it holds.

    ``dt`` is the clock's tick [s], ``elapsed`` the ticks of time since the previous
    call (>= 1; default 1: the stepped loops).  An empty condition (no terms) never holds.
    """
    n = col.shape[0]
    if n == 0:
        return False
    h = dt * elapsed
    alpha = h / (RATE_TAU_S + h)
    result = not join_or
    for i in range(n):
        x = row[col[i]]
        valid = True
        if fn[i] == FN_VALUE:
            val = x
        elif fn[i] == FN_ABS:
            val = abs(x)
        else:
            if seen[i] == 0:
                valid = False
                rate[i] = 0.0
            elif seen[i] == 1:
                rate[i] = (x - prev[i]) / h
            else:
                rate[i] += alpha * ((x - prev[i]) / h - rate[i])
            val = rate[i] if fn[i] == FN_RATE else abs(rate[i])
        prev[i] = x
        seen[i] += 1
        ok = False
        if valid:
            o = op[i]
            if o == OP_LT:
                ok = val < thr[i]
            elif o == OP_LE:
                ok = val <= thr[i]
            elif o == OP_GT:
                ok = val > thr[i]
            else:
                ok = val >= thr[i]
        if ok:
            held[i] = held[i] + elapsed if held[i] > 0 else 1
        else:
            held[i] = 0
        term = held[i] >= hold[i]
        if join_or:
            result = result or term
        else:
            result = result and term
    return result
