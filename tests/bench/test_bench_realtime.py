"""Real-time benchmarks over the wire (``make bench``; not part of ``make test``).

* the wall-clock loop's lateness over 5 minutes at 1 kHz — ``rig run`` of
  ``stand_soak.yaml`` against the emulator, with the MCAP logger and live
  traces running — next to ``cyclictest`` (Debian rt-tests) measured in the
  same minutes on the same machine (the host's own stalls);
* the round trips through the emulator (CAN echo, command -> measurement,
  Modbus write + read back) are tests/bench/test_bench_echo.py's.

Figures are printed and written to ``out/bench/realtime.json``; nothing is
asserted about time.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_log import read_log

sys.path.insert(0, str(Path(__file__).parent))
from bench_util import cyclictest_late_per_min as _cyclictest_late_per_min  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "bench"
SOAK = ROOT / "config" / "cyclograms" / "stand_soak.yaml"
DURATION_S = float(os.environ.get("RIG_BENCH_SOAK_S", "300"))


@pytest.mark.skipif(shutil.which("cyclictest") is None, reason="cyclictest (Debian rt-tests) not installed")
def test_bench_loop_lateness_against_cyclictest(tmp_path):
    cyc = tmp_path / "soak.yaml"
    cyc.write_text(SOAK.read_text().replace("for 298 s", f"for {max(5.0, DURATION_S - 2):g} s"))
    out = tmp_path / "soak.mcap"
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    # both at SCHED_FIFO 80 with locked memory (root here; without the right, both fall back)
    ct = subprocess.Popen(["cyclictest", "-i", "1000", "-D", str(int(DURATION_S)), "-p", "80", "-m", "-q",
                           "-h", "2000"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        run = subprocess.run([sys.executable, "-m", "rig.cli", "run", str(cyc), "--stand", "emulated",
                              "--stand-config", str(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"),
                              "--live", "--fifo", "80", *os.environ.get("RIG_BENCH_RUN_ARGS", "").split(),
                              "--out", str(out)], cwd=ROOT, capture_output=True, text=True, env=env,
                             timeout=DURATION_S + 300)
    finally:
        ct_out, _ = ct.communicate(timeout=DURATION_S + 60)
    assert out.exists(), run.stdout + run.stderr
    log = read_log(out)
    tm = log.channels["/timing"]
    late_us = tm["timing/lateness_us"]
    minutes = len(late_us) / 1000 / 60
    ours = {
        "ticks": int(len(late_us)), "minutes": minutes,
        "lateness_us": {q: float(np.percentile(late_us, p)) for q, p in
                        (("p50", 50), ("p99", 99), ("p99.9", 99.9))} | {"max": float(late_us.max())},
        "late_ticks_per_min": float((late_us > 1000).sum() / minutes),
        "work_us_p50": float(np.median(tm["timing/work_us"])),
        "log_rows_lost": int(log.metadata.get("log_stats", {}).get("ring_overflows", "-1")),
        "run_output": run.stdout.strip().splitlines()[0] if run.stdout else run.stderr[-500:],
    }
    ref = _cyclictest_late_per_min(ct_out, DURATION_S / 60)
    res = {"loop": ours, "cyclictest": ref,
           "ratio_late_per_min": ours["late_ticks_per_min"] / max(ref["late_per_min"], 1e-9),
           "goal": "p50 <= 5 us; late ticks/min <= 1.2 x cyclictest's; no log rows lost"}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "realtime.json").write_text(json.dumps(res, indent=1))
    print(f"\nloop over {minutes:.1f} min: lateness p50 {ours['lateness_us']['p50']:.1f} us, "
          f"p99 {ours['lateness_us']['p99']:.0f} us, p99.9 {ours['lateness_us']['p99.9']:.0f} us, "
          f"max {ours['lateness_us']['max']:.0f} us, {ours['late_ticks_per_min']:.0f} late ticks/min; "
          f"cyclictest same minutes: {ref['late_per_min']:.0f} cycles/min later than 1 ms, max {ref['max_us']} us "
          f"-> ratio {res['ratio_late_per_min']:.2f}; log rows lost {ours['log_rows_lost']}")
