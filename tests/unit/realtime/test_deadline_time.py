"""The wall clock's time is its deadlines' (skipped ones are gaps), and the condition kernel reckons holds
and rates in that time (realtime/wall_clock.py, realtime/condition_kernel.py, realtime/clock.py).

The wall clock runs on a simulated host (:class:`FakeHost`: every reading of the clock costs 1 µs, a sleep
takes exactly as long as asked, a stall is added by hand), so nothing here depends on the machine's timing.
"""
from __future__ import annotations

import numpy as np
import pytest

from realtime.clock import TIMING_SIGNALS, SteppedClock, TimingRecorder
from realtime.condition_kernel import FN_RATE, FN_VALUE, OP_GT, RATE_TAU_S, evaluate
from realtime.wall_clock import OverrunPolicy, WallClock

DT = 1e-3


class FakeHost:
    """A monotonic clock in ns that advances 1 µs per reading and by exactly the time slept."""

    def __init__(self):
        self.ns = 0

    def time_ns(self) -> int:
        self.ns += 1000
        return self.ns

    def sleep(self, s: float) -> None:
        self.ns += int(s * 1e9)


def wall_clock(policy: str = "skip") -> tuple[WallClock, FakeHost]:
    host = FakeHost()
    ck = WallClock(DT, OverrunPolicy(policy), time_ns=host.time_ns, sleep=host.sleep)
    ck.start()
    return ck, host


def run_ticks(ck: WallClock, host: FakeHost, n: int, stalls: dict[int, float]) -> list[tuple[float, int, float]]:
    """``n`` ticks; ``stalls``: deadline index -> a host stall [s] inside that tick's work.
    Returns (t, elapsed, wall_s) per tick, as the loop sees them."""
    rows = []
    for _ in range(n):
        k, elapsed = ck.next_tick, ck.elapsed
        ck.wait()
        assert ck.now == pytest.approx((k - 1) * DT, abs=1e-12)     # during the tick: its start
        host.ns += int(stalls.get(k, 0.0) * 1e9)
        ck.done()
        rows.append((ck.now, elapsed, ck.wall_s))
    return rows


def test_skipped_deadlines_are_a_gap_in_the_time_not_a_lag():
    ck, host = wall_clock("skip")
    # a stall of 100.5 ms in the work of tick 10: deadlines 11..110 are past when it ends
    # (100.5 - 1 ms late for deadline 11: floor(99.5) + 1 = 100 skipped), the next tick is deadline 111
    rows = run_ticks(ck, host, 20, {10: 0.1005})
    t = np.array([r[0] for r in rows])
    assert ck.ticks == 20 and ck.skipped == 100
    assert t[9] == pytest.approx(0.010, abs=1e-12) and t[10] == pytest.approx(0.111, abs=1e-12)
    assert ck.now == pytest.approx((20 + 100) * DT, abs=1e-12)        # wall time, not ticks run x dt
    assert [r[1] for r in rows] == [1] * 10 + [101] + [1] * 9         # elapsed: dt_actual = 101 dt once
    assert np.diff(t) == pytest.approx([DT] * 9 + [0.101] + [DT] * 9, abs=1e-12)
    # wall_s is taken when the wait ends: the deadline plus the lateness, < 1 µs on this host (1 µs a reading)
    wall = np.array([r[2] for r in rows])
    assert np.all(wall - t >= -1e-12) and np.all(wall - t < 1e-6 + 1e-12)


def test_catch_up_runs_late_ticks_back_to_back_with_no_gap():
    ck, host = wall_clock("catch_up")
    rows = run_ticks(ck, host, 20, {10: 0.0055})
    assert ck.skipped == 0 and ck.overruns >= 1
    assert [r[1] for r in rows] == [1] * 20
    assert ck.now == pytest.approx(20 * DT, abs=1e-12)
    late = [r[2] - r[0] for r in rows]
    # the next tick starts 5.5 - 1 ms after its deadline, plus three readings of 1 µs (done, wait, spin) and
    # the stalled tick's own lateness (< 1 µs)
    assert late[10] == pytest.approx(0.0045 + 3e-6, abs=1e-6)


def test_the_stepped_clock_has_one_tick_of_time_per_tick():
    ck = SteppedClock(DT)
    assert (ck.next_tick, ck.elapsed) == (1, 1)
    ck.advance(7)
    assert (ck.next_tick, ck.elapsed, ck.ticks) == (8, 1, 7)


def _one_term(fn: int, thr: float, hold_ticks: int):
    z = np.zeros(1, dtype=np.int64)
    return dict(col=z.copy(), fn=np.array([fn]), op=np.array([OP_GT]), thr=np.array([thr]),
                hold=np.array([hold_ticks]), join_or=False, held=z.copy(), rate=np.zeros(1), prev=np.zeros(1),
                seen=z.copy())


def _eval(c, x: float, elapsed: int) -> bool:
    return evaluate(np.array([x]), DT, c["col"], c["fn"], c["op"], c["thr"], c["hold"], c["join_or"], c["held"],
                    c["rate"], c["prev"], c["seen"], elapsed)


def test_a_for_hold_counts_the_time_that_passed_not_the_samples():
    # "x > 0 for 0.5 s" (500 ticks), true from the first sample: with a 200-tick gap after sample 100 the
    # hold is the time since the first true sample plus its tick, so it holds at sample 300 (t = 0.5 s)
    c = _one_term(FN_VALUE, 0.0, 500)
    fired = [_eval(c, 1.0, 201 if i == 101 else 1) for i in range(1, 400)]
    assert fired.index(True) + 1 == 300 and c["held"][0] >= 500
    # a gap before the first true sample does not count: held starts at 1
    c = _one_term(FN_VALUE, 0.0, 500)
    assert not _eval(c, -1.0, 1) and not _eval(c, 1.0, 300)
    assert c["held"][0] == 1


def test_a_rate_divides_by_the_time_that_passed():
    # x = 2 t sampled at ticks with gaps: every difference quotient is exactly 2 per second, so the
    # filtered rate stays 2 (to float rounding); dividing by dt alone would read 2 x 151 after a 151-tick gap
    c = _one_term(FN_RATE, 0.0, 1)
    k = 0
    for elapsed in [1, 1, 151, 1, 40, 1]:
        k += elapsed
        _eval(c, 2.0 * k * DT, elapsed)
        if c["seen"][0] > 1:
            assert c["rate"][0] == pytest.approx(2.0, rel=1e-9)
    assert RATE_TAU_S > 0


def test_one_tick_of_time_is_bit_for_bit_the_stepped_evaluation():
    rng = np.random.default_rng(3)
    x = np.cumsum(rng.normal(size=2000))
    a, b = _one_term(FN_RATE, 0.5, 20), _one_term(FN_RATE, 0.5, 20)
    for v in x:
        row = np.array([v])
        ra = evaluate(row, DT, a["col"], a["fn"], a["op"], a["thr"], a["hold"], a["join_or"], a["held"], a["rate"],
                      a["prev"], a["seen"])                      # the stepped loops' call, elapsed omitted
        rb = _eval(b, v, 1)
        assert ra == rb and a["held"][0] == b["held"][0] and a["rate"][0] == b["rate"][0]


def test_the_timing_recorder_fills_the_wall_time_column():
    rec = TimingRecorder()
    rec.start()
    first = rec.stop(np.arange(1, 5) * DT)
    rec.start()
    second = rec.stop(np.arange(5, 9) * DT)
    assert first.values.shape == (4, len(TIMING_SIGNALS)) and TIMING_SIGNALS[3] == ("timing/wall_s", "s")
    wall = np.concatenate([first.values[:, 3], second.values[:, 3]])
    assert wall[0] == 0.0 and np.all(np.diff(wall) >= 0.0)
