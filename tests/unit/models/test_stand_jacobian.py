"""The analytic Jacobian of the stand model against central differences of its right-hand side.

States are taken along the Section 5.1 sequence (spin-up vented, regime A's
transient and constant-pressure stage, the coast-down, regime B, an EM speed
command) and perturbed at random.  The reference is a central difference of
``derivs`` in plain numpy, one column at a time; a column whose forward and
backward differences disagree straddles a switch of the model (a stop, a
valve edge, a mode change) and is not compared there.  The control
chamber's row of a cavitating chamber is not a derivative (it holds p_0 on
its floor) and has its own test.  Entries are compared
in the integrator's scaled variables, z = y / scale, where W = I - gamma h J
is formed: rtol 1e-5 of the entry plus 1e-7 of the row's largest entry.
"""
from __future__ import annotations

import numpy as np
import pytest

from models import stand_a7v as m
from models.stand_a7v_jacobian import HOLD_RATE, jacobian
from models.stand_model import COL, StandModel

SCALE = np.array([1e-3, 1e-1, 1e-2, 1e-1, 1e6, 1e6, 1e2, 1e2])


def _f(y, u, p):
    dy, pw = np.zeros(8), np.zeros(7)
    m.derivs(y, u, p, dy, pw)
    return dy


def _central(y, u, p):
    """Central-difference Jacobian; NaN in the columns that straddle a switch."""
    f0 = _f(y, u, p)
    jac = np.full((8, 8), np.nan)
    for j in range(8):
        d = 1e-6 * max(abs(y[j]), SCALE[j])
        yp, ym = y.copy(), y.copy()
        yp[j] += d
        ym[j] -= d
        fp, fm = _f(yp, u, p), _f(ym, u, p)
        fwd, bwd = (fp - f0) / d, (f0 - fm) / d
        tol = 1e-3 * np.abs(fwd) + 1e-4 * np.abs(fp - fm).max() / d + 1e-9
        if np.all(np.abs(fwd - bwd) <= tol):
            jac[:, j] = (fp - fm) / (2 * d)
    return jac


def _cavitates(y, u, p):
    """derivs holds p_0: at the floor with the chamber still emptying (x_net < 0 <=> dp_0/dt < 0 unheld)."""
    if y[4] > p[m.P_P_CAV]:
        return False
    q = p.copy()
    q[m.P_P_CAV] = -1e30                                 # the same state with cavitation switched off
    return _f(y, u, q)[4] < 0.0


def _states(cfg):
    """(y, u) pairs along the experiment's regimes."""
    model = StandModel(cfg)
    out = np.zeros((40000, len(COL)))
    picks = []

    def run(ticks, every):
        nonlocal model
        for _ in range(ticks // every):
            model.advance(every, out)
            picks.append((model.y.copy(), model.u.copy()))

    model.set_command("em/enable", 1.0)
    run(3000, 500)                                        # spin-up, circuit vented
    model.set_command("valve/relief_active", 1.0)
    model.set_command("valve/relief_setpoint", 50e5)
    run(200, 10)                                          # regime A's transient
    run(15000, 1500)                                      # pressure-limited and constant-pressure stages
    model.set_command("em/enable", 0.0)
    model.set_command("valve/relief_active", 0.0)
    run(2000, 500)                                        # coast-down
    model.set_command("valve/px10_reverse", 1.0)
    model.set_command("valve/px06", 1.0)
    model.set_command("valve/relief_active", 1.0)
    run(300, 10)                                          # regime B's transient
    run(6000, 1000)
    model.set_command("em/enable", 1.0)
    model.set_command("em/speed_setpoint", 120.0)         # V/f drive against the circuit
    run(3000, 500)
    model = StandModel(cfg)                               # at rest: the stroke limiter pushes the piston
    model.set_command("a7v/displacement_setpoint", 0.5)  # down, the control chamber cavitates
    run(250, 25)
    return model.params, picks


@pytest.fixture(scope="module")
def states(cfg):
    return _states(cfg)


def test_analytic_jacobian_matches_central_differences(states):
    p, picks = states
    rng = np.random.default_rng(7)
    compared = 0
    for y0, u in picks:
        for trial in range(3):
            y = y0 if trial == 0 else y0 + rng.normal(0.0, 0.02, 8) * np.maximum(np.abs(y0), SCALE) * 0.1
            ref = _central(y, u, p)
            if _cavitates(y, u, p):
                ref[4] = np.nan
            got = np.zeros((8, 8))
            jacobian(y, u, p, got)
            scaled_ref = ref * SCALE[None, :] / SCALE[:, None]
            scaled_got = got * SCALE[None, :] / SCALE[:, None]
            row_max = np.max(np.abs(np.nan_to_num(scaled_ref)), axis=1, keepdims=True)
            ok = np.isnan(scaled_ref) | (np.abs(scaled_got - scaled_ref)
                                         <= 1e-5 * np.abs(scaled_ref) + 1e-7 * row_max)
            assert ok.all(), (f"state {y}, inputs {u}: entries {np.argwhere(~ok).tolist()} "
                              f"analytic {scaled_got[~ok]} vs central {scaled_ref[~ok]}")
            compared += int((~np.isnan(ref)).sum())
    assert compared > 0.9 * 64 * 3 * len(picks)          # nearly every entry away from a switch
    assert any(_cavitates(y, u, p) for y, u in picks)    # the hold row is exercised below as well


def test_a_cavitating_chamber_holds_its_pressure_in_the_linear_stages(states):
    """At the floor with the piston drawing the chamber open: derivs holds p_0; the row is -HOLD_RATE on the diagonal."""
    p, picks = states
    y, u = next((y, u) for y, u in picks if _cavitates(y, u, p))
    assert _f(y, u, p)[4] == 0.0
    got = np.zeros((8, 8))
    jacobian(y, u, p, got)
    expect = np.zeros(8)
    expect[4] = -HOLD_RATE
    assert got[4].tolist() == expect.tolist()
    assert HOLD_RATE > 1e3 * 1e5                          # far above the stiffest mode (~1e5 1/s)


def test_analytic_jacobian_is_zero_where_a_body_rests_on_its_stop(states):
    """Resting contact cancels the push: the spool's and the piston's rows vanish, as derivs holds a = 0.

    The spool sits on its right stop pushed by a p_A 20 % above the one its
    spring balances there; the piston on its
    lower stop (k_min) pushed by a control pressure 10 bar above the one that
    balances it.
    """
    p, _ = states
    u = np.zeros(m.N_INPUTS)
    u[m.U_DISP_SET] = 1.0
    pA = 1.2 * p[m.P_C2] * (p[m.P_X_PL_RIGHT] - p[m.P_X_PL_CONTACT]) / p[m.P_S_I]
    p0 = (p[m.P_F_SP_MAX] - p[m.P_C1] * p[m.P_X_C0] + p[m.P_S_II] * pA) / p[m.P_S2_II] + 10e5
    y = np.array([p[m.P_X_PL_RIGHT], 0.0, 0.0, 0.0, p0, pA, 100.0, 50.0])
    assert m.spool_force(y, p, 0.0) > 0.0 and m.piston_force(y, p, 0.0) < 0.0
    got = np.zeros((8, 8))
    jacobian(y, u, p, got)
    assert got[1].tolist() == [0.0] * 8
    assert got[3].tolist() == [0.0] * 8
    into = {0: 1.0, 1: 1.0, 2: -1.0, 3: -1.0}   # positions and velocities only into the stops
    for j in range(8):                          # small pushes: still resting
        for d in (-1e-7, 1e-7):
            yd = y.copy()
            yd[j] += (abs(d) * into[j] if j in into else d) * SCALE[j]
            f = _f(yd, u, p)
            assert f[1] == 0.0 and f[3] == 0.0


@pytest.mark.parametrize("reverse, side", [(0.0, +1), (1.0, -1)], ids=["filling_vent_side", "emptying_makeup_side"])
def test_on_the_valve_edge_the_slope_is_the_side_p_a_moves_to(states, reverse, side):
    """p_A exactly 0, relief vented, the A7V turning: filling the line, the vented relief's slope (one-sided
    difference upwards); emptying it (PX10 reversed), the makeup valve's (downwards)."""
    p, _ = states
    u = np.zeros(m.N_INPUTS)
    u[m.U_DISP_SET], u[m.U_PX10] = 1.0, reverse
    y = np.array([p[m.P_X_PL_CONTACT], 0.0, p[m.P_H], 0.0, 0.0, 0.0, 50.0, 0.0])
    assert np.sign(_f(y, u, p)[5]) == side
    d = 1e-3                                             # Pa
    yd = y.copy()
    yd[5] = side * d
    one_sided = (_f(yd, u, p)[5] - _f(y, u, p)[5]) / (side * d)
    got = np.zeros((8, 8))
    jacobian(y, u, p, got)
    assert got[5, 5] == pytest.approx(one_sided, rel=1e-4)
    other = y.copy()
    other[5] = -side * d
    assert abs(got[5, 5] - (_f(y, u, p)[5] - _f(other, u, p)[5]) / (side * d)) > 0.1 * abs(got[5, 5])
