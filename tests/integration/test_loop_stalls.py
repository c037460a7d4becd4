"""Stalls of the loop process: the steps end on wall time and a stall shorter than the watchdog never trips.

``rig run stand_smoke.yaml --stand emulated`` is stopped ten times with SIGSTOP/SIGCONT, 20 ms each,
while its ``charge`` step (a ``for 3 s`` hold) runs.  Expected, derived from the cyclogram and the DBC:

* the run completes without a trip: a 20 ms stall plus at most one heartbeat period (10 ms) between the
  last heartbeat and the stall is 30 ms, below the emulator's 50 ms watchdog;
* ``charge`` lasts 3 s of deadline time and ``vent`` 0.5 s, to one tick (1 ms), whatever was skipped;
* the log's deadline time ``t`` has the stalls as gaps (at least ten of 15 ms or more).

The host itself stalls this VM for up to 200 ms now and then; a run is retried (once) only when its log
shows a gap longer than 40 ms, a stall that was not ours and is longer than what this test claims.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from rig.mcap_log import read_log

ROOT = Path(__file__).resolve().parents[2]
SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
STOPS, STOP_S, EVERY_S = 10, 0.020, 0.20
TICK_S = 1e-3


def _run_with_stalls(out: Path) -> tuple[int, str]:
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    proc = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", str(SMOKE), "--stand", "emulated",
                             "--stand-config", str(STAND), "--out", str(out)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        for line in proc.stdout:                  # one line per step: wait for the hold to begin
            lines.append(line)
            if "step charge" in line:
                break
        time.sleep(0.3)
        for _ in range(STOPS):
            os.kill(proc.pid, signal.SIGSTOP)
            time.sleep(STOP_S)
            os.kill(proc.pid, signal.SIGCONT)
            time.sleep(EVERY_S)
        rest, _ = proc.communicate(timeout=120)
        lines.append(rest)
    finally:
        if proc.poll() is None:
            os.kill(proc.pid, signal.SIGCONT)
            proc.kill()
            proc.wait(10)
    return proc.returncode, "".join(lines)


def _steps(log) -> dict[str, tuple[float, float]]:
    starts = {e["message"]: e["t"] for e in log.events if e["kind"] == "step_start"}
    ends = {e["message"].split(":")[0]: e["t"] for e in log.events if e["kind"] == "step_end"}
    return {name: (starts[name], ends[name]) for name in starts if name in ends}


def test_stalls_of_the_loop_shorter_than_the_watchdog_neither_trip_nor_stretch_the_steps(tmp_path, host_stall_retry):
    for attempt in range(2):
        out = tmp_path / f"stalls{attempt}.mcap"
        rc, console = _run_with_stalls(out)
        log = read_log(out)
        t = log.channels["/timing"].t
        gaps = np.diff(t)
        if rc != 0 and gaps.max() > 0.040 and attempt == 0:
            host_stall_retry(f"a gap of {gaps.max() * 1e3:.0f} ms in the log's deadlines")
            continue                               # the host's own long stall, not ours: once more
        break
    assert rc == 0, console[-3000:]
    assert not [e for e in log.events if e["kind"] == "trip"], console[-3000:]
    steps = _steps(log)
    charge, vent = steps["charge"], steps["vent"]
    assert abs((charge[1] - charge[0]) - 3.0) <= TICK_S + 1e-9, steps
    assert abs((vent[1] - vent[0]) - 0.5) <= TICK_S + 1e-9, steps
    inside = gaps[(t[1:] > charge[0]) & (t[1:] <= charge[1])]
    assert (inside >= 0.015).sum() >= STOPS - 2, np.sort(inside)[-STOPS:]   # two may merge with a host stall
