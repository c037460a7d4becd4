"""Quantities with units: config strings to SI floats and back (foundation.units).

Expected values are written from the definitions of the units (1 rev =
2*pi rad, 1 bar = 1e5 Pa, 0 degC = 273.15 K, 1 L = 1e-3 m^3), not from the
code under test.
"""
import math

import pytest
from hypothesis import given, strategies as st

from foundation.units import accepted_units, from_si, parse_quantity, rate_unit, to_display, to_si


@pytest.mark.parametrize(
    ("text", "unit", "expected"),
    [
        ("1450 rpm", "rad/s", 1450 * 2 * math.pi / 60),
        ("1450 RPM", "rad/s", 1450 * 2 * math.pi / 60),
        ("150 rad/s", "rad/s", 150.0),
        ("3 1/s", "rad/s", 3.0),
        ("50 bar", "Pa", 5e6),
        ("50bar", "Pa", 5e6),
        ("250 kPa", "Pa", 2.5e5),
        ("35 MPa", "Pa", 3.5e7),
        ("-3.5e2 Pa", "Pa", -350.0),
        ("0.2", "-", 0.2),
        ("50 %", "-", 0.5),
        ("1 -", "-", 1.0),
        ("12 mm", "m", 0.012),
        ("2.5 cm", "m", 0.025),
        ("120 N·m", "N·m", 120.0),
        ("120 N*m", "N·m", 120.0),
        ("120 Nm", "N·m", 120.0),
        ("1.2 kN·m", "N·m", 1200.0),
        ("25 degC", "K", 298.15),
        ("25 °C", "K", 298.15),
        ("-40 degC", "K", 233.15),
        ("300 K", "K", 300.0),
        ("2 s", "s", 2.0),
        ("300 ms", "s", 0.3),
        ("2 min", "s", 120.0),
        ("1 h", "s", 3600.0),
        ("36 km/h", "m/s", 10.0),
        ("1.1 m/s^2", "m/s^2", 1.1),
        ("15 kW", "W", 15000.0),
        ("60 L/min", "m^3/s", 1e-3),
        ("250 cm^3", "m^3", 250e-6),
        ("0.5 rad/s^2", "rad/s^2", 0.5),
        ("0.5 rad/s/s", "rad/s^2", 0.5),
        ("60 rpm/s", "rad/s^2", 2 * math.pi),
        ("10 bar/s", "Pa/s", 1e6),
        ("3 degC/s", "K/s", 3.0),
    ],
)
def test_quantity_converts_to_si(text, unit, expected):
    assert parse_quantity(text, unit) == pytest.approx(expected, rel=1e-12, abs=1e-15)


def test_1450_rpm_is_151_844_rad_per_s():
    assert parse_quantity("1450 rpm", "rad/s") == pytest.approx(151.843644923507, rel=1e-9)


def test_numbers_are_taken_as_si():
    assert parse_quantity(5, "Pa") == 5.0
    assert parse_quantity(2.5, "s") == 2.5
    assert parse_quantity("7", "K") == 7.0


def test_rate_of_degc_has_no_offset_but_temperature_has():
    assert parse_quantity("1 degC/s", "K/s") == pytest.approx(1.0)
    assert parse_quantity("1 degC", "K") == pytest.approx(274.15)


def test_pressure_in_rpm_names_the_accepted_units():
    with pytest.raises(ValueError) as info:
        parse_quantity("50 rpm", "Pa")
    text = str(info.value)
    assert "'rpm' is an angular speed" in text
    for unit in ("Pa", "kPa", "bar", "MPa"):
        assert unit in text


def test_rate_unit_for_a_value_is_rejected():
    with pytest.raises(ValueError, match="rate"):
        parse_quantity("2 bar/s", "Pa")


@pytest.mark.parametrize("text", ["", "bar", "fifty bar", "1,5 bar", "nan", "inf Pa", "1e400 Pa",
                                  "5 furlongs", "--1 Pa"])
def test_garbage_is_a_value_error(text):
    with pytest.raises(ValueError):
        parse_quantity(text, "Pa")


@pytest.mark.parametrize("value", [True, None, [1], {"a": 1}, float("nan"), float("inf")])
def test_non_numbers_are_rejected(value):
    with pytest.raises(ValueError):
        parse_quantity(value, "Pa")


def test_unknown_expected_unit_accepts_only_itself():
    assert parse_quantity("3 kg·m^2", "kg·m^2") == 3.0
    assert parse_quantity("3", "kg·m^2") == 3.0
    with pytest.raises(ValueError):
        parse_quantity("3 kg", "kg·m^2")


def test_accepted_units_list_si_first():
    assert accepted_units("Pa")[0] == "Pa"
    assert "bar" in accepted_units("Pa")
    assert "rpm/s" in accepted_units("rad/s^2")
    assert accepted_units("rad/s^2")[0] == "rad/s^2"


def test_rate_unit():
    assert rate_unit("rad/s") == "rad/s^2"
    assert rate_unit("Pa") == "Pa/s"
    assert rate_unit("-") == "1/s"


@pytest.mark.parametrize(
    ("value", "unit", "shown"),
    [
        (5e6, "Pa", "50 bar"),
        (298.15, "K", "25 °C"),
        (1450 * 2 * math.pi / 60, "rad/s", "151.8 rad/s (1450 rpm)"),
        (1e-3, "m^3/s", "60 L/min"),
        (10.0, "m/s", "36 km/h"),
        (0.5, "-", "0.5"),
        (2e5, "Pa/s", "2 bar/s"),
        (2.0, "s", "2 s"),
        (1.1, "m/s^2", "1.1 m/s^2"),
        (0.0, "Pa", "0 bar"),
    ],
)
def test_display_in_engineering_units(value, unit, shown):
    assert to_display(value, unit) == shown


def test_to_si_and_from_si_are_inverse():
    assert to_si(25.0, "degC", "K") == pytest.approx(298.15)
    assert from_si(298.15, "degC", "K") == pytest.approx(25.0)
    assert from_si(5e6, "bar", "Pa") == pytest.approx(50.0)


@given(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False),
       st.sampled_from([("bar", "Pa"), ("rpm", "rad/s"), ("degC", "K"), ("ms", "s"),
                        ("km/h", "m/s"), ("L/min", "m^3/s"), ("kN·m", "N·m"), ("%", "-")]))
def test_parse_then_from_si_round_trips(value, pair):
    unit, si = pair
    parsed = parse_quantity(f"{value!r} {unit}", si)
    assert from_si(parsed, unit, si) == pytest.approx(value, rel=1e-9, abs=1e-9)
