"""Quantities with units: engineering units in config, SI inside the program.

Config files and cyclograms may write ``"50 bar"``, ``"1450 rpm"``,
``"0.5 rad/s^2"``, ``"300 ms"`` or ``"25 degC"``; the program works in the SI
units of the signal table (drivers/signals.py): ``rad/s``, ``Pa``, ``-``,
``m``, ``N·m``, ``K``, ``s``, ``m/s``, ``m/s^2``, ``W``, ``m^3/s``.

:func:`parse_quantity` reads a quantity and checks it against the SI unit the
field expects, so ``"50 rpm"`` for a pressure is an error that lists the
units a pressure accepts.  A plain number (``"0.2"``, ``5``) is taken as
already SI.  Rates are any accepted unit followed by ``/s`` (``"rpm/s"``,
``"bar/s"``); ``"rad/s^2"`` is the same as ``"rad/s/s"``.  The only affine
unit is ``degC`` (``°C``): ``25 degC`` is 298.15 K, but a *rate* or a
*difference* in degC/s is the same as K/s.

:func:`to_display` goes the other way for messages and the UI.

>>> round(parse_quantity("1450 rpm", "rad/s"), 3)
151.844
>>> parse_quantity("50 bar", "Pa")
5000000.0
>>> to_display(5e6, "Pa")
'50 bar'
"""
from __future__ import annotations

import functools
import math
import re

__all__ = [
    "parse_quantity",
    "to_display",
    "accepted_units",
    "rate_unit",
    "to_si",
    "from_si",
    "normalize_unit",
]

_TWO_PI = 2.0 * math.pi

#: expected SI unit -> {accepted unit: (scale, offset)}; SI = value * scale + offset.
#: The first entry is the SI unit itself.  Keys are in normalized form.
_UNITS: dict[str, dict[str, tuple[float, float]]] = {
    "rad/s": {"rad/s": (1.0, 0.0), "rpm": (_TWO_PI / 60.0, 0.0), "1/s": (1.0, 0.0),
              "r/min": (_TWO_PI / 60.0, 0.0), "deg/s": (math.pi / 180.0, 0.0)},
    "Pa": {"Pa": (1.0, 0.0), "kPa": (1e3, 0.0), "bar": (1e5, 0.0), "mbar": (1e2, 0.0),
           "MPa": (1e6, 0.0)},
    "-": {"-": (1.0, 0.0), "%": (0.01, 0.0)},
    "m": {"m": (1.0, 0.0), "mm": (1e-3, 0.0), "cm": (1e-2, 0.0), "um": (1e-6, 0.0),
          "km": (1e3, 0.0)},
    "N·m": {"N·m": (1.0, 0.0), "Nm": (1.0, 0.0), "kN·m": (1e3, 0.0), "kNm": (1e3, 0.0)},
    "K": {"K": (1.0, 0.0), "degC": (1.0, 273.15)},
    "s": {"s": (1.0, 0.0), "ms": (1e-3, 0.0), "us": (1e-6, 0.0), "min": (60.0, 0.0),
          "h": (3600.0, 0.0)},
    "m/s": {"m/s": (1.0, 0.0), "km/h": (1.0 / 3.6, 0.0), "mm/s": (1e-3, 0.0)},
    "W": {"W": (1.0, 0.0), "kW": (1e3, 0.0), "MW": (1e6, 0.0)},
    "A": {"A": (1.0, 0.0), "mA": (1e-3, 0.0), "kA": (1e3, 0.0)},
    "m^3/s": {"m^3/s": (1.0, 0.0), "L/min": (1e-3 / 60.0, 0.0), "l/min": (1e-3 / 60.0, 0.0),
              "L/s": (1e-3, 0.0), "cm^3/s": (1e-6, 0.0)},
    "m^3": {"m^3": (1.0, 0.0), "cm^3": (1e-6, 0.0), "L": (1e-3, 0.0), "l": (1e-3, 0.0)},
    "m^3/rad": {"m^3/rad": (1.0, 0.0), "cm^3/rev": (1e-6 / _TWO_PI, 0.0)},
    "rad": {"rad": (1.0, 0.0), "deg": (math.pi / 180.0, 0.0), "rev": (_TWO_PI, 0.0)},
    "J": {"J": (1.0, 0.0), "kJ": (1e3, 0.0), "MJ": (1e6, 0.0), "Wh": (3600.0, 0.0),
          "kWh": (3.6e6, 0.0)},
    "N": {"N": (1.0, 0.0), "kN": (1e3, 0.0)},
    "kg": {"kg": (1.0, 0.0), "g": (1e-3, 0.0), "t": (1e3, 0.0)},
}

_KIND = {
    "rad/s": "an angular speed", "Pa": "a pressure", "-": "a dimensionless number",
    "m": "a length", "N·m": "a torque", "K": "a temperature", "s": "a time",
    "m/s": "a speed", "W": "a power", "A": "a current", "m^3/s": "a volume flow", "m^3": "a volume",
    "m^3/rad": "a displacement per radian", "rad": "an angle", "J": "an energy",
    "N": "a force", "kg": "a mass",
}

#: SI unit -> engineering unit shown by to_display (absent: show SI only).
_DISPLAY = {"Pa": "bar", "K": "degC", "m^3/s": "L/min", "m/s": "km/h", "m": "mm",
            "W": "kW", "m^3": "cm^3", "m^3/rad": "cm^3/rev", "J": "kJ", "rad": "deg"}

_NUMBER = re.compile(
    r"\s*(?P<num>[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)\s*(?P<unit>.*?)\s*\Z", re.S
)


def normalize_unit(unit: str) -> str:
    """Return the canonical spelling of a unit string.

    ``°C`` → ``degC``, ``N*m``/``N m``/``N⋅m`` → ``N·m``, ``m³/s`` → ``m^3/s``,
    ``µm`` → ``um``, ``rad/s^2`` → ``rad/s/s``, ``RPM`` → ``rpm``.

    Args:
        unit: A unit as written by a user or in the signal table.

    Returns:
        The normalized unit (``""`` for no unit).
    """
    u = unit.strip()
    u = u.replace("²", "^2").replace("³", "^3").replace("µ", "u").replace("μ", "u")
    u = u.replace("°C", "degC").replace("℃", "degC").replace("deg C", "degC")
    u = re.sub(r"\s*[*⋅·]\s*", "·", u)
    u = re.sub(r"\s*/\s*", "/", u)
    u = re.sub(r"\s+", "·", u)
    u = re.sub(r"/s\^2(?![\d.])", "/s/s", u)
    if u in ("RPM", "U/min", "1/min"):
        u = "rpm"
    return u


def _pretty(unit: str) -> str:
    """Normalized unit → the usual written form (``rad/s/s`` → ``rad/s^2``)."""
    return unit.replace("/s/s", "/s^2")


def _table(expected: str) -> dict[str, tuple[float, float]] | None:
    """Accepted units for a normalized SI unit, rates derived by ``/s``."""
    if expected in _UNITS:
        return _UNITS[expected]
    if expected.endswith("/s"):
        base = _table(expected[:-2])
        if base is not None:
            rates = {u + "/s": (scale, 0.0) for u, (scale, _) in base.items()}
            if expected[:-2] == "-":
                rates = {"1/s": (1.0, 0.0), "/s": (1.0, 0.0), "%/s": (0.01, 0.0)}
            return rates
    return None


def accepted_units(expected_unit: str) -> list[str]:
    """Units accepted for a field whose SI unit is ``expected_unit``.

    Args:
        expected_unit: SI unit as in drivers/signals.py (``"Pa"``, ``"rad/s"``,
            or a rate such as ``"rad/s^2"``, ``"Pa/s"``).

    Returns:
        The accepted units, the SI unit first.
    """
    exp = normalize_unit(expected_unit)
    table = _table(exp)
    if table is None:
        return [_pretty(exp)]
    return [_pretty(u) for u in table]


def rate_unit(unit: str) -> str:
    """SI unit of the time derivative of a quantity in ``unit``.

    >>> rate_unit("rad/s"), rate_unit("Pa"), rate_unit("-")
    ('rad/s^2', 'Pa/s', '1/s')
    """
    u = normalize_unit(unit)
    return "1/s" if u in ("-", "") else _pretty(u + "/s")


def _kind_of(unit: str) -> str | None:
    """Which quantity a (normalized) unit belongs to, for error messages."""
    for si, table in _UNITS.items():
        if unit in table:
            return f"{_KIND[si]} [{_pretty(si)}]"
    depth = 0
    while unit.endswith("/s") and depth < 3:
        unit, depth = unit[:-2], depth + 1
        for si, table in _UNITS.items():
            if unit in table:
                return f"the rate of {_KIND[si]} [{_pretty(si + '/s' * depth)}]"
    return None


def _describe(expected: str) -> str:
    if expected in _KIND:
        return f"{_KIND[expected]} [{_pretty(expected)}]"
    if expected.endswith("/s") and _table(expected) is not None:
        base = expected[:-2]
        return f"a rate of {_describe(base)} per second"
    return f"a quantity in {_pretty(expected)}"


@functools.lru_cache(maxsize=1024)
def _known_factor(unit: str, expected_unit: str) -> tuple[float, float] | None:
    """``(scale, offset)`` from ``unit`` to ``expected_unit``, or None if it does not fit (memoised: the
    emulators convert every Modbus value they push, and normalising takes eight regex passes)."""
    exp = normalize_unit(expected_unit)
    u = normalize_unit(unit)
    if u == "" or u == exp:
        return (1.0, 0.0)
    return (_table(exp) or {}).get(u)


def _factor(unit: str, expected_unit: str, text: str) -> tuple[float, float]:
    known = _known_factor(unit, expected_unit)
    if known is not None:
        return known
    u = normalize_unit(unit)
    exp = normalize_unit(expected_unit)
    other = _kind_of(u)
    why = f"'{unit}' is {other}" if other else f"unknown unit '{unit}'"
    raise ValueError(
        f"{text!r} is not {_describe(exp)}: {why}; accepted units: "
        f"{', '.join(accepted_units(exp))} (a plain number is taken as {_pretty(exp)})"
    )


def parse_quantity(text: str | float | int, expected_unit: str) -> float:
    """Read a quantity and return its value in the expected SI unit.

    Args:
        text: ``"<number> [unit]"``, e.g. ``"50 bar"``, ``"-3.5e2 Pa"``,
            ``"0.5 rad/s^2"``; a number or a string without a unit is taken
            as already SI.
        expected_unit: The SI unit the field or signal is in, as in
            drivers/signals.py; rates as ``"<unit>/s"`` or ``"rad/s^2"``.

    Returns:
        The value in SI units (a finite float).

    Raises:
        ValueError: Not a number, not finite, or a unit that does not fit the
            expected unit; the message lists the accepted units.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise ValueError(
            f"expected a number or a quantity such as '{_example(expected_unit)}', "
            f"got {type(text).__name__} {text!r}"
        )
    if isinstance(text, (int, float)):
        try:
            value = float(text)
        except OverflowError:
            raise ValueError(f"{_short_number(text)} is out of the floating-point range") from None
        if not math.isfinite(value):
            raise ValueError(f"{text!r} is not a finite number")
        return value
    match = _NUMBER.match(text)
    if match is None:
        raise ValueError(
            f"{text!r} is not a quantity: expected a number followed by a unit, "
            f"e.g. '{_example(expected_unit)}' (accepted units: "
            f"{', '.join(accepted_units(expected_unit))})"
        )
    scale, offset = _factor(match["unit"], expected_unit, text)
    value = float(match["num"]) * scale + offset
    if not math.isfinite(value):
        raise ValueError(f"{text!r} is out of the floating-point range")
    return value


def _short_number(value: int | float) -> str:
    """An integer too large for a float, shortened for a message."""
    digits = len(str(abs(value))) if isinstance(value, int) and abs(value) < 10 ** 4000 else None
    if digits is None:
        return "an integer of more than 4000 digits"
    text = str(value)
    return text if len(text) <= 24 else f"{text[:10]}...{text[-4:]} ({digits} digits)"


def _example(expected_unit: str) -> str:
    exp = normalize_unit(expected_unit)
    eng = {"rad/s": "rpm", "K": "degC"}.get(exp) or _DISPLAY.get(exp) or _pretty(exp)
    return f"1.5 {eng}".rstrip(" -")


def to_si(value: float, unit: str, expected_unit: str) -> float:
    """Convert a number in ``unit`` to the SI unit ``expected_unit``.

    Raises:
        ValueError: ``unit`` does not fit ``expected_unit``.
    """
    scale, offset = _known_factor(unit, expected_unit) or _factor(unit, expected_unit, f"{value} {unit}")
    return float(value) * scale + offset


def from_si(value_si: float, unit: str, expected_unit: str) -> float:
    """Convert an SI value in ``expected_unit`` to ``unit`` (inverse of to_si).

    Raises:
        ValueError: ``unit`` does not fit ``expected_unit``.
    """
    scale, offset = _factor(unit, expected_unit, unit)
    return (float(value_si) - offset) / scale


def _fmt(x: float) -> str:
    """About four significant digits, no exponent for ordinary magnitudes."""
    if x == 0 or not math.isfinite(x):
        return "0" if x == 0 else str(x)
    mag = math.floor(math.log10(abs(x)))
    if -3 <= mag < 7:
        text = f"{x:.{max(0, 3 - mag)}f}"
        if "." in text:
            text = text.rstrip("0").rstrip(".")
        return "0" if text in ("-0", "") else text
    return f"{x:.4g}"


def to_display(value_si: float, unit_si: str) -> str:
    """Human string for an SI value, in the engineering unit.

    ``rad/s`` shows both (``"151.8 rad/s (1450 rpm)"``), ``Pa`` shows bar,
    ``K`` shows °C, ``m^3/s`` L/min, ``m/s`` km/h; rates follow their base
    unit (``"Pa/s"`` → ``bar/s``).  Dimensionless values are plain numbers.

    Args:
        value_si: The value in ``unit_si``.
        unit_si: The SI unit, as in drivers/signals.py.

    Returns:
        E.g. ``"50 bar"``, ``"25 °C"``, ``"0.5"``.
    """
    u = normalize_unit(unit_si)
    if u in ("-", ""):
        return _fmt(value_si)
    if u == "rad/s":
        return f"{_fmt(value_si)} rad/s ({_fmt(value_si * 60.0 / _TWO_PI)} rpm)"
    if u == "m/s/s":
        return f"{_fmt(value_si)} m/s^2"
    if u == "rad/s/s":
        return f"{_fmt(value_si)} rad/s^2 ({_fmt(value_si * 60.0 / _TWO_PI)} rpm/s)"
    base, suffix = u, ""
    while base.endswith("/s") and base not in _UNITS:
        base, suffix = base[:-2], suffix + "/s"
    eng = _DISPLAY.get(base)
    if eng is None or (base not in _UNITS):
        return f"{_fmt(value_si)} {_pretty(u)}"
    scale, offset = _UNITS[base][eng]
    if suffix:
        offset = 0.0
    shown = (value_si - offset) / scale
    return f"{_fmt(shown)} {_pretty(eng.replace('degC', '°C') + suffix)}"
