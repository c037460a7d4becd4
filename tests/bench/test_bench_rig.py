"""The real-time rig on this machine class without SCHED_FIFO (``make bench``; not part of ``make test``).

``rig run stand_soak.yaml --stand emulated --live`` at 1 kHz with the MCAP logger and live traces on,
at the normal scheduling policy, for ``RIG_BENCH_RIG_S`` seconds (default 300), while
``cyclictest -i 1000`` runs at the same policy in the same minutes as the host's reference.  Reported:

* the controller's work per tick (``/timing``), p50 / p99;
* CPU of every process of the run (from /proc, steady state after the first 15 s) and their sum;
* deadlines skipped (gaps in the log's deadline time ``t``) and late ticks per minute against
  cyclictest's cycles later than 1 ms per minute;
* the live-trace file's size per minute of run.

Figures are printed and written to ``out/bench/rig.json``; nothing is asserted about time.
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
from bench_util import TreeSampler, cyclictest_late_per_min  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]
OUT = ROOT / "out" / "bench"
SOAK = ROOT / "config" / "cyclograms" / "stand_soak.yaml"
DURATION_S = float(os.environ.get("RIG_BENCH_RIG_S", "300"))


def log_figures(path: Path, dt: float = 1e-3) -> dict:
    """Work per tick, lateness, skipped deadlines and late ticks of a wall-clock log."""
    log = read_log(path)
    tm = log.channels["/timing"]
    t = tm.t
    work, late = tm["timing/work_us"], tm["timing/lateness_us"]
    minutes = (t[-1] - t[0]) / 60.0
    deadlines = int(round((t[-1] - t[0]) / dt)) + 1
    return {"ticks": int(len(t)), "minutes": float(minutes),
            "work_us": {"p50": float(np.percentile(work, 50)), "p99": float(np.percentile(work, 99))},
            "lateness_us": {"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99))},
            "skipped_deadlines": deadlines - len(t), "skipped_fraction": (deadlines - len(t)) / deadlines,
            "late_ticks_per_min": float((late > 1000).sum() / minutes),
            "log_rows_lost": int(log.metadata.get("log_stats", {}).get("ring_overflows", "-1"))}


@pytest.mark.skipif(shutil.which("cyclictest") is None, reason="cyclictest (Debian rt-tests) not installed")
def test_bench_the_emulated_rig_without_sched_fifo(tmp_path):
    cyc = tmp_path / "soak.yaml"
    cyc.write_text(SOAK.read_text().replace("for 298 s", f"for {max(5.0, DURATION_S - 2):g} s"))
    out = tmp_path / "soak.mcap"
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    ct = subprocess.Popen(["cyclictest", "-i", "1000", "-D", str(int(DURATION_S)), "-m", "-q", "-h", "50000"],
                          stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    run = subprocess.Popen([sys.executable, "-m", "rig.cli", "run", str(cyc), "--stand", "emulated", "--live",
                            "--stand-config", str(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"),
                            "--quiet", "--out", str(out)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT, text=True)
    sampler = TreeSampler(run.pid).start()
    try:
        console, _ = run.communicate(timeout=DURATION_S + 300)
    finally:
        sampler.stop()
        if run.poll() is None:
            run.kill()
        ct_out, _ = ct.communicate(timeout=DURATION_S + 60)
    assert out.exists(), console
    ours = log_figures(out)
    ref = cyclictest_late_per_min(ct_out, DURATION_S / 60, hist_us=50000)
    cpu = sampler.shares()
    rrd = out.with_suffix(".rrd")
    res = {"loop": ours, "cpu_cores": cpu, "cyclictest": ref,
           "ratio_late_per_min": ours["late_ticks_per_min"] / max(ref["late_per_min"], 1e-9),
           "live_trace_mb_per_min": rrd.stat().st_size / 1e6 / ours["minutes"] if rrd.exists() else None,
           "console_lines": len(console.splitlines()),
           "goal": "work p50 <= 20 us, p99 <= 100 us; all processes <= 0.6 core, emulator <= 0.2; skipped "
                   "<= 0.5 %; late/min <= 1.2 x cyclictest's; live traces <= 20 MB/min"}
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "rig.json").write_text(json.dumps(res, indent=1))
    print(f"\nemulated rig, {ours['minutes']:.1f} min, no SCHED_FIFO: work per tick p50 {ours['work_us']['p50']:.0f} us, "
          f"p99 {ours['work_us']['p99']:.0f} us; CPU " + ", ".join(f"{k} {v:.2f}" for k, v in cpu.items())
          + f" core; skipped {100 * ours['skipped_fraction']:.2f} % of deadlines (cyclictest's cycles as late "
          f"would skip {100 * ref['skipped_fraction']:.2f} %); late ticks "
          f"{ours['late_ticks_per_min']:.0f}/min vs cyclictest {ref['late_per_min']:.0f}/min (same minutes) -> "
          f"{res['ratio_late_per_min']:.2f}; live traces {res['live_trace_mb_per_min'] or 0:.1f} MB/min; "
          f"console {res['console_lines']} lines")
