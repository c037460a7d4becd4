"""The safety supervisor (rig/supervisor.py): levels, persistence, hysteresis, derating, predictive forms.

Thresholds are derived by hand from the stand file's limits (100 bar, EM and KES1 3000 rpm, J_KES1^Sigma
1.205 kg m^2) and the table's fractions; persistence in ticks of 1 ms.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.signals import A7V_ZM44_KES_SIGNALS, SignalTable
from drivers.stand import Measurements
from rig.simulate import load_stand
from rig.supervisor import LEVELS, Supervisor

STAND = Path(__file__).resolve().parents[3] / "config" / "stands" / "a7v_zm44_kes.yaml"
RPM = math.pi / 30
MEASURED = [s for s in A7V_ZM44_KES_SIGNALS if s.kind == "measured"]
NAMES = tuple(s.name for s in MEASURED)
NOMINAL = {"hst/pressure": 25e5, "em/speed": 160.0, "kes1/speed": 50.0, "a7v/displacement": 0.4,
           "a7v/torque": 5.0, "em/current": 4.0, "io/estop": 0.0, "io/guard_closed": 1.0,
           "stand/fault_heartbeat_lost": 0.0, "stand/state": 2.0}
CMD = {"valve/relief_active": 0.0, "valve/relief_setpoint": 50e5, "valve/px10_reverse": 0.0,
       "a7v/displacement_setpoint": 1.0, "em/speed_setpoint": 0.0}


@pytest.fixture()
def sup():
    return Supervisor(load_stand(STAND), NAMES, ("kes1/speed",))


class Feed:
    """Measurements tick by tick (1 ms) into a supervisor; records transitions."""

    def __init__(self, sup):
        self.sup, self.t, self.events = sup, 1.0, []
        self.table = SignalTable(MEASURED)
        self.ages = np.zeros(len(MEASURED))
        for n, v in NOMINAL.items():
            self.table[n] = v

    def tick(self, n=1, cmd=None, **values):
        for name, v in values.items():
            self.table[name.replace("__", "/")] = v
        for _ in range(n):
            for tr in self.sup.check(Measurements(self.table, self.ages), self.t, dict(CMD, **(cmd or {}))):
                self.events.append((round(self.t * 1000), tr.limit.split(" [")[0], LEVELS[tr.old], LEVELS[tr.new]))
            self.t += 1e-3
        return self

    def level(self, limit):
        return LEVELS[int(self.sup.level[[r.name for r in self.sup.rows].index(limit)])]


def test_nominal_values_change_nothing(sup):
    f = Feed(sup).tick(200)
    assert f.events == [] and sup.trip() is None and sup.caps() == {}


def test_pressure_levels(sup):
    # warn 85 bar (persist 20 ticks), derate 92 bar (20 ticks), stop 100 bar (10 ticks); hysteresis 5 %
    f = Feed(sup).tick(50)                                   # settle the rate filter
    f.tick(20, hst__pressure=86e5)
    assert f.level("circuit pressure p_A") == "ok"           # 20 ticks at the threshold: not yet more than 20
    f.tick(1)
    assert f.level("circuit pressure p_A") == "warn"
    f.tick(21, hst__pressure=93e5)
    assert f.level("circuit pressure p_A") == "derate"
    assert sup.caps()["valve/relief_setpoint"] == pytest.approx(85e5)       # 0.85 x 100 bar
    assert sup.apply_caps(dict(CMD, **{"valve/relief_setpoint": 95e5}))["valve/relief_setpoint"] == pytest.approx(85e5)
    assert sup.apply_caps(dict(CMD))["valve/relief_setpoint"] == pytest.approx(50e5)      # a cap, not a set
    f.tick(50, hst__pressure=88e5)                           # below 92 bar but above 92 x 0.95 = 87.4 bar
    assert f.level("circuit pressure p_A") == "derate"
    f.tick(1, hst__pressure=87e5)                            # below 87.4 bar: one level down
    assert f.level("circuit pressure p_A") == "warn"
    f.tick(11, hst__pressure=101e5)
    assert f.level("circuit pressure p_A") == "safe stop"
    trip = sup.trip()
    assert trip is not None and "hst/pressure" in trip.cause and trip.values["limit"] == pytest.approx(100e5)
    f.tick(100, hst__pressure=25e5)                          # the violation clears: the safe stop latches
    assert f.level("circuit pressure p_A") == "safe stop"
    sup.reset()
    f.tick(5)
    assert sup.trip() is None


def test_predictive_pressure_derates_before_the_limit(sup):
    # rising at 1000 bar/s (the filter, tau 20 ms, has settled), 10 ms ahead is 10 bar above: the predicted
    # form counts from 85 bar and derates 10 ticks later at ~95 bar; the plain form would count from
    # 92 bar and derate 20 ticks later at ~112 bar, past the 100 bar limit
    f = Feed(sup).tick(50)
    p = 25e5
    while f.level("p_A predicted (h_p ahead)") == "ok" and p < 150e5:
        p += 1e5                                             # 1 bar per 1 ms tick
        f.tick(1, hst__pressure=p)
    assert 93e5 <= p <= 97e5
    assert f.level("circuit pressure p_A") in ("ok", "warn")   # the plain form has not derated yet
    assert sup.caps()["a7v/displacement_setpoint"] == pytest.approx(0.2)


def test_pressure_rate(sup):
    # 5000 bar/s limit: warn at 2500 bar/s (20 ticks), stop at 5000 bar/s (20 ticks)
    f = Feed(sup).tick(50)
    p = 1e5
    for _ in range(80):
        p += 3e5                                             # 3000 bar/s: the filter reaches 2500 at ~36 ticks
        f.tick(1, hst__pressure=p)
    assert ("p_A rate of rise", "ok", "warn") in [e[1:] for e in f.events]
    assert f.level("p_A rate of rise") == "warn"             # below 5000 bar/s: no more


def test_kes1_energy_levels(sup):
    # E_max = 1/2 1.205 (3000 rpm)^2 = 59.46 kJ; 0.8 E_max at w = sqrt(0.8) x 314.16 = 281.0 rad/s
    w_warn = math.sqrt(0.8) * 3000 * RPM
    f = Feed(sup).tick(50)
    f.tick(200, kes1__speed=w_warn * 0.99)
    assert f.level("KES1 kinetic energy") == "ok"
    f.tick(60, kes1__speed=w_warn * 1.001)
    assert f.level("KES1 kinetic energy") == "warn"


def test_predictive_energy_derates_while_charging(sup):
    # charging at 30 rad/s^2 from 250 rad/s: 1 s ahead E rises by J w dw/dt = 1.205 x 250 x 30 = 9 kJ,
    # so the predicted energy crosses 0.95 E_max = 56.5 kJ when E itself is ~47 kJ (w ~ 280 rad/s)
    f = Feed(sup).tick(50, kes1__speed=250.0)
    w = 250.0
    while f.level("KES1 energy predicted (h_E ahead)") == "ok" and w < 314:
        w += 0.03
        f.tick(1, kes1__speed=w)
    assert 0.5 * 1.205 * w * w < 0.9 * 59464.4
    assert sup.caps()["a7v/displacement_setpoint"] == pytest.approx(0.2)


@pytest.mark.parametrize("values, limit", [
    (dict(em__speed=3001 * RPM), "EM shaft speed"),
    (dict(kes1__speed=3001 * RPM), "KES1 speed"),
    (dict(a7v__torque=40.0, em__speed=160.0), "EM power"),          # 6.4 kW > 2 x 3 kW
    (dict(em__current=14.0), "EM current"),                          # > 2 x 6.5 A
    (dict(io__estop=1.0), "e-stop"),
    (dict(io__guard_closed=0.0), "guard open"),
    (dict(stand__fault_heartbeat_lost=1.0), "heartbeat lost (the stand's report)"),
    (dict(stand__state=3.0), "stand in its safe stop (its report)"),
])
def test_each_limit_reaches_its_levels(sup, values, limit):
    f = Feed(sup).tick(50).tick(600, **values)
    assert f.level(limit) == "safe stop", f.events
    assert sup.trip() is not None


def test_a_displacement_oscillation_stops(sup):
    f = Feed(sup).tick(50)
    for i in range(300):                        # k_hat 0.2 <-> 1.0 every 20 ms: mean |dk/dt| 40/s > 20/s
        f.tick(1, a7v__displacement=0.2 if (i // 20) % 2 else 1.0)
    assert f.level("A7V displacement rate") == "safe stop"


def test_a_stale_signal_stops_and_names_itself(sup):
    f = Feed(sup).tick(50)
    f.ages[NAMES.index("kes1/speed")] = 0.2                  # 2 x the 0.1 s limit
    f.tick(1)
    trip = sup.trip()
    assert trip is not None and "kes1/speed" in trip.cause and trip.values["age_s"] == pytest.approx(0.2)


def test_status_flags_wait_for_the_first_status_frames_of_the_run():
    sup = Supervisor(load_stand(STAND), NAMES, ())
    f = Feed(sup)
    f.t = 0.0
    f.tick(100, stand__fault_heartbeat_lost=1.0)            # t < 0.3 s: not judged
    assert sup.trip() is None
    f.tick(250)
    assert sup.trip() is not None


def _flow_consistent_kes1(cfg, k, w_em, p_dot=0.0):
    """KES1 speed of the lossy steady flow balance, regime A, by hand (i_em = i_gm = 1)."""
    D_P, D_M = 29e-6 / (2 * math.pi), 20e-6 / (2 * math.pi)
    return (D_P * k * w_em * 0.96 - 2.136e-3 / 1.4e9 * p_dot) * 0.93 / D_M


def test_plausibility_accepts_the_flow_balance_and_stops_a_biased_sensor(sup):
    cfg = load_stand(STAND)
    assert cfg.fluid.bulk_modulus_Pa == pytest.approx(1.4e9) and cfg.a7v.volumetric_efficiency == 0.96
    w = _flow_consistent_kes1(cfg, 0.4, 160.0)
    closed = {"valve/relief_active": 1.0}
    f = Feed(sup).tick(400, cmd=closed, kes1__speed=w)
    assert sup.q[15] == pytest.approx(0.0, abs=1e-6) and f.events == []
    # +60 rad/s on the sensor: 60 / w_ref (221.7 rad/s) = 0.27 > 0.25 -> safe stop after 0.3 s
    f.tick(290, cmd=closed, kes1__speed=w + 60.0)
    assert f.level("KES1 speed vs the flow p_A and k_hat imply") == "warn"
    f.tick(20, cmd=closed)
    assert f.level("KES1 speed vs the flow p_A and k_hat imply") == "safe stop"
    # with the relief valve vented the balance does not hold, and is not judged
    sup2 = Supervisor(cfg, NAMES, ())
    Feed(sup2).tick(400, kes1__speed=w + 60.0)
    assert sup2.trip() is None


def test_the_readme_table_is_the_limit_table():
    from rig.supervisor import limit_table

    readme = (STAND.parents[2] / "docs" / "safety.md").read_text()
    rows = limit_table(load_stand(STAND))
    for r in rows:
        line = "| " + " | ".join(v.replace("|", "/") for v in r.values()) + " |"
        assert line in readme, f"docs/safety.md's limit table is out of date: {line}"
