"""The energy-recovery map (rig.recovery_sweep, seed 000 Fig. 5b): its shape on coarse grids.

What is asserted is what the model does and physically should do (see the
module docstring for where it differs from the paper and why): no net
recovery at low deceleration (D at k_min = 0.2 brakes harder than asked, so
the friction brake takes it all), recovery rising with v_max and with |a|
inside the feasible region, a limit at high |a| (D at full stroke), a
feasible maximum at the corner of the |a| limit and the PF flow limit,
20-25 % there.  Also: local processes and a Dask LocalCluster give the same
numbers, the ``--json`` command prints one object, bad arguments exit 2.
"""
import argparse
import json
import math
import sys
from pathlib import Path

import pytest

from foundation.errors import ConfigError
from rig.recovery_sweep import (
    N_KES_START_RPM, add_sweep_parser, parse_grid, recovery_cell, recovery_plot, recovery_table,
    run_sweep_command, sweep_recovery,
)

# spawned workers import rig.* from the checkout (see test_sweep_runner.py)
_ROOT = str(Path(__file__).resolve().parents[3])
if _ROOT not in sys.path:
    sys.path.insert(0, _ROOT)

A5 = [0.4, 0.9, 1.1, 1.37, 1.8]
V5 = [20.0, 25.0, 30.0, 32.5, 45.0]


@pytest.fixture(scope="module")
def grid5():
    return sweep_recovery(A5, V5, workers=1, progress=False)


def _parser():
    p = argparse.ArgumentParser(prog="rig")
    add_sweep_parser(p.add_subparsers(dest="command", required=True))
    return p


def test_result_keys_and_shape(grid5):
    r = grid5
    assert r["a_mps2"] == A5 and r["vmax_kmh"] == V5
    for key in ("recovery", "brake_share", "feasible"):
        assert len(r[key]) == len(A5) and all(len(row) == len(V5) for row in r[key])
    json.dumps(r, allow_nan=False)


def test_recovery_and_brake_share_are_fractions(grid5):
    for row_r, row_b in zip(grid5["recovery"], grid5["brake_share"]):
        for rec, share in zip(row_r, row_b):
            assert 0.0 <= rec <= 1.0
            assert 0.0 <= share <= 1.0


def test_low_deceleration_goes_to_the_friction_brake(grid5):
    """|a| = 0.4: the braking force demand is below D's at k_min = 0.2 -> no recuperation."""
    assert all(s == 1.0 for s in grid5["brake_share"][0])
    assert all(r == 0.0 for r in grid5["recovery"][0])
    c = recovery_cell(0.4, 30.0)
    assert c["no_recuperation_flag"] and not c["recuperation"] and c["e_brake_wheel_recup_J"] == 0.0
    # and it recuperates once the demand is well above that (0.9 m/s^2, 30 km/h)
    c = recovery_cell(0.9, 30.0)
    assert c["brake_share"] < 0.05 and c["recovery"] > 0.0


def test_recovery_rises_with_vmax_in_the_feasible_region(grid5):
    for i, a in enumerate(A5[1:4], start=1):
        row = [(v, r) for v, r, f in zip(V5, grid5["recovery"][i], grid5["feasible"][i]) if f and r > 0]
        assert len(row) >= 2, a
        recs = [r for _v, r in row]
        assert recs == sorted(recs), (a, row)


def test_recovery_rises_with_the_deceleration_up_to_the_limit(grid5):
    for j, v in enumerate(V5[:4]):
        col = [grid5["recovery"][i][j] for i in range(4)]      # |a| 0.4 .. 1.37, all feasible
        assert all(grid5["feasible"][i][j] for i in range(4)), v
        assert col == sorted(col) and col[-1] > col[0], (v, col)


def test_the_deceleration_limit_is_the_d_unit_at_full_stroke(grid5):
    """|a| = 1.8 is beyond what D at 350 bar and k = 1 gives (1.40 m/s^2): not on the profile."""
    assert not any(grid5["feasible"][-1])
    c = recovery_cell(1.8, 30.0)
    assert c["traction_clamped"] and c["launch_accel_mps2"] < 1.45
    assert recovery_cell(1.37, 30.0)["feasible"]


def test_the_pf_flow_limits_the_launch_at_high_vmax():
    c = recovery_cell(1.1, 45.0)
    assert c["launch_from_kes"] and not c["feasible"] and c["traction_clamped"]


def test_feasible_maximum_near_the_papers_level():
    """Max at the corner of the two limits: 20-25 % (paper: 20-25 % at 1.0-1.2 m/s^2, 35-45 km/h)."""
    r = sweep_recovery([1.0, 1.2, 1.37], [25.0, 32.5, 40.0], workers=1, progress=False)
    best = r["max"]
    assert 0.20 <= best["recovery"] <= 0.25
    assert best["a_mps2"] == 1.37 and best["vmax_kmh"] == 32.5


def test_start_state_changes_the_ratio_by_a_few_points():
    """Not start-independent: a slower KES (PF slower, less friction loss) recovers a bit more."""
    for a, v in ((1.1, 25.0), (1.37, 25.0), (0.9, 30.0)):
        full = recovery_cell(a, v)
        lower = recovery_cell(a, v, n_kes_start_rpm=7000.0)
        assert full["n_kes_start_rpm"] == N_KES_START_RPM
        assert full["feasible"] and lower["feasible"]
        assert 0.0 < lower["recovery"] - full["recovery"] < 0.03


def test_a_short_trapezoid_is_triangular():
    c = recovery_cell(0.4, 60.0)
    assert c["triangular"] and c["profile_peak_kmh"] < 60.0


def test_table_and_plot(grid5, tmp_path):
    text = recovery_table(grid5)
    assert "max" in text and "1.37" in text
    assert len(text.splitlines()) == 4 + len(A5) + 1
    path = recovery_plot(grid5, tmp_path / "map.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def dask_address():
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1,
                                       host="127.0.0.1", dashboard_address="127.0.0.1:0")
    try:
        yield cluster.scheduler_address
    finally:
        cluster.close()


def test_local_processes_and_dask_agree(dask_address):
    a, v = [0.8, 1.1, 1.37], [20.0, 30.0, 40.0]
    inline = sweep_recovery(a, v, workers=1, progress=False)
    procs = sweep_recovery(a, v, workers=2, progress=False)
    dask = sweep_recovery(a, v, scheduler=dask_address, progress=False)
    for key in ("recovery", "brake_share", "feasible"):
        assert procs[key] == inline[key] == dask[key], key
    assert dask["scheduler"] == dask_address


def test_json_command_prints_one_object(capsys, tmp_path):
    args = _parser().parse_args(["sweep", "recovery", "--grid", "0.8:1.2:2,20:30:2", "--json",
                                 "--workers", "1", "--plot", str(tmp_path / "m.png")])
    assert run_sweep_command(args) == 0
    out = capsys.readouterr().out
    obj = json.loads(out)                 # exactly one JSON document on stdout
    assert out.count("\n") == 1
    assert obj["a_mps2"] == [0.8, 1.2] and obj["vmax_kmh"] == [20.0, 30.0]
    assert len(obj["recovery"]) == 2 and len(obj["brake_share"][0]) == 2
    assert (tmp_path / "m.png").is_file()


def test_table_command_writes_the_png(capsys, tmp_path):
    args = _parser().parse_args(["sweep", "recovery", "--grid", "1.0:1.0:1,30:30:1", "--workers", "1",
                                 "--plot", str(tmp_path / "t.png")])
    assert run_sweep_command(args) == 0
    out = capsys.readouterr().out
    assert "v_max" in out and str(tmp_path / "t.png") in out


@pytest.mark.parametrize("grid", ["0.2:2:21", "0.2:2.0:x,10:60:21", "0:2:5,10:60:5", "2:1:5,10:60:5",
                                  "0.2:2:0,10:60:5", "0.2:20:5,10:60:5", "0.2:2:5,10:600:5",
                                  "0.5:0.5:3,10:60:5"])
def test_bad_grid_is_a_config_error(grid):
    with pytest.raises(ConfigError) as err:
        parse_grid(grid)
    assert err.value.exit_code == 2 and "--grid" in str(err.value)


def test_bad_arguments_exit_2(tmp_path):
    p = _parser()
    for argv in (["sweep", "recovery", "--workers", "0"],
                 ["sweep", "recovery", "--dt", "2"],
                 ["sweep", "recovery", "--vehicle-config", str(tmp_path / "missing.yaml")],
                 ["sweep", "recovery", "--scheduler", "nonsense"]):
        with pytest.raises(ConfigError) as err:
            run_sweep_command(p.parse_args(argv + ["--grid", "1:1:1,20:20:1"]))
        assert err.value.exit_code == 2
    with pytest.raises(SystemExit) as ex:            # argparse's own: not an integer
        p.parse_args(["sweep", "recovery", "--workers", "two"])
    assert ex.value.code == 2


def test_default_grid_is_21_by_21():
    args = _parser().parse_args(["sweep", "recovery"])
    a, v = parse_grid(args.grid)
    assert len(a) == len(v) == 21
    assert math.isclose(a[0], 0.2) and math.isclose(a[-1], 2.0)
    assert v[0] == 10.0 and v[-1] == 60.0
