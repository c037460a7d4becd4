"""The single cycle of seed 000 (Section 3.4, Fig. 4) through ``simulate_bus`` into a real MCAP log.

config/cyclograms/bus_fig4_single_cycle.yaml: charge at rest (mode I, 20 s),
launch by the KES at 1.0 m/s^2 to 30 km/h (II), cruise (IV, 30 s), brake at
1.0 m/s^2 to a stop (III), charge at rest (I, 20 s).  The log is read back
with rig.mcap_log.read_log, the way `rig review` reads it; nothing is taken
from the runner's in-memory result except where said.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rig.bus_simulate import simulate_bus
from rig.mcap_log import read_log

pytestmark = pytest.mark.offline          # nothing on the wall clock (tests/integration/conftest.py)
ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "config" / "cyclograms" / "bus_fig4_single_cycle.yaml"
RPM = 30.0 / np.pi
TARGET_KMH = 30.0          # the launch step's until: vehicle/speed >= 30 km/h


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    out = tmp_path_factory.mktemp("bus") / "fig4.mcap"
    res = simulate_bus(SCENARIO, out, progress=False)
    return res, read_log(out)


def _phase(log, name):
    """(t_start, t_end) of a step from its step_start event and the next step_start / run_end."""
    marks = [(e["t"], e["kind"], e["message"]) for e in log.events if e["kind"] in ("step_start", "run_end")]
    for i, (t, kind, msg) in enumerate(marks):
        if kind == "step_start" and msg == name:
            return t, marks[i + 1][0]
    raise KeyError(name)


def _at(log, name, t):
    """Value of a signal at the row ending at time t (within half a tick)."""
    tt, v, _ = log.signal(name)
    i = int(np.argmin(np.abs(tt - t)))
    assert abs(tt[i] - t) < 6e-3, (name, t, tt[i])
    return float(v[i])


def test_the_run_completes_and_the_energy_books_balance(run):
    res, log = run
    assert res.ok, res.reason
    assert not log.truncated
    bal = [e for e in log.events if e["kind"] == "energy_balance"]
    assert len(bal) == 1
    assert bal[0]["values"]["residual_fraction"] < 1e-3
    assert bal[0]["values"]["residual_fraction"] == pytest.approx(res.residual_fraction)
    assert log.metadata["provenance"]["vehicle_config_sha256"]
    assert log.metadata["provenance"]["scenario_sha256"]
    # the logged cumulative energies balance too (rig review's reading: input - stored change - dissipated)
    e = log.channels["/model/energy"]
    d = lambda name: float(e[name][-1] - e[name][0])          # noqa: E731
    stored = d("energy/stored/kinetic") + d("energy/stored/kes")
    dissipated = sum(d(n) for n in e.signals if n.startswith("energy/dissipated/"))
    inp = d("energy/input/ice")
    assert abs(inp - stored - dissipated) < 1e-3 * max(abs(inp), abs(stored), abs(dissipated))


def test_the_modes_come_in_the_order_of_the_single_cycle(run):
    _res, log = run
    _t, mode, _ = log.signal("bus/mode")
    m = np.rint(mode).astype(int)
    runs = [int(x) for i, x in enumerate(m) if i == 0 or x != m[i - 1]]
    assert runs == [1, 2, 4, 3, 1]                  # I, II, IV, III, I
    changes = [e["message"] for e in log.events if e["kind"] == "mode_change"]
    assert changes == ["- -> I", "I -> II", "II -> IV", "IV -> III", "III -> I"]


def test_the_bus_reaches_the_target_speed_and_ends_at_rest(run):
    _res, log = run
    t0, t1 = _phase(log, "launch_by_kes")
    assert _at(log, "vehicle/speed", t1) * 3.6 == pytest.approx(TARGET_KMH, abs=0.5)
    # constant 1.0 m/s^2 from rest to 30 km/h takes 30 / 3.6 / 1.0 = 8.33 s
    assert t1 - t0 == pytest.approx(TARGET_KMH / 3.6 / 1.0, abs=0.02)
    c0, c1 = _phase(log, "cruise_charging")
    t, v, _ = log.signal("vehicle/speed")
    cruise = v[(t > c0 + 1e-6) & (t <= c1 + 1e-6)] * 3.6
    assert np.all(np.abs(cruise - TARGET_KMH) < 0.5)
    assert v[-1] == pytest.approx(0.0, abs=1e-6)
    b0, b1 = _phase(log, "recuperative_braking")
    # braking at 1.0 m/s^2 from 30 km/h to rest: 8.33 s again
    assert b1 - b0 == pytest.approx(TARGET_KMH / 3.6 / 1.0, abs=0.05)


def test_the_kes_speed_rises_in_mode_i_falls_in_ii_rises_in_iii(run):
    _res, log = run

    def change(step):
        t0, t1 = _phase(log, step)
        return _at(log, "kes/speed", t1) * RPM - _at(log, "kes/speed", t0 + 0.01) * RPM

    # Mode I: the ICE (88 kW at its best point) pumps through PD into the PF, which motors
    # the KES; the bus stands, so everything that is not lost goes into the rotor: up.
    # In 20 s at ~45 kW net from 6000 rpm: 1/2 J w^2 goes 2.0 -> ~2.9 MJ, i.e. ~+1100 rpm.
    assert change("charge_at_rest") > 500
    assert change("charge_at_rest_2") > 500
    # Mode II: the bus's kinetic energy (1/2 * 1.01 * 15 t * (8.33 m/s)^2 = 0.53 MJ) plus the
    # road and HST losses come out of the KES alone (ICE decoupled, k_gamma = 0): down.
    assert change("launch_by_kes") < -500
    # Mode III: D pumps with the wheels driving it, the PF motors the KES with that flow;
    # the kinetic energy less the losses goes into the rotor: up (net over the step).
    assert change("recuperative_braking") > 50
    # and the signs of the displacements say the same (models/bus_control_law conventions)
    for step, sign in (("charge_at_rest", -1), ("launch_by_kes", +1)):
        t0, t1 = _phase(log, step)
        assert np.sign(_at(log, "hst/k_beta", 0.5 * (t0 + t1))) == sign, step
    t0, t1 = _phase(log, "recuperative_braking")
    assert _at(log, "hst/k_alpha", 0.5 * (t0 + t1)) > 0.0      # D pumps: recuperation


def test_the_flows_balance_at_every_logged_row(run):
    _res, log = run
    f = log.channels["/model/flows"]
    q_pd, q_d, q_pf = f["hst/q_pd"], f["hst/q_d"], f["hst/q_pf"]
    # constant-pressure hypothesis (a): Q_PD + Q_D + Q_PF = 0 at every instant.  The D flow is
    # ~5e-3 m^3/s at the end of the launch (2 x 160 cm^3 x 0.75 x 130 rad/s / 2 pi), so
    # 1e-9 m^3/s is a few millionths of it.
    assert np.abs(f["hst/q_residual"]).max() < 1e-9
    assert np.abs(q_pd + q_d + q_pf).max() < 1e-9
    assert np.abs(q_d).max() > 1e-3            # the check is not vacuous: the flows are there
    assert len(f) == len(log.channels["/measurements"]) == 8668


def test_review_and_export_read_a_bus_log(run, tmp_path):
    res, _log = run
    env = dict(os.environ, RERUN_DISABLE_ANALYTICS="1")
    r = subprocess.run([sys.executable, "-m", "rig.cli", "review", str(res.log_path), "--json"], cwd=ROOT,
                       capture_output=True, text=True, env=env, timeout=300)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert [p["name"] for p in s["phases"]] == ["charge_at_rest", "launch_by_kes", "cruise_charging",
                                                 "recuperative_braking", "charge_at_rest_2"]
    assert s["completed"] and s["energy"]["residual_fraction"] < 1e-3
    assert s["signals"]["kes/speed"]["unit"] == "rad/s"
    r = subprocess.run([sys.executable, "-m", "rig.cli", "export", str(res.log_path), "--format", "csv",
                        "--out", str(tmp_path / "csv")], cwd=ROOT, capture_output=True, text=True, env=env,
                       timeout=300)
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "csv" / "measurements.csv").is_file()
    assert (tmp_path / "csv" / "model_energy.csv").is_file()


def test_the_fig4_plot_is_written(run, tmp_path):
    from rig.bus_plots import plot_bus_log

    res, _log = run
    png = plot_bus_log(res.log_path, tmp_path / "fig4.png")
    assert png.stat().st_size > 20_000


def test_a_step_that_times_out_fails_the_run(tmp_path):
    # 1.0 m/s^2 for at most 5 s reaches 18 km/h, never 40 km/h: the step times out
    vehicle = ROOT / "config" / "vehicles" / "city_bus.yaml"
    sc = tmp_path / "timeout.yaml"
    sc.write_text(f"scenario: timeout\nvehicle: {vehicle}\ndt: 10 ms\n"
                  "initial: {kes_speed: 8000 rpm, ice: off}\n"
                  "steps:\n"
                  "  - {name: launch, mode: II, a_demand: 1.0 m/s^2, until: vehicle/speed >= 40 km/h,"
                  " timeout: 5 s}\n"
                  "  - {name: never, mode: idle, duration: 1 s}\n")
    res = simulate_bus(sc, tmp_path / "t.mcap", progress=False)
    assert not res.ok and "timed out" in res.reason
    assert [s["name"] for s in res.steps_done] == ["launch"]
    log = read_log(res.log_path)
    assert any(e["kind"] == "step_timeout" for e in log.events)
    assert log.signal("vehicle/speed")[1][-1] * 3.6 == pytest.approx(18.0, abs=0.1)
