"""The shared-memory row ring, the logger process and the wall clock's bookkeeping.

No timing is asserted (this machine class stalls for up to 200 ms); the
tests check order, counts and that nothing is lost silently.
"""
from __future__ import annotations

import time

import numpy as np
import pytest

from realtime.os_tuning import restore, tune
from realtime.ring_buffer import RowRing
from realtime.wall_clock import OverrunAbort, OverrunPolicy, WallClock
from rig.log_process import ChannelSpec, LogProcess
from rig.mcap_log import read_log


def test_ring_keeps_order_across_wraparound():
    ring = RowRing(3, 8)
    try:
        seen = []
        k = 0
        for burst in (5, 7, 3, 8, 1):
            rows = np.array([[k + i, 2 * (k + i), -(k + i)] for i in range(burst)], dtype=float)
            assert ring.push_block(rows) == burst
            k += burst
            seen.append(ring.pop_all())
        got = np.vstack(seen)
        np.testing.assert_array_equal(got[:, 0], np.arange(k))
        np.testing.assert_array_equal(got[:, 1], 2 * np.arange(k))
        assert ring.overflows == 0 and ring.pending == 0
    finally:
        ring.release()


def test_full_ring_counts_every_row_it_could_not_take():
    ring = RowRing(2, 4)
    try:
        assert ring.push_block(np.ones((3, 2))) == 3
        assert ring.push(np.ones(2)) is True
        assert ring.push(np.ones(2)) is False
        assert ring.push_block(np.ones((5, 2))) == 0
        assert ring.overflows == 6
        assert ring.push_block(np.ones((5, 2)), count_overflow=False) == 0
        assert ring.overflows == 6
        assert len(ring.pop_all(limit=3)) == 3 and ring.pending == 1
    finally:
        ring.release()


def test_a_second_handle_sees_the_same_rows():
    ring = RowRing(2, 16)
    other = RowRing(name=ring.name)
    try:
        ring.push(np.array([1.5, 2.5]))
        ring.close()
        assert other.closed and other.pop_all().tolist() == [[1.5, 2.5]]
    finally:
        other.release()
        ring.release()


def test_logger_process_writes_every_row_and_event(tmp_path):
    path = tmp_path / "log.mcap"
    specs = [ChannelSpec("/a", (("x", "m"), ("y", "m/s")), 1, 3), ChannelSpec("/b", (("z", "-"),), 3, 4)]
    n = 25000                                    # more than the ring holds: the writer must keep up or wait
    rows = np.zeros((n, 4))
    rows[:, 0] = np.arange(n) * 1e-3
    rows[:, 1] = np.arange(n)
    rows[:, 2] = -np.arange(n)
    rows[:, 3] = 7.0
    with LogProcess(path, specs, 4, {"run": {"clock": "stepped"}}, capacity=4096) as lp:
        for i in range(0, n, 1000):
            lp.push_block_wait(rows[i:i + 1000])
        lp.event(1.0, "step_start", "one", {"index": 0.0})
    log = read_log(path)
    assert not log.truncated
    a = log.channels["/a"]
    np.testing.assert_array_equal(a["x"], np.arange(n))
    np.testing.assert_array_equal(log.channels["/b"]["z"], np.full(n, 7.0))
    assert log.metadata["log_stats"]["rows_written"] == str(n)
    assert log.metadata["log_stats"]["ring_overflows"] == "0"
    assert [e["message"] for e in log.events] == ["one"]


def test_wall_clock_counts_ticks_and_never_reports_negative_lateness():
    clock = WallClock(1e-3, OverrunPolicy("skip"))
    clock.start()
    late = []
    for _ in range(200):
        late.append(clock.wait())
        clock.done()
    # a tick's time is its deadline: skipped deadlines (a host stall) count too
    assert clock.ticks == 200 and clock.now == pytest.approx((clock.ticks + clock.skipped) * 1e-3)
    assert min(late) >= 0


def test_skip_policy_skips_the_deadlines_a_long_tick_missed():
    clock = WallClock(1e-3, OverrunPolicy("skip"))
    clock.start()
    clock.wait()
    time.sleep(0.0105)                  # a 10.5 ms tick: at least 10 deadlines are gone
    clock.done()
    assert clock.overruns == 1 and clock.skipped >= 10
    assert clock.ticks == 1             # the model advanced one tick, not eleven


def test_abort_after_consecutive_overruns():
    clock = WallClock(1e-3, OverrunPolicy("catch_up", max_consecutive=3))
    clock.start()
    with pytest.raises(OverrunAbort):
        for _ in range(10):
            clock.wait()
            time.sleep(0.003)
            clock.done()
    assert clock.overruns == 3


def test_tuning_reports_what_it_did_and_restores():
    import gc
    t = tune(cpu=0, fifo_priority=0, freeze_gc=True)
    try:
        assert "gc_frozen" in t.applied and not gc.isenabled()
        assert "cpu0" in t.applied or "cpu" in t.skipped
    finally:
        restore(t)
    assert gc.isenabled()
    with pytest.raises(ValueError):
        OverrunPolicy("sometimes")


def test_loop_cpu_takes_a_number_auto_or_none():
    import os

    import pytest

    from realtime.os_tuning import loop_cpu

    assert loop_cpu("none") is None and loop_cpu(" None ") is None
    assert loop_cpu("3") == 3 and loop_cpu("0") == 0
    allowed = sorted(os.sched_getaffinity(0))
    assert loop_cpu("auto") == (allowed[-1] if len(allowed) >= 2 else None)   # a CPU of its own, or nothing
    for bad in ("-1", "x", "1.5", ""):
        with pytest.raises(ValueError):
            loop_cpu(bad)
