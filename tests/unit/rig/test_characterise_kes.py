"""rig characterise kes: the KES loss fit (stands/kes/fit.py, stands/kes/characterise.py) and the
bus model's ``kes.losses_file`` (models/bus_params.py).

The data are generated here, independently of the code under test, from the closed-form
solution of the stand's law at constant torque and housing pressure::

    J dw/dt = M - (a + b w + c w^2),   c = c_vac + c_gas p / p_ref

(checked against an RK4 integration at 1 ms written below), then given sensor noise and
quantisation: speed N(0, 0.05 rad/s) in steps of 0.01 rad/s, torques N(0, 0.2 N·m) in
steps of 0.05 N·m, pressure 1 % in steps of 0.1 Pa, sampled at 100 Hz.

The data set is designed so that the standard errors are small against the tolerances:
4 sigma must stay below 5 % for a, b and c_gas, below 10 % for c_vac and below 1 % for J
(asserted), and each fitted value must then be within 4 sigma and within that tolerance.
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pytest

from models.bus_params import load_bus_config, to_vector, P_KES_A, P_KES_B, P_KES_C, P_J_KES
from stands.kes.characterise import write_kes_parameters
from rig.cli import characterise_main as main
from foundation.errors import ConfigError
from stands.kes.fit import KesFitError, Segment, fit_kes_losses

ROOT = Path(__file__).resolve().parents[3]
BUS_YAML = ROOT / "config" / "vehicles" / "city_bus.yaml"
TRUE = {"J": 10.11, "a": 0.3, "b": 6e-4, "c_vac": 4e-7, "c_gas": 1e-6}
P_REF = 100.0
FS = 100.0                                   # sample rate [Hz]
TOL = {"a": 0.05, "b": 0.05, "c_gas": 0.05, "c_vac": 0.10, "J": 0.01}


# ----------------------------------------------------------------------------- independent data
def closed_form(t, w0, M, p, true=TRUE):
    """w(t) of J w' = M - (a + b w + c w^2) at constant M and p (c > 0), from w(0) = w0."""
    J, a, b = true["J"], true["a"], true["b"]
    c = true["c_vac"] + true["c_gas"] * p / P_REF
    D = b * b - 4 * c * (a - M)
    t = np.asarray(t, dtype=float)
    if D > 0:                 # real roots r1 < r2: (w - r2)/(w - r1) decays as exp(-c (r2 - r1) t / J)
        r1, r2 = (-b - math.sqrt(D)) / (2 * c), (-b + math.sqrt(D)) / (2 * c)
        u = (w0 - r2) / (w0 - r1) * np.exp(-c * (r2 - r1) * t / J)
        return (r2 - r1 * u) / (1 - u)
    s = math.sqrt(-D) / (2 * c)   # w = -b/2c + s tan(theta), theta' = -c s / J
    theta = math.atan((w0 + b / (2 * c)) / s) - c * s * t / J
    return -b / (2 * c) + s * np.tan(theta)


def rk4(w0, M, p, duration, dt=1e-3, true=TRUE):
    J, a, b = true["J"], true["a"], true["b"]
    c = true["c_vac"] + true["c_gas"] * p / P_REF
    f = lambda w: (M - (a + b * w + c * w * w)) / J  # noqa: E731
    w = w0
    for _ in range(int(round(duration / dt))):
        k1 = f(w); k2 = f(w + 0.5 * dt * k1); k3 = f(w + 0.5 * dt * k2); k4 = f(w + dt * k3)
        w += dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return w


def sensor(rng, t, w, ms, mb, p):
    q = lambda x, step: np.round(x / step) * step  # noqa: E731
    return (t, q(w + rng.normal(0, 0.05, t.size), 0.01), q(ms + rng.normal(0, 0.2, t.size), 0.05),
            q(mb + rng.normal(0, 0.2, t.size), 0.05), q(p * (1 + rng.normal(0, 0.01, t.size)), 0.1))


SPEEDS = (120.0, 250.0, 400.0, 550.0, 700.0, 830.0)       # rad/s (n_max 8000 rpm = 838 rad/s)
PRESSURES = (5.0, 50.0, 150.0, 300.0)                     # Pa
STEPS = ((100.0, 150.0, 0.0), (300.0, 100.0, 0.0), (500.0, -80.0, 0.0), (800.0, -200.0, 0.0),
         (700.0, 0.0, 60.0), (300.0, 200.0, 0.0))          # (w0, M_shaft, M_brake), 20 s at 10 Pa


def make_segments(*, noise: bool, spin_s: float = 600.0, steps: bool = True, pressures=PRESSURES, seed=7):
    rng = np.random.default_rng(seed)
    raw = []
    t = np.arange(int(spin_s * FS) + 1) / FS
    for w0 in SPEEDS:
        for p in pressures:
            z = np.zeros_like(t)
            raw.append((t, closed_form(t, w0, 0.0, p), z, z, np.full_like(t, p)))
    if steps:
        ts = np.arange(int(20 * FS) + 1) / FS
        for w0, ms, mb in STEPS:
            raw.append((ts, closed_form(ts, w0, ms - mb, 10.0), np.full_like(ts, ms), np.full_like(ts, mb),
                        np.full_like(ts, 10.0)))
    if noise:
        raw = [sensor(rng, *r) for r in raw]
    return [Segment(*r, name=f"seg {i}") for i, r in enumerate(raw)]


@pytest.fixture(scope="module")
def noisy():
    return make_segments(noise=True)


@pytest.fixture(scope="module")
def noisy_fit(noisy):
    return fit_kes_losses(noisy, J=None, window_s=10.0)


# ----------------------------------------------------------------------------- the generator itself
@pytest.mark.parametrize("w0,M,p", [(800.0, 0.0, 5.0), (150.0, 0.0, 300.0), (100.0, 150.0, 10.0),
                                    (800.0, -200.0, 10.0)])
def test_closed_form_matches_rk4(w0, M, p):
    assert closed_form(2.0, w0, M, p) == pytest.approx(rk4(w0, M, p, 2.0), rel=1e-12, abs=1e-9)


# ----------------------------------------------------------------------------- the fit
def test_noise_free_gives_the_true_coefficients():
    segs = make_segments(noise=False, spin_s=120.0)
    for J in (None, TRUE["J"]):
        fit = fit_kes_losses(segs, J=J, window_s=10.0)
        for k in ("a", "b", "c_vac", "c_gas", "J"):
            assert getattr(fit, k) == pytest.approx(TRUE[k], rel=1e-6), k
        assert fit.J_fitted is (J is None)
        assert fit.residual_rms_rad_s < 1e-6


def test_noisy_fit_within_standard_errors_and_tolerances(noisy_fit):
    fit = noisy_fit
    assert fit.J_fitted and fit.unknowns == ("a", "b", "c_vac", "c_gas", "J")
    for k, tol in TOL.items():
        value, se = getattr(fit, k), fit.std_errors[k]
        assert 4 * se < tol * TRUE[k], f"{k}: data set does not determine it to {tol:.0%}"
        assert abs(value - TRUE[k]) <= 4 * se, f"{k} = {value} ± {se}, true {TRUE[k]}"
        assert abs(value - TRUE[k]) <= tol * TRUE[k], k
    # report: counts, residuals (noise only: a few % of the loss effect), conditioning
    assert fit.n_segments == len(SPEEDS) * len(PRESSURES) + len(STEPS)
    assert fit.n_windows == len(SPEEDS) * len(PRESSURES) * 60 + len(STEPS) * 2
    assert fit.n_driven_windows == len(STEPS) * 2
    assert 0.005 < fit.residual_rms_rad_s < 0.05
    assert fit.loss_residual_share < 0.05 and fit.residual_share < fit.loss_residual_share
    assert 1 < fit.condition_number < 1e3
    assert fit.p_range_Pa[0] == pytest.approx(5.0, rel=0.05) and fit.p_range_Pa[1] == pytest.approx(300, rel=0.01)


def test_known_inertia(noisy):
    fit = fit_kes_losses(noisy, J=TRUE["J"], window_s=10.0)
    assert not fit.J_fitted and fit.J == TRUE["J"] and "J" not in fit.std_errors
    for k in ("a", "b", "c_vac", "c_gas"):
        assert abs(getattr(fit, k) - TRUE[k]) <= min(4 * fit.std_errors[k], TOL[k] * TRUE[k]), k


def test_spin_downs_only_cannot_identify_J():
    segs = make_segments(noise=True, spin_s=60.0, steps=False)
    with pytest.raises(KesFitError, match="J cannot be identified") as exc:
        fit_kes_losses(segs, J=None)
    assert exc.value.exit_code == 2 and exc.value.field == "J"
    fit = fit_kes_losses(segs, J=TRUE["J"])            # with J given the same data fit
    assert fit.c_gas == pytest.approx(TRUE["c_gas"], rel=0.1)


def test_one_housing_pressure_cannot_separate_the_windage():
    with pytest.raises(KesFitError, match="c_vac and c_gas cannot be separated"):
        fit_kes_losses(make_segments(noise=False, spin_s=60.0, steps=False, pressures=(50.0,)), J=TRUE["J"])


def test_too_little_data():
    segs = make_segments(noise=False, spin_s=60.0, steps=False)[:1]
    with pytest.raises(KesFitError, match="not enough data"):
        fit_kes_losses(segs, J=TRUE["J"], window_s=30.0)


def test_eta_map(noisy_fit):
    w, m, eta = noisy_fit.eta_map(10.0, n_max_rpm=8000.0, torque_max_Nm=350.0, n_speed=9, n_torque=8)
    assert w[-1] == pytest.approx(8000 * math.pi / 30) and m[-1] == 350.0
    c = noisy_fit.c_vac + noisy_fit.c_gas * 0.1
    loss = noisy_fit.a + noisy_fit.b * w[-1] + c * w[-1] ** 2
    assert eta[-1, -1] == pytest.approx(350.0 / (350.0 + loss), rel=1e-12)
    assert np.all(eta[0] == 1.0) and np.all(eta[1:, 0] == 0.0)      # at rest; no torque


# ----------------------------------------------------------------------------- parameter file -> bus model
def _vehicle(tmp_path: Path, losses: str) -> Path:
    text = BUS_YAML.read_text()
    anchor = "  loss_torque_windage_Nms2: 1.4105e-6\n"
    assert anchor in text
    path = tmp_path / "vehicles" / "bus.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text.replace(anchor, anchor + f"  losses_file: {losses}\n"))
    return path


def test_parameter_file_loads_in_the_bus_model(tmp_path, noisy_fit):
    from models.kes_efficiency import kes_efficiency

    src = tmp_path / "spin.mcap"
    src.write_bytes(b"not really a log, only hashed")
    out = write_kes_parameters(noisy_fit, tmp_path / "params" / "kes_fit.yaml", housing_pressure_Pa=10.0,
                               sources=[src])
    text = out.read_text()
    assert "sha256" in text and "std_error" in text and "# " in text
    cfg = load_bus_config(_vehicle(tmp_path, "../params/kes_fit.yaml"))
    a, b, c = noisy_fit.bus_coefficients(10.0)
    assert cfg.kes.loss_torque_constant_Nm == a and cfg.kes.loss_torque_viscous_Nms == b
    assert cfg.kes.loss_torque_windage_Nms2 == c == noisy_fit.c_vac + noisy_fit.c_gas * 0.1
    assert cfg.kes.inertia_kgm2 == noisy_fit.J
    assert cfg.kes.losses_file == str(out.resolve())
    vec = to_vector(cfg)
    assert (vec[P_KES_A], vec[P_KES_B], vec[P_KES_C], vec[P_J_KES]) == (a, b, c, noisy_fit.J)
    w, m, eta = noisy_fit.eta_map(10.0, n_speed=7, n_torque=5)
    bus_eta = np.array([[kes_efficiency(wi, mj, vec[P_KES_A], vec[P_KES_B], vec[P_KES_C]) for mj in m] for wi in w])
    np.testing.assert_array_equal(bus_eta, eta)


def test_bus_default_unchanged():
    cfg = load_bus_config(BUS_YAML)
    assert cfg.kes.losses_file is None
    assert (cfg.kes.loss_torque_constant_Nm, cfg.kes.loss_torque_viscous_Nms,
            cfg.kes.loss_torque_windage_Nms2, cfg.kes.inertia_kgm2) == (0.3, 5.968e-4, 1.4105e-6, 10.11)


GOOD = """kes:
  loss_torque_constant_Nm: 0.31
  loss_torque_viscous_Nms: 6.0e-4
  loss_torque_windage_Nms2: 1.5e-6
fit:
  sources: []
"""


@pytest.mark.parametrize("old,new,field,line", [
    ("  loss_torque_windage_Nms2: 1.5e-6\n", "  loss_torque_windage_Nms2: 1.5e-6\n  windage: 2\n", "kes.windage", 5),
    ("6.0e-4", "-6.0e-4", "kes.loss_torque_viscous_Nms", 3),
    ("fit:\n", "fitted: 1\nfit:\n", "fitted", 5),
])
def test_bad_parameter_file_names_file_line_and_field(tmp_path, old, new, field, line):
    bad = tmp_path / "kes_fit.yaml"
    bad.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as exc:
        load_bus_config(_vehicle(tmp_path, str(bad)))
    err = exc.value
    assert (Path(err.path), err.line, err.field) == (bad, line, field), str(err)
    assert str(err).startswith(f"{bad}:{line}: {field}: ") and "kes.losses_file" in err.hint


def test_missing_parameter_file(tmp_path):
    vpath = _vehicle(tmp_path, "nowhere/kes_fit.yaml")
    with pytest.raises(ConfigError, match="not found") as exc:
        load_bus_config(vpath)
    line = next(i for i, s in enumerate(vpath.read_text().splitlines(), 1) if "losses_file" in s)
    assert (Path(exc.value.path), exc.value.line, exc.value.field) == (vpath, line, "kes.losses_file")


# ----------------------------------------------------------------------------- the command line and a log
MEAS = [("kes/speed", "rad/s"), ("kes/shaft_torque", "N*m"), ("brake/torque", "N*m"),
        ("kes/housing_pressure", "Pa")]
CMDS = [("drive/torque_setpoint", "N*m"), ("brake/torque_setpoint", "N*m"), ("vacuum/pressure_setpoint", "Pa")]
#: phases of the tiny test: (name, duration [s], drive torque, brake torque, housing pressure)
#: (800 rad/s at the start; the speed stays within 300..838 rad/s)
PHASES = (("spin-down 10 Pa", 60.0, 0.0, 0.0, 10.0), ("spin-down 300 Pa", 60.0, 0.0, 0.0, 300.0),
          ("discharge 150 N·m", 20.0, -150.0, 0.0, 10.0), ("charge 150 N·m", 20.0, 150.0, 0.0, 10.0),
          ("spin-down 100 Pa", 60.0, 0.0, 0.0, 100.0), ("brake 50 N·m", 20.0, 0.0, 50.0, 100.0))


def _write_log(path: Path, *, drop: str | None = None, fs: float = 20.0) -> Path:
    from rig.mcap_log import LogWriter

    rows, cmds, starts = [], [], []
    t0, w = 0.0, 800.0
    for name, dur, ms, mb, p in PHASES:
        t = np.arange(int(dur * fs)) / fs
        ws = closed_form(t, w, ms - mb, p)
        starts.append((t0, name))
        rows.append(np.column_stack([t0 + t, ws, np.full_like(t, ms), np.full_like(t, mb), np.full_like(t, p)]))
        w = float(closed_form(dur, w, ms - mb, p))
        t0 += dur
    data = np.vstack(rows)
    meas = [s for s in MEAS if s[0] != drop]
    cols = [1 + [n for n, _ in MEAS].index(n) for n, _ in meas]
    with LogWriter(path) as log:
        log.add_channel("/measurements", meas)
        log.add_channel("/commands", CMDS)
        log.write_block("/measurements", data[:, 0], data[:, cols])
        log.write_block("/commands", data[:, 0], data[:, 2:5])
        for i, (ts, name) in enumerate(starts):
            log.write_event(ts, "step_start", name, {"index": float(i)})
    return path


def test_main_fits_a_log_and_writes_the_parameter_file(tmp_path, capsys):
    log = _write_log(tmp_path / "kes_stand.mcap")
    out, plots = tmp_path / "kes_fit.yaml", tmp_path / "plots"
    rc = main(["kes", str(log), "--out", str(out), "--housing-pressure-Pa", "10", "--json", "--plot", str(plots)])
    cap = capsys.readouterr()
    assert rc == 0, cap.err
    res = json.loads(cap.out)
    assert res["ok"] and res["J_fitted"] and res["n_segments"] == len(PHASES)
    assert (res["n_windows"], res["n_driven_windows"]) == (3 * 6 + 3 * 2, 3 * 2)
    assert 750 < res["w_max_rad_s"] < 800.001
    for k in ("a", "b", "c_vac", "c_gas", "J"):
        assert res["coefficients"][k]["value"] == pytest.approx(TRUE[k], rel=1e-4), k
    assert len(res["eta_map"]["eta"]) == len(res["eta_map"]["speed_rpm"])
    assert sorted(p.name for p in plots.iterdir()) == ["kes_efficiency_map.png", "kes_spin_down.png"]
    cfg = load_bus_config(_vehicle(tmp_path, "../kes_fit.yaml"))
    assert cfg.kes.inertia_kgm2 == pytest.approx(TRUE["J"], rel=1e-4)
    assert cfg.kes.loss_torque_windage_Nms2 == pytest.approx(TRUE["c_vac"] + TRUE["c_gas"] * 0.1, rel=1e-4)
    from foundation.config_loader import sha256_file
    assert sha256_file(log) in out.read_text()
    # the readable table
    assert main(["kes", str(log)]) == 0
    table = capsys.readouterr().out
    assert "c_gas" in table and "eta_KES" in table and re.search(r"residual: RMS", table)


def test_main_residual_over_the_limit_exits_1(tmp_path, capsys):
    log = _write_log(tmp_path / "kes_stand.mcap")
    out = tmp_path / "kes_fit.yaml"
    assert main(["kes", str(log), "--out", str(out), "--max-residual-share", "1e-15"]) == 1
    assert "exceeds" in capsys.readouterr().err and not out.exists()


def test_main_bad_input_exits_2(tmp_path, capsys):
    missing = tmp_path / "nope.mcap"
    assert main(["kes", str(missing)]) == 2
    assert f"{missing}: log file not found" in capsys.readouterr().err
    log = _write_log(tmp_path / "no_pressure.mcap", drop="kes/housing_pressure")
    assert main(["kes", str(log)]) == 2
    err = capsys.readouterr().err
    assert str(log) in err and "kes/housing_pressure" in err
    log = _write_log(tmp_path / "ok.mcap")
    assert main(["kes", str(log), "--window-s", "500"]) == 2          # no window fits in a segment
    assert "not enough data" in capsys.readouterr().err
