"""CPU of the stand emulator process while ``rig run`` drives it: the whole process and per thread.

Usage (from the repository root, the venv made)::

    sed 's/for 298 s/for 30 s/' config/cyclograms/stand_soak.yaml > /tmp/a7v_soak30.yaml
    .venv/bin/python tests/bench/emulator_cpu.py -- .venv/bin/python -m rig.cli run /tmp/a7v_soak30.yaml \
        --stand emulated --live --stand-config config/stands/a7v_zm44_kes.yaml --quiet --out /tmp/a7v_soak.mcap

It starts the command, finds its child process running ``rig.cli emulate``, waits ``--settle`` seconds,
then reads utime + stime of the process (/proc/PID/stat) and of each of its threads
(/proc/PID/task/TID/stat) at the start and the end of a ``--window`` of wall time, and prints the
share of one core each used (ticks / CLK_TCK / seconds; per thread also user and system apart).  The main thread is the one whose TID is the
PID.  Nothing is asserted; the command is left to finish (or ended by its PID at the end).
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

TCK = os.sysconf("SC_CLK_TCK")


def _ticks(path: str) -> tuple[str, int, int]:
    with open(path) as f:
        text = f.read()
    comm = text[text.index("(") + 1:text.rindex(")")]
    fields = text[text.rindex(")") + 2:].split()
    return comm, int(fields[11]), int(fields[12])         # utime, stime (fields 14, 15 of stat(5))


def _snapshot(pid: int) -> tuple[int, dict[int, tuple[str, int, int]]]:
    _comm, user, system = _ticks(f"/proc/{pid}/stat")
    total = user + system
    threads = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            threads[int(tid)] = _ticks(f"/proc/{pid}/task/{tid}/stat")
        except OSError:
            pass
    return total, threads


def _children(pid: int) -> list[int]:
    out = []
    for tid in os.listdir(f"/proc/{pid}/task"):
        try:
            with open(f"/proc/{pid}/task/{tid}/children") as f:
                out += [int(c) for c in f.read().split()]
        except OSError:
            pass
    return out


def _find_emulator(root: int, timeout_s: float) -> int:
    end = time.monotonic() + timeout_s
    while time.monotonic() < end:
        todo = [root]
        while todo:
            p = todo.pop()
            try:
                with open(f"/proc/{p}/cmdline", "rb") as f:
                    cmd = f.read().split(b"\0")
                if b"emulate" in cmd:
                    return p
                todo += _children(p)
            except OSError:
                pass
        time.sleep(0.2)
    raise SystemExit("no emulator process found")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--settle", type=float, default=6.0, help="seconds after the emulator appears [s]")
    ap.add_argument("--window", type=float, default=15.0, help="measured wall time [s]")
    ap.add_argument("command", nargs=argparse.REMAINDER)
    args = ap.parse_args()
    cmd = args.command[1:] if args.command[:1] == ["--"] else args.command
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL)
    try:
        pid = _find_emulator(proc.pid, 60.0)
        time.sleep(args.settle)
        t0, (a0, th0) = time.monotonic(), _snapshot(pid)
        time.sleep(args.window)
        t1, (a1, th1) = time.monotonic(), _snapshot(pid)
        wall = t1 - t0
        rows = []
        for tid, (comm, user, system) in th1.items():
            if tid in th0:
                du, ds = user - th0[tid][1], system - th0[tid][2]
                rows.append({"tid": tid, "main": tid == pid, "comm": comm, "core": (du + ds) / TCK / wall,
                             "user": du / TCK / wall, "system": ds / TCK / wall})
        rows.sort(key=lambda r: -r["core"])
        result = {"emulator_pid": pid, "window_s": round(wall, 2), "process_core": (a1 - a0) / TCK / wall,
                  "threads": rows}
        print(json.dumps(result, indent=1))
        rc = proc.wait(timeout=120)
        print(f"command exit code {rc}", file=sys.stderr)
    finally:
        if proc.poll() is None:
            proc.terminate()
            proc.wait(timeout=30)
    return 0


if __name__ == "__main__":
    sys.exit(main())
