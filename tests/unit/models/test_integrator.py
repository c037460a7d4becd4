"""The ROS2 integrator of the stand model: order, L-stability, robustness to stiff parameters."""
from __future__ import annotations

import math

import numpy as np
import pytest

from models import stand_a7v as m
from models import stand_a7v_ros2 as ros2
from models.linalg import solve
from models.stand_model import COL, StandModel
from models.stand_params import to_vector


def _energy_residual(rows):
    names = [n for n in COL if n.startswith("energy/")]
    first, last = rows[0], rows[-1]
    d = {n: last[COL[n]] - first[COL[n]] for n in names}
    inp = d["energy/input/em"]
    stored = sum(v for n, v in d.items() if "/stored/" in n)
    diss = sum(v for n, v in d.items() if "/dissipated/" in n)
    return abs(inp - stored - diss) / abs(inp)


def test_ros2_stability_function_is_l_stable():
    """R(z) of ROS2 on y' = lambda y, derived by hand: R(-inf) = 1 - 2/g + 1/(2 g^2) = 0 for g = 1 + 1/sqrt2."""
    g = ros2.GAMMA
    assert g == pytest.approx(1 + 1 / math.sqrt(2))
    assert 1 - 2 / g + 0.5 / g ** 2 == pytest.approx(0.0, abs=1e-15)


def test_lu_solve_matches_a_known_solution():
    """8x8 systems (the size the kernels are compiled for) with a known solution."""
    x = np.arange(1.0, 9.0) * np.array([1, -1] * 4)
    a = np.diag(np.full(8, 4.0)) + np.diag(np.full(7, -2.0), 1) + np.diag(np.full(7, -2.0), -1)
    np.testing.assert_allclose(solve(a, a @ x), x, rtol=1e-13)
    perm = np.eye(8)[[7, 0, 1, 2, 3, 4, 5, 6]]        # zero diagonal: needs row swaps
    np.testing.assert_allclose(solve(perm, perm @ x), x, rtol=1e-15)
    with pytest.raises(np.linalg.LinAlgError):
        solve(np.zeros((8, 8)), x)
    with pytest.raises(ValueError, match="8x8"):
        solve(np.eye(3), x[:3])


def _transient_start(cfg):
    """The EM at speed with the circuit vented: the moment regime A's relief valve is set."""
    model = StandModel(cfg)
    out = np.zeros((3000, len(COL)))
    model.set_command("em/enable", 1.0)
    model.advance(3000, out)
    model.set_command("valve/relief_active", 1.0)
    model.set_command("valve/relief_setpoint", 50e5)
    return model


def test_ros2_converges_with_second_order_through_a_transient(cfg):
    """50 ms after the relief valve is set: p_A climbs from 0.5 to 50 bar, the spool and piston move."""
    base = _transient_start(cfg)
    y0, u, p = base.y.copy(), base.u.copy(), base.params
    ref = None
    errors = {}
    for sub in (512, 8, 16, 32):
        y = y0.copy()
        acc, work = m.make_acc(p), ros2.make_work()
        for _ in range(50):
            ros2.step(y, u, p, 1e-3, sub, acc, work, 1)
        if ref is None:
            ref = y
        else:
            errors[sub] = abs(y[m.S_PA] - ref[m.S_PA]) / 1e5 + abs(y[m.S_WE] - ref[m.S_WE])
    assert errors[8] > 1e-9                                  # a real transient, not round-off
    assert errors[8] / errors[16] > 3.0 and errors[16] / errors[32] > 3.0   # 4 for order 2


@pytest.mark.parametrize("overrides", [
    {"control_valve__linear_damping_kg_s": 2.0},          # b_pl from A4: spool almost undamped
    {"control_valve__max_flow_area_m2": 2.0e-4},          # a valve 10x larger: p_0 stiffer
    {"relief_valve__vented_flow_gain_m3_s_Pa": 1.5e-7},   # vented relief 10x stiffer
    {"control_piston__damping_kg_s": 10.0},               # b_c from A9
], ids=["b_pl_2", "f_10x", "vent_10x", "b_c_10"])
def test_stiff_parameter_variants_stay_stable_and_conserve_energy(make_stand_cfg, overrides):
    cfg = make_stand_cfg(**overrides)
    model = StandModel(cfg)
    out = np.zeros((40000, len(COL)))
    rows = [model.initial_row()]
    model.set_command("em/enable", 1.0)
    k, _ = model.advance(3000, out)
    rows.append(out[k - 1].copy())
    model.set_command("valve/relief_active", 1.0)
    k, _ = model.advance(20000, out)
    assert np.isfinite(out[:k]).all()
    pA = out[:k, COL["hst/pressure"]]
    assert pA.max() < 60e5 and pA.min() > -1e5
    rows.append(out[k - 1].copy())
    assert _energy_residual(np.array(rows)) < 1e-3


def test_parameter_vector_is_si(cfg):
    p = to_vector(cfg)
    assert p[m.P_D_P] == pytest.approx(29e-6 / (2 * math.pi))     # m^3/rad
    assert p[m.P_P_TR] == pytest.approx(0.1e5)                    # Pa
    assert p[m.P_X_PL_NULL] == pytest.approx(1.4676e-3)           # m


def test_shipped_numerics_agree_with_a_fine_reference_through_regime_a(cfg):
    """The shipped substeps (and Jacobian refresh) against 32 substeps with a fresh Jacobian each.

    From the moment the relief valve is set, 12 s of regime A: the pressure
    rise, the pressure-limited start and the constant-pressure stage with k_hat
    rising.  The tolerances are the config's stated accuracy (0.05 bar, 0.006
    rad/s, 0.003 of k_hat), checked every 0.5 s.
    """
    base = _transient_start(cfg)
    y0, u, p = base.y.copy(), base.u.copy(), base.params
    acc0 = base.acc.copy()
    runs = {}
    for sub, je in ((cfg.numerics.substeps_per_tick, cfg.numerics.jacobian_every_substeps), (32, 1)):
        y, acc, work = y0.copy(), acc0.copy(), ros2.make_work()
        samples = []
        for k in range(12000):
            ros2.step(y, u, p, 1e-3, sub, acc, work, je)
            if (k + 1) % 500 == 0:
                samples.append((y[m.S_PA], y[m.S_WE], y[m.S_WK], m.k_hat(y[m.S_XC], p)))
        runs[sub] = np.array(samples)
    got, ref = runs[cfg.numerics.substeps_per_tick], runs[32]
    assert ref[:, 0].max() > 20e5 and ref[:, 3].max() - ref[:, 3].min() > 0.05   # a real regime A
    np.testing.assert_allclose(got[:, 0], ref[:, 0], atol=0.05e5)
    np.testing.assert_allclose(got[:, 1], ref[:, 1], atol=0.006)
    np.testing.assert_allclose(got[:, 2], ref[:, 2], atol=0.006)
    np.testing.assert_allclose(got[:, 3], ref[:, 3], atol=0.003)
