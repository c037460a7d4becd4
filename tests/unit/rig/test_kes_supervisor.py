"""The KES stand's supervisor (stands/kes/supervisor.py) and safe stop (stands/kes/safe_stop.py).

Thresholds by hand from config/stands/kes.yaml: J = 10.11 kg m^2, trip 8400 rpm (879.65 rad/s),
E_trip = 1/2 J w_trip^2 = 3.911 MJ, loss law valid to 5 kPa, bearings alarm 80 degC / trip 100 degC,
vibration 4.5 / 7.1 mm/s, brake 20 kW, 400 N·m, 4 MJ per stop, caliper 50 ms.  Persistence in ticks of
1 ms: a level is entered on the tick its threshold has been met for more than its persistence.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.signals import SignalSpec, SignalTable
from drivers.stand import Measurements
from stands.kes.model import COL, KesStandModel
from stands.kes.params import load_kes_stand_config
from rig import supervisor as a7v_supervisor
from stands.kes.safe_stop import (BRAKE_FAIL_MIN_NM, BRAKE_FAIL_PERSIST_S, KesSafeStopPolicy, KesSafeStopState,
                               kes_safe_speed_rad_s, kes_safe_stop_commands)
from stands.kes.supervisor import LEVELS, KesSupervisor, limit_table
from rig.safe_stop import Trip

STAND = Path(__file__).resolve().parents[3] / "config" / "stands" / "kes.yaml"
RPM = math.pi / 30
J = 10.11
W_TRIP = 8400 * RPM
E_TRIP = 0.5 * J * W_TRIP ** 2
MEASURED = [SignalSpec(n, u, "measured") for n, u in (
    ("kes/speed", "rad/s"), ("kes/shaft_torque", "N·m"), ("kes/housing_pressure", "Pa"),
    ("kes/bearing_temp_de", "K"), ("kes/bearing_temp_nde", "K"), ("kes/vibration", "m/s"),
    ("drive/speed", "rad/s"), ("drive/power", "W"), ("brake/torque", "N·m"), ("brake/power", "W"),
    ("kes/containment_closed", "-"), ("io/estop", "-"), ("drive/current", "A"), ("stand/state", "-"),
    ("stand/fault_heartbeat_lost", "-"))]
NAMES = tuple(s.name for s in MEASURED)
NOMINAL = {"kes/speed": 600.0, "kes/shaft_torque": 0.0, "kes/housing_pressure": 100.0,
           "kes/bearing_temp_de": 300.0, "kes/bearing_temp_nde": 300.0, "kes/vibration": 1.5e-3,
           "drive/speed": 300.0, "drive/power": 0.0, "brake/torque": 0.0, "brake/power": 0.0,
           "kes/containment_closed": 1.0, "io/estop": 0.0, "drive/current": 10.0, "stand/state": 2.0,
           "stand/fault_heartbeat_lost": 0.0}
CMD = {"drive/enable": 1.0, "drive/torque_setpoint": 100.0, "brake/torque_setpoint": 0.0,
       "vacuum/pressure_setpoint": 100.0, "rig/heartbeat": 1.0}


@pytest.fixture(scope="module")
def cfg():
    return load_kes_stand_config(STAND)


@pytest.fixture()
def sup(cfg):
    return KesSupervisor(cfg, NAMES, ("kes/speed",))


class Feed:
    """Measurements tick by tick (1 ms) into a supervisor; records transitions."""

    def __init__(self, sup, t0=1.0):
        self.sup, self.t, self.events = sup, t0, []
        self.table = SignalTable(MEASURED)
        self.ages = np.zeros(len(MEASURED))
        for n, v in NOMINAL.items():
            self.table[n] = v

    def tick(self, n=1, **values):
        for name, v in values.items():
            self.table[name.replace("__", "/")] = v
        for _ in range(n):
            for tr in self.sup.check(Measurements(self.table, self.ages), self.t, dict(CMD)):
                self.events.append((round(self.t * 1000), tr.limit.split(" [")[0], LEVELS[tr.old], LEVELS[tr.new]))
            self.t += 1e-3
        return self

    def level(self, limit):
        return LEVELS[int(self.sup.level[[r.name for r in self.sup.rows].index(limit)])]


def test_the_interface_is_the_a7v_supervisors(sup):
    for name in ("check", "apply_caps", "caps", "trip", "reset"):
        assert callable(getattr(sup, name))
    assert {"top", "level", "rows", "q"} <= set(vars(sup))
    f = Feed(sup).tick(5)
    f.table["io/estop"] = 1.0
    out = sup.check(Measurements(f.table, f.ages), f.t, CMD)
    assert len(out) == 1 and type(out[0]) is a7v_supervisor.Transition
    assert (out[0].limit, out[0].old, out[0].new) == ("e-stop [io/estop]", 0, 3) and "threshold" in out[0].values
    assert isinstance(sup.trip(), Trip) and sup.top == 3
    assert sup.check(Measurements(f.table, f.ages), f.t, CMD) == []      # latched: no new transition


def test_nominal_values_change_nothing(sup):
    f = Feed(sup).tick(2000)
    assert f.events == [] and sup.trip() is None and sup.caps() == {} and sup.top == 0
    assert sup.apply_caps(CMD) is CMD


def test_overspeed_levels_persistence_and_hysteresis(sup):
    # warn 0.96 x 8400 = 8064 rpm (persist 20 ticks), derate 8232 rpm (20 ticks), stop 8400 rpm (10 ticks);
    # hysteresis 1 %
    row = "rotor overspeed"
    f = Feed(sup).tick(10, kes__speed=8000 * RPM)
    assert f.level(row) == "ok"
    f.tick(20, kes__speed=8064 * RPM + 1e-9)
    assert f.level(row) == "ok"                              # 20 ticks at the threshold: not yet more than 20
    f.tick(1)
    assert f.level(row) == "warn"
    f.tick(20, kes__speed=8240 * RPM)
    assert f.level(row) == "warn"
    f.tick(1)
    assert f.level(row) == "derate"
    assert sup.caps()["drive/torque_setpoint"] == 0.0        # no more charging torque
    assert sup.apply_caps(dict(CMD, **{"drive/torque_setpoint": 200.0}))["drive/torque_setpoint"] == 0.0
    assert sup.apply_caps(dict(CMD, **{"drive/torque_setpoint": -50.0}))["drive/torque_setpoint"] == -50.0  # a cap
    f.tick(100, kes__speed=8160 * RPM)                       # below 8232 but above 8232 x 0.99 = 8149.7 rpm
    assert f.level(row) == "derate"
    f.tick(1, kes__speed=8140 * RPM)                         # through the hysteresis: one level down
    assert f.level(row) == "warn"
    f.tick(10, kes__speed=8401 * RPM)
    assert f.level(row) == "warn"                            # derate and stop persistences are counting
    f.tick(1)
    assert f.level(row) == "safe stop"                       # 11 ticks > 10 (the stop outranks the derate)
    trip = sup.trip()
    assert "rotor overspeed [kes/speed]" in trip.cause and trip.values["limit"] == pytest.approx(W_TRIP)
    f.tick(100, kes__speed=600.0)                            # the violation clears: the safe stop latches
    assert f.level(row) == "safe stop"
    sup.reset()
    f.tick(5)
    assert sup.trip() is None and f.level(row) == "ok"


def test_predictive_energy_derates_while_charging(sup):
    # charging at a constant 10 rad/s^2: dE/dt = J w alpha, seen through the rate filter (tau 0.5 s, settled),
    # which lags the ramp by tau: J alpha (w - alpha tau).  So E + 2 s x filtered dE/dt reaches 0.95 E_trip at
    #   1/2 J w^2 + h J alpha (w - alpha tau) = 0.95 E_trip
    #   ->  w = -h alpha + sqrt(h^2 alpha^2 + 2 h alpha^2 tau + 0.95 w_trip^2) = 837.7 rad/s (8000 rpm),
    # derating 51 ticks (0.51 rad/s) later: far below the trip speed (879.6 rad/s) and below the plain
    # overspeed derate (8232 rpm = 862.1 rad/s).
    alpha, h, tau = 10.0, 2.0, 0.5
    w_pred = -h * alpha + math.sqrt((h * alpha) ** 2 + 2 * h * alpha ** 2 * tau + 0.95 * W_TRIP ** 2)
    w_stop = -h * alpha + math.sqrt((h * alpha) ** 2 + 2 * h * alpha ** 2 * tau + W_TRIP ** 2)  # ... = E_trip
    row = "kinetic energy predicted (h_E ahead)"
    f = Feed(sup).tick(100, kes__speed=700.0)
    w = 700.0
    while f.level(row) == "ok" and w < W_TRIP:
        w += alpha * 1e-3
        f.tick(1, kes__speed=w)
    assert w == pytest.approx(w_pred + 51 * alpha * 1e-3, abs=0.02)
    assert f.level("rotor overspeed") == "ok"
    assert sup.caps() == {"drive/torque_setpoint": 0.0}
    assert 0.5 * J * w * w < 0.95 * E_TRIP - 2 * J * alpha * w + 1e4       # E itself is well below
    # a drive that ignores its cap: the energy keeps rising and the predictive row stops the run at
    # E + 2 s dE/dt = E_trip (w = 859.9 rad/s, 8211 rpm), before even the overspeed derate
    while f.level(row) != "safe stop" and w < W_TRIP:
        w += alpha * 1e-3
        f.tick(1, kes__speed=w)
    assert w == pytest.approx(w_stop + 51 * alpha * 1e-3, abs=0.02)
    assert w < 8232 * RPM
    trip = sup.trip()
    assert "kes/energy_predicted" in trip.cause and trip.values["limit"] == pytest.approx(E_TRIP)
    assert trip.values["kes/energy_rate"] == pytest.approx(J * w * alpha, rel=0.01)


def test_the_prediction_holds_still_at_n_max(sup):
    # at rest at 8000 rpm (E = 3.548 MJ) the prediction is E: 0.907 E_trip, below the 0.95 derate
    f = Feed(sup).tick(3000, kes__speed=8000 * RPM)
    assert f.events == []


def test_housing_pressure_levels(sup):
    # 0.2 / 0.5 / 1.0 x 5 kPa = 1 / 2.5 / 5 kPa, persistence 500 / 200 / 100 ticks, hysteresis 10 %
    row = "housing pressure (vacuum loss)"
    f = Feed(sup).tick(500, kes__housing_pressure=1000.0)
    assert f.level(row) == "ok"
    f.tick(1)
    assert f.level(row) == "warn"
    f.tick(200, kes__housing_pressure=2500.0)
    assert f.level(row) == "warn"
    f.tick(1)
    assert f.level(row) == "derate" and sup.caps() == {"drive/torque_setpoint": 0.0}
    f.tick(50, kes__housing_pressure=2260.0)                 # above 2500 x 0.9 = 2250 Pa: holds
    assert f.level(row) == "derate"
    f.tick(1, kes__housing_pressure=2240.0)
    assert f.level(row) == "warn" and sup.caps() == {}
    f.tick(1, kes__housing_pressure=500.0)                   # below 1000 x 0.9: ok
    assert f.level(row) == "ok"
    f.tick(100, kes__housing_pressure=5000.0)
    assert f.level(row) == "ok"
    f.tick(1)
    assert f.level(row) == "safe stop" and "kes/housing_pressure" in sup.trip().cause


@pytest.mark.parametrize("signal", ["kes/bearing_temp_de", "kes/bearing_temp_nde"])
def test_bearing_temperature_levels(sup, signal):
    # warn at the alarm (353.15 K) after 1000 ticks, derate when it has held for 5000 ticks, stop at the
    # trip (373.15 K) after 1000 ticks; hysteresis 1 % (353.15 x 0.99 = 349.62 K)
    row = "bearing temperature " + signal.rsplit("_", 1)[1].upper()
    f = Feed(sup).tick(1000, **{signal.replace("/", "__"): 353.15})
    assert f.level(row) == "ok"
    f.tick(1)
    assert f.level(row) == "warn"
    f.tick(3999)
    assert f.level(row) == "warn"
    f.tick(1)
    assert f.level(row) == "derate" and sup.caps() == {"drive/torque_setpoint": 0.0}
    f.tick(10, **{signal.replace("/", "__"): 350.0})          # above 349.62 K: holds
    assert f.level(row) == "derate"
    f.tick(1, **{signal.replace("/", "__"): 349.0})
    assert f.level(row) == "warn"
    f.tick(1)
    assert f.level(row) == "ok"                              # the warn threshold is the same alarm
    f.tick(1001, **{signal.replace("/", "__"): 373.2})
    assert f.level(row) == "safe stop" and signal in sup.trip().cause
    assert [e[3] for e in f.events if e[1] == row][-1] == "safe stop"


def test_vibration_levels(sup):
    # warn at 4.5 mm/s after 1000 ticks, no derate, stop at 7.1 mm/s after 100 ticks; hysteresis 5 %
    f = Feed(sup).tick(1000, kes__vibration=4.5 * 1e-3)          # the limit exactly as the config gives it
    assert f.level("vibration") == "ok"
    f.tick(1)
    assert f.level("vibration") == "warn"
    f.tick(10000)
    assert f.level("vibration") == "warn" and sup.caps() == {}
    f.tick(1, kes__vibration=4.3e-3)                         # above 4.5 x 0.95 = 4.275 mm/s
    assert f.level("vibration") == "warn"
    f.tick(1, kes__vibration=4.2e-3)
    assert f.level("vibration") == "ok"
    f.tick(100, kes__vibration=7.2e-3)
    assert f.level("vibration") == "ok"
    f.tick(1)
    assert f.level("vibration") == "safe stop"


def test_brake_power_derates_the_brake_torque(sup, cfg):
    # warn at 18 kW after 100 ticks, derate at 20 kW after 100 ticks: brake/torque_setpoint <= 20 kW / w
    f = Feed(sup).tick(100, kes__speed=8000 * RPM, brake__power=19e3)
    assert f.level("brake power") == "ok"
    f.tick(1)
    assert f.level("brake power") == "warn"
    f.tick(101, brake__power=20.5e3)
    assert f.level("brake power") == "derate"
    assert sup.caps() == {"brake/torque_setpoint": pytest.approx(20e3 / (8000 * RPM))}      # 23.87 N·m
    out = sup.apply_caps(dict(CMD, **{"brake/torque_setpoint": 100.0}))
    assert out["brake/torque_setpoint"] == pytest.approx(23.873, abs=1e-3) and out["drive/torque_setpoint"] == 100.0
    f.tick(1, kes__speed=20.0)                               # slow: 20 kW / 20 rad/s = 1000 N·m > M_max
    assert sup.caps()["brake/torque_setpoint"] == cfg.brake.max_torque_Nm
    f.tick(1, brake__power=19.1e3)                           # above 20 x 0.95 = 19 kW: holds
    assert f.level("brake power") == "derate"
    f.tick(1, brake__power=18.9e3)
    assert f.level("brake power") == "warn"
    f.tick(10000, brake__power=25e3)
    assert sup.trip() is None                                # no stop level


def test_a_stale_signal_stops_and_names_itself(sup):
    f = Feed(sup).tick(50)
    f.ages[NAMES.index("kes/speed")] = 0.2                   # 2 x the 0.1 s limit
    f.tick(1)
    trip = sup.trip()
    assert trip is not None and "kes/speed" in trip.cause and trip.values["age_s"] == pytest.approx(0.2)
    assert trip.values["limit_s"] == pytest.approx(0.1)


@pytest.mark.parametrize("signal, ok_age, stop_age", [
    ("kes/bearing_temp_de", 0.9, 1.1),          # Modbus: 1 s
    ("kes/housing_pressure", 0.9, 1.1),
    ("io/estop", 0.9, 1.1),
    ("stand/state", 0.45, 0.55),                # status: 0.5 s
    ("brake/power", 0.09, 0.11),                # fast: 0.1 s
])
def test_each_watched_signal_has_its_age_limit(sup, signal, ok_age, stop_age):
    f = Feed(sup).tick(5)
    f.ages[NAMES.index(signal)] = ok_age
    f.tick(1)
    assert f.level(sup.rows[7].name) == "warn" and sup.trip() is None
    f.ages[NAMES.index(signal)] = stop_age
    f.tick(1)
    trip = sup.trip()
    assert trip is not None and trip.cause.startswith("signal age") and signal in trip.cause


def test_a_never_received_speed_stops_and_leaves_the_filter_alone(sup):
    f = Feed(sup).tick(5)
    f.table["kes/speed"] = float("nan")
    f.ages[NAMES.index("kes/speed")] = math.inf
    f.tick(1)
    assert "kes/speed" in sup.trip().cause
    assert sup.state[0] == pytest.approx(0.5 * J * 600.0 ** 2)


@pytest.mark.parametrize("values, limit", [
    (dict(io__estop=1.0), "e-stop"),
    (dict(kes__containment_closed=0.0), "containment open"),
    (dict(stand__fault_heartbeat_lost=1.0), "heartbeat lost (the stand's report)"),
    (dict(stand__state=3.0), "stand in its safe stop (its report)"),
])
def test_binary_inputs_stop_on_the_first_tick(sup, values, limit):
    f = Feed(sup).tick(50).tick(1, **values)
    assert f.level(limit) == "safe stop", f.events
    assert limit in sup.trip().cause


def test_status_flags_wait_for_the_first_status_frames_of_the_run(cfg):
    sup = KesSupervisor(cfg, NAMES, ())
    f = Feed(sup, t0=0.0)
    f.tick(300, stand__fault_heartbeat_lost=1.0)             # t < 0.3 s: not judged
    assert sup.trip() is None
    f.tick(1)
    assert sup.trip() is not None


def test_limit_table(cfg):
    rows = {r["limit"]: r for r in limit_table(cfg)}
    assert rows["rotor overspeed"]["safe stop"] == "8400 rpm" and rows["rotor overspeed"]["warn"] == "8064 rpm"
    assert rows["kinetic energy predicted (h_E ahead)"]["safe stop"] == "3.911 MJ"
    assert rows["bearing temperature DE"]["safe stop"] == "100 °C"
    assert rows["brake power"]["derate caps"] == "brake/torque_setpoint <= min(400 N·m, 20 kW / w)"
    assert rows["housing pressure (vacuum loss)"]["persistence"] == "500 ms / 200 ms / 100 ms"
    assert all(r["test"].startswith("test_kes_supervisor.py::") for r in rows.values())
    import tests.unit.rig.test_kes_supervisor as me
    for r in rows.values():
        assert hasattr(me, r["test"].split("::")[1]), r["test"]


# ---------------------------------------------------------------------------------------------- safe stop
def _m(**values):
    table = SignalTable(MEASURED)
    for n, v in dict(NOMINAL, **{k.replace("__", "/"): v for k, v in values.items()}).items():
        table[n] = v
    return Measurements(table, np.zeros(len(MEASURED)))


def test_safe_speed(cfg):
    assert kes_safe_speed_rad_s(cfg) == pytest.approx(100 * RPM)


def test_braking_within_the_rated_power_and_at_max_torque_when_slow(cfg):
    st = KesSafeStopState()
    out = kes_safe_stop_commands(_m(kes__speed=8000 * RPM), cfg, st)
    assert out == {"brake/torque_setpoint": pytest.approx(20e3 / 837.758, rel=1e-6)}
    assert out["brake/torque_setpoint"] == pytest.approx(23.87, abs=0.01)
    assert st.reason == "braking within 20 kW" and st.changed
    kes_safe_stop_commands(_m(kes__speed=8000 * RPM), cfg, st)
    assert not st.changed
    assert kes_safe_stop_commands(_m(kes__speed=300 * RPM), cfg, KesSafeStopState()) == {
        "brake/torque_setpoint": 400.0}                     # 20 kW / 31.4 rad/s = 637 N·m > M_max
    assert kes_safe_stop_commands(_m(kes__speed=0.0), cfg, KesSafeStopState())["brake/torque_setpoint"] == 400.0


def test_coasting_when_the_brake_energy_would_exceed_its_rating(cfg):
    # 1/2 J w^2 > 4 MJ above 889.5 rad/s (8494 rpm)
    st = KesSafeStopState()
    assert kes_safe_stop_commands(_m(kes__speed=8600 * RPM), cfg, st) == {"brake/torque_setpoint": 0.0}
    assert st.reason == "coasting: brake energy rating"
    assert kes_safe_stop_commands(_m(kes__speed=8450 * RPM), cfg, KesSafeStopState())["brake/torque_setpoint"] > 0
    # 3.6 MJ absorbed already + 0.499 MJ left at 3000 rpm > 4 MJ
    st = KesSafeStopState(absorbed_J=3.6e6)
    assert kes_safe_stop_commands(_m(kes__speed=3000 * RPM), cfg, st)["brake/torque_setpoint"] == 0.0
    # braking resumes only 2 % below the rating (3.92 MJ), once the losses have taken the difference
    w = lambda e_left: math.sqrt(2 * e_left / J)
    kes_safe_stop_commands(_m(kes__speed=w(0.39e6)), cfg, st)                # 3.99 MJ: coasting
    assert st.reason == "coasting: brake energy rating"
    kes_safe_stop_commands(_m(kes__speed=w(0.31e6)), cfg, st)                # 3.91 MJ
    assert st.reason == "braking within 20 kW" and st.changed
    # the absorbed energy is the measured brake power, integrated
    st = KesSafeStopState(dt=1e-3)
    for _ in range(1000):
        kes_safe_stop_commands(_m(kes__speed=500.0, brake__power=15e3, brake__torque=30.0), cfg, st)
    assert st.absorbed_J == pytest.approx(15e3)


def test_coasting_when_the_brake_fails(cfg):
    # the expected torque (command through the 50 ms lag) passes 2 N·m on call n0; the failure is declared
    # when the measured torque (0) has stayed below half of it for more than 200 ticks: on call n0 + 200
    st = KesSafeStopState(dt=1e-3)
    w = 8000 * RPM
    m_cmd = 20e3 / w
    a = 1 - math.exp(-1e-3 / 0.05)
    n0 = next(n for n in range(1, 1000) if m_cmd * (1 - (1 - a) ** (n - 1)) > BRAKE_FAIL_MIN_NM)
    n_fail = n0 + round(BRAKE_FAIL_PERSIST_S / 1e-3)
    for n in range(1, n_fail):
        out = kes_safe_stop_commands(_m(kes__speed=w, brake__torque=0.0), cfg, st)
        assert out["brake/torque_setpoint"] == pytest.approx(m_cmd), n
    out = kes_safe_stop_commands(_m(kes__speed=w, brake__torque=0.0), cfg, st)
    assert out == {"brake/torque_setpoint": 0.0} and st.reason == "coasting: brake failure" and st.changed
    out = kes_safe_stop_commands(_m(kes__speed=w, brake__torque=30.0), cfg, st)       # latched for the stop
    assert out == {"brake/torque_setpoint": 0.0}


def test_a_brake_that_follows_its_lag_or_loses_a_third_is_not_failing(cfg):
    for share in (1.0, 0.7):
        st = KesSafeStopState(dt=1e-3)
        for _ in range(2000):
            out = kes_safe_stop_commands(_m(kes__speed=800.0, brake__torque=share * st.expected_Nm), cfg, st)
        assert out["brake/torque_setpoint"] == pytest.approx(25.0) and not st.brake_failed


def test_the_policy_object_for_the_run_loop(cfg):
    pol = KesSafeStopPolicy(cfg)
    assert pol.commands(_m(kes__speed=8000 * RPM), 1e-3)["brake/torque_setpoint"] == pytest.approx(23.873, abs=1e-3)
    assert pol.reason == "braking within 20 kW" and pol.state.dt == 1e-3


# ------------------------------------------------------------------------------------------- end to end
class ModelStand:
    """KesStandModel rows as the supervisor's measurements (the stand's own flags constant and healthy)."""

    def __init__(self, cfg, speed_rad_s):
        self.model = KesStandModel(cfg, dt=1e-3)
        self.model.reset(speed_rad_s=speed_rad_s)
        self.table = SignalTable(MEASURED)
        for n, v in NOMINAL.items():
            self.table[n] = v
        self.from_row = [n for n in NAMES if n in COL]
        self.idx = np.array([self.table.index[n] for n in self.from_row])
        self.cols = np.array([COL[n] for n in self.from_row])
        self.m = Measurements(self.table, np.zeros(len(MEASURED)))
        self.row = self.model.initial_row()
        self.table.values[self.idx] = self.row[self.cols]

    def step(self, commands):
        self.row = self.model.step(commands)
        self.table.values[self.idx] = self.row[self.cols]
        return self.m


def test_end_to_end_overspeed_trip_then_braking_within_the_rating(cfg):
    # a drive that ignores its derate cap charges at 200 N·m (power-limited to 75 kW) from 8300 rpm; the
    # horizon of the predictive row is 0 here, so the plain overspeed row (10 ticks) trips first at 8400 rpm
    sup = KesSupervisor(cfg, NAMES, ("kes/speed",), horizon_energy_s=0.0)
    st = ModelStand(cfg, 8300 * RPM)
    charge = {"drive/enable": 1.0, "drive/torque_setpoint": 200.0, "brake/torque_setpoint": 0.0}
    t = 1.0
    while sup.trip() is None and t < 10.0:
        m = st.step(charge)
        sup.check(m, t, charge)
        t += 1e-3
    trip = sup.trip()
    assert trip is not None and trip.cause.startswith("rotor overspeed"), trip
    w0 = st.m["kes/speed"]
    assert W_TRIP < w0 < W_TRIP + 0.2
    # the safe stop: drive off, the brake by the policy, until below the safe speed
    w_safe = kes_safe_speed_rad_s(cfg)
    ss = KesSafeStopState(dt=1e-3)
    m = st.step({"drive/enable": 0.0, "drive/torque_setpoint": 0.0})
    reasons, p_max, n = [], 0.0, 0
    while m["kes/speed"] >= w_safe and n < 400_000:
        cmd = kes_safe_stop_commands(m, cfg, ss)
        if ss.changed:
            reasons.append(ss.reason)
        m = st.step(cmd)
        p_max = max(p_max, st.row[COL["brake/power"]])
        n += 1
    t_stop = (n + 1) * 1e-3
    assert m["kes/speed"] < w_safe
    assert reasons == ["braking within 20 kW"]
    assert p_max <= 20e3                                     # the model's brake/power column, every tick
    assert p_max > 0.999 * 20e3
    assert ss.absorbed_J <= 4e6 and st.row[COL["energy/brake_J"]] <= 4e6
    # by hand: constant power 20 kW from w0 to w1 = P / M_max = 50 rad/s, then 400 N·m to the safe speed
    p, m_max = 20e3, 400.0
    w1 = p / m_max
    t_hand = 0.5 * J * (w0 ** 2 - w1 ** 2) / p + J * (w1 - w_safe) / m_max        # 194.9 s + 1.0 s
    assert t_hand == pytest.approx(195.9, abs=0.1)
    assert t_stop == pytest.approx(t_hand, rel=0.05)
    assert t_stop < t_hand                                   # the losses help


def test_end_to_end_brake_failure_coasts(cfg):
    st = ModelStand(cfg, 8000 * RPM)
    st.model.set_input("fault/brake_failure", 1.0)
    ss = KesSafeStopState(dt=1e-3)
    m = st.step({"drive/enable": 0.0})
    for _ in range(1000):
        m = st.step(kes_safe_stop_commands(m, cfg, ss))
    assert ss.brake_failed and ss.reason == "coasting: brake failure"
    assert st.model.input("brake/torque_setpoint") == 0.0 and st.row[COL["brake/torque"]] == 0.0


def test_the_readme_table_is_the_kes_limit_table(cfg):
    readme = (Path(__file__).resolve().parents[3] / "docs" / "safety.md").read_text()
    for r in limit_table(cfg):
        line = "| " + " | ".join(v.replace("|", "/") for v in r.values()) + " |"
        assert line in readme, f"docs/safety.md's KES limit table is out of date: {line}"
