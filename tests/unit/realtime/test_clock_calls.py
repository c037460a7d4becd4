"""The clock inside a kernel (realtime/clock_calls.py) against Python's clocks and the WallClock.

The intrinsics read the same clocks as ``time.perf_counter_ns`` and ``time.time``, so a reading taken
between two Python readings lies between them.  ``wall_done`` must advance the clock's state exactly as
``WallClock.done`` does; both read the real clock, so the test puts the deadlines one second apart
and the "now" in the middle of a tick (half a second from either edge: no host stall of this machine
class, at most 0.2 s, moves a reading across a deadline).
"""
from __future__ import annotations

import time

import numpy as np
import pytest
from numba import njit

from realtime import clock_calls as C
from realtime.wall_clock import OverrunPolicy, WallClock

pytestmark = pytest.mark.skipif(not C.AVAILABLE, reason="the intrinsics call Linux's C library")


@njit(cache=True)
def _now():
    return C.monotonic_ns()


@njit(cache=True)
def _epoch():
    return C.realtime_s()


@njit(cache=True)
def _sleep(deadline_ns):
    return C.sleep_until_ns(deadline_ns)


def test_the_kernel_reads_pythons_clocks():
    _now(), _epoch()                                     # compiled / loaded before the readings
    a = time.perf_counter_ns()
    b = _now()
    c = time.perf_counter_ns()
    assert a <= b <= c
    e0 = time.time()
    e = _epoch()
    e1 = time.time()
    assert e0 - 1e-6 <= e <= e1 + 1e-6                 # (time.time rounds to the microsecond here)


def test_an_absolute_sleep_ends_at_its_deadline_and_a_past_one_returns_at_once():
    _sleep(0)
    t0 = time.perf_counter_ns()
    assert _sleep(t0 + 20_000_000) == 0
    assert time.perf_counter_ns() - t0 >= 20_000_000     # never early (late is the host's)
    t1 = time.perf_counter_ns()
    assert _sleep(t1 - 1_000_000) == 0                   # a deadline in the past
    assert time.perf_counter_ns() - t1 < 150_000_000


def _clock_in_the_middle_of_tick(k_late: int, policy: OverrunPolicy) -> WallClock:
    """A 1 s clock whose tick k=1 started ``k_late`` + 0.5 s ago: ``done`` finds ``now`` half a tick past the
    deadline ``k_late`` ticks after the next one."""
    ck = WallClock(1.0, policy, spin_us=0.0)
    ck.start()
    ck.t0_ns -= int((k_late + 1.5) * 1e9)               # the tick's deadline k=1 lies k_late + 0.5 s back
    ck._now_k = 0
    return ck


@pytest.mark.parametrize("mode,max_consecutive", [("skip", 0), ("catch_up", 0), ("skip", 2)])
@pytest.mark.parametrize("k_late", [0, 3])
def test_wall_done_advances_the_state_as_wallclock_done(mode, max_consecutive, k_late):
    policy = OverrunPolicy(mode, max_consecutive)
    ref = _clock_in_the_middle_of_tick(k_late, policy)
    ref._consecutive = 1                                 # one overrun before: the limit 2 is reached here
    state = ref.state_array()
    aborted_ref = False
    try:
        ref.done()
    except Exception as exc:                             # noqa: BLE001 - OverrunAbort, compared below
        aborted_ref = type(exc).__name__ == "OverrunAbort"
    aborted = C.wall_done(state)
    assert aborted == aborted_ref == (max_consecutive == 2 and k_late > 0)   # an overrun only when late
    again = WallClock(1.0, policy, spin_us=0.0)
    again.load_state(state)
    for name in ("ticks", "skipped", "overruns", "last_k", "next_k", "_now_k", "_consecutive"):
        assert getattr(again, name) == getattr(ref, name), name


def test_wall_done_without_overrun_resets_the_run_of_overruns():
    ck = WallClock(1.0, OverrunPolicy(), spin_us=0.0)
    ck.start()
    ck._consecutive = 3
    state = ck.state_array()
    assert not C.wall_done(state)
    assert state[C.C_CONSEC] == 0 and state[C.C_NEXT_K] == 2 and state[C.C_TICKS] == 1


def test_wall_wait_returns_at_the_deadline_with_its_lateness():
    ck = WallClock(0.02, OverrunPolicy(), spin_us=0.0)
    ck.start()
    state = ck.state_array()
    late_ns, wall_ns = C.wall_wait(state)
    assert late_ns >= 0 and wall_ns >= 20_000_000
    assert wall_ns - late_ns == 20_000_000               # the deadline of tick 1 since start
    assert state[C.C_NOW_K] == 0                         # during the tick: (k - 1)


def test_state_array_round_trip():
    ck = WallClock(1e-3, OverrunPolicy("catch_up", 5), spin_us=200.0)
    ck.start()
    ck.ticks, ck.skipped, ck.overruns, ck.last_k, ck.next_k, ck._now_k = 7, 3, 2, 9, 10, 9
    a = ck.state_array()
    assert a[C.C_DT_NS] == 1_000_000 and a[C.C_SPIN_NS] == 200_000 and a[C.C_SKIP] == 0 and a[C.C_MAX_CONSEC] == 5
    other = WallClock(1e-3, OverrunPolicy("catch_up", 5))
    other.load_state(a, wall_ns=1_500_000)
    assert (other.ticks, other.skipped, other.overruns, other.last_k, other.next_k) == (7, 3, 2, 9, 10)
    assert other.wall_s == pytest.approx(1.5e-3)
    assert np.array_equal(other.state_array()[1:], a[1:])                      # (t0 stays the other clock's)
