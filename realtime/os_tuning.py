"""Operating-system tuning for the real-time loop, each step optional and reported.

* the garbage collector frozen (``gc.freeze()``) and disabled while the loop
  runs — one gen-2 collection costs 2–13 ms on this machine class;
* the loop pinned to one CPU (``os.sched_setaffinity``);
* SCHED_FIFO at a given priority (``os.sched_setscheduler``) when permitted
  (root, or CAP_SYS_NICE); RT throttling stays on, so a loop that spins 100 %
  gets throttled — the loop sleeps most of each tick;
* memory locked (``mlockall`` through ctypes) so page faults do not stall it.

:func:`tune` returns what it applied and what it could not; :func:`restore`
undoes it.  Nothing here is required for correctness.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import threading
from typing import Iterable
from dataclasses import dataclass, field

MCL_CURRENT, MCL_FUTURE = 1, 2


@dataclass
class Tuning:
    """What :func:`tune` did (``applied``) and why the rest was not done (``skipped``)."""

    applied: list[str] = field(default_factory=list)
    skipped: dict[str, str] = field(default_factory=dict)
    _affinity: set[int] | None = None
    _sched: tuple[int, int] | None = None
    _gc_was_enabled: bool = True

    def as_metadata(self) -> dict[str, str]:
        return {"applied": ",".join(self.applied) or "none",
                **{f"skipped_{k}": v for k, v in self.skipped.items()}}


def loop_cpu(spec: str) -> int | None:
    """The CPU to pin the loop to, from ``rig run --cpu``: ``N`` as given; ``auto`` the highest CPU
    this process may run on when it may run on two or more (the loop then has a CPU to itself: the
    emulator it wakes with every send, the logger and the other helpers run on the rest, and neither
    preempts nor evicts the loop's caches -- on this two-core machine class, with another job loading
    it, work per tick p50 went from ≈ 75 to ≈ 47 µs, p99 from ≈ 220 to ≈ 110 µs); ``none`` no pinning.

    Raises:
        ValueError: ``spec`` is none of these.
    """
    spec = str(spec).strip().lower()
    if spec == "none":
        return None
    if spec == "auto":
        try:
            allowed = sorted(os.sched_getaffinity(0))
        except (AttributeError, OSError):
            return None
        return allowed[-1] if len(allowed) >= 2 else None
    try:
        cpu = int(spec)
    except ValueError:
        raise ValueError(f"expected a CPU number, 'auto' or 'none', got {spec!r}") from None
    if cpu < 0:
        raise ValueError(f"a CPU number is >= 0, got {cpu}")
    return cpu


def move_off_cpu(pids: Iterable[int], cpu: int, keep: int | None = None) -> list[int]:
    """Keep every thread of the processes ``pids`` off ``cpu`` (the loop's), but thread ``keep`` (the
    loop's own, when ``pids`` holds its process); returns the PIDs moved.

    ``sched_setaffinity`` acts on one thread: each thread under
    ``/proc/PID/task`` is moved.  Nothing happens on a one-CPU machine.
    """
    others = set(os.sched_getaffinity(0)) | set(range(os.cpu_count() or 1))
    others.discard(cpu)
    moved = []
    if not others:
        return moved
    for pid in pids:
        try:
            tids = [int(x) for x in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            continue
        for tid in tids:
            if tid == keep:
                continue
            try:
                os.sched_setaffinity(tid, others)
            except OSError:
                pass
        moved.append(pid)
    return moved


def set_fifo(pids: Iterable[int], priority: int) -> list[int]:
    """Give every thread of the processes ``pids`` SCHED_FIFO ``priority``; returns the PIDs changed.

    For the run's wire I/O process and the emulated stand (hardware stand-ins):
    below the loop's priority, above everything that is not real time, so a
    busy host does not starve them for longer than the signal-age limits.
    """
    changed = []
    if priority <= 0:
        return changed
    for pid in pids:
        try:
            tids = [int(x) for x in os.listdir(f"/proc/{pid}/task")]
        except OSError:
            continue
        ok = False
        for tid in tids:
            try:
                os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
                ok = True
            except OSError:
                pass
        if ok:
            changed.append(pid)
    return changed


def tune(*, cpu: int | None = None, fifo_priority: int = 0, lock_memory: bool = False,
         freeze_gc: bool = True, helpers: Iterable[int] = (), rt_helpers: Iterable[int] = ()) -> Tuning:
    """Apply the requested tuning to the calling thread.

    Args:
        cpu: Pin the calling thread to this CPU, and move the ``helpers`` off it.
        fifo_priority: SCHED_FIFO priority (0: leave the policy alone).
        lock_memory: ``mlockall`` current and future pages.
        freeze_gc: Collect, freeze and disable the garbage collector.
        helpers: PIDs of this run's helper processes (logger, wire I/O), kept off ``cpu``.
        rt_helpers: PIDs that get SCHED_FIFO ``fifo_priority - 1`` with the loop (wire I/O, emulator).
    """
    t = Tuning()
    if freeze_gc:
        t._gc_was_enabled = gc.isenabled()
        gc.collect()
        gc.freeze()
        gc.disable()
        t.applied.append("gc_frozen")
    if cpu is not None:
        try:
            t._affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, {cpu})
            t.applied.append(f"cpu{cpu}")
            # the helpers, and this process's other threads (the Modbus poller), off the loop's CPU
            if move_off_cpu([*helpers, os.getpid()], cpu, keep=threading.get_native_id()):
                t.applied.append(f"helpers_off_cpu{cpu}")
        except (OSError, AttributeError, ValueError) as exc:
            t.skipped["cpu"] = str(exc)
    if fifo_priority > 0:
        try:
            t._sched = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(fifo_priority))
            t.applied.append(f"SCHED_FIFO:{fifo_priority}")
            rt = set_fifo(rt_helpers, fifo_priority - 1)
            if rt:
                t.applied.append(f"helpers_SCHED_FIFO:{fifo_priority - 1}:" + "/".join(map(str, rt)))
        except (OSError, AttributeError) as exc:
            t._sched = None
            t.skipped["sched_fifo"] = str(exc)
    if set_timer_slack(TIMER_SLACK_NS):
        t.applied.append(f"timer_slack:{TIMER_SLACK_NS}ns")
    else:
        t.skipped["timer_slack"] = "prctl(PR_SET_TIMERSLACK) not available"
    if lock_memory:
        libc_name = ctypes.util.find_library("c")
        try:
            libc = ctypes.CDLL(libc_name, use_errno=True)
            if libc.mlockall(MCL_CURRENT | MCL_FUTURE) != 0:
                raise OSError(ctypes.get_errno(), os.strerror(ctypes.get_errno()))
            t.applied.append("mlockall")
        except OSError as exc:
            t.skipped["mlockall"] = str(exc)
    return t


#: timer slack of a real-time thread [ns]: Linux lets a normal thread's sleep end up to 50 µs late
#: (its default slack) so that wake-ups can be merged; the loop and the emulator sleep to their deadline
#: instead of spinning for it (a 200 µs spin per 1 ms tick was a fifth of a core)
TIMER_SLACK_NS = 1000
_PR_SET_TIMERSLACK = 29


def set_timer_slack(ns: int) -> bool:
    """Set the calling thread's timer slack (``prctl(PR_SET_TIMERSLACK)``); False where not available."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c"), use_errno=True)
        return libc.prctl(_PR_SET_TIMERSLACK, ctypes.c_ulong(int(ns)), 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def restore(t: Tuning) -> None:
    """Undo :func:`tune` (scheduler, affinity, garbage collector)."""
    if t._sched is not None:
        policy, prio = t._sched
        try:
            os.sched_setscheduler(0, policy, os.sched_param(prio))
        except OSError:
            pass
    if t._affinity is not None:
        try:
            os.sched_setaffinity(0, t._affinity)
        except OSError:
            pass
    if "gc_frozen" in t.applied:
        gc.unfreeze()
        if t._gc_was_enabled:
            gc.enable()
