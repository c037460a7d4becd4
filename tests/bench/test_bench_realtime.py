"""Real-time benchmarks over the wire (``make bench``; not part of ``make test``).

* the wall-clock loop's lateness over 5 minutes at 1 kHz — ``rig run`` of
  ``stand_soak.yaml`` against the emulator, with the MCAP logger and live
  traces running — next to ``cyclictest`` (Debian rt-tests) measured in the
  same minutes on the same machine (the host's own stalls);
* command -> measurement round trips through the emulator: on CAN (a
  TEST_FaultInjection bias on p_A until a STAND_Pressures frame shows it) and
  on Modbus (a coil write until a read returns it).

Figures are printed and written to ``out/bench/realtime.json``; nothing is
asserted about time.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import time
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


def test_bench_round_trips_through_the_emulator():
    import can
    from pymodbus.client import ModbusTcpClient

    from drivers.can_codec import CanCodec
    from rig.run_setup import DEFAULT_DBC, emulator_process

    codec = CanCodec(DEFAULT_DBC)
    stand = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"
    res = {}
    with emulator_process(stand, []) as emu:
        bus = can.Bus(interface="rig_unix", channel=emu["can_channel"])
        try:
            rtt = []
            for i in range(300):
                on = i % 2 == 0
                bus.send(codec.encode("TEST_FaultInjection", {"test/fault_id": 3, "test/fault_target": 4,
                                                              "test/fault_on": 1 if on else 0,
                                                              "test/fault_value": 2e5}, counter=i))
                t0 = time.perf_counter()
                while time.perf_counter() - t0 < 1.0:
                    msg = bus.recv(0.1)
                    if msg is None:
                        continue
                    try:
                        name, vals, _c = codec.decode(msg)
                    except Exception:
                        continue
                    if name == "STAND_Pressures" and (vals["hst/pressure"] > 1.5e5) == on:
                        rtt.append(time.perf_counter() - t0)
                        break
            res["can_command_to_measurement_ms"] = {
                "p50": float(np.percentile(rtt, 50) * 1e3), "p99": float(np.percentile(rtt, 99) * 1e3),
                "n": len(rtt)}
        finally:
            bus.shutdown()
        client = ModbusTcpClient("127.0.0.1", port=int(emu["modbus_port"]), timeout=1.0)
        client.connect()
        try:
            rtt = []
            for i in range(300):
                t0 = time.perf_counter()
                client.write_coil(1, bool(i % 2), device_id=2)          # valve/px10_reverse
                r = client.read_coils(1, count=1, device_id=2)
                if not r.isError() and bool(r.bits[0]) == bool(i % 2):
                    rtt.append(time.perf_counter() - t0)
            res["modbus_write_then_read_ms"] = {
                "p50": float(np.percentile(rtt, 50) * 1e3), "p99": float(np.percentile(rtt, 99) * 1e3),
                "n": len(rtt)}
        finally:
            client.close()
    OUT.mkdir(parents=True, exist_ok=True)
    (OUT / "round_trips.json").write_text(json.dumps(res, indent=1))
    c, mb = res["can_command_to_measurement_ms"], res["modbus_write_then_read_ms"]
    print(f"\nround trips through the emulator: CAN command -> measurement p50 {c['p50']:.2f} ms, "
          f"p99 {c['p99']:.2f} ms (n={c['n']}); Modbus write + read p50 {mb['p50']:.2f} ms, "
          f"p99 {mb['p99']:.2f} ms (n={mb['n']})")
