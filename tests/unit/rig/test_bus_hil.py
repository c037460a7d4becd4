"""The bus in the loop (rig/bus_hil.py) on the in-process stand (``rig run --fast``, stepped clock).

Expected values are derived by hand from the configs: the scale factors from
Table 1/Table 3 numbers, the EM speed command from the ICE's idle and best
speeds and the A22 curve's synchronous speed, the measured deceleration of
regime B from the ZM44 torque on KES1.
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

ROOT = Path(__file__).resolve().parents[3]
CYC = ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml"
RPM = math.pi / 30.0
# the A22 curve's zero-torque speed, mu + b r^2 - c r^4 = 0 (Table A2 numbers)
MU, B, C, W_N = 2.0, 2.29666296, 3.29666296, 152.886
W_SYNC = W_N * math.sqrt((B + math.sqrt(B * B + 4 * C * MU)) / (2 * C))          # 167.59 rad/s
W_KES1_REF = W_N * 29.0 / 20.0            # omega_EM,N V_P k_max / V_M (i_em = i_gm = 1): 221.68 rad/s
V_REF = 40 / 3.6


def rig(*args, check=True):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    res = subprocess.run([sys.executable, "-m", "rig.cli", *args], cwd=ROOT, capture_output=True, text=True,
                         env=env, timeout=600)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {args} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("hil") / "hil.mcap"
    rig("run", str(CYC), "--fast", "--out", str(out))
    review = json.loads(rig("review", str(out), "--json").stdout)
    return read_log(out), review


def _rows(log, regime):
    return log.channels["/bus/measured"]["bus/regime"] == regime


def test_the_scale_factors_are_those_derived_by_hand(run):
    log, _ = run
    md = {k: float(v) for k, v in log.metadata["bus_in_the_loop"].items() if k[0] in "sel"
          and k not in ("steps",)}
    assert md["sigma_ice"] == pytest.approx(W_SYNC / (1400 * RPM), rel=1e-6)          # 1.1431
    assert md["sigma_kes_A"] == pytest.approx(8000 * RPM / W_KES1_REF, rel=1e-6)      # 3.779
    assert md["sigma_v_B"] == pytest.approx(V_REF / W_KES1_REF, rel=1e-6)             # 0.0501 m/rad
    # one energy scale: 1/2 J_KES1 w^2 against 1/2 m delta v^2 at the reference stop
    assert md["energy_scale_B"] == pytest.approx(1.205 * W_KES1_REF ** 2 / (15000 * 1.01 * V_REF ** 2), rel=1e-6)
    assert md["energy_scale_A"] == pytest.approx(1.205 * W_KES1_REF ** 2 / (10.11 * (8000 * RPM) ** 2), rel=1e-6)


def test_the_em_follows_the_models_ice_through_its_speed_command(run):
    log, _ = run
    cmd = log.channels["/commands"]["em/speed_setpoint"]
    coupled_ice = log.channels["/bus/coupled"]["ice/speed"]
    a = _rows(log, 1)
    # (the command is exact, the logged ICE speed a float32: one rounding of at most 2^-24, and the product's)
    np.testing.assert_allclose(cmd[a], np.maximum(coupled_ice[a] * W_SYNC / (1400 * RPM), 1.0), rtol=1.3e-7)
    t = log.channels["/commands"].t
    idle = a & (t < 1.5)                                   # spin-up: the ICE idles at 600 rpm
    assert cmd[idle] == pytest.approx(600 * RPM * W_SYNC / (1400 * RPM), rel=1e-9)     # 71.83 rad/s
    steps = {p["name"]: p for p in run[1]["phases"]}
    t_a = steps["regime_a"]["t_start"]
    best = a & (t > t_a + 2.0)                             # ICE at its best point: the nominal frequency
    assert cmd[best] == pytest.approx(W_SYNC, rel=1e-9)
    em = log.channels["/measurements"]["em/speed"]
    slip = cmd[best] - em[best]
    assert np.all(slip > 0) and np.all(slip < W_SYNC - W_N)   # within the nominal slip: load below M_N
    spin = (t > 1.0) & (t < steps["spin_up_kes2"]["t_end"])
    assert em[spin][-1] == pytest.approx(600 * RPM * W_SYNC / (1400 * RPM), abs=1.0)   # unloaded: ~0 slip


def test_the_stand_is_mapped_to_the_bus_by_the_energy_scale(run):
    log, _ = run
    meas, stand = log.channels["/bus/measured"], log.channels["/measurements"]
    a, b = _rows(log, 1), _rows(log, 2)
    # both sides stored as float32: two roundings of at most 2^-24 each
    np.testing.assert_allclose(meas["kes/speed"][a], stand["kes1/speed"][a] * 8000 * RPM / W_KES1_REF, rtol=1.3e-7)
    np.testing.assert_allclose(meas["vehicle/speed"][b], stand["kes1/speed"][b] * V_REF / W_KES1_REF, rtol=1.3e-7)
    p_s = float(log.metadata["bus_in_the_loop"]["stand_pressure_Pa"])    # the compensator's setting
    assert p_s == pytest.approx(25e5, rel=1e-3)                              # "just around 25 bar"
    np.testing.assert_allclose(meas["hst/dp"][a | b], stand["hst/pressure"][a | b] * 350e5 / p_s, rtol=1.3e-7)
    # regime B: the bus KES starts at 2000 rpm and gains the EM shaft's energy gain / energy scale
    w_em = stand["em/speed"][b]
    gain = 0.5 * 0.145 * (w_em ** 2 - w_em[0] ** 2)
    es_b = 1.205 * W_KES1_REF ** 2 / (15150 * V_REF ** 2)
    expect = np.sqrt(np.maximum((2000 * RPM) ** 2 + 2 * gain / (es_b * 10.11), 0.0))
    np.testing.assert_allclose(meas["kes/speed"][b], expect, rtol=2.5e-7)   # from float32 speeds: ~2 roundings


def test_regime_b_decelerates_the_bus_as_the_zm44_torque_on_kes1_says(run):
    # dv/dt_bus = sigma_v lambda_B dw_KES1/dt_stand with dw/dt = -(D_M p / eta_m + M_c) / J_KES1 (the ZM44
    # pumping) and lambda_B = J i_gm w_ref a_ref / (D_M p_s v_ref); so v0 - v - c0 t = c1 * int p dt_bus
    log, _ = run
    meas, stand = log.channels["/bus/measured"], log.channels["/measurements"]
    b = _rows(log, 2)
    t_b, v, p = meas["bus/time"][b], meas["vehicle/speed"][b], stand["hst/pressure"][b]
    p_s = float(log.metadata["bus_in_the_loop"]["stand_pressure_Pa"])
    D_M, J, M_c, eta_m = 20e-6 / (2 * math.pi), 1.205, 0.2, 0.85
    lam_b = J * W_KES1_REF * 1.0 / (D_M * p_s * V_REF)
    assert lam_b == pytest.approx(float(log.metadata["bus_in_the_loop"]["lambda_B"]), rel=1e-9)
    sigma = V_REF / W_KES1_REF
    c1, c0 = sigma * lam_b * D_M / (eta_m * J), sigma * lam_b * M_c / J
    loaded = v > 0.5                                        # KES1 turning
    tt, vv, pp = t_b[loaded], v[loaded], p[loaded]
    int_p = np.concatenate(([0.0], np.cumsum(0.5 * (pp[1:] + pp[:-1]) * np.diff(tt))))
    lhs = vv[0] - vv - c0 * (tt - tt[0])
    assert lhs[-1] == pytest.approx(c1 * int_p[-1], rel=0.03)
    assert np.max(np.abs(lhs - c1 * int_p)) < 0.03 * (vv[0] - vv[-1])
    # and at the compensator's setting it is the reference stop's deceleration / eta_m
    assert c1 * p_s == pytest.approx(1.0 / eta_m, rel=1e-9)


def test_the_stand_charges_kes1_at_the_buss_power_at_stand_scale(run):
    # mode I: relief valve 13 follows the bus KES torque at stand scale, so the open-loop bus model and
    # the stand (scaled by one energy scale) must store the same energy; a wrong scale or a missing
    # power limit shows as a gap of tens of per cent (the EM alone would charge 2.1x the energy)
    _, review = run
    a = review["bus_in_the_loop"]["steps"][1]["signals"]["kes/energy"]
    assert a["measured_final"] == pytest.approx(a["predicted_final"], rel=0.03)
    b = review["bus_in_the_loop"]["steps"][2]
    assert b["recovery_measured"] == pytest.approx(b["recovery_predicted"], abs=0.03)


def test_the_relief_valve_limits_the_charge_once_the_ice_limits_the_bus(run):
    # at the start the bus's PF is at full stroke (constant torque): the command sits above the A7V
    # compensator's ~25 bar; later it falls as the KES speeds up (constant power, p ~ 1/w)
    log, review = run
    steps = {p["name"]: p for p in review["phases"]}
    cmd = log.channels["/commands"]
    t, p_set = cmd.t, cmd["valve/relief_setpoint"]
    t_a = steps["regime_a"]["t_start"]
    early = (t > t_a + 1.0) & (t < t_a + 4.0)
    late = (t > t_a + 20.0) & (t < steps["regime_a"]["t_end"])
    assert np.all(p_set[early] > 24.9e5)
    w = log.channels["/measurements"]["kes1/speed"]
    pw = p_set[late] * w[late]                       # p w = P / D_M: constant at constant power
    assert np.all(np.diff(p_set[late]) <= 1e-6) and pw.std() / pw.mean() < 0.05
    assert p_set[steps["regime_b"]["t_start"] < t][0] == pytest.approx(50e5)   # the cyclogram's value back


def test_review_compares_prediction_and_measurement(run):
    _, review = run
    hil = review["bus_in_the_loop"]
    assert [(s["step"], s["regime"]) for s in hil["steps"]] == [("spin_up_kes2", "A"), ("regime_a", "A"),
                                                                ("regime_b", "B")]
    b = hil["steps"][2]
    v = b["signals"]["vehicle/speed"]
    # the same start; the prediction is logged after its first tick: a_ref dt / lambda_B = 3.3e-4 m/s
    assert v["predicted_initial"] == pytest.approx(v["measured_initial"], abs=1.2 * 1.0 * 1e-3 / 3.02)
    assert v["measured_final"] < v["measured_initial"]
    assert 0.0 < b["recovery_measured"] < 1.0 and 0.0 < b["recovery_predicted"] < 1.0
    # bus time of the stop = stand time / lambda_B
    lam_b = hil["scales"]["lambda_B"]
    assert b["bus_time_s"] == pytest.approx((b["t_end"] - b["t_start"]) / lam_b, rel=2e-3)
    text = rig("review", review["log"]).stdout
    assert "Bus in the loop" in text and "energy recovered" in text


@pytest.mark.parametrize("edit, replacement, message, on_line", [
    ("    regime_b: {mode: III", "    regime_x: {mode: III", "no step named 'regime_x'", "regime_x"),
    ("    regime_a: {mode: I}", "    regime_b2: {mode: I}", "no step named", "regime_b2"),
    ("a_demand: -1.0 m/s^2, kes", "a_demand: 0.5 m/s^2, kes", "negative a_demand", "0.5 m/s^2"),
    ("    regime_a: {mode: I}", "    regime_a: {mode: III, a_demand: -1 m/s^2}", "valve/px10_reverse 0",
     "regime_a: {mode: III"),
    ("    regime_b: {mode: III, a_demand: -1.0 m/s^2, kes_speed: 2000 rpm}", "    regime_b: {mode: I}",
     "valve/px10_reverse 1", "regime_b: {mode: I}"),
    ("  a_ref: 1.0 m/s^2", "  a_ref: 1.0 m/s^2\n  a_reff: 2", "a_reff", "a_reff"),
    ("kes_speed: 2000 rpm", "kes_speed: 9000 rpm", "above the KES maximum", "9000 rpm"),
    ("initial: {ice: on, ice_speed: 600 rpm}", "initial: {ice: off}", "the model's ICE is off", "ice: off"),
    ('  - name: em_off\n    text: "Set em/enable to 0 for 0.5 s"\n', "", "em/enable 1", "regime_b:"),
    ("targets: {valve/relief_active: 1}\n    duration: 25 s",
     "targets: {valve/relief_active: 1, valve/relief_setpoint: 30 bar}\n    duration: 25 s",
     "which the bus model drives", "regime_a: {mode: I}"),
])
def test_a_bad_bus_section_is_refused_with_its_line(tmp_path, edit, replacement, message, on_line):
    text = CYC.read_text()
    assert edit in text
    bad_text = text.replace(edit, replacement)
    bad = tmp_path / "cyclograms" / "bad.yaml"
    bad.parent.mkdir()
    bad.write_text(bad_text)
    out = tmp_path / "out.mcap"
    res = rig("run", str(bad), "--fast", "--out", str(out), "--stand-config",
              str(ROOT / "config" / "stands" / "a7v_zm44_kes.yaml"), check=False)
    assert res.returncode == 2, res.stderr
    assert message in res.stderr and str(bad) in res.stderr
    line = int(res.stderr.split(f"{bad}:")[1].split(":")[0])
    assert on_line in bad_text.splitlines()[line - 1]
    assert not out.exists()
