"""The KES stand's round trip: cyclograms on the emulated stand -> logs -> ``rig characterise kes`` -> the bus model.

The two shipped cyclograms (free spin-downs at 100, 500 and 2000 Pa from 8000,
5000 and 2000 rpm; charge and discharge at constant torque steps) run with
``rig run --fast`` on :class:`stands.kes.stepped_stand.KesSteppedStand`: the KES
emulator's plant, sensor noise, quantisation and own supervision on the
stepped clock (about a minute of wall time for the 19 simulated minutes).
The stand's rotor is not the bus's default one (:data:`ROTOR`, a copy of
``config/stands/kes.yaml`` with other losses): the fit must give back its
coefficients, read from that file with yaml (not through the code under
test), and the bus run must then use them, not its own.

Tolerances: each coefficient within 4 standard errors of the fit and within a
stated relative tolerance: a 3 %, b 5 %, c_vac 10 % (the smallest term: 0.4 N·m
at 8000 rpm against 2.3 N·m of the rest, and the one most correlated with b),
c_gas 1 %, J 0.5 %.
"""
from __future__ import annotations

import json
import math
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from rig.mcap_log import read_log

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
CYC = ROOT / "config" / "cyclograms"
RIG = [sys.executable, "-m", "rig.cli"]
TOL = {"a": 0.03, "b": 0.05, "c_vac": 0.10, "c_gas": 0.01, "J": 0.005}


def rig(*args, check=True, cwd=ROOT):
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1", CI="1")
    res = subprocess.run(RIG + [str(a) for a in args], cwd=cwd, capture_output=True, text=True, env=env,
                         timeout=900)
    if check and res.returncode != 0:
        raise AssertionError(f"rig {' '.join(map(str, args))} -> {res.returncode}\n{res.stdout}\n{res.stderr}")
    return res


#: the rotor on the stand: not the bus's default (config/vehicles/city_bus.yaml: a 0.3, b 5.968e-4,
#: c 1.4105e-6 at 100 Pa), so that the bus run shows which map it used
ROTOR = {"constant_Nm": 0.45, "viscous_Nms": 7.5e-4, "windage_vacuum_Nms2": 0.6e-6, "windage_gas_Nms2": 1.3e-6}


def _truth(stand: Path) -> dict[str, float]:
    cfg = yaml.safe_load(stand.read_text())
    lo = cfg["losses"]
    assert lo["reference_pressure_Pa"] == 100
    return {"a": lo["constant_Nm"], "b": lo["viscous_Nms"], "c_vac": lo["windage_vacuum_Nms2"],
            "c_gas": lo["windage_gas_Nms2"], "J": cfg["rotor"]["inertia_kgm2"]}


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    out = tmp_path_factory.mktemp("kes")
    cfg = yaml.safe_load((ROOT / "config" / "stands" / "kes.yaml").read_text())
    cfg["losses"].update(ROTOR)
    stand = out / "kes_rotor_b.yaml"
    stand.write_text(yaml.safe_dump(cfg, sort_keys=False))
    for name in ("kes_spin_down", "kes_torque_steps"):
        rig("run", CYC / f"{name}.yaml", "--fast", "--stand-config", stand, "--out", out / f"{name}.mcap")
    return out, stand


def test_the_fit_gives_back_the_emulators_coefficients(logs):
    logs, stand = logs
    fit_file = logs / "kes_fit.yaml"
    res = rig("characterise", "kes", logs / "kes_spin_down.mcap", logs / "kes_torque_steps.mcap",
              "--out", fit_file, "--json")
    fit = json.loads(res.stdout)
    assert fit["ok"] and fit["J_fitted"]
    truth = _truth(stand)
    for name, rel in TOL.items():
        c = fit["coefficients"][name]
        err = c["value"] - truth[name]
        assert abs(err) <= 4.0 * c["std_error"], (name, c, truth[name])
        assert abs(err) <= rel * truth[name], (name, c["value"], truth[name])
    # every pressure and speed of the spin-downs was used
    lo, hi = fit["p_range_Pa"]
    assert lo == pytest.approx(100, rel=0.05) and hi == pytest.approx(2000, rel=0.05)
    assert fit["w_max_rad_s"] == pytest.approx(8000 * math.pi / 30, rel=0.01)
    assert fit["residual_share"] < 1e-3
    # the parameter file: the bus keys at the operating pressure, c = c_vac + c_gas p / p_ref
    par = yaml.safe_load(fit_file.read_text())["kes"]
    p = yaml.safe_load(fit_file.read_text())["fit"]["housing_pressure_Pa"]
    assert p == pytest.approx(100, rel=0.02)
    c_expect = fit["coefficients"]["c_vac"]["value"] + fit["coefficients"]["c_gas"]["value"] * p / 100.0
    assert par["loss_torque_windage_Nms2"] == pytest.approx(c_expect, rel=1e-9)
    assert par["loss_torque_windage_Nms2"] == pytest.approx(truth["c_vac"] + truth["c_gas"] * p / 100.0, rel=0.02)


def test_the_bus_model_runs_with_the_measured_map(logs, tmp_path):
    """The fitted file replaces the bus KES's losses; the bus run records it and its loss torque follows it."""
    logs, _stand = logs
    fit_file = logs / "kes_fit.yaml"
    if not fit_file.exists():
        rig("characterise", "kes", logs / "kes_spin_down.mcap", logs / "kes_torque_steps.mcap", "--out", fit_file)
    cfg_dir = tmp_path / "config"
    shutil.copytree(ROOT / "config", cfg_dir)
    veh = cfg_dir / "vehicles" / "city_bus.yaml"
    text = veh.read_text()
    assert "\nkes:\n" in text
    veh.write_text(text.replace("\nkes:\n", f"\nkes:\n  losses_file: {fit_file}\n", 1))
    out = tmp_path / "bus.mcap"
    rig("simulate", cfg_dir / "cyclograms" / "bus_braking.yaml", "--out", out, "--quiet")
    log = read_log(out)
    prov = log.metadata["provenance"]
    assert any("kes_losses" in k for k in prov), prov
    par = yaml.safe_load(fit_file.read_text())["kes"]
    # the logged KES loss torque is the measured law at the logged speed (where the rotor turns); the loss
    # is evaluated on the tick's speed, the speed logged at its end: one tick of speed change (<= 0.1 rad/s)
    # changes it by < (b + 2 c w) 0.1 rad/s < 4e-4 N·m, i.e. < 4e-4 of the ~1.2 N·m
    ch = next(c for c in log.channels.values() if "kes/loss_torque" in c.signals)
    w = log.signal("kes/speed")[1]
    n = min(len(ch), len(w))
    sel = w[:n] > 10.0
    assert sel.sum() > 100
    law = lambda a, b, c: a + b * w[:n][sel] + c * w[:n][sel] ** 2        # noqa: E731
    got = np.abs(ch["kes/loss_torque"][:n][sel])
    np.testing.assert_allclose(got, law(par["loss_torque_constant_Nm"], par["loss_torque_viscous_Nms"],
                                        par["loss_torque_windage_Nms2"]), rtol=4e-4)
    default = law(0.3, 5.968e-4, 1.4105e-6)                             # the vehicle file's own map
    assert np.min(got / default) > 1.2                                  # ... is not what the bus used


def test_a_kes_run_goes_through_review_report_and_compare(logs, tmp_path):
    logs, _stand = logs
    spin, steps = logs / "kes_spin_down.mcap", logs / "kes_torque_steps.mcap"
    s = json.loads(rig("review", spin, "--json").stdout)
    assert s["completed"] and not s["truncated"]
    assert [p["name"] for p in s["phases"]][2:4] == ["spin_up_100Pa", "coast_8000rpm_100Pa"]
    report = tmp_path / "report"
    rig("review", steps, "--report", report)
    page = (report / "index.html").read_text()
    for text in ("Theory beside measurement", "the KES stand model", "eta_KES", "loss power", "balance residual"):
        assert text in page, text
    assert page.count("<img") == 4          # timeline, signals, model beside measurement, energy bars
    res = rig("compare", spin, steps, "--json")
    table = json.loads(res.stdout)
    kpi_names = json.dumps(table)
    for key in ("kes/speed_max_rad_s", "kes/round_trip_ratio", "kes/energy_in_J"):
        assert key in kpi_names, key
