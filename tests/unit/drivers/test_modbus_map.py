"""The Modbus register map: the shipped file, the SI codec, and errors that name the line."""
from __future__ import annotations

import math
import struct
from pathlib import Path

import pydantic
import pytest

from drivers.modbus_map import load_register_map
from drivers.signals import A7V_ZM44_KES_SIGNALS
from foundation.errors import ConfigError

ROOT = Path(__file__).resolve().parents[3]
MAP_YAML = ROOT / "config" / "modbus" / "a7v_zm44_kes.yaml"
TEXT = MAP_YAML.read_text()
RPM = 2 * math.pi / 60  # rad/s per rpm, by definition


@pytest.fixture(scope="module")
def rmap():
    return load_register_map(MAP_YAML)


def variant(tmp_path: Path, old: str, new: str, *, after: str = "") -> tuple[Path, int]:
    """The shipped map with the first ``old`` (after ``after``) replaced; returns (file, its line)."""
    start = TEXT.index(after) if after else 0
    pos = TEXT.index(old, start)
    text = TEXT[:pos] + new + TEXT[pos + len(old):]
    path = tmp_path / "map.yaml"
    path.write_text(text)
    return path, TEXT[:pos].count("\n") + 1


# ---------------------------------------------------------------- the shipped map
def test_shipped_map_has_the_slow_signals_of_the_stand(rmap):
    names = set(rmap.signals)
    assert {"em/enable", "em/speed_setpoint", "em/current", "em/fault_code", "em/drive_speed",
            "valve/px10_reverse", "valve/px06", "valve/relief_active_fb", "valve/relief_setpoint_fb",
            "io/estop", "io/guard_closed", "oil/tank_temperature", "em/winding_temperature"} <= names
    # relief valve 13 is commanded on CAN only; the tank temperature is not CAN's oil/temperature
    assert not {"valve/relief_active", "valve/relief_setpoint", "oil/temperature"} & names
    assert rmap.transport.host == "127.0.0.1"
    assert sorted(rmap.unit_ids()) == [1, 2, 3]


def test_known_signals_keep_the_si_unit_and_kind_of_the_signal_table(rmap):
    table = {s.name: s for s in A7V_ZM44_KES_SIGNALS}
    for s in rmap.signals.values():
        if s.name in table:
            assert s.si_unit == table[s.name].unit, s.name
            assert s.spec().kind == table[s.name].kind, s.name


def test_float32_takes_two_registers_and_refs_are_one_based(rmap):
    prefix = {"coil": 0, "discrete_input": 1, "input": 3, "holding": 4}
    for dev in rmap.devices.values():
        for e in dev.registers:
            assert rmap.signal(e.signal).count == (2 if e.type == "float32" else 1)
            assert e.ref is not None
            assert int(e.ref) == prefix[e.table] * 10 ** (len(e.ref) - 1) + e.address + 1


# ---------------------------------------------------------------- codec
def test_float32_is_ieee754_with_the_high_word_first(rmap):
    s = rmap.signal("em/speed_setpoint")
    regs = s.encode(1450.0 * RPM)
    hi, lo = struct.unpack(">HH", struct.pack(">f", 1450.0))  # independent IEEE 754 encoding
    assert regs == [hi, lo]
    assert s.decode(regs) == pytest.approx(1450.0 * RPM, rel=1e-7)


def test_uint16_scaled_pressure_in_counts_of_10_mbar(rmap):
    s = rmap.signal("valve/relief_setpoint_fb")
    assert s.encode(25e5) == [2500]  # 25 bar / 0.01 bar
    assert s.decode([8500]) == pytest.approx(85e5)
    assert s.encode(25.004e5) == [2500]  # rounds to the nearest count


def test_int16_temperature_is_signed_in_tenths_of_degc(rmap):
    s = rmap.signal("oil/tank_temperature")
    regs = s.encode(273.15 - 10.5)
    assert regs == [0x10000 - 105]  # two's complement of -105
    assert s.decode(regs) == pytest.approx(273.15 - 10.5, abs=1e-9)
    assert s.decode([400]) == pytest.approx(313.15)


def test_bool_is_a_coil_state(rmap):
    s = rmap.signal("valve/px10_reverse")
    assert s.encode(1.0) == [True] and s.encode(0.0) == [False]
    assert s.decode([True]) == 1.0


@pytest.mark.parametrize("name, value", [("valve/relief_setpoint_fb", 101e5), ("em/speed_setpoint", -1.0),
                                         ("oil/tank_temperature", math.nan), ("valve/px06", 2.0)])
def test_values_outside_the_range_are_refused(rmap, name, value):
    with pytest.raises(ValueError, match="outside the range"):
        rmap.signal(name).encode(value)


def test_clamp_saturates_at_the_range(rmap):
    s = rmap.signal("em/current")
    assert s.clamp(250.0) == 100.0 and s.clamp(-1.0) == 0.0


def test_unknown_signal_names_the_ones_that_exist(rmap):
    with pytest.raises(KeyError, match="oil/tank_temperature"):
        rmap.signal("oil/tank_temprature")


def test_with_transport_validates_the_change(rmap):
    assert rmap.with_transport(port=0).transport.port == 0
    assert rmap.with_transport(port=0).signal("em/enable") == rmap.signal("em/enable")
    with pytest.raises(pydantic.ValidationError):
        rmap.with_transport(port=70000)


# ---------------------------------------------------------------- errors name file, line, field
def test_overlapping_addresses_in_one_table(tmp_path):
    # em/current at input 1 collides with the second register of the float32 em/drive_speed (0..1)
    path, line = variant(tmp_path, 'address: 2\n        ref: "30003"', 'address: 1\n        ref: "30002"')
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line
    assert err.value.field == "devices.em_drive.registers[4].address"
    assert "overlaps em/drive_speed" in err.value.message


def test_same_address_in_another_table_or_unit_is_fine(rmap):
    a = rmap.signal("em/speed_setpoint")      # unit 1 holding 0
    b = rmap.signal("em/drive_speed")         # unit 1 input 0
    c = rmap.signal("valve/relief_setpoint_fb")  # unit 2 input 0
    d = rmap.signal("oil/tank_temperature")   # unit 3 input 0
    assert (a.address, b.address, c.address, d.address) == (0, 0, 0, 0)


def test_float32_at_the_last_register(tmp_path):
    text = TEXT.replace('address: 10\n        ref: "40011"', "address: 65535")
    text = text.replace("address: 0\n        ref: \"40001\"\n        type: float32", "address: 65535\n        type: float32")
    path = tmp_path / "map.yaml"
    path.write_text(text)
    line = text[:text.index("address: 65535\n        type: float32")].count("\n") + 1
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line
    assert "runs past the last register 65535" in err.value.message


def test_duplicate_signal_names(tmp_path):
    path, line = variant(tmp_path, "signal: valve/px06", "signal: valve/px10_reverse")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    # valve_io's registers: [0] valve/px10_reverse, [1] valve/px06
    assert err.value.line == line and err.value.field == "devices.valve_io.registers[1].signal"
    assert "appears twice" in err.value.message


def test_reference_that_does_not_match_the_address(tmp_path):
    path, line = variant(tmp_path, 'ref: "30003"', 'ref: "30002"')
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and "expected 30003" in err.value.message


def test_unit_that_does_not_fit_the_signal(tmp_path):
    path, line = variant(tmp_path, "unit: rpm", "unit: bar")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and err.value.field.endswith(".unit")


def test_input_register_cannot_be_rw(tmp_path):
    path, line = variant(tmp_path, "access: r\n", "access: rw\n", after="signal: em/current")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and ("cannot be written" in err.value.message
                                       or "access must be r" in err.value.message)


def test_a_command_must_be_rw(tmp_path):
    path, line = variant(tmp_path, "access: rw", "access: r")  # em/enable
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and "command signal" in err.value.message


def test_range_beyond_the_type(tmp_path):
    path, line = variant(tmp_path, "range: [0, 100]", "range: [0, 1000]", after="signal: em/current")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and "beyond uint16" in err.value.message


def test_schema_errors_come_through_the_config_loader(tmp_path):
    path, line = variant(tmp_path, "unit_id: 2", "unit_id: 300")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and err.value.field == "devices.valve_io.unit_id"
    path, line = variant(tmp_path, "scale: 0.1", "scael: 0.1", after="signal: oil/tank_temperature")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and "unknown key 'scael'" in err.value.message
    assert "did you mean 'scale'" in err.value.hint
    assert str(path) in str(err.value)


def test_duplicate_unit_ids(tmp_path):
    path, line = variant(tmp_path, "unit_id: 3", "unit_id: 1")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and "already used by device 'em_drive'" in err.value.message


def test_bool_only_in_bit_tables(tmp_path):
    path, line = variant(tmp_path, "type: uint16", "type: bool", after="signal: em/fault_code")
    with pytest.raises(ConfigError) as err:
        load_register_map(path)
    assert err.value.line == line and err.value.field.endswith(".type")
