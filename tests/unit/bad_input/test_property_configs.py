"""Bad stand and vehicle configs end in exit code 2 naming file, line and field (issue 5).

The shipped files (config/stands/a7v_zm44_kes.yaml, config/vehicles/city_bus.yaml)
are mutated -- a required key deleted, an unknown key inserted, a value
replaced by a wrong type, NaN, inf, a negative or huge number, an empty
string, a list or a mapping, a number with a unit that is no unit; the text
truncated, a line of broken YAML or bytes that are not UTF-8 inserted, a key
given twice -- and fed to ``rig simulate`` / ``rig run --fast`` in process.
Every one must exit with 2 and ``rig: error: FILE:LINE: FIELD: message``,
without a traceback and without creating the output directory.
"""
from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest
from hypothesis import given
from hypothesis import strategies as st

_spec = importlib.util.spec_from_file_location("bad_input_mutations", Path(__file__).with_name("mutations.py"))
m = sys.modules.get("bad_input_mutations")
if m is None:
    m = importlib.util.module_from_spec(_spec)
    sys.modules["bad_input_mutations"] = m
    _spec.loader.exec_module(m)

from foundation.config_loader import format_path  # noqa: E402

SMOKE = m.CYCLOGRAMS / "stand_smoke.yaml"
BRAKING = m.CYCLOGRAMS / "bus_braking.yaml"

STAND_TEXT = m.STAND.read_text()
STAND_DATA, STAND_LINES = m.load_text(STAND_TEXT)
VEHICLE_TEXT = m.VEHICLE.read_text()
VEHICLE_DATA, VEHICLE_LINES = m.load_text(VEHICLE_TEXT)

#: keys with a default (deleting them gives a valid file)
STAND_OPTIONAL = {("description",), ("zm44", "leakage_m3_s_Pa"), ("kes1", "shaft_inertia_kgm2"),
                  ("kes1", "coulomb_friction_Nm"), ("kes1", "viscous_friction_Nms")}
VEHICLE_OPTIONAL = {("description",), ("hydraulic_losses", "lossless"), ("kes", "lossless")}


@pytest.fixture(scope="module")
def work():
    w = m.Workdir()
    yield w
    w.close()


@st.composite
def structural(draw, data, optional, *, flags=()):
    """(mutated data, kind, path): one structural mutation of a schema-checked file."""
    leaves = m.leaves(data)
    kind = draw(st.sampled_from(["delete", "unknown", "replace", "replace", "replace", "section"]))
    if kind == "delete":
        path = draw(st.sampled_from([p for p, _v in m.paths(data) if p not in optional]))
        return m.deleted(data, path), kind, path
    if kind == "unknown":
        where = draw(st.sampled_from(m.mappings(data)))
        existing = list(m.get(data, where))
        key = draw(st.sampled_from(["zz_unknown", "Stand", "em/speed", "x-y"] + [k + "s" for k in existing]))
        value = draw(st.sampled_from([1, "x", [1], {"a": 2}, None]))
        at = draw(st.integers(0, len(existing)))
        return m.inserted(data, where, key, value, at), kind, where + (key,)
    if kind == "section":
        path = draw(st.sampled_from([p for p, v in m.paths(data) if isinstance(v, dict)]))
        bad = draw(st.sampled_from([5, "abc", [1, 2], None, True]))
        return m.replaced(data, path, bad), kind, path
    path = draw(st.sampled_from(leaves))
    value = m.get(data, path)
    if isinstance(value, bool) or path[-1] in flags:
        bad = draw(st.sampled_from(["yes", 1, 0.5, [1], {"a": 1}, m.Raw("*no_such_anchor")]))
    elif isinstance(value, str):
        pool = list(m.BAD_TEXTS) + ([""] if path[-1] in ("stand", "vehicle") else [])
        bad = draw(st.sampled_from(pool))
    else:
        bad = draw(st.sampled_from(m.BAD_NUMBERS + ((1.5,) if isinstance(value, int) and path[-1]
                                                    in ("count", "substeps_per_tick") else ())))
    return m.replaced(data, path, bad), kind, path


def _expect_structural(res, path, lines, kind, loc, text):
    if kind == "delete":
        line = lines.line(loc[:-1]) if len(loc) > 1 else lines.root_line
    else:
        line = lines.line(loc)
    got_line, got_field = m.check_config_error(res, path, n_lines=m.n_lines(text), field=format_path(loc),
                                               context=(kind, loc))
    assert got_line == line, f"line {got_line}, expected {line} ({kind} {format_path(loc)})\n{res.stderr}"


def _stand_argv(command, stand, out):
    if command == "simulate":
        return ["simulate", str(SMOKE), "--out", str(out), "--stand-config", str(stand), "--quiet"]
    return ["run", str(SMOKE), "--fast", "--out", str(out), "--stand-config", str(stand)]


@m.prop(80)
@given(mut=structural(STAND_DATA, STAND_OPTIONAL), command=st.sampled_from(["simulate", "run"]))
def test_stand_config_structural_mutations_exit_2_with_file_line_and_field(work, mut, command):
    data, kind, loc = mut
    text, lines = m.dump_with_lines(data)
    d = work.new()
    stand = m.write(d / "stand.yaml", text)
    res = m.run_cli(_stand_argv(command, stand, d / "out" / "log.mcap"))
    _expect_structural(res, stand, lines, kind, loc, text)
    m.assert_nothing_written(d / "out", (kind, loc))


def _cut_range(text: str) -> tuple[int, int]:
    """From the second key line to the start of the last key line: a cut there loses a required key."""
    keys = m.key_lines(text)
    raw = text.encode()
    return m.byte_offset_of_line(raw, keys[1]), m.byte_offset_of_line(raw, keys[-1])


@m.prop(60)
@given(data=st.data(), command=st.sampled_from(["simulate", "run"]))
def test_stand_config_text_mutations_exit_2_with_file_line_and_field(work, data, command):
    lo, hi = _cut_range(STAND_TEXT)
    edit = data.draw(m.text_mutation(STAND_TEXT, cut_from=lo, cut_to=hi))
    raw = edit.apply(STAND_TEXT)
    d = work.new()
    stand = m.write(d / "stand.yaml", raw)
    res = m.run_cli(_stand_argv(command, stand, d / "out" / "log.mcap"))
    m.check_config_error(res, stand, n_lines=m.n_lines(raw), context=edit)
    m.assert_nothing_written(d / "out", edit)


def _scenario_for(vehicle: Path, d: Path) -> Path:
    """bus_braking.yaml with ``vehicle:`` pointing at a (mutated) vehicle file."""
    text = BRAKING.read_text().replace("vehicle: city_bus", f"vehicle: {vehicle}")
    return m.write(d / "scenario.yaml", text)


@m.prop(60)
@given(mut=structural(VEHICLE_DATA, VEHICLE_OPTIONAL, flags=("lossless",)))
def test_vehicle_config_structural_mutations_exit_2_with_file_line_and_field(work, mut):
    data, kind, loc = mut
    text, lines = m.dump_with_lines(data)
    d = work.new()
    vehicle = m.write(d / "bus.yaml", text)
    res = m.run_cli(["simulate", str(_scenario_for(vehicle, d)), "--out", str(d / "out" / "bus.mcap"), "--quiet"])
    _expect_structural(res, vehicle, lines, kind, loc, text)
    m.assert_nothing_written(d / "out", (kind, loc))


@m.prop(40)
@given(data=st.data())
def test_vehicle_config_text_mutations_exit_2_with_file_line_and_field(work, data):
    lo, hi = _cut_range(VEHICLE_TEXT)
    edit = data.draw(m.text_mutation(VEHICLE_TEXT, cut_from=lo, cut_to=hi))
    raw = edit.apply(VEHICLE_TEXT)
    d = work.new()
    vehicle = m.write(d / "bus.yaml", raw)
    res = m.run_cli(["simulate", str(_scenario_for(vehicle, d)), "--out", str(d / "out" / "bus.mcap"), "--quiet"])
    m.check_config_error(res, vehicle, n_lines=m.n_lines(raw), context=edit)
    m.assert_nothing_written(d / "out", edit)


@pytest.mark.parametrize("pair, field", [
    (("working_pressure_bar: 350.0", "working_pressure_bar: 450.0"), "hst.working_pressure_bar"),
    (("min_speed_rpm: 2000", "min_speed_rpm: 9000"), "kes.min_speed_rpm"),
    (("rated_speed_rpm: 2200", "rated_speed_rpm: 1300"), "ice.rated_speed_rpm"),
    (("cutoff_speed_rpm: 2400", "cutoff_speed_rpm: 2100"), "ice.cutoff_speed_rpm"),
    (("best_consumption_torque_Nm: 600.0", "best_consumption_torque_Nm: 800.0"), "ice.best_consumption_torque_Nm"),
    (("max_power_kW: 148.0", "max_power_kW: 900.0"), "ice.max_power_kW"),
])
def test_vehicle_cross_checks_name_the_field_and_its_line(work, pair, field):
    text = VEHICLE_TEXT.replace(*pair)
    d = work.new()
    vehicle = m.write(d / "bus.yaml", text)
    res = m.run_cli(["simulate", str(_scenario_for(vehicle, d)), "--out", str(d / "out" / "bus.mcap"), "--quiet"])
    line, _ = m.check_config_error(res, vehicle, n_lines=m.n_lines(text), field=field)
    assert pair[1] in text.splitlines()[line - 1]
    m.assert_nothing_written(d / "out")


@pytest.mark.parametrize("old, new, field", [
    ("k_max: 1.0", "k_max: 0.1", "a7v.k_min"),
    ("null_position_mm: 1.4676", "null_position_mm: 0.5", "control_valve.null_position_mm"),
    ("shaft_inertia_kgm2: 1.205", "shaft_inertia_kgm2: 1.0", "kes1.shaft_inertia_kgm2"),
])
def test_stand_cross_checks_name_the_field_and_its_line(work, old, new, field):
    assert old in STAND_TEXT
    text = STAND_TEXT.replace(old, new)
    d = work.new()
    stand = m.write(d / "stand.yaml", text)
    res = m.run_cli(_stand_argv("simulate", stand, d / "out" / "log.mcap"))
    m.check_config_error(res, stand, n_lines=m.n_lines(text), field=field)
    m.assert_nothing_written(d / "out")


def test_the_unmutated_files_round_trip(work):
    """The dumped (unmutated) files load: a failure above is the mutation's, not the dumper's."""
    from models.bus_params import load_bus_config
    from rig.simulate import load_stand

    d = work.new()
    load_stand(m.write(d / "stand.yaml", m.dump(STAND_DATA)))
    load_bus_config(m.write(d / "bus.yaml", m.dump(VEHICLE_DATA)))
