"""Clocks and timing statistics of the fixed-step loop.

The loop owns time: models and controllers are handed ``t`` and ``dt`` and
never read a clock.  Two clocks share one interface:

* :class:`SteppedClock` — deterministic, as fast as possible.  It has no
  deadlines, so lateness is zero by definition; what it records is the wall
  time the work took (per block of ticks, spread evenly over its ticks).
* the wall clock (absolute deadlines, sleep then spin, ``realtime/wall_clock.py``)
  — it records each tick's lateness against its deadline; its time is the
  deadlines' (skipped deadlines are gaps in it).

Both offer ``now``, ``ticks``, ``next_tick`` (the coming tick's time in ticks:
its time is ``next_tick dt``) and ``elapsed`` (ticks of time since the
previous tick: always 1 here).

The ``/timing`` log channel (:data:`TIMING_SIGNALS`) has per tick: lateness
[us], work time [us], the late flag and ``timing/wall_s``, the wall time since
the loop started, taken at the start of the tick (``time.perf_counter``).
:class:`TimingRecorder` fills it for blocks of stepped ticks.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

TIMING_SIGNALS = (("timing/lateness_us", "us"), ("timing/work_us", "us"), ("timing/late", "-"),
                  ("timing/wall_s", "s"))


class SteppedClock:
    """Simulated time advanced by whole ticks.

    Args:
        dt: tick [s].
    """

    name = "stepped"

    def __init__(self, dt: float):
        if not dt > 0:
            raise ValueError(f"tick must be positive, got {dt!r} s")
        self.dt = float(dt)
        self.ticks = 0

    @property
    def now(self) -> float:
        """Simulated time [s]."""
        return self.ticks * self.dt

    @property
    def next_tick(self) -> int:
        """The coming tick's time in ticks (``ticks + 1``)."""
        return self.ticks + 1

    @property
    def elapsed(self) -> int:
        """Ticks of time from the last tick to the coming one: always 1 (no deadlines to skip)."""
        return 1

    def advance(self, n: int) -> None:
        """Account for ``n`` ticks done."""
        self.ticks += int(n)

    def ticks_for(self, seconds: float) -> int:
        """Whole ticks in a duration (rounded to the nearest tick, at least 0)."""
        return max(0, int(round(seconds / self.dt)))


@dataclass
class TimingBlock:
    """Timing rows of a block of ticks, ready for the log."""

    t: np.ndarray        # (n,) tick end times [s]
    values: np.ndarray   # (n, 4) lateness [us], work [us], late flag, wall time [s] (TIMING_SIGNALS)


class TimingRecorder:
    """Measures the wall time of blocks of ticks done by a stepped clock.

    ``timing/wall_s`` is measured from the first :meth:`start`; a block's ticks
    start evenly spread over its work time.
    """

    def __init__(self) -> None:
        self._t0 = 0.0
        self._origin: float | None = None
        self.total_work_s = 0.0
        self.ticks = 0

    def start(self) -> None:
        self._t0 = time.perf_counter()
        if self._origin is None:
            self._origin = self._t0

    def stop(self, t_rows: np.ndarray) -> TimingBlock:
        """Close the block started by :meth:`start` for the ticks ending at ``t_rows``."""
        work = time.perf_counter() - self._t0
        n = len(t_rows)
        self.total_work_s += work
        self.ticks += n
        vals = np.zeros((n, len(TIMING_SIGNALS)))
        if n:
            vals[:, 1] = work / n * 1e6
            vals[:, 3] = (self._t0 - (self._origin or self._t0)) + np.arange(n) * (work / n)
        return TimingBlock(np.asarray(t_rows, dtype=np.float64), vals)
