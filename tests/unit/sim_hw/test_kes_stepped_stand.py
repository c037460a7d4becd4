"""The KES stand on the stepped clock (stands/kes/stepped_stand.py): noise, faults, own supervision.

Expected numbers come from config/stands/kes.yaml by hand: J = 10.11 kg·m²,
sensor noise 0.5 rpm / 1 Pa / 0.05 K, bearing C = 6000 J/K, vacuum-loss vent
time constant 5 s against the pump's 60 s, loss torque a + b w + c w² =
0.95 N·m at 500 rad/s and 100 Pa.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from stands.kes.params import load_kes_stand_config
from foundation.errors import DriverError
from stands.kes.stepped_stand import KesSteppedStand

ROOT = Path(__file__).resolve().parents[3]
RPM = math.pi / 30.0
DT = 1e-3


@pytest.fixture(scope="module")
def cfg():
    return load_kes_stand_config(ROOT / "config" / "stands" / "kes.yaml")


def _stand(cfg, seed=1, speed=0.0):
    s = KesSteppedStand(cfg, DT, seed=seed)
    s.configure()
    if speed:
        s.model.reset(speed_rad_s=speed)
    s.activate()
    return s


def _run(s, t0, seconds, commands=None, period=DT, names=("kes/speed",)):
    """Read/write for ``seconds``; return (t_end, {name: array of readings})."""
    n = int(round(seconds / period))
    out = {k: np.empty(n) for k in names}
    t = t0
    for i in range(n):
        t += period
        m = s.read(t, period)
        for k in names:
            out[k][i] = m[k]
        if s.state.value == "active":
            s.write(t, period, commands or {})
    return t, out


def test_same_seed_same_readings_other_seed_other_noise(cfg):
    runs = []
    for seed in (7, 7, 8):
        s = _stand(cfg, seed)
        _t, r = _run(s, 0.0, 0.3, {"drive/enable": 1.0, "drive/torque_setpoint": 50.0},
                     names=("kes/speed", "kes/housing_pressure", "kes/bearing_temp_de"))
        runs.append(r)
        s.shutdown()
    for k in runs[0]:
        assert np.array_equal(runs[0][k], runs[1][k]), k
    assert not np.array_equal(runs[0]["kes/speed"], runs[2]["kes/speed"])


def test_noise_has_the_configured_standard_deviation(cfg):
    s = _stand(cfg, seed=3)
    _t, r = _run(s, 0.0, 4.0, names=("kes/speed", "kes/housing_pressure"))
    n = len(r["kes/speed"])
    # rotor at rest: readings are pure noise (0.5 rpm std); the std estimate's own spread is 1/sqrt(2n) = 1.1 %
    assert np.std(r["kes/speed"]) == pytest.approx(0.5 * RPM, rel=0.05)
    assert abs(np.mean(r["kes/speed"])) < 4 * 0.5 * RPM / math.sqrt(n)
    # 0.1 rpm steps on the wire
    steps = r["kes/speed"] / (0.1 * RPM)
    assert np.allclose(steps, np.round(steps), atol=1e-6)
    p = r["kes/housing_pressure"]
    assert np.std(p) == pytest.approx(1.0, rel=0.05)
    assert np.mean(p) == pytest.approx(100.0, abs=0.2)


def test_drive_torque_accelerates_the_rotor_at_m_over_j(cfg):
    s = _stand(cfg)
    m_set = 100.0
    _t, r = _run(s, 0.0, 2.0, {"drive/enable": 1.0, "drive/torque_setpoint": m_set})
    # the 5 ms torque lag costs 5 ms of acceleration; the losses (~0.3 N·m + b w) 0.3 %
    expected = m_set / cfg.rotor.inertia_kgm2 * (2.0 - 0.005)
    assert r["kes/speed"][-1] == pytest.approx(expected, rel=0.01)


def test_vacuum_loss_vents_the_housing_against_the_pump(cfg):
    s = _stand(cfg)
    s.inject(0.0, "vacuum_loss")
    _t, r = _run(s, 0.0, 1.0, period=0.01, names=("kes/housing_pressure",))
    v = cfg.vacuum
    # dp/dt = (p_atm - p)/tau_fault - (p - p_set)/tau_pump  (leak negligible)
    k = 1 / v.fault_vent_time_constant_s + 1 / v.pump_down_time_constant_s
    p_inf = (v.atmospheric_pressure_Pa / v.fault_vent_time_constant_s + 100.0 / v.pump_down_time_constant_s) / k
    expected = p_inf + (100.0 - p_inf) * math.exp(-k * 1.0)
    assert r["kes/housing_pressure"][-1] == pytest.approx(expected, rel=0.01)


def test_bearing_overheat_heats_the_drive_end_bearing_only(cfg):
    s = _stand(cfg)
    s.inject(0.0, "bearing_overheat", value=600.0)
    _t, r = _run(s, 0.0, 20.0, period=0.01, names=("kes/bearing_temp_de", "kes/bearing_temp_nde"))
    c, rth = cfg.bearings.de.heat_capacity_J_K, cfg.bearings.de.thermal_resistance_K_W
    rise = 600.0 * rth * (1 - math.exp(-20.0 / (rth * c)))          # 1.97 K
    t_amb = cfg.bearings.ambient_temperature_K
    assert np.mean(r["kes/bearing_temp_de"][-20:]) - t_amb == pytest.approx(rise, abs=0.1)
    assert np.mean(r["kes/bearing_temp_nde"][-20:]) == pytest.approx(t_amb, abs=0.1)


def test_vibration_rise_adds_to_the_rms_velocity(cfg):
    s = _stand(cfg)
    s.inject(0.0, "vibration_rise", value=5e-3)                     # m/s
    _t, r = _run(s, 0.0, 0.5, names=("kes/vibration",))
    assert np.mean(r["kes/vibration"][-100:]) == pytest.approx((0.5 + 5.0) * 1e-3, abs=0.02e-3)


def test_brake_failure_halves_the_brake_torque_and_the_deceleration(cfg):
    w0 = 400.0
    s = _stand(cfg, speed=w0)
    s.inject(0.0, "brake_failure", value=0.5)
    _t, r = _run(s, 0.0, 1.0, {"brake/torque_setpoint": 100.0}, names=("kes/speed", "brake/torque"))
    assert np.mean(r["brake/torque"][-100:]) == pytest.approx(50.0, abs=0.2)
    # 50 N·m (after the 50 ms lag) + ~0.9 N·m of losses on 10.11 kg·m²
    decel = (w0 - r["kes/speed"][-1]) / (1.0 - 0.05)
    assert decel == pytest.approx(50.9 / cfg.rotor.inertia_kgm2, rel=0.03)


def test_estop_safe_state_lets_the_rotor_coast_and_refuses_drive_torque(cfg):
    w0 = 500.0
    s = _stand(cfg, speed=w0)
    t, _ = _run(s, 0.0, 0.1, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0})
    w1 = s.model.state()["kes/speed"]
    s.inject(t, "estop")
    t, r = _run(s, t, 2.0, {"drive/enable": 1.0, "drive/torque_setpoint": 100.0},
                names=("kes/speed", "stand/state", "stand/fault_estop", "io/estop", "kes/shaft_torque"))
    assert r["stand/state"][-1] == 3 and r["stand/fault_estop"][-1] == 1 and r["io/estop"][-1] == 1
    assert s.model.input("drive/enable") == 0.0 and s.model.input("brake/torque_setpoint") == 0.0
    # coasting: only the losses, ~0.95 N·m at 500 rad/s -> 0.19 rad/s in 2 s; no drive torque
    drop = w1 - s.model.state()["kes/speed"]
    assert 0.1 < drop < 0.3
    assert abs(np.mean(r["kes/shaft_torque"][-100:])) < 0.1
    with pytest.raises(DriverError):                                # latched
        s.deactivate(), s.activate()


def test_hold_safe_brakes_during_a_safe_stop(cfg):
    s = _stand(cfg, speed=300.0)
    t, _ = _run(s, 0.0, 0.05)
    s.deactivate()                                                  # the controller's safe state
    w = s.model.state()["kes/speed"]
    for _ in range(1000):
        t += DT
        s.read(t, DT)
        s.hold_safe({"brake/torque_setpoint": 60.0})
    m = s.read(t + DT, DT)
    assert m["stand/fault_heartbeat_lost"] == 1 and m["stand/state"] == 3   # the heartbeat stopped
    assert w - s.model.state()["kes/speed"] == pytest.approx(60.9 / 10.11 * (1.0 - 0.05), rel=0.05)


def test_heartbeat_loss_trips_after_the_dbc_timeout(cfg):
    s = _stand(cfg)
    s.inject(0.2, "heartbeat_loss")
    _t, r = _run(s, 0.0, 0.4, names=("stand/fault_heartbeat_lost",))
    first = int(np.argmax(r["stand/fault_heartbeat_lost"] > 0))
    assert (first + 1) * DT == pytest.approx(0.2 + 0.05, abs=0.003)


def test_containment_open_and_forced_overspeed_trip(cfg):
    s = _stand(cfg)
    s.inject(0.01, "containment_open")
    _t, r = _run(s, 0.0, 0.05, names=("stand/fault_containment", "kes/containment_closed"))
    assert r["stand/fault_containment"][-1] == 1 and r["kes/containment_closed"][-1] == 0
    s = _stand(cfg)
    s.inject(0.01, "overspeed")
    _t, r = _run(s, 0.0, 0.05, names=("stand/fault_overspeed", "kes/speed"))
    assert r["stand/fault_overspeed"][-1] == 1
    assert r["kes/speed"][-1] == pytest.approx(1.2 * cfg.rotor.overspeed_trip_rpm * RPM, abs=0.01)


def test_wire_faults_make_signals_stale(cfg):
    s = _stand(cfg)
    s.inject(0.01, "can_drop", value=1.0)
    s.inject(0.01, "modbus_silence")
    t, _ = _run(s, 0.0, 0.1)
    m = s.read(t + DT, DT)
    assert m.age("kes/speed") == pytest.approx(0.091, abs=0.002)
    assert m.age("drive/current") == pytest.approx(0.091, abs=0.002)
    s2 = _stand(cfg)
    t, _ = _run(s2, 0.0, 0.1)
    m2 = s2.read(t + DT, DT)
    assert m2.age("kes/speed") == 0.0 and m2.age("drive/current") == 0.0
    with pytest.raises(ValueError):
        s2.inject(1.0, "freeze", target="em/speed")                # not a KES sensor
