"""``rig run``: the cyclogram tick by tick through the Stand interface.

``--fast`` runs the in-process model stand on the stepped clock; its result is
compared with ``rig simulate`` (compiled stepped loop).  The two differ by the
convention of one tick (a stand's read returns the state before this tick's
commands go out), so phase ends agree within a few ticks, not bit for bit.
"""
from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
CYC = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"
STAND = ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"


def rig(*args, check=True):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         env=env, timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


def phases(log: Path) -> dict[str, float]:
    s = json.loads(rig("review", str(log), "--json").stdout)
    return {p["name"]: p["t_end"] - p["t_start"] for p in s["phases"]}, s


@pytest.fixture(scope="module")
def both(tmp_path_factory):
    d = tmp_path_factory.mktemp("run")
    rig("run", str(CYC), "--fast", "--out", str(d / "fast.mcap"))
    rig("simulate", str(CYC), "--out", str(d / "sim.mcap"), "--quiet")
    return phases(d / "fast.mcap"), phases(d / "sim.mcap")


@pytest.mark.offline
def test_run_fast_and_simulate_agree_on_the_experiment(both):
    (fast, s_fast), (sim, s_sim) = both
    assert list(fast) == list(sim)
    for name in sim:
        assert fast[name] == pytest.approx(sim[name], abs=0.01), name   # 10 ticks
    for sig in ("kes1/speed", "em/speed", "hst/pressure"):
        assert s_fast["signals"][sig]["max"] == pytest.approx(s_sim["signals"][sig]["max"], rel=2e-3), sig
    assert s_fast["completed"] and s_fast["run"]["clock"] == "stepped"


@pytest.mark.offline
def test_a_relief_setting_above_the_pressure_limit_is_refused_before_anything_starts(tmp_path):
    # the same stand with a 40 bar limit: regime A's relief setting (50 bar, initial) is outside the envelope
    text = STAND.read_text().replace("  pressure_max_bar: 100", "  pressure_max_bar: 40")
    stand = tmp_path / "stand.yaml"
    stand.write_text(text)
    out = tmp_path / "trip.mcap"
    res = rig("run", str(CYC), "--fast", "--stand-config", str(stand), "--out", str(out), check=False)
    assert res.returncode == 2, res.stdout + res.stderr
    line = next(i for i, t in enumerate(CYC.read_text().splitlines(), 1) if "valve/relief_setpoint: 50 bar" in t)
    assert f"{CYC}:" in res.stderr and "initial.valve/relief_setpoint" in res.stderr and "envelope" in res.stderr
    assert not out.exists()
    assert line > 0


@pytest.mark.offline
def test_an_em_speed_limit_trips_the_run_and_waits_for_the_flywheels(tmp_path):
    # a 1500 rpm EM limit: the mains-fed EM runs up to 1592 rpm, so the supervisor goes warn (1350 rpm),
    # derate (1425 rpm; capping a speed command of 0 -- the mains -- changes nothing) and safe stop at
    # 1500 rpm; then the EM shaft coasts below 100 rpm before the run reports "safe"
    text = STAND.read_text().replace("  em_speed_max_rpm: 3000", "  em_speed_max_rpm: 1500")
    stand = tmp_path / "stand.yaml"
    stand.write_text(text)
    out = tmp_path / "trip.mcap"
    res = rig("run", str(CYC), "--fast", "--stand-config", str(stand), "--out", str(out), check=False)
    assert res.returncode == 1, res.stdout + res.stderr
    assert "safety trip" in res.stdout and "safe after" in res.stdout
    s = json.loads(rig("review", str(out), "--json").stdout)
    kinds = [e["kind"] for e in s["events"]]
    sup = [e["message"] for e in s["events"] if e["kind"] == "supervisor"]
    assert [m.split(": ")[-1] for m in sup] == ["ok -> warn", "warn -> derate", "derate -> safe stop"]
    assert kinds.index("trip") < kinds.index("safe_stop") < kinds.index("safe") < kinds.index("run_end")
    trip = next(e for e in s["events"] if e["kind"] == "trip")
    assert trip["values"]["em/speed"] >= 1500 * math.pi / 30 and trip["values"]["limit"] == pytest.approx(
        1500 * math.pi / 30)
    safe = next(e for e in s["events"] if e["kind"] == "safe")
    assert all(v < 100 * math.pi / 30 for v in safe["values"].values())
    # the EM speed never went beyond the limit by more than its coast-on after the trip: the drive is off
    assert s["signals"]["em/speed"]["max"] < 1.02 * 1500 * math.pi / 30


@pytest.mark.offline
def test_bad_cyclogram_for_run_is_refused_before_anything_starts(tmp_path):
    bad = tmp_path / "cyc.yaml"
    bad.write_text(CYC.read_text().replace("targets: {em/enable: 1}", "targets: {em/enabel: 1}"))
    out = tmp_path / "x.mcap"
    res = rig("run", str(bad), "--fast", "--out", str(out), check=False)
    assert res.returncode == 2 and "em/enabel" in res.stderr and not out.exists()


@pytest.mark.offline
def test_live_traces_go_to_a_headless_rrd_that_rerun_verifies(tmp_path):
    import shutil
    import re
    out = tmp_path / "live.mcap"
    rig("run", str(ROOT / "config" / "cyclograms" / "stand_smoke.yaml"), "--fast", "--live", "--out", str(out))
    rrd = out.with_suffix(".rrd")
    assert rrd.exists() and rrd.stat().st_size > 0
    rerun = shutil.which("rerun", path=str(Path(sys.executable).parent)) or shutil.which("rerun")
    env = dict(os.environ, CI="1", RERUN_DISABLE_ANALYTICS="1")   # CI set: no analytics, no welcome prompt
    ok = subprocess.run([rerun, "rrd", "verify", str(rrd)], capture_output=True, text=True, env=env, timeout=120)
    assert ok.returncode == 0, ok.stderr
    stats = subprocess.run([rerun, "rrd", "stats", str(rrd)], capture_output=True, text=True, env=env, timeout=120)
    n_paths = int(re.search(r"num_entity_paths = (\d+)", stats.stdout).group(1))
    # rerun groups thousands with a (narrow) space: keep the digits
    n_rows = int(re.sub(r"\D", "", re.search(r"num_rows = ([^\n]+)", stats.stdout).group(1)))
    # 10 measurements + 8 commands, one trace each, every 20th of ~4250 ticks
    assert n_paths >= 18
    assert 18 * 200 <= n_rows <= 19 * 230


SMOKE = ROOT / "config" / "cyclograms" / "stand_smoke.yaml"


def test_the_same_cyclogram_in_process_and_over_the_wire_agree(tmp_path):
    """stand_smoke.yaml with --fast (stepped, in-process) and against the emulator (wall clock, CAN + Modbus).

    The differences have known causes, hence the tolerances: the wire adds one
    to a few ticks of latency each way (frames are read at the next tick); a
    host stall skips controller ticks while the emulator's physics follows the
    wall clock, so a step "for 3 s" of controller time can last longer in
    physics time (a 200 ms stall: 7 % more charge); the emulator's reported
    values are quantised by the DBC (0.125 rpm, 0.01 bar).
    """
    fast, wire = tmp_path / "fast.mcap", tmp_path / "wire.mcap"
    rig("run", str(SMOKE), "--fast", "--out", str(fast))
    res = rig("run", str(SMOKE), "--stand", "emulated", "--out", str(wire), "--safe-wait", "10", check=False)
    assert res.returncode == 0, res.stdout + res.stderr
    pf, sf = phases(fast)
    pw, sw = phases(wire)
    assert list(pf) == list(pw) == ["spin_up", "charge", "vent"]
    end = next(e for e in sw["events"] if e["kind"] == "run_end")
    skipped_s = end["values"]["skipped_ticks"] * 1e-3      # controller time lost to host stalls
    assert pw["spin_up"] == pytest.approx(pf["spin_up"], abs=0.05 + skipped_s)
    assert sw["run"]["clock"] == "wall" and sf["run"]["clock"] == "stepped"
    # the relief valve at 30 bar caps the pressure on both (override at full pump flow: 2 bar)
    for s in (sf, sw):
        assert 29e5 < s["signals"]["hst/pressure"]["max"] < 33e5
    # KES1 charged for 3 s at the relief setting: the same speed within the stall allowance
    kf = sf["phases"][1]["signals"]["kes1/speed"]["final"]
    kw = sw["phases"][1]["signals"]["kes1/speed"]["final"]
    assert kw == pytest.approx(kf, rel=0.05 + skipped_s / 3.0)
    assert sw["completed"] and any(e["kind"] == "run_end" for e in sw["events"])


@pytest.mark.parametrize("fault, cause", [("estop", "e-stop"), ("can_drop=1.0", "stale")],
                         ids=["estop", "all_can_frames_lost"])
def test_a_fault_on_the_wire_trips_the_run_to_the_safe_state(tmp_path, fault, cause):
    out = tmp_path / "trip.mcap"
    res = rig("run", str(SMOKE), "--stand", "emulated", "--fault", fault, "--out", str(out), "--safe-wait", "5",
              check=False)
    assert res.returncode in (1, 3), res.stdout + res.stderr
    if res.returncode == 3:
        # no CAN frame at all: configure() refuses; the e-stop latched at start: activate() refuses
        assert "Traceback" not in res.stderr
        assert ("CAN" in res.stderr) if fault.startswith("can_drop") else ("SafeStop" in res.stderr)
        return
    s = json.loads(rig("review", str(out), "--json").stdout)
    trips = [e for e in s["events"] if e["kind"] == "trip"]
    assert trips and cause in trips[0]["message"], trips


def test_faults_from_a_file_and_a_bad_fault_file(tmp_path):
    good = ROOT / "config" / "faults" / "frozen_pressure.yaml"
    out = tmp_path / "frozen.mcap"
    rig("run", str(SMOKE), "--stand", "emulated", "--faults", str(good), "--out", str(out))
    s = json.loads(rig("review", str(out), "--json").stdout)
    p = s["phases"][1]["signals"]["hst/pressure"]
    assert p["max"] == p["min"]                       # the pressure sensor is frozen in the charge phase
    bad = tmp_path / "bad.yaml"
    bad.write_text("faults:\n  - freeze=hst/pressure\n  - can_drop=2\n")
    res = rig("run", str(SMOKE), "--stand", "emulated", "--faults", str(bad), "--out", str(tmp_path / "x.mcap"),
              check=False)
    assert res.returncode == 2 and f"{bad}:3:" in res.stderr and "faults[1]" in res.stderr
    assert not (tmp_path / "x.mcap").exists()


@pytest.mark.offline
def test_derating_holds_kes1_below_a_lower_limit(tmp_path):
    # a 2000 rpm KES1 limit: unchecked, regime A would end at the kinematic limit, 212 rad/s = 2025 rpm
    # (the nominal run); the supervisor warns at 0.9 (1800 rpm), derates at 0.95 (1900 rpm) by capping
    # the A7V's stroke limiter at k_min, and KES1 stops short of the limit: the run completes
    text = STAND.read_text().replace("  kes1_speed_max_rpm: 3000", "  kes1_speed_max_rpm: 2000")
    stand = tmp_path / "stand.yaml"
    stand.write_text(text)
    out = tmp_path / "derate.mcap"
    rig("run", str(CYC), "--fast", "--stand-config", str(stand), "--out", str(out))
    s = json.loads(rig("review", str(out), "--json").stdout)
    sup = [e["message"] for e in s["events"] if e["kind"] == "supervisor" and "KES1 speed" in e["message"]]
    assert sup[:2] == ["KES1 speed [kes1/speed]: ok -> warn", "KES1 speed [kes1/speed]: warn -> derate"]
    w_max = s["signals"]["kes1/speed"]["max"] * 30 / math.pi
    assert 1900 <= w_max < 2000
    assert not [e for e in s["events"] if e["kind"] == "trip"]


@pytest.mark.offline
def test_fast_with_a_fault_runs_the_in_process_emulation_of_the_io_controller(tmp_path):
    # --fast --fault estop: the stepped stand with the emulator's I/O behaviour, the e-stop pressed from
    # t = 0: the stand's own trip and the supervisor's safe stop on the first status report
    out = tmp_path / "estop.mcap"
    res = rig("run", str(SMOKE), "--fast", "--fault", "estop", "--out", str(out), check=False)
    assert res.returncode == 1, res.stdout + res.stderr
    s = json.loads(rig("review", str(out), "--json").stdout)
    trip = next(e for e in s["events"] if e["kind"] == "trip")
    assert "e-stop" in trip["message"] or "safe stop" in trip["message"], trip
    assert trip["t"] < 0.5
    bad = rig("run", str(SMOKE), "--fast", "--fault", "estop=1", "--out", str(tmp_path / "b.mcap"), check=False)
    assert bad.returncode == 2 and "--fault" in bad.stderr and not (tmp_path / "b.mcap").exists()


@pytest.mark.offline
def test_simulate_refuses_a_cyclogram_outside_the_envelope(tmp_path):
    text = STAND.read_text().replace("  pressure_max_bar: 100", "  pressure_max_bar: 40")
    stand = tmp_path / "stand.yaml"
    stand.write_text(text)
    out = tmp_path / "sim.mcap"
    res = rig("simulate", str(CYC), "--stand-config", str(stand), "--out", str(out), "--quiet", check=False)
    assert res.returncode == 2 and "envelope" in res.stderr and not out.exists()
