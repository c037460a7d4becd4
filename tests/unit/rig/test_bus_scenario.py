"""Bus scenario files (rig.bus_scenario): the shipped scenarios load, bad files name file:line: field.

Expected line numbers are found by searching the test's own YAML text for a
unique marker, not taken from the loader.
"""
import math
import textwrap
from pathlib import Path

import pytest

from rig.bus_scenario import MODE_VALUES, is_bus_scenario, load_bus_scenario
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
CYC = ROOT / "config" / "cyclograms"
VEHICLE = ROOT / "config" / "vehicles" / "city_bus.yaml"

GOOD = f"""\
scenario: t
vehicle: {VEHICLE}
dt: 10 ms
initial: {{speed: 0 km/h, kes_speed: 4000 rpm, ice: on}}
steps:
  - name: charge
    mode: I
    duration: 20 s
  - name: launch
    mode: II
    a_demand: 1.0 m/s^2
    until: vehicle/speed >= 40 km/h
    timeout: 30 s
"""


def write(tmp_path, text, name="s.yaml"):
    p = tmp_path / name
    p.write_text(textwrap.dedent(text))
    return p


def line_of(text, marker):
    hits = [i + 1 for i, ln in enumerate(text.splitlines()) if marker in ln]
    assert len(hits) == 1, marker
    return hits[0]


def expect_error(tmp_path, text, marker, field):
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_bus_scenario(p)
    err = ei.value
    assert err.exit_code == 2
    assert err.path == str(p)
    assert err.line == line_of(text, marker), str(err)
    assert err.field == field, str(err)
    assert str(err).startswith(f"{p}:{err.line}: {field}: ")
    return err


def test_a_good_file_loads_in_si(tmp_path):
    sc = load_bus_scenario(write(tmp_path, GOOD))
    assert sc.dt_s == pytest.approx(0.01)
    assert sc.initial.w_kes == pytest.approx(4000 * math.pi / 30)
    assert sc.initial.ice_on is True
    charge, launch = sc.steps
    assert (charge.mode, charge.duration_s, charge.until) == (MODE_VALUES["I"], 20.0, None)
    assert launch.mode == 2 and launch.a_demand == pytest.approx(1.0)
    term = launch.until.terms[0]
    assert (term.signal, term.op) == ("vehicle/speed", ">=")
    assert term.threshold == pytest.approx(40 / 3.6)
    assert launch.timeout_s == 30.0 and launch.line == line_of(GOOD, "- name: launch")


def test_unknown_mode(tmp_path):
    text = GOOD.replace("mode: II", "mode: VI")
    err = expect_error(tmp_path, text, "mode: VI", "steps[1].mode")
    assert "'II'" in err.message and "'auto'" in err.message


def test_bad_unit_of_an_acceleration(tmp_path):
    text = GOOD.replace("a_demand: 1.0 m/s^2", "a_demand: 1.0 km/h")
    err = expect_error(tmp_path, text, "a_demand: 1.0 km/h", "steps[1].a_demand")
    assert "m/s^2" in err.message


def test_bad_unit_in_a_condition(tmp_path):
    text = GOOD.replace(">= 40 km/h", ">= 40 bar")
    err = expect_error(tmp_path, text, ">= 40 bar", "steps[1].until")
    assert "bar" in err.message


def test_unknown_signal_in_a_condition_suggests_the_bus_name(tmp_path):
    text = GOOD.replace("vehicle/speed >=", "vehicle/sped >=")
    err = expect_error(tmp_path, text, "vehicle/sped", "steps[1].until")
    assert "vehicle/speed" in err.hint


def test_missing_vehicle(tmp_path):
    text = GOOD.replace(f"vehicle: {VEHICLE}\n", "")
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_bus_scenario(p)
    assert ei.value.line == 1 and ei.value.field == "vehicle"
    assert str(ei.value).startswith(f"{p}:1: vehicle: missing")


def test_a_vehicle_that_does_not_exist(tmp_path):
    text = GOOD.replace(f"vehicle: {VEHICLE}", "vehicle: tram_x")
    err = expect_error(tmp_path, text, "vehicle: tram_x", "vehicle")
    assert "tram_x" in err.message


def test_an_until_step_needs_a_timeout(tmp_path):
    text = GOOD.replace("    timeout: 30 s\n", "")
    err = expect_error(tmp_path, text, "- name: launch", "steps[1]")
    assert "timeout" in err.message


def test_mode_iii_needs_a_negative_demand(tmp_path):
    text = GOOD.replace("mode: II", "mode: III")
    err = expect_error(tmp_path, text, "- name: launch", "steps[1]")
    assert "negative" in err.message


def test_steps_and_drive_cycle_are_exclusive(tmp_path):
    text = GOOD + "drive_cycle: drive_cycles/udds.csv\n"
    p = write(tmp_path, text)
    with pytest.raises(ConfigError) as ei:
        load_bus_scenario(p)
    assert "exactly one" in ei.value.message


def test_unknown_key(tmp_path):
    text = GOOD.replace("    duration: 20 s\n", "    duraton: 20 s\n")
    err = expect_error(tmp_path, text, "duraton", "steps[0].duraton")
    assert "duration" in err.hint


def test_the_udds_scenario_loads():
    sc = load_bus_scenario(CYC / "bus_udds.yaml")
    assert sc.steps == () and sc.cycle_mode == MODE_VALUES["auto"]
    assert sc.drive_cycle.name == "udds"
    assert sc.drive_cycle.duration_s == pytest.approx(1369.0)
    assert sc.vehicle_path.resolve() == VEHICLE.resolve()
    assert sc.horizon_s == pytest.approx(1369.0)


@pytest.mark.parametrize("name", ["bus_fig4_single_cycle", "bus_launch", "bus_braking", "bus_udds",
                                  "bus_sort2", "bus_fig5a"])
def test_every_shipped_bus_scenario_loads_and_is_recognised(name):
    path = CYC / f"{name}.yaml"
    assert is_bus_scenario(path)
    load_bus_scenario(path)


def test_stand_cyclograms_are_not_bus_scenarios():
    for p in CYC.glob("stand_*.yaml"):
        assert not is_bus_scenario(p), p
    assert not is_bus_scenario(CYC / "no_such_file.yaml")
