"""Where a wall-clock tick's work goes: ``rig run`` with a timer around each part of the tick.

::

    .venv/bin/python tests/bench/tick_parts.py run config/cyclograms/stand_soak.yaml --stand emulated \\
        --tick python --live --stand-config config/stands/a7v_zm44_kes.yaml --quiet --out /tmp/soak.mcap

Any ``rig`` command line works (with ``--tick python``: the compiled loop, the default, calls none of
these methods); at the end the p50 / p90 / p99 of each part over the last two thirds of
the run go to stderr.  The timers wrap the methods from outside (nothing in the package changes) and
cost about 0.3 µs each, so the parts add up to a little more than ``timing/work_us`` of the same run.
"""
from __future__ import annotations

import atexit
import sys
import time
from pathlib import Path

import numpy as np

PARTS: dict[str, list[int]] = {}


def _timed(owner, name: str, key: str) -> None:
    inner = getattr(owner, name)

    def timed(*args, **kwargs):
        t0 = time.perf_counter_ns()
        try:
            return inner(*args, **kwargs)
        finally:
            PARTS.setdefault(key, []).append(time.perf_counter_ns() - t0)

    setattr(owner, name, timed)


def _report() -> None:
    for key, ns in PARTS.items():
        a = np.asarray(ns[len(ns) // 3:], dtype=float) / 1e3
        if a.size:
            p50, p90, p99 = np.percentile(a, [50, 90, 99])
            print(f"{key:24s} n={a.size:7d}  p50 {p50:7.1f}  p90 {p90:7.1f}  p99 {p99:7.1f} us", file=sys.stderr)


def main() -> int:
    sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
    from drivers import can_unix, stand, wire_inline, wire_stand
    from rig import log_process, run, supervisor
    from rig.cli import main as rig_main

    _timed(stand.Stand, "read", "read")
    _timed(wire_inline.InlineIO, "read_bound", "read: InlineIO.read_bound")
    _timed(wire_inline, "read_tick", "read: kernel (recv, intake, table)")
    _timed(supervisor.LimitSupervisor, "check", "supervisor")
    _timed(supervisor.LimitSupervisor, "apply_caps", "supervisor: caps")
    _timed(stand.Stand, "write", "write")
    _timed(wire_stand, "pack_send", "write: kernel (pack, send)")
    _timed(can_unix.UnixDatagramBus, "peer_fds", "write: peers")
    _timed(wire_stand.WireStand, "_write_compiled", "write: _write_compiled")
    _timed(log_process.LogProcess, "push", "log row")
    _timed(run._StepState, "finished", "step: finished?")
    atexit.register(_report)
    sys.argv = ["rig", *sys.argv[1:]]
    return rig_main()


if __name__ == "__main__":          # the logger is a spawned process: it imports this file, runs nothing
    sys.exit(main())
