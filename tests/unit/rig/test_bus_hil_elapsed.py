"""The bus in the loop advances by the stand time that really passed between ticks (rig/bus_hil.py).

On the wall clock a tick's time is its deadline, so after skipped deadlines ``t - t_prev`` is the gap.
The check uses what is exact by hand: the bus time ``t_bus = t_stand / lambda_A`` and, in bus mode I, the
model's ICE, which the governor ramps from its 600 rpm idle towards its 1400 rpm best point at
``speed_rate_rpm_s`` = 2000 rpm/s (config/vehicles/city_bus.yaml) -- linear in time, whatever the step.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from drivers.signals import A7V_ZM44_KES_SIGNALS
from models import bus_driveline as kern
from rig.bus_hil import BusCoupling, load_bus_hil
from rig.cyclogram import load_cyclogram
from rig.simulate import load_stand, resolve_stand_config

ROOT = Path(__file__).resolve().parents[3]
CYC = ROOT / "config" / "cyclograms" / "bus_hil_charge_and_brake.yaml"
RPM = math.pi / 30.0
# a stand state of regime A, held constant (only the coupling's own ICE state evolves)
MEAS = {"kes1/speed": 100.0, "em/speed": 150.0, "hst/pressure": 50e5, "a7v/displacement": 0.8}


def _coupling_in_regime_a():
    cyc = load_cyclogram(CYC, A7V_ZM44_KES_SIGNALS)
    spec = load_bus_hil(cyc, load_stand(resolve_stand_config(cyc, None)))
    c = BusCoupling(spec, 1e-3)
    c.step_start(next(s for s in cyc.steps if s.name == "regime_a"), 0.0, {})
    return c, np.zeros(sum(len(s) for _, s in c.channels))


@pytest.mark.parametrize("gap_s", [0.25, 2.0])          # beyond the old 100-tick bound; 2 s: 145 substeps
def test_a_gap_between_ticks_is_integrated_not_dropped(gap_s):
    c, out = _coupling_in_regime_a()
    lam = c.s.lambda_A
    for t in (0.0, 1e-3, 1e-3 + gap_s):                  # the first tick counts one dt
        c.tick(t, MEAS, {}, out)
    t_stand = 2e-3 + gap_s
    assert c.t_bus == pytest.approx(t_stand / lam, rel=1e-12)
    # the ICE ramp is exact for any step: 600 rpm + 2000 rpm/s x t_bus, capped at 1400 rpm
    w_ice = min(600.0 + 2000.0 * t_stand / lam, 1400.0) * RPM       # 2 s: capped (the best point at 0.4 s)
    assert c.coup[kern.S_W_ICE] == pytest.approx(w_ice, rel=1e-9)


def test_one_gap_and_the_same_time_in_1_ms_ticks_agree_on_the_ice():
    a, out_a = _coupling_in_regime_a()
    b, out_b = _coupling_in_regime_a()
    for t in (0.0, 1e-3, 0.251):
        a.tick(t, MEAS, {}, out_a)
    for k in range(252):
        b.tick(k * 1e-3, MEAS, {}, out_b)
    assert a.t_bus == pytest.approx(b.t_bus, rel=1e-9)
    assert a.coup[kern.S_W_ICE] == pytest.approx(b.coup[kern.S_W_ICE], rel=1e-9)
