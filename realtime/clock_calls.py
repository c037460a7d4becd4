"""The clock inside a numba kernel: ``clock_gettime`` and an absolute ``clock_nanosleep``.

A compiled run of ticks (:mod:`rig.run_compiled`) waits for its deadlines without going back to
the interpreter: these intrinsics emit direct calls of the C library's ``clock_gettime`` and
``clock_nanosleep`` (glibc and musl; Linux), as :mod:`drivers.posix_calls` does for ``recv`` and
``send``, so the kernels stay cacheable.

The clocks are Python's: :func:`monotonic_ns` is ``time.perf_counter_ns()`` and
``time.monotonic_ns()`` (both ``CLOCK_MONOTONIC`` on Linux), :func:`realtime_s` is ``time.time()``.
:func:`sleep_until_ns` sleeps to an absolute ``CLOCK_MONOTONIC`` time (``TIMER_ABSTIME``), as
``time.sleep`` does internally; a signal ends it early (the caller re-checks the time).
"""
from __future__ import annotations

import sys

from llvmlite import ir
from numba import njit, types
from numba.core import cgutils
from numba.extending import intrinsic

__all__ = ["monotonic_ns", "realtime_s", "sleep_until_ns", "wall_wait", "wall_done", "AVAILABLE"]

#: the intrinsics call Linux's C library by name; elsewhere the Python loop runs
AVAILABLE = sys.platform.startswith("linux")

CLOCK_REALTIME, CLOCK_MONOTONIC, TIMER_ABSTIME = 0, 1, 1       # Linux's values

_I32, _I64 = ir.IntType(32), ir.IntType(64)
_TIMESPEC = ir.LiteralStructType([_I64, _I64])                 # struct timespec on 64-bit Linux


def _gettime(builder, clock: int):
    """(seconds, nanoseconds) of ``clock`` as two i64."""
    fnty = ir.FunctionType(_I32, [_I32, _TIMESPEC.as_pointer()])
    fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_gettime")
    ts = cgutils.alloca_once(builder, _TIMESPEC)
    builder.call(fn, [ir.Constant(_I32, clock), ts])
    sec = builder.load(builder.gep(ts, [ir.Constant(_I32, 0), ir.Constant(_I32, 0)]))
    nsec = builder.load(builder.gep(ts, [ir.Constant(_I32, 0), ir.Constant(_I32, 1)]))
    return sec, nsec


@intrinsic
def monotonic_ns(typingctx):
    """``CLOCK_MONOTONIC`` [ns] (``time.perf_counter_ns()``)."""
    def codegen(context, builder, signature, args):
        sec, nsec = _gettime(builder, CLOCK_MONOTONIC)
        return builder.add(builder.mul(sec, ir.Constant(_I64, 1_000_000_000)), nsec)
    return types.int64(), codegen


@intrinsic
def realtime_s(typingctx):
    """``CLOCK_REALTIME`` [s] (``time.time()``)."""
    def codegen(context, builder, signature, args):
        sec, nsec = _gettime(builder, CLOCK_REALTIME)
        f64 = ir.DoubleType()
        return builder.fadd(builder.sitofp(sec, f64),
                            builder.fmul(builder.sitofp(nsec, f64), ir.Constant(f64, 1e-9)))
    return types.float64(), codegen


@intrinsic
def sleep_until_ns(typingctx, deadline_ns):
    """Sleep until ``CLOCK_MONOTONIC`` reaches ``deadline_ns`` [ns]; returns 0, or the error number
    (``EINTR``: a signal ended the sleep early)."""
    def codegen(context, builder, signature, args):
        (deadline,) = args
        fnty = ir.FunctionType(_I32, [_I32, _I32, _TIMESPEC.as_pointer(), _TIMESPEC.as_pointer()])
        fn = cgutils.get_or_insert_function(builder.module, fnty, "clock_nanosleep")
        ts = cgutils.alloca_once(builder, _TIMESPEC)
        billion = ir.Constant(_I64, 1_000_000_000)
        builder.store(builder.sdiv(deadline, billion), builder.gep(ts, [ir.Constant(_I32, 0), ir.Constant(_I32, 0)]))
        builder.store(builder.srem(deadline, billion), builder.gep(ts, [ir.Constant(_I32, 0), ir.Constant(_I32, 1)]))
        rc = builder.call(fn, [ir.Constant(_I32, CLOCK_MONOTONIC), ir.Constant(_I32, TIMER_ABSTIME), ts,
                               ir.Constant(_TIMESPEC.as_pointer(), None)])
        return builder.sext(rc, _I64)
    return types.int64(types.int64), codegen


# ---- the wall clock's tick in a kernel (realtime.wall_clock.WallClock, state in one int64 array) ----
#: indices of the clock's state array (:meth:`realtime.wall_clock.WallClock.state_array`)
C_T0, C_NEXT_K, C_LAST_K, C_NOW_K, C_TICKS, C_SKIPPED, C_OVERRUNS, C_CONSEC = range(8)
C_DT_NS, C_SPIN_NS, C_SKIP, C_MAX_CONSEC, C_EINTR = range(8, 13)
CLOCK_STATE = 13


@njit(cache=True, _nrt=False)
def wall_wait(clk):
    """:meth:`realtime.wall_clock.WallClock.wait`: sleep (then spin ``C_SPIN_NS``) to the next deadline;
    returns ``(lateness [ns], wall time since start [ns])``.  A signal that ends the sleep early is
    counted in ``clk[C_EINTR]`` (the caller gives the interpreter a chance to run its handler)."""
    deadline = clk[C_T0] + clk[C_NEXT_K] * clk[C_DT_NS]
    clk[C_NOW_K] = clk[C_NEXT_K] - 1
    wake = deadline - clk[C_SPIN_NS]
    if monotonic_ns() < wake:
        if sleep_until_ns(wake) != 0:
            clk[C_EINTR] += 1
    while True:
        now = monotonic_ns()
        if now >= deadline:
            return now - deadline, now - clk[C_T0]


@njit(cache=True, _nrt=False)
def wall_done(clk):
    """:meth:`realtime.wall_clock.WallClock.done`; returns True when the policy's consecutive-overrun
    limit is reached (the caller raises :class:`realtime.wall_clock.OverrunAbort`)."""
    clk[C_TICKS] += 1
    clk[C_LAST_K] = clk[C_NEXT_K]
    clk[C_NOW_K] = clk[C_NEXT_K]
    clk[C_NEXT_K] += 1
    next_deadline = clk[C_T0] + clk[C_NEXT_K] * clk[C_DT_NS]
    now = monotonic_ns()
    if now > next_deadline:
        clk[C_OVERRUNS] += 1
        clk[C_CONSEC] += 1
        if clk[C_MAX_CONSEC] > 0 and clk[C_CONSEC] >= clk[C_MAX_CONSEC]:
            return True
        if clk[C_SKIP]:
            missed = (now - next_deadline) // clk[C_DT_NS] + 1
            clk[C_SKIPPED] += missed
            clk[C_NEXT_K] += missed
    else:
        clk[C_CONSEC] = 0
    return False
