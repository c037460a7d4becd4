"""Helpers of the benchmarks: CPU per process of a process tree from /proc (Linux), cyclictest's figures.

:class:`TreeSampler` runs a thread that reads ``/proc/<pid>/stat`` (utime + stime) of a root process and
all its descendants once per ``period_s`` and keeps, per process, the CPU it used after ``skip_s`` (the
start-up: imports, numba's cache, the logger's files) -- the steady state.  ``shares()`` gives each
process's CPU as a fraction of one core over the steady window, named by what it is (``rig run``,
``rig emulate``, the logger, the wire I/O helper).
"""
from __future__ import annotations

import os
import re
import threading
import time

_HZ = os.sysconf("SC_CLK_TCK")


def _children() -> dict[int, list[int]]:
    out: dict[int, list[int]] = {}
    for name in os.listdir("/proc"):
        if name.isdigit():
            try:
                with open(f"/proc/{name}/stat") as f:
                    ppid = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            out.setdefault(ppid, []).append(int(name))
    return out


def tree(root: int) -> list[int]:
    """``root`` and its descendants."""
    kids, out, todo = _children(), [root], [root]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def cpu_s(pid: int) -> float | None:
    """User + system CPU of ``pid`` so far [s]."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            rest = f.read().rsplit(")", 1)[1].split()
        return (int(rest[11]) + int(rest[12])) / _HZ
    except (OSError, IndexError, ValueError):
        return None


def role(pid: int) -> str:
    """What a process of the rig is, from its command line."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            cmd = f.read().replace(b"\0", b" ").decode(errors="replace")
    except OSError:
        return "gone"
    if " emulate " in cmd:
        return "emulator"
    if "spawn_main" in cmd:
        return "helper"            # the logger, or rig-wire-io (told apart by start order in shares())
    if " run " in cmd:
        return "loop"
    return cmd.split(" ")[0].rsplit("/", 1)[-1] or "?"


class TreeSampler:
    """Steady-state CPU per process of ``root``'s tree (see the module docstring)."""

    def __init__(self, root: int, skip_s: float = 15.0, period_s: float = 1.0):
        self.root, self.skip_s, self.period_s = root, float(skip_s), float(period_s)
        self._first: dict[int, tuple[float, float]] = {}
        self._last: dict[int, tuple[float, float]] = {}
        self._roles: dict[int, str] = {}
        self._order: list[int] = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "TreeSampler":
        self._t0 = time.monotonic()
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)

    def _run(self) -> None:
        while not self._stop.wait(self.period_s):
            now = time.monotonic()
            for pid in tree(self.root):
                c = cpu_s(pid)
                if c is None:
                    continue
                if pid not in self._roles:
                    self._roles[pid] = role(pid)
                    self._order.append(pid)
                if now - self._t0 >= self.skip_s:
                    self._first.setdefault(pid, (now, c))
                    self._last[pid] = (now, c)

    def shares(self) -> dict[str, float]:
        """Fraction of one core per process over its steady window; helpers named logger / wire_io."""
        out: dict[str, float] = {}
        helpers = [p for p in self._order if self._roles[p] == "helper"]
        for pid, (t1, c1) in self._last.items():
            t0, c0 = self._first[pid]
            if t1 - t0 < 5 * self.period_s:
                continue
            name = self._roles[pid]
            if name == "helper":        # rig-wire-io starts before the logger (configure, then the run)
                name = "logger" if len(helpers) == 1 or pid == helpers[-1] else "wire_io"
            out[name] = out.get(name, 0.0) + (c1 - c0) / (t1 - t0)
        out["total"] = sum(out.values())
        return out


def cyclictest_late_per_min(text: str, minutes: float, hist_us: int = 2000) -> dict:
    """Cycles later than 1 ms per minute, from cyclictest's histogram (``-h hist_us``) output."""
    late = missed = cycles = 0
    for line in text.splitlines():
        m = re.match(r"^(\d+)\s+(\d+)", line)
        if m:
            cycles += int(m.group(2))
            if int(m.group(1)) >= 1000:
                late += int(m.group(2))
                missed += int(m.group(2)) * (int(m.group(1)) // 1000)
    over = re.search(r"# Histogram Overflows: (\d+)", text)
    late += int(over.group(1)) if over else 0
    cycles += int(over.group(1)) if over else 0
    missed += int(over.group(1)) * (hist_us // 1000) if over else 0   # beyond the histogram: at least that
    mx = re.search(r"# Max Latencies: (\d+)", text)
    avg = re.search(r"# Avg Latencies: (\d+)", text)
    # after a stall cyclictest skips the intervals it missed (a 50 ms SIGSTOP shows as one late cycle and
    # 50 fewer cycles), as the loop's --overrun skip does: a cycle L late skipped floor(L / 1 ms) -- the
    # deadlines the host alone made a 1 kHz loop skip, as a fraction of the cycles
    return {"late_per_min": late / minutes, "skipped_fraction": missed / max(cycles + missed, 1),
            "max_us": int(mx.group(1)) if mx else None,
            "avg_us": int(avg.group(1)) if avg else None}
