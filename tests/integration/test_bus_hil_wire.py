"""The bus in the loop over the wire: ``rig run`` against the emulator (CAN + Modbus, wall clock).

The EM's speed command goes out over Modbus each time the model's ICE speed
changes; the emulated drive must follow it (the spin-up ends at the idle
speed's equivalent, regime A at the nominal frequency).  The same cyclogram
on the in-process stand (``--fast``) is the reference for the bus-side numbers.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_reader import read_log

ROOT = Path(__file__).resolve().parents[2]
CYC = ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml"
RPM = math.pi / 30.0
MU, B, C, W_N = 2.0, 2.29666296, 3.29666296, 152.886
W_SYNC = W_N * math.sqrt((B + math.sqrt(B * B + 4 * C * MU)) / (2 * C))          # 167.59 rad/s
W_IDLE_EQ = 600 * RPM * W_SYNC / (1400 * RPM)                                    # 71.83 rad/s


def rig(*args):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         env=env, timeout=600)
    assert res.returncode == 0, f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}"
    return res


#: share of the wall clock's deadlines a run may skip for its bus-side numbers to be compared with --fast
MAX_SKIPPED_SHARE = 0.02


def _skipped_share(review: dict) -> float:
    """Deadlines the loop skipped after overruns, as a share of the deadlines of the run."""
    end = next(e for e in review["events"] if e["kind"] == "run_end")["values"]
    skipped = end.get("skipped_ticks", 0.0)
    return skipped / (skipped + review["timing"]["ticks"])


def test_the_bus_in_the_loop_runs_over_the_wire(tmp_path, host_stall_retry):
    """With the skip policy the run's clock advances only by the ticks it ran: where the host cannot keep
    the 1 ms loop (seen: 11-13 % of the deadlines skipped on a loaded 2-core host, the controller, the
    wire I/O, the emulator and the logger sharing it), regime A lasts that much longer on the stand than
    in the log and KES1 ends it faster.  The run is tried twice; if both skipped more than 2 % of their
    deadlines, the stand-side checks still hold and the comparison of the bus-side numbers is skipped, named."""
    wire, fast = tmp_path / "wire.mcap", tmp_path / "fast.mcap"
    rig("run", str(CYC), "--fast", "--out", str(fast))
    ref = json.loads(rig("review", str(fast), "--json").stdout)
    for _attempt in range(2):
        rig("run", str(CYC), "--out", str(wire), "--max-signal-age", "0.3", "--safe-wait", "10")
        review = json.loads(rig("review", str(wire), "--json").stdout)
        if _skipped_share(review) <= MAX_SKIPPED_SHARE:
            break
        if _attempt == 0:
            host_stall_retry(f"{100 * _skipped_share(review):.1f} % of the deadlines skipped")
    log = read_log(wire)
    assert review["completed"] and review["run"]["clock"] == "wall"
    phases = {p["name"]: p for p in review["phases"]}
    em = log.channels["/measurements"]
    t = em.t
    spin_end = phases["spin_up_kes2"]["t_end"]
    assert em["em/speed"][t <= spin_end][-1] == pytest.approx(W_IDLE_EQ, abs=2.0)   # no load: ~no slip
    t_a = phases["regime_a"]
    late_a = (t > t_a["t_start"] + 3.0) & (t < t_a["t_end"])
    assert np.all(em["em/speed"][late_a] < W_SYNC) and np.all(em["em/speed"][late_a] > W_N)
    cmd = log.channels["/commands"]["em/speed_setpoint"]
    assert cmd[late_a] == pytest.approx(W_SYNC, rel=1e-9)
    # the bus side: the same steps and, within the wire's tick convention, the same stop
    steps = [(s["step"], s["regime"]) for s in review["bus_in_the_loop"]["steps"]]
    assert steps == [("spin_up_kes2", "A"), ("regime_a", "A"), ("regime_b", "B")]
    b, b_ref = review["bus_in_the_loop"]["steps"][2], ref["bus_in_the_loop"]["steps"][2]
    share = _skipped_share(review)
    if share > MAX_SKIPPED_SHARE:
        pytest.skip(f"the host did not keep the 1 ms loop: {share:.1%} of the deadlines skipped (limit "
                    f"{MAX_SKIPPED_SHARE:.0%}); the stand-side checks passed, the bus-side numbers are not "
                    f"comparable with --fast")
    # the stop ends when p_A has been below 0.3 bar for 1 s: on the wall clock that moment moves by a few
    # hundred ms of stand time (stalls, the wire's latency), and the open-loop prediction's end value with
    # it (1 m/s^2 x 0.3 s bus time = 0.3 m/s), so the end values compare to 5 % of the stop's start
    for name in ("vehicle/speed", "kes/speed"):
        scale = 0.05 * b_ref["signals"][name]["measured_initial"]
        for k in ("measured_initial", "measured_final", "predicted_final"):
            assert b["signals"][name][k] == pytest.approx(b_ref["signals"][name][k], abs=scale), (name, k)
    assert b["recovery_measured"] == pytest.approx(b_ref["recovery_measured"], abs=0.03)
