"""The experiment of seed 000, Section 5.1, end to end through the ``rig`` command.

``rig simulate`` runs the shipped cyclogram on the stepped clock; ``rig review
--json`` and the log itself are checked against what the paper reports and
against hand-derived numbers:

* regime A of the order of 30 s in three stages: pressure-limited start at
  minimum displacement (p_A at the relief setting, k_hat = 0.2), a
  constant-pressure stage with k_hat rising, a constant-displacement stage with
  the EM speeding up;
* KES1's stable speed = omega_EM V_P / V_M within the volumetric efficiencies
  (29 / 20 = 1.45; eta_vP eta_vM = 0.96 * 0.93);
* a working pressure of the order of 25 bar (the spool's null position:
  c_2 (x_l - x_bar) / S_I = 85e3 * 0.4676e-3 / 1.59e-5 = 25.0 bar);
* regime B of the order of 30 s, ending with p_A at zero;
* the energy account closes to 1e-3.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from rig.mcap_log import read_log

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
CYCLOGRAM = ROOT / "config" / "cyclograms" / "stand_regimes_ab.yaml"
RIG = [sys.executable, "-m", "rig.cli"]
BAR = 1e5


def run_rig(*args, check=True, **kw):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run(RIG + list(args), cwd=ROOT, capture_output=True, text=True, env=env, timeout=600, **kw)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {' '.join(args)} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


@pytest.fixture(scope="module")
def experiment(tmp_path_factory):
    out = tmp_path_factory.mktemp("stand") / "run.mcap"
    run_rig("simulate", str(CYCLOGRAM), "--out", str(out), "--quiet")
    summary = json.loads(run_rig("review", str(out), "--json").stdout)
    return out, summary, read_log(out)


def _phase(summary, name):
    return next(p for p in summary["phases"] if p["name"] == name)


def _window(log, name, t0, t1):
    t, v, _unit = log.signal(name)
    sel = (t >= t0) & (t <= t1)
    return t[sel], v[sel]


def test_review_reports_the_run(experiment):
    _out, s, _log = experiment
    assert [p["name"] for p in s["phases"]] == [
        "spin_up_kes2", "regime_a", "kes2_spin_down", "reverse_px10", "regime_b", "unload"]
    assert s["dt_s"] == pytest.approx(1e-3)
    assert s["ticks"] == pytest.approx(s["duration_s"] / 1e-3, abs=2)
    assert s["truncated"] is False and s["completed"] is True
    assert s["timing"]["clock"] == "stepped" and s["timing"]["late_ticks"] == 0
    for key in ("git_revision", "stand_config_sha256", "cyclogram_sha256", "packages"):
        assert s["provenance"][key]
    assert s["signals"]["hst/pressure"]["unit"] == "Pa"
    kinds = {e["kind"] for e in s["events"]}
    assert {"step_start", "step_end", "run_end"} <= kinds


def test_energy_account_closes(experiment):
    _out, s, _log = experiment
    e = s["energy"]
    assert e["residual_fraction"] < 1e-3
    assert e["total_input_J"] > 30e3                     # the EM did tens of kJ of work
    for name in ("a7v", "zm44", "relief", "friction"):
        assert e["dissipated"][name] > 0.0


def test_regime_a_lasts_of_the_order_of_30_s_in_three_stages(experiment):
    _out, s, log = experiment
    a = _phase(s, "regime_a")
    assert 25.0 <= a["t_end"] - a["t_start"] <= 50.0
    t, k = _window(log, "a7v/displacement", a["t_start"], a["t_end"])
    _t, pA = _window(log, "hst/pressure", a["t_start"], a["t_end"])
    _t, wE = _window(log, "em/speed", a["t_start"], a["t_end"])
    # stage 1: at the relief setting (50 bar), minimum displacement
    stage1 = (pA > 0.9 * 50 * BAR) & (k < 0.2 + 1e-6)
    assert 1.5 <= stage1.sum() * 1e-3 <= 8.0
    # stage 2: constant pressure near 25 bar while k_hat rises
    stage2 = (np.abs(pA - 25 * BAR) < 1.0 * BAR) & (k > 0.21) & (k < 0.99)
    assert stage2.sum() * 1e-3 >= 15.0
    k2 = k[stage2]
    assert k2[-1] - k2[0] > 0.5 and np.all(np.diff(k2) > -1e-3)
    # stage 3: full displacement, the EM speeds up as the load falls
    i2_end = np.flatnonzero(stage2)[-1]
    i3 = i2_end + np.flatnonzero(k[i2_end:] > 1.0 - 1e-9)
    assert len(i3) * 1e-3 >= 2.0
    assert wE[i3[-1]] - wE[i3[0]] > 2.0
    # order of the stages
    assert np.flatnonzero(stage1)[-1] < np.flatnonzero(stage2)[0] < i3[0]


def test_kes1_stable_speed_follows_the_hst_ratio(experiment):
    _out, s, log = experiment
    a = _phase(s, "regime_a")
    _t, wK = _window(log, "kes1/speed", a["t_end"] - 0.01, a["t_end"])
    _t, wE = _window(log, "em/speed", a["t_end"] - 0.01, a["t_end"])
    ratio = wK[-1] / (wE[-1] * 29.0 / 20.0)
    assert 0.96 * 0.93 * 0.97 <= ratio <= 0.96 * 0.93 * 1.001


def test_working_pressure_is_of_the_order_of_25_bar(experiment):
    _out, s, log = experiment
    for name in ("regime_a", "regime_b"):
        ph = _phase(s, name)
        _t, pA = _window(log, "hst/pressure", ph["t_start"], ph["t_end"])
        plateau = pA[(pA > 15 * BAR) & (pA < 35 * BAR)]
        assert len(plateau) * 1e-3 > 5.0
        assert np.median(plateau) == pytest.approx(25 * BAR, abs=1.5 * BAR)


def test_regime_b_returns_energy_and_ends_with_zero_pressure(experiment):
    _out, s, log = experiment
    b = _phase(s, "regime_b")
    assert 10.0 <= b["t_end"] - b["t_start"] <= 45.0
    ends = [e for e in s["events"] if e["kind"] == "step_end" and e["message"].startswith("regime_b")]
    assert ends and ends[0]["message"].endswith("condition")
    _t, pA = _window(log, "hst/pressure", b["t_end"] - 0.5, b["t_end"])
    assert abs(pA[-1]) < 0.3 * BAR
    _t, wK = _window(log, "kes1/speed", b["t_start"], b["t_end"])
    _t, wE = _window(log, "em/speed", b["t_start"], b["t_end"])
    assert wE[0] < 1.0                       # regime B starts with the EM at rest
    assert wK[-1] < 0.6 * wK[0]              # KES1 gave up most of its energy ...
    assert wE.max() > 100.0                  # ... to the EM shaft and KES2
    assert wE.max() < 3000 * 2 * np.pi / 60  # within the A7V's permitted speed


def test_simplified_model_is_logged_beside_the_full_one(experiment):
    _out, s, log = experiment
    a = _phase(s, "regime_a")
    _t, ws = _window(log, "simplified/kes1/speed", a["t_start"], a["t_end"])
    _t, wf = _window(log, "kes1/speed", a["t_start"], a["t_end"])
    assert ws[0] == pytest.approx(wf[0], abs=1e-9)   # both start from the measured state
    assert ws[-1] > wf[-1]                          # theory has no losses: it runs ahead


def test_a_killed_controller_leaves_a_complete_file_of_an_unfinished_run(tmp_path):
    """Only the run is killed: its logger process drains the ring and closes the file."""
    out = tmp_path / "orphan.mcap"
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    proc = subprocess.Popen(RIG + ["simulate", str(CYCLOGRAM), "--out", str(out), "--quiet"], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 3_000_000):
            time.sleep(0.01)
            assert proc.poll() is None, "the run ended before it could be killed"
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    deadline = time.monotonic() + 60
    log = None
    while time.monotonic() < deadline:
        log = read_log(out)
        if not log.truncated and "log_stats" in log.metadata:
            break
        time.sleep(0.2)
    assert log is not None and not log.truncated
    assert log.metadata["log_stats"]["orphaned"] == "True"
    assert log.metadata["log_stats"]["ring_overflows"] == "0"
    s = json.loads(run_rig("review", str(out), "--json").stdout)
    assert s["completed"] is False and s["duration_s"] > 1.0


def test_export_writes_one_csv_per_channel(experiment, tmp_path):
    out, _s, _log = experiment
    run_rig("export", str(out), "--format", "csv", "--out", str(tmp_path / "csv"))
    meas = (tmp_path / "csv" / "measurements.csv").read_text().splitlines()
    assert meas[0].startswith("t [s],em/speed [rad/s],")
    assert len(meas) > 90000
    assert (tmp_path / "csv" / "events.csv").exists()


def test_a_killed_writer_leaves_a_readable_truncated_log(tmp_path):
    out = tmp_path / "killed.mcap"
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    # own session: the run and its logger process are killed together, by the group we started
    proc = subprocess.Popen(RIG + ["simulate", str(CYCLOGRAM), "--out", str(out), "--quiet"], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and (not out.exists() or out.stat().st_size < 3_000_000):
            time.sleep(0.01)
            assert proc.poll() is None, "the run ended before it could be killed"
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    s = json.loads(run_rig("review", str(out), "--json").stdout)
    assert s["truncated"] is True and s["completed"] is False
    assert s["duration_s"] > 1.0 and s["phases"]
    run_rig("export", str(out), "--format", "csv", "--out", str(tmp_path / "csv"))
    assert (tmp_path / "csv" / "measurements.csv").exists()


def test_log_precision_float64_stores_what_the_default_rounds(experiment, tmp_path):
    """The default log stores commands exactly and everything else as float32; --log-precision float64 stores
    all exactly, and rounding its values to float32 gives the default log bit for bit (the run is deterministic)."""
    out, _s, log = experiment
    exact = tmp_path / "exact.mcap"
    run_rig("simulate", str(CYCLOGRAM), "--out", str(exact), "--quiet", "--log-precision", "float64")
    full = read_log(exact)
    assert full.metadata["run"]["log_precision"] == "float64" and log.metadata["run"]["log_precision"] == "default"
    assert {ch.precision for ch in full.channels.values()} == {"float64"}
    assert log.channels["/commands"].precision == "float64"
    assert {ch.precision for topic, ch in log.channels.items() if topic != "/commands"} == {"float32"}
    for topic, ch in log.channels.items():
        ref = full.channels[topic]
        np.testing.assert_array_equal(ch.t, ref.t)
        if topic == "/timing":                     # the host's work times: not deterministic
            continue
        np.testing.assert_array_equal(ch.values, ch.as_stored(ref.values))
    # what the rounding costs: at most 2^-24 of the value, e.g. < 0.3 Pa at 40 bar (the DBC's bit is 1000 Pa)
    p32, p64 = log.channels["/measurements"]["hst/pressure"], full.channels["/measurements"]["hst/pressure"]
    assert np.max(np.abs(p32 - p64) / np.maximum(np.abs(p64), 1e-30)) <= 2.0 ** -24
    assert exact.stat().st_size > 1.4 * out.stat().st_size
