"""Drive cycles (rig.drive_cycles): the UDDS file, trapezoids, the loaders' errors.

Expected values come from outside the code under test: EPA's published UDDS
figures (7.45 mi, 56.7 mph, 1369 s), closed-form kinematics of a trapezoid
(d = v^2/(2a) + v t_cruise + v^2/(2a)), and hand-written bad files whose
offending line we know.
"""
import math
from pathlib import Path

import numpy as np
import pytest

from rig.drive_cycles import (
    MPH_TO_KMH, DriveCycle, load_csv_cycle, load_drive_cycle, resample, trapezoid_cycle,
)
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
CYCLES = ROOT / "config" / "drive_cycles"


# --------------------------------------------------------------------------- UDDS

@pytest.fixture(scope="module")
def udds() -> DriveCycle:
    return load_drive_cycle(CYCLES / "udds.csv")


def test_udds_has_1370_samples_at_1_hz(udds):
    assert udds.time_s.size == 1370
    assert udds.time_s[0] == 0.0 and udds.time_s[-1] == 1369.0
    assert udds.dt_s == pytest.approx(1.0)


def test_udds_distance_matches_epa_7_45_mi(udds):
    epa_km = 7.45 * 1.609344  # 11.99 km
    assert udds.total_distance_m / 1000 == pytest.approx(epa_km, rel=0.005)
    assert udds.total_distance_m / 1000 == pytest.approx(11.99, rel=0.005)


def test_udds_max_speed_is_56_7_mph(udds):
    assert udds.max_speed_kmh == pytest.approx(56.7 * MPH_TO_KMH, abs=1e-4)
    assert udds.max_speed_kmh == pytest.approx(91.25, abs=0.1)


def test_udds_average_speed_31_5_kmh(udds):
    assert udds.mean_speed_kmh == pytest.approx(31.5, abs=0.1)


def test_udds_speeds_are_the_official_tenths_of_a_mph(udds):
    mph = udds.speed_mps * 3.6 / MPH_TO_KMH
    assert np.allclose(mph, np.round(mph, 1), atol=1e-5)


def test_udds_acceleration_is_central_difference(udds):
    v = udds.speed_mps
    central = (v[2:] - v[:-2]) / 2.0  # dt = 1 s
    assert np.allclose(udds.accel_mps2[1:-1], central, atol=1e-12)
    assert udds.accel_mps2[0] == pytest.approx(v[1] - v[0])


def test_resampling_udds_keeps_its_distance(udds):
    fine = resample(udds, 0.1)
    assert fine.time_s.size == 13691
    assert fine.time_s[-1] == pytest.approx(1369.0)
    # Linear interpolation of a piecewise-linear trace: the integral is unchanged.
    assert fine.total_distance_m == pytest.approx(udds.total_distance_m, rel=1e-9)
    assert np.interp(240.5, fine.time_s, fine.speed_mps) == pytest.approx(56.7 * 0.44704)


def test_load_with_dt_resamples(udds):
    c = load_drive_cycle(CYCLES / "udds.csv", dt_s=0.5)
    assert c.dt_s == pytest.approx(0.5)
    assert c.name == "udds" and "EPA" in c.source


# --------------------------------------------------------------------------- trapezoids

@pytest.mark.parametrize("a, vmax_kmh, dist, dt", [
    (1.0, 40, 500, 0.1), (1.2, 35, 500, 0.01), (0.5, 60, 1000, 0.05), (1.1, 45, 500, 0.3)])
def test_trapezoid_covers_the_distance_exactly(a, vmax_kmh, dist, dt):
    c = trapezoid_cycle(a, vmax_kmh, dist, dt, 20.0)
    assert not c.triangular
    assert c.total_distance_m == pytest.approx(dist, rel=1e-6)
    v = vmax_kmh / 3.6
    # closed form, independent of the sampling: two ramps plus the cruise
    assert v * v / a + v * c.cruise_time_s == pytest.approx(dist, rel=1e-12)
    assert c.accel_time_s == pytest.approx(v / a) and c.decel_time_s == pytest.approx(v / a)
    assert c.max_speed_kmh == pytest.approx(vmax_kmh, rel=1e-9)
    assert c.speed_mps[-1] == 0.0 and c.speed_mps[0] == 0.0
    assert c.duration_s >= 2 * v / a + c.cruise_time_s + 20.0 - 1e-9
    assert c.dt_s == pytest.approx(dt)


def test_trapezoid_sampled_speed_integrates_to_the_distance_on_a_fine_grid():
    c = trapezoid_cycle(1.0, 40, 500, 0.001, 0.0)
    v = c.speed_mps
    assert np.sum(0.5 * (v[1:] + v[:-1])) * 0.001 == pytest.approx(500.0, rel=1e-6)


def test_trapezoid_acceleration_phases_have_plus_minus_a():
    c = trapezoid_cycle(1.2, 40, 500, 0.1, 10.0)
    t, acc = c.time_s, c.accel_mps2
    ramp_up = (t > 0.2) & (t < c.accel_time_s - 0.2)
    cruise = (t > c.accel_time_s + 0.2) & (t < c.accel_time_s + c.cruise_time_s - 0.2)
    t_brake = c.accel_time_s + c.cruise_time_s
    brake = (t > t_brake + 0.2) & (t < t_brake + c.decel_time_s - 0.2)
    assert np.allclose(acc[ramp_up], 1.2) and np.allclose(acc[cruise], 0.0)
    assert np.allclose(acc[brake], -1.2)


def test_trapezoid_becomes_triangular_when_vmax_is_out_of_reach():
    # 80 km/h needs (22.2 m/s)^2 / 0.9 = 549 m of ramps > 500 m
    c = trapezoid_cycle(0.9, 80, 500, 0.1, 20)
    assert c.triangular
    assert c.cruise_time_s == 0.0
    assert c.peak_speed_mps == pytest.approx(math.sqrt(0.9 * 500))  # v^2/a = d
    assert c.max_speed_kmh < 80
    assert c.total_distance_m == pytest.approx(500, rel=1e-6)
    assert "triangular" in c.source


def test_trapezoid_just_reaching_vmax_is_not_triangular():
    v = math.sqrt(1.0 * 500)  # v^2/a == d exactly
    c = trapezoid_cycle(1.0, v * 3.6 * (1 - 1e-9), 500, 0.1, 0)
    assert not c.triangular and c.cruise_time_s == pytest.approx(0.0, abs=1e-6)


@pytest.mark.parametrize("kwargs", [
    dict(a_mps2=0, vmax_kmh=40), dict(a_mps2=1, vmax_kmh=-5), dict(a_mps2=1, vmax_kmh=40, dt_s=0),
    dict(a_mps2=1, vmax_kmh=40, distance_m=float("nan")), dict(a_mps2=1, vmax_kmh=40, stop_s=-1)])
def test_trapezoid_rejects_bad_parameters(kwargs):
    with pytest.raises(ValueError):
        trapezoid_cycle(**kwargs)


# --------------------------------------------------------------------------- YAML files

def _trapeze_time(v_kmh, dist, acc, dec, stop):
    v = v_kmh / 3.6
    return v / acc + v / dec + (dist - v * v / (2 * acc) - v * v / (2 * dec)) / v + stop


def test_sort2_like_cycle_matches_its_trapezes():
    c = load_drive_cycle(CYCLES / "sort2.yaml")
    assert c.name == "sort2_like" and "SORT-like" in c.source
    assert c.total_distance_m == pytest.approx(800.0, rel=1e-9)
    assert c.max_speed_kmh == pytest.approx(50.0)
    expected = (_trapeze_time(20, 100, 1.0, 0.8, 20) + _trapeze_time(40, 300, 0.8, 0.8, 20)
                + _trapeze_time(50, 400, 0.6, 0.8, 20))
    assert c.duration_s == pytest.approx(expected, abs=0.1)  # the grid ends on a 0.1 s step
    # the three cruise speeds are each held for a while
    for v_kmh in (20, 40, 50):
        assert np.count_nonzero(np.isclose(c.speed_mps, v_kmh / 3.6)) > 10


def test_fig5a_file_equals_the_generator():
    c = load_drive_cycle(CYCLES / "fig5a_trapezoid.yaml")
    g = trapezoid_cycle(1.0, 40, 500, 0.1, 20)
    assert np.allclose(c.time_s, g.time_s) and np.allclose(c.speed_mps, g.speed_mps)
    assert np.allclose(c.distance_m, g.distance_m)


def test_trapezoid_yaml_repeat_and_initial_stop(tmp_path):
    p = tmp_path / "rep.yaml"
    p.write_text("drive_cycle: rep\ndt_s: 0.05\ninitial_stop_s: 5\nrepeat: 3\ntrapezoids:\n"
                 "  - {target_speed_kmh: 30, distance_m: 200, accel_mps2: 1.0, stop_s: 10}\n")
    c = load_drive_cycle(p)
    assert c.total_distance_m == pytest.approx(600.0)
    assert np.all(c.speed_mps[c.time_s < 5.0] == 0.0)
    assert c.duration_s == pytest.approx(5 + 3 * _trapeze_time(30, 200, 1.0, 1.0, 10), abs=0.05)
    assert np.all(np.diff(c.distance_m) >= -1e-12)


def test_unreachable_target_speed_in_yaml_names_the_line(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("drive_cycle: bad\ntrapezoids:\n"
                 "  - {target_speed_kmh: 20, distance_m: 100, accel_mps2: 1.0}\n"
                 "  - {target_speed_kmh: 80, distance_m: 100, accel_mps2: 1.0}\n")
    with pytest.raises(ConfigError) as err:
        load_drive_cycle(p)
    assert f"{p}:4: trapezoids[1].distance_m" in str(err.value)
    assert err.value.exit_code == 2
    p.write_text(p.read_text().replace("accel_mps2: 1.0}\n", "accel_mps2: 1.0, "
                                       "allow_triangular: true}\n"))
    assert load_drive_cycle(p).max_speed_kmh < 80


def test_unknown_key_in_yaml_names_the_line(tmp_path):
    p = tmp_path / "typo.yaml"
    p.write_text("drive_cycle: t\ntrapezoids:\n"
                 "  - target_speed_kmh: 20\n    distance_m: 100\n    acel_mps2: 1.0\n")
    with pytest.raises(ConfigError) as err:
        load_drive_cycle(p)
    # the first error is the missing accel_mps2 (line of its trapeze), the typo is listed too
    assert str(err.value).startswith(f"{p}:3: trapezoids[0].accel_mps2: missing required")
    assert f"{p}:5: trapezoids[0].acel_mps2: unknown key" in str(err.value)


# --------------------------------------------------------------------------- bad CSV files

def _write(tmp_path, text, name="c.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_missing_speed_column_names_the_header_line(tmp_path):
    p = _write(tmp_path, "# a comment\n\ntime_s,speed\n0,0\n1,1\n")
    with pytest.raises(ConfigError) as err:
        load_csv_cycle(p)
    assert str(err.value).startswith(f"{p}:3: speed_kmh: missing speed column")
    assert err.value.exit_code == 2


def test_missing_time_column(tmp_path):
    p = _write(tmp_path, "t,speed_kmh\n0,0\n")
    with pytest.raises(ConfigError, match=r"c\.csv:1: time_s: missing column 'time_s'"):
        load_csv_cycle(p)


def test_non_monotone_time_names_the_line(tmp_path):
    p = _write(tmp_path, "time_s,speed_mps\n0,0\n1,1\n2,2\n2,3\n")
    with pytest.raises(ConfigError) as err:
        load_csv_cycle(p)
    assert str(err.value).startswith(f"{p}:5: time_s: time must increase strictly")
    assert "line 4" in str(err.value)


def test_negative_speed_names_the_line_and_column(tmp_path):
    p = _write(tmp_path, "# name: x\ntime_s,speed_kmh\n0,0\n1,5\n2,-1.5\n")
    with pytest.raises(ConfigError) as err:
        load_csv_cycle(p)
    assert str(err.value) == f"{p}:5: speed_kmh: speed must be >= 0 (got -1.5)"


def test_not_a_number_and_short_row(tmp_path):
    p = _write(tmp_path, "time_s,speed_kmh\n0,0\n1,fast\n")
    with pytest.raises(ConfigError, match=r"c\.csv:3: speed_kmh: not a number: 'fast'"):
        load_csv_cycle(p)
    p = _write(tmp_path, "time_s,speed_kmh\n0,0\n1\n")
    with pytest.raises(ConfigError, match=r"c\.csv:3: expected 2 fields"):
        load_csv_cycle(p)
    p = _write(tmp_path, "time_s,speed_kmh\n0,nan\n")
    with pytest.raises(ConfigError, match=r"c\.csv:2: speed_kmh: not a finite number"):
        load_csv_cycle(p)


def test_too_few_rows_and_missing_file(tmp_path):
    with pytest.raises(ConfigError, match="need at least 2 data rows"):
        load_csv_cycle(_write(tmp_path, "time_s,speed_kmh\n0,0\n"))
    with pytest.raises(ConfigError, match="file not found"):
        load_drive_cycle(tmp_path / "nope.csv")
    with pytest.raises(ConfigError, match="unknown drive-cycle file type"):
        load_drive_cycle(_write(tmp_path, "x", name="c.txt"))


def test_mph_and_mps_columns_convert_to_si(tmp_path):
    a = load_csv_cycle(_write(tmp_path, "time_s,speed_mph,other\n0,0,x\n10,10,y\n", "a.csv"))
    b = load_csv_cycle(_write(tmp_path, "speed_mps,time_s\n0,0\n4.4704,10\n", "b.csv"))
    assert a.speed_mps[-1] == pytest.approx(4.4704) and b.speed_mps[-1] == pytest.approx(4.4704)
    assert a.total_distance_m == pytest.approx(22.352)  # 0.5 * 4.4704 m/s * 10 s
    assert a.name == "a" and b.source == str(tmp_path / "b.csv")
