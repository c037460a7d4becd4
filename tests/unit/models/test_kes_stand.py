"""Physics of the KES stand model (stands/kes/model_kernels.py, stands/kes/model.py).

Expected values are closed forms derived by hand, not numbers from the code:

* losses a only:    J dw/dt = -a          ->  w = w0 - a t / J, at rest at t = J w0 / a;
* losses c only:    J dw/dt = -c w^2      ->  w = w0 / (1 + c w0 t / J);
* constant torque:  J dw/dt = M           ->  w = M t / J up to w1 = P / M (t1 = J w1 / M), then
  J w dw/dt = P     ->  1/2 J w^2 = 1/2 J w1^2 + P (t - t1);
  with the lag tau: J dw/dt = M (1 - exp(-t/tau))  ->  w = M/J (t - tau (1 - exp(-t/tau)));
* brake, no losses: w = w0 - M_b t / J, exactly 0 from J w0 / M_b on;
* bearing:          C dT/dt = Q - (T - T_amb)/R  ->  T -> T_amb + Q R, Q = share (a + b w) w (+ fault);
* housing:          tau dp/dt = p_set - p  ->  p = p_set + (p0 - p_set) exp(-t/tau).

Energy balance: the integrator books each element's work so that
Delta(1/2 J w^2) = W_drive - W_brake - W_bearing - W_windage holds on every
substep in exact arithmetic; in float64 each substep adds a rounding error of a
few ulp of the energies (<= ~1e-15 relative), so over 1e6 substeps the sum
stays below 1e-9 of the energy turned over: the tolerance used.
"""
from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import numpy as np
import pytest
import yaml

from stands.kes import model_kernels as kern
from models.kes_efficiency import kes_loss_torque
from stands.kes.model import COL, COLUMNS, COMMANDS, FAULTS, GROUPS, INPUTS, KesStandModel
from stands.kes.params import KesStandConfig, load_kes_stand_config, to_vector
from foundation.config_loader import load_yaml
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
KES_YAML = ROOT / "config" / "stands" / "kes.yaml"
BUS_YAML = ROOT / "config" / "vehicles" / "city_bus.yaml"
J = 10.11
RPM = math.pi / 30


def kes_cfg(**overrides) -> KesStandConfig:
    """The shipped KES stand with ``section__key=value`` (or ``section__sub__key``) overrides."""
    data, _lines = load_yaml(KES_YAML)
    d = copy.deepcopy(data)
    for key, value in overrides.items():
        *path, field = key.split("__")
        node = d
        for part in path:
            node = node[part]
        node[field] = value
    return KesStandConfig.model_validate(d)


LOSSLESS = {"losses__constant_Nm": 0.0, "losses__viscous_Nms": 0.0, "losses__windage_vacuum_Nms2": 0.0,
            "losses__windage_gas_Nms2": 0.0}


def _balance_error(rows):
    e = {n: rows[:, COL["energy/" + n]] for n in ("drive_J", "brake_J", "bearing_J", "windage_J", "kinetic_J")}
    return e, (e["kinetic_J"] - e["kinetic_J"][0]) - (e["drive_J"] - e["brake_J"] - e["bearing_J"] - e["windage_J"])


# ---- config -------------------------------------------------------------------------------
def test_shipped_config_values_and_si_vector():
    cfg = load_kes_stand_config(KES_YAML)
    p = to_vector(cfg)
    from stands.kes import params as kp
    assert cfg.stand == "kes"
    assert p[kp.P_J] == 10.11
    assert p[kp.P_W_MAX] == pytest.approx(8000 * math.pi / 30, rel=1e-15)
    assert p[kp.P_PD_MAX] == 75e3 and p[kp.P_TAU_D] == pytest.approx(5e-3) and p[kp.P_V_TRIP] == pytest.approx(7.1e-3)
    assert p[kp.P_C_VAC] + p[kp.P_C_GAS] == pytest.approx(1.4105e-6, rel=1e-12)
    assert 0.5 * J * (8000 * RPM) ** 2 == pytest.approx(3.548e6, rel=1e-3)


def test_layout_time_first_groups_and_names():
    assert COLUMNS[0] == ("t", "s", "")
    assert [c[0] for c in COLUMNS[1:]] == [n for _topic, sigs in GROUPS for n, _u in sigs]
    assert COMMANDS == ("drive/torque_setpoint", "drive/enable", "brake/torque_setpoint", "vacuum/pressure_setpoint")
    topics = dict(GROUPS)
    assert ("energy/kinetic_J", "J") in topics["/model/energy"]
    for name in ("kes/speed", "kes/shaft_torque", "kes/housing_pressure", "kes/bearing_temp_de",
                 "kes/bearing_temp_nde", "kes/vibration", "drive/speed", "drive/power", "brake/torque",
                 "brake/power", "kes/containment_closed"):
        assert name in dict(topics["/measurements"])
    assert set(FAULTS) <= set(INPUTS) and len(INPUTS) == kern.N_INPUTS


# ---- (a) spin-down on the constant loss only -----------------------------------------------
def test_spin_down_constant_loss_is_linear_and_stops_at_J_w0_over_a():
    a, w0 = 3.0, 100.0
    m = KesStandModel(kes_cfg(**{**LOSSLESS, "losses__constant_Nm": a}, numerics__loss_ramp_speed_rad_s=1e-3))
    m.reset(speed_rad_s=w0)
    t_stop = J * w0 / a                                     # 337.0 s
    # RK4 is exact for a constant rate; what remains is rounding, <= 1 ulp(100 rad/s) = 1.4e-14
    # per substep: 1.35e6 substeps to the stop -> 2e-8 rad/s at most
    rows = m.advance(100_000)                               # 100 s
    assert rows[-1, COL["kes/speed"]] == pytest.approx(w0 - a * 100.0 / J, abs=2e-8)    # 70.326 rad/s
    rows = m.advance(int(round((t_stop - 0.1 - 100.0) * 1000)))
    assert rows[-1, COL["kes/speed"]] == pytest.approx(a * 0.1 / J, abs=2e-8)            # 0.0297 rad/s left
    rows = m.advance(200)                                   # to t_stop + 0.1 s: below the ramp, decays with J w_eps / a
    assert 0.0 <= rows[-1, COL["kes/speed"]] < 1e-6
    assert rows[-1, COL["energy/bearing_J"]] == pytest.approx(0.5 * J * w0 ** 2, rel=1e-9)
    assert rows[-1, COL["energy/windage_J"]] == 0.0


# ---- (b) spin-down on windage only ------------------------------------------------------------
def test_spin_down_windage_only_follows_the_hyperbola():
    c, w0 = 1e-3, 500.0
    m = KesStandModel(kes_cfg(**{**LOSSLESS, "losses__windage_vacuum_Nms2": c}))
    m.reset(speed_rad_s=w0)
    rows = m.advance(20_000)
    for t in (1.0, 5.0, 20.0):
        w = rows[int(round(t * 1000)) - 1, COL["kes/speed"]]
        assert w == pytest.approx(w0 / (1.0 + c * w0 * t / J), rel=1e-10)      # 251.37 rad/s at 20 s
    w = rows[-1, COL["kes/speed"]]
    assert rows[-1, COL["energy/windage_J"]] == pytest.approx(0.5 * J * (w0 ** 2 - w ** 2), rel=1e-10)


# ---- (c) constant-torque charge, then the power limit ------------------------------------------
def test_charge_from_rest_torque_then_power_limited():
    M, P = 200.0, 75e3
    m = KesStandModel(kes_cfg(**LOSSLESS, drive__torque_time_constant_ms=0.0))
    m.reset()
    rows = m.advance(40_000, {"drive/enable": 1.0, "drive/torque_setpoint": 300.0})   # clipped to 200 N·m
    w1 = P / M                                              # 375 rad/s, the corner
    t1 = J * w1 / M                                         # 18.956 s
    assert rows[9_999, COL["kes/speed"]] == pytest.approx(M * 10.0 / J, rel=1e-12)       # 197.82 rad/s
    assert rows[9_999, COL["kes/shaft_torque"]] == M
    w40 = math.sqrt(w1 ** 2 + 2.0 * P * (40.0 - t1) / J)    # 1/2 J w^2 = 1/2 J w1^2 + P (t - t1)
    last = rows[-1]
    assert last[COL["kes/speed"]] == pytest.approx(w40, rel=1e-9)                        # 672.9 rad/s
    assert last[COL["kes/shaft_torque"]] * last[COL["kes/speed"]] == pytest.approx(P, rel=1e-12)
    assert last[COL["drive/power"]] == pytest.approx(P / 0.97, rel=1e-12)                # gear losses on top
    assert last[COL["drive/speed"]] == pytest.approx(0.5 * last[COL["kes/speed"]], rel=1e-15)
    assert last[COL["energy/drive_J"]] == pytest.approx(0.5 * J * w40 ** 2, rel=1e-9)


def test_charge_with_the_torque_lag_follows_the_lagged_ramp():
    M, tau = 200.0, 5e-3
    m = KesStandModel(kes_cfg(**LOSSLESS))
    rows = m.advance(1000, {"drive/enable": 1.0, "drive/torque_setpoint": M})
    assert rows[-1, COL["kes/speed"]] == pytest.approx(M / J * (1.0 - tau * (1.0 - math.exp(-1.0 / tau))),
                                                       rel=1e-10)              # 19.684 rad/s
    assert rows[4, COL["kes/shaft_torque"]] == pytest.approx(M * (1 - math.exp(-5e-3 / tau)), rel=1e-12)
    row = m.step({"drive/enable": 0.0})                     # pulse inhibit: no torque at once
    assert row[COL["kes/shaft_torque"]] == 0.0


# ---- (d) energy balance ---------------------------------------------------------------------------
def test_energy_balance_closes_over_a_mixed_sequence():
    m = KesStandModel(kes_cfg())
    m.warm_up()
    seq = [
        (30_000, {"drive/enable": 1.0, "drive/torque_setpoint": 200.0}),            # charge (power limit)
        (5_000, {"vacuum/pressure_setpoint": 2000.0}),                                # vent: windage grows
        (10_000, {"drive/torque_setpoint": -150.0, "fault/vacuum_loss": 1.0}),        # regenerate, vacuum lost
        (10_000, {"drive/enable": 0.0, "fault/vacuum_loss": 0.0, "brake/torque_setpoint": 25.0}),
        (5_000, {"fault/brake_failure": 0.6, "fault/bearing_heat_de": 300.0}),
        (30_000, {"fault/brake_failure": 0.0, "brake/torque_setpoint": 400.0}),       # stops on the brake
        (2_000, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0}),               # held by the brake
        (3_000, {"brake/torque_setpoint": 0.0}),                                      # breaks away
        (2_000, {"drive/torque_setpoint": -200.0}),                                   # drive brakes to rest
    ]
    rows = np.vstack([m.initial_row()[None, :]] + [m.advance(n, c).copy() for n, c in seq])
    e, err = _balance_error(rows)
    turnover = e["drive_J"].max() + e["brake_J"][-1] + e["bearing_J"][-1] + e["windage_J"][-1]
    assert turnover > 3e6
    assert np.max(np.abs(err)) <= 1e-9 * turnover
    for name in ("brake_J", "bearing_J", "windage_J"):
        assert np.all(np.diff(e[name]) >= 0.0)
    assert rows[:, COL["kes/speed"]].min() == 0.0 and rows[-1, COL["kes/speed"]] == 0.0
    assert rows[-1, COL["model/rotor_stops"]] >= 2


# ---- (e) housing pressure and the bus loss law ------------------------------------------------------
def test_windage_at_100_Pa_is_the_bus_models_law():
    bus = yaml.safe_load(BUS_YAML.read_text())["kes"]
    a, b, c = (float(bus[k]) for k in ("loss_torque_constant_Nm", "loss_torque_viscous_Nms",
                                       "loss_torque_windage_Nms2"))
    m = KesStandModel(load_kes_stand_config(KES_YAML))
    for w in (0.5, 1.0, 100.0, 8000 * RPM):
        m.reset(speed_rad_s=w, pressure_Pa=100.0)
        row = m.initial_row()
        ramp = min(1.0, w / 1.0)
        assert row[COL["kes/windage_torque"]] == pytest.approx(c * w * w * ramp, rel=1e-12)
        assert row[COL["kes/bearing_loss_torque"]] == pytest.approx((a + b * w) * ramp, rel=1e-12)
        total = row[COL["kes/windage_torque"]] + row[COL["kes/bearing_loss_torque"]]
        assert total == pytest.approx(kes_loss_torque(w, a, b, c), rel=1e-12)
    assert total == pytest.approx(1.79, abs=0.005)          # 0.3 + 0.5 + 0.99 N·m at 8000 rpm


def test_higher_housing_pressure_spins_down_faster():
    speeds = []
    for pr in (100.0, 1000.0, 4000.0):
        m = KesStandModel(kes_cfg(vacuum__leak_rate_Pa_s=0.0))
        m.reset(speed_rad_s=800.0, pressure_Pa=pr)
        m.set_input("vacuum/pressure_setpoint", pr)
        rows = m.advance(60_000)
        assert rows[-1, COL["kes/housing_pressure"]] == pr          # held at its setpoint
        speeds.append(rows[-1, COL["kes/speed"]])
    assert speeds[0] > speeds[1] > speeds[2]
    # the extra windage c_gas (p / p_ref) w^2 at 800 rad/s, 1000 vs 100 Pa: 9e-6 * 6.4e5 = 5.76 N·m
    m = KesStandModel(kes_cfg())
    m.reset(speed_rad_s=800.0, pressure_Pa=1000.0)
    hi = m.initial_row()[COL["kes/windage_torque"]]
    m.reset(speed_rad_s=800.0, pressure_Pa=100.0)
    assert hi - m.initial_row()[COL["kes/windage_torque"]] == pytest.approx(5.76, rel=1e-12)
    m.reset(speed_rad_s=800.0, pressure_Pa=6000.0)
    assert m.initial_row()[COL["kes/loss_law_extrapolated"]] == 1.0


def test_housing_pressure_first_order_and_vacuum_loss():
    m = KesStandModel(kes_cfg(vacuum__leak_rate_Pa_s=0.0))
    m.reset(pressure_Pa=1000.0)
    rows = m.advance(30_000, {"vacuum/pressure_setpoint": 100.0})          # pump down, tau 60 s
    assert rows[-1, COL["kes/housing_pressure"]] == pytest.approx(100 + 900 * math.exp(-30 / 60), rel=1e-10)
    rows = m.advance(10_000, {"vacuum/pressure_setpoint": 5000.0})         # vent, tau 10 s
    p0 = 100 + 900 * math.exp(-0.5)
    assert rows[-1, COL["kes/housing_pressure"]] == pytest.approx(5000 + (p0 - 5000) * math.exp(-1), rel=1e-10)
    m.reset(pressure_Pa=100.0)
    rows = m.advance(5_000, {"fault/vacuum_loss": 1.0})
    # pump (tau 60 s) against the vent (tau 5 s): tau' = 1/(1/60 + 1/5), p_inf = (100/60 + 101325/5) tau'
    tau = 1.0 / (1 / 60 + 1 / 5)
    p_inf = (100 / 60 + 101325 / 5) * tau
    assert rows[-1, COL["kes/housing_pressure"]] == pytest.approx(p_inf + (100 - p_inf) * math.exp(-5 / tau),
                                                                  rel=1e-9)


# ---- (f) brake -----------------------------------------------------------------------------------------
def test_brake_stops_the_rotor_exactly_at_zero_and_holds_it():
    Mb, w0 = 400.0, 20.0
    m = KesStandModel(kes_cfg(**LOSSLESS, brake__torque_time_constant_ms=0.0))
    m.reset(speed_rad_s=w0)
    rows = m.advance(1_000, {"brake/torque_setpoint": Mb})
    t_stop = J * w0 / Mb                                   # 0.5055 s
    assert rows[199, COL["kes/speed"]] == pytest.approx(w0 - Mb * 0.2 / J, rel=1e-12)
    i = int(math.ceil(t_stop * 1000))
    assert np.all(rows[i:, COL["kes/speed"]] == 0.0) and np.all(rows[:, COL["kes/speed"]] >= 0.0)
    assert rows[-1, COL["model/rotor_stops"]] == 1.0
    assert rows[-1, COL["energy/brake_J"]] == pytest.approx(0.5 * J * w0 ** 2, rel=1e-12)
    assert rows[-1, COL["brake/power"]] == 0.0 and rows[-1, COL["brake/torque"]] == 0.0   # nothing to hold


def test_brake_with_losses_and_lag_never_reverses_the_rotor():
    w0 = 5.0
    m = KesStandModel(kes_cfg())
    m.reset(speed_rad_s=w0)
    first = m.initial_row()
    rows = m.advance(3_000, {"brake/torque_setpoint": 400.0})
    assert rows[:, COL["kes/speed"]].min() == 0.0 and rows[-1, COL["kes/speed"]] == 0.0
    assert np.all(rows[:, COL["brake/power"]] >= 0.0)
    _e, err = _balance_error(np.vstack([first[None, :], rows]))
    ke0 = 0.5 * J * w0 ** 2
    assert np.max(np.abs(err)) <= 1e-12 * ke0
    assert (rows[-1, COL["energy/brake_J"]] + rows[-1, COL["energy/bearing_J"]]
            + rows[-1, COL["energy/windage_J"]]) == pytest.approx(ke0, rel=1e-12)


def test_rotor_at_rest_stays_at_rest():
    m = KesStandModel(kes_cfg())
    assert np.all(m.advance(1_000)[:, COL["kes/speed"]] == 0.0)                       # nothing applied
    rows = m.advance(1_000, {"drive/enable": 1.0, "drive/torque_setpoint": -100.0})  # no reversal
    assert np.all(rows[:, COL["kes/speed"]] == 0.0) and rows[-1, COL["kes/shaft_torque"]] == 0.0
    m.advance(500, {"drive/enable": 0.0, "brake/torque_setpoint": 400.0})             # brake on (50 ms lag)
    rows = m.advance(1_000, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0})
    assert np.all(rows[:, COL["kes/speed"]] == 0.0)                                   # held by the brake
    assert rows[-1, COL["brake/torque"]] == pytest.approx(100.0, rel=1e-12)           # carries what is there
    rows = m.advance(1_000, {"fault/brake_failure": 1.0})                             # brake gone: turns
    assert rows[-1, COL["kes/speed"]] > 5.0
    assert m.energy()["energy/drive_J"] > 0.0


# ---- (g) bearing temperatures ------------------------------------------------------------------------------
def test_bearing_temperature_settles_at_ambient_plus_loss_times_resistance():
    w0, R, q_fault = 500.0, 0.1, 50.0
    cfg = kes_cfg(vacuum__leak_rate_Pa_s=0.0, drive__torque_time_constant_ms=0.0,
                  bearings__de__heat_capacity_J_K=10.0, bearings__nde__heat_capacity_J_K=10.0)   # tau = 1 s
    m = KesStandModel(cfg)
    m.reset(speed_rad_s=w0, pressure_Pa=100.0)
    a, b, c = 0.3, 5.968e-4, 1.4105e-6
    rows = m.advance(30_000, {"drive/enable": 1.0, "drive/torque_setpoint": a + b * w0 + c * w0 * w0,
                              "vacuum/pressure_setpoint": 100.0, "fault/bearing_heat_de": q_fault})
    assert rows[-1, COL["kes/speed"]] == pytest.approx(w0, rel=1e-9)                  # held by the drive
    q = 0.5 * (a + b * w0) * w0                                                       # 149.6 W each
    assert rows[-1, COL["kes/bearing_temp_nde"]] == pytest.approx(293.15 + q * R, abs=1e-6)            # +14.96 K
    assert rows[-1, COL["kes/bearing_temp_de"]] == pytest.approx(293.15 + (q + q_fault) * R, abs=1e-6)  # +19.96 K


def test_bearing_steady_state_has_zero_derivative_in_the_kernel():
    cfg = load_kes_stand_config(KES_YAML)
    m = KesStandModel(cfg)
    w0 = 8000 * RPM
    q = 0.5 * (0.3 + 5.968e-4 * w0) * w0                                              # 335.1 W
    m.reset(speed_rad_s=w0, temperatures_K=(293.15 + q * 0.1, 293.15 + q * 0.1))     # 326.66 K
    d = kern.rotor_rates(m.y, m.u, m.params)
    assert abs(d[2]) < 1e-12 and abs(d[3]) < 1e-12
    assert m.y[kern.S_TDE] < cfg.bearings.alarm_temperature_K


# ---- vibration -----------------------------------------------------------------------------------------------
def test_vibration_grows_with_speed_squared_plus_fault():
    m = KesStandModel(kes_cfg())
    m.reset(speed_rad_s=4000 * RPM)
    m.set_input("fault/vibration_extra", 3e-3)
    assert m.initial_row()[COL["kes/vibration"]] == pytest.approx(0.5e-3 + 2.0e-3 * 0.25 + 3e-3, rel=1e-12)


# ---- (h) bad config -------------------------------------------------------------------------------------------
def _line_of(text, needle):
    return next(i for i, s in enumerate(text.splitlines(), 1) if needle in s)


@pytest.mark.parametrize("old, new, field", [
    ("  inertia_kgm2: 10.11", "  inertia_kgm2: 10.11\n  inertia_lbft2: 240", "rotor.inertia_lbft2"),
    ("  max_torque_Nm: 200", "  max_torque_Nm: lots", "drive.max_torque_Nm"),
    ("  max_speed_rpm: 8000", "  max_speed_rpm: -5", "rotor.max_speed_rpm"),
    ("  substeps_per_tick: 4", "  substeps_per_tick: 2.5", "numerics.substeps_per_tick"),
    ("    thermal_resistance_K_W: 0.1         # chosen: oil", "    thermal_resistance_K_W: true  # oil",
     "bearings.de.thermal_resistance_K_W"),
    ("  trip_mm_s: 7.1", "  trip_mm_s: 3.0", "vibration.trip_mm_s"),
    ("  overspeed_trip_rpm: 8400", "  overspeed_trip_rpm: 7000", "rotor.overspeed_trip_rpm"),
    ("stand: kes", "stand: a7v_zm44_kes", "stand"),
])
def test_bad_config_names_file_line_and_field(tmp_path, old, new, field):
    text = KES_YAML.read_text()
    assert old in text
    text = text.replace(old, new, 1)
    f = tmp_path / "kes.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as e:
        load_kes_stand_config(f)
    line = _line_of(text, new.splitlines()[-1].strip())
    assert e.value.field == field and e.value.line == line
    assert f"kes.yaml:{line}: {field}" in str(e.value)
    assert e.value.exit_code == 2


# ---- (i) every value carries its source --------------------------------------------------------------------
def test_every_value_in_the_stand_file_has_a_paper_or_chosen_comment():
    lines = KES_YAML.read_text().splitlines()
    value_lines = 0
    for i, s in enumerate(lines):
        m = re.match(r"^\s*([A-Za-z_][\w]*):\s*(.*)$", s)
        if not m or not m.group(2) or m.group(2).startswith("#"):
            continue                                        # a section header
        value_lines += 1
        inline = s.split(" #", 1)[1] if " #" in s else ""
        block = []
        j = i - 1
        while j >= 0 and lines[j].strip().startswith("#"):
            block.append(lines[j])
            j -= 1
        source = inline + " ".join(block)
        assert re.search(r"\b(paper|chosen)\b", source), f"line {i + 1} has no 'paper'/'chosen' comment: {s!r}"

    def leaves(node):
        return sum(leaves(v) for v in node.values()) if isinstance(node, dict) else 1

    data, _ = load_yaml(KES_YAML)
    assert value_lines == leaves(data)                      # no value escaped the line scan
