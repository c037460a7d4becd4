"""The wall clock of the fixed-step loop: absolute deadlines, sleep then spin, honest lateness.

Deadlines are absolute (``t0 + k dt`` on ``time.perf_counter_ns``, k = 1, 2, ...), so a late
tick does not shift the ones after it.  The loop sleeps until ``spin_us``
before the deadline and spins the rest (FIELD_NOTES: p50 lateness ≈ 0.2 µs at
1 kHz this way; the tail is the host's).  Every tick's lateness (start minus
deadline) is returned by :meth:`WallClock.wait`, which also notes the tick's
start (:attr:`WallClock.wall_s`); the caller closes the tick with :meth:`WallClock.done`.

Time is wall time on the deadline grid: the tick that ran for deadline k has
the time ``k dt`` (:attr:`WallClock.now` once it is done; during it ``now`` is
``(k - 1) dt``, the stepped clock's convention), and :attr:`WallClock.elapsed`
is the number of deadlines since the previous tick's (1, or more after
skipped deadlines; ``dt_actual = elapsed dt``).  Step durations, ramps,
condition holds and rates are reckoned on this time, so they keep to the
stand's wall time whatever the host's stalls.

Overrun policy (from the run config):

* ``skip`` — when the work of a tick ran past the next deadline(s), those
  deadlines are skipped (counted in ``skipped``) and the loop resumes at the
  next one in the future; the next tick's time is that deadline's, so a
  skipped deadline is a gap in the time (and in the log's ``t``), not a tick
  the run falls behind by;
* ``catch_up`` — no deadline is skipped: late ticks run back to back until the
  loop is on time again (each with ``elapsed`` 1);
* ``abort`` after ``max_consecutive`` overruns in a row, with either policy:
  :class:`OverrunAbort` is raised.

The time source (``time_ns``, ``sleep``) can be replaced, e.g. by a test's
simulated host with stalls at chosen ticks.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from realtime import clock_calls as C
from foundation.errors import RigError


class OverrunAbort(RigError):
    """Too many consecutive ticks missed their deadline."""

    exit_code = 1


@dataclass(frozen=True)
class OverrunPolicy:
    """What to do when a tick misses its deadline."""

    mode: str = "skip"            # "skip" | "catch_up"
    max_consecutive: int = 0      # abort after this many overruns in a row; 0 = never

    def __post_init__(self):
        if self.mode not in ("skip", "catch_up"):
            raise ValueError(f"overrun mode must be 'skip' or 'catch_up', got {self.mode!r}")
        if self.max_consecutive < 0:
            raise ValueError("max_consecutive must be >= 0")


class WallClock:
    """Fixed-step wall clock on absolute deadlines.

    Args:
        dt: tick [s].
        policy: overrun policy.
        spin_us: spin this long before each deadline instead of sleeping [µs].
        time_ns: monotonic time source [ns] (default ``time.perf_counter_ns``).
        sleep: sleep [s] (default ``time.sleep``).
    """

    name = "wall"

    def __init__(self, dt: float, policy: OverrunPolicy | None = None, spin_us: float = 200.0,
                 time_ns=None, sleep=None):
        if not dt > 0:
            raise ValueError(f"tick must be positive, got {dt!r} s")
        self.dt = float(dt)
        self.dt_ns = int(round(dt * 1e9))
        self.policy = policy or OverrunPolicy()
        self.spin_ns = int(spin_us * 1e3)
        self._time_ns = time_ns or time.perf_counter_ns
        self._sleep = sleep or time.sleep
        self.ticks = 0            # ticks run
        self.skipped = 0          # deadlines skipped (policy "skip")
        self.overruns = 0         # ticks whose work ran past the next deadline
        self.last_k = 0           # deadline index of the last tick done (0: none yet)
        self.next_k = 1           # deadline index of the next tick
        self.wall_s = 0.0         # start of the current (last) tick, since start() [s]
        self.t0_ns = 0
        self._now_k = 0
        self._consecutive = 0

    def start(self) -> None:
        """Set tick 0's deadline one tick from now."""
        self.t0_ns = self._time_ns()
        self.last_k, self.next_k, self._now_k = 0, 1, 0

    @property
    def now(self) -> float:
        """Run time [s] on the deadline grid: the last tick's ``k dt``; during a tick ``(k - 1) dt``."""
        return self._now_k * self.dt

    @property
    def next_tick(self) -> int:
        """Deadline index k of the next (or current) tick: its time is ``k dt``."""
        return self.next_k

    @property
    def elapsed(self) -> int:
        """Ticks of time from the last tick done to the next (current) one: 1, more after skipped deadlines."""
        return self.next_k - self.last_k

    def wait(self) -> int:
        """Wait for the next deadline; returns the lateness of the tick start [ns] (>= 0)."""
        deadline = self.t0_ns + self.next_k * self.dt_ns
        self._now_k = self.next_k - 1
        now = self._time_ns()
        rest = deadline - now - self.spin_ns
        if rest > 0:
            self._sleep(rest * 1e-9)
        while True:
            now = self._time_ns()
            if now >= deadline:
                self.wall_s = (now - self.t0_ns) * 1e-9
                return now - deadline

    def state_array(self) -> np.ndarray:
        """The clock's state for a compiled run of ticks (:mod:`realtime.clock_calls`, indices ``C_*``);
        :meth:`load_state` takes it back."""
        a = np.zeros(C.CLOCK_STATE, dtype=np.int64)
        a[C.C_T0], a[C.C_NEXT_K], a[C.C_LAST_K], a[C.C_NOW_K] = self.t0_ns, self.next_k, self.last_k, self._now_k
        a[C.C_TICKS], a[C.C_SKIPPED], a[C.C_OVERRUNS], a[C.C_CONSEC] = (self.ticks, self.skipped, self.overruns,
                                                                        self._consecutive)
        a[C.C_DT_NS], a[C.C_SPIN_NS] = self.dt_ns, self.spin_ns
        a[C.C_SKIP], a[C.C_MAX_CONSEC] = int(self.policy.mode == "skip"), self.policy.max_consecutive
        return a

    def load_state(self, a: np.ndarray, wall_ns: int | None = None) -> None:
        """Take back the state of :meth:`state_array` after a compiled run (``wall_ns``: the last tick's
        start since :meth:`start` [ns])."""
        self.next_k, self.last_k, self._now_k = int(a[C.C_NEXT_K]), int(a[C.C_LAST_K]), int(a[C.C_NOW_K])
        self.ticks, self.skipped, self.overruns = int(a[C.C_TICKS]), int(a[C.C_SKIPPED]), int(a[C.C_OVERRUNS])
        self._consecutive = int(a[C.C_CONSEC])
        if wall_ns is not None:
            self.wall_s = wall_ns * 1e-9

    def overrun_abort(self) -> OverrunAbort:
        """The error :meth:`done` raises when the policy's consecutive-overrun limit is reached."""
        return OverrunAbort(f"{self._consecutive} consecutive ticks overran their deadline "
                            f"(tick {self.ticks}, t = {self.now:.3f} s)")

    def done(self) -> None:
        """Close the tick: its time becomes ``now``; apply the overrun policy and set the next deadline."""
        self.ticks += 1
        self.last_k = self._now_k = self.next_k
        self.next_k += 1
        next_deadline = self.t0_ns + self.next_k * self.dt_ns
        now = self._time_ns()
        if now > next_deadline:
            self.overruns += 1
            self._consecutive += 1
            if self.policy.max_consecutive and self._consecutive >= self.policy.max_consecutive:
                raise self.overrun_abort()
            if self.policy.mode == "skip":
                missed = int((now - next_deadline) // self.dt_ns + 1)
                self.skipped += missed
                self.next_k += missed
        else:
            self._consecutive = 0
