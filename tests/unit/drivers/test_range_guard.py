"""RangeGuard: the compiled read of the poller's table (take_table) against the Python filter (apply).

The same stream of samples -- good, NaN, out of range, repeated (an old sample read again) -- goes
through both; they must keep the same values and stamps, count the same new bad samples and warn
the same times.  The reference is apply() with exact stamps (no bounds), the case take_table serves.
"""
from __future__ import annotations

import logging

import numpy as np

from drivers.wire_io import RangeGuard, WarnLimiter

NAMES = ("a", "b", "c", "d")
LO, HI = [0.0, -1.0, 10.0, 0.0], [1.0, 1.0, 20.0, 1e5]


class _Warnings(WarnLimiter):
    def __init__(self):
        super().__init__(logging.getLogger("test_range_guard"))
        self.seen: list[tuple[str, str]] = []

    def warn(self, kind, key, text, now=None):       # keep every call, the rate limit aside
        self.seen.append((kind, key))


def test_take_table_keeps_what_apply_keeps():
    rng = np.random.default_rng(4)
    ref_w, got_w = _Warnings(), _Warnings()
    ref, got = RangeGuard(NAMES, LO, HI, ref_w, "Modbus"), RangeGuard(NAMES, LO, HI, got_w, "Modbus")
    # the writer's table holds the signals in another order, with one more signal
    order = [2, 0, 4, 3, 1]                       # table row of guard signal i: src_idx[i]
    src_idx = np.array([order.index(i) for i in range(4)], dtype=np.int64)
    seq, tv, tt = np.zeros(1, dtype=np.int64), np.full(5, np.nan), np.full(5, -np.inf)
    gv, gt = np.zeros(4), np.zeros(4)
    t = 0.0
    for step in range(400):
        for i in range(4):
            if rng.random() < 0.6:                # a new sample of signal i (else the old one again)
                t += 1e-3
                u = rng.random()
                v = np.nan if u < 0.1 else (HI[i] + 1.0 if u < 0.25 else rng.uniform(LO[i], HI[i]))
                tv[src_idx[i]], tt[src_idx[i]] = v, t
        rv, rt = tv[src_idx].copy(), tt[src_idx].copy()
        ref.apply(rv, rt)
        assert got.take_table(seq, tv, tt, src_idx, gv, gt)
        np.testing.assert_array_equal(gv, rv)
        np.testing.assert_array_equal(gt, rt)
    assert got.count == ref.count > 20
    assert got_w.seen == ref_w.seen


def test_take_table_takes_nothing_while_the_writer_is_in_the_middle():
    g = RangeGuard(NAMES, LO, HI, _Warnings(), "Modbus")
    seq, tv, tt = np.ones(1, dtype=np.int64), np.full(4, 0.5), np.full(4, 2.0)
    tv[2] = 15.0
    v, t = np.full(4, -7.0), np.full(4, -7.0)
    assert not g.take_table(seq, tv, tt, np.arange(4), v, t)
    assert (v == -7.0).all() and (t == -7.0).all()
    seq[0] = 2
    assert g.take_table(seq, tv, tt, np.arange(4), v, t)
    np.testing.assert_array_equal(v, tv)
    np.testing.assert_array_equal(t, tt)
