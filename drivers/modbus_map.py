"""The stand's Modbus register map: schema, loader and SI codec.

The map (``config/modbus/*.yaml``) is the contract between the controller
(:mod:`drivers.modbus_poller`) and the emulator (:mod:`sim_hw.modbus_server`):
both load the same file with :func:`load_register_map`.  It has a transport
section (where the gateway is, timeouts) kept apart from the device maps
(unit id, table, address, type, scaling, access, range of every signal), in
the spirit of the pymodbus simulator's configuration.

Conventions (also written in the YAML file):

* ``address`` is the 0-based protocol address; ``ref`` is the optional 1-based
  Modicon reference (``40001`` = holding address 0), checked against it.
* ``float32`` occupies two registers; word order from ``conventions``
  (``big``: high word first).  Registers are converted by pymodbus' own
  ``ModbusTcpClient.convert_to_registers`` / ``convert_from_registers``.
* engineering value = raw * scale + offset, in ``unit``; SI conversion goes
  through :mod:`foundation.units`, SI units come from :mod:`drivers.signals` (or the
  entry's ``si_unit`` for signals that exist only on Modbus).

>>> m = load_register_map("config/modbus/a7v_zm44_kes.yaml")  # doctest: +SKIP
>>> s = m.signal("valve/relief_setpoint_fb")                   # doctest: +SKIP
>>> s.encode(25e5), s.decode([2500])                           # doctest: +SKIP
([2500], 2500000.0)
"""
from __future__ import annotations

import ipaddress
import math
from dataclasses import dataclass
from os import PathLike
from typing import Annotated, Any, Iterator, Literal, Sequence

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, Strict, StringConstraints, field_validator
from pymodbus.client import ModbusTcpClient

from drivers.signals import A7V_ZM44_KES_SIGNALS, SignalSpec
from foundation.config_loader import format_path, load_model, load_yaml
from foundation.errors import ConfigError
from foundation.units import from_si, normalize_unit, to_si

__all__ = ["TABLES", "Conventions", "Transport", "RegisterEntry", "Device", "RegisterMap",
           "MappedSignal", "load_register_map", "check_register_map"]

Table = Literal["coil", "discrete_input", "holding", "input"]
DType = Literal["bool", "uint16", "int16", "float32"]
TABLES: tuple[str, ...] = ("coil", "discrete_input", "holding", "input")

_DATATYPE = {"uint16": ModbusTcpClient.DATATYPE.UINT16, "int16": ModbusTcpClient.DATATYPE.INT16,
             "float32": ModbusTcpClient.DATATYPE.FLOAT32}
_WIDTH = {"bool": 1, "uint16": 1, "int16": 1, "float32": 2}
_RAW_LIMITS = {"uint16": (0, 65535), "int16": (-32768, 32767), "float32": (-3.4028234e38, 3.4028234e38)}
_REF_PREFIX = {"coil": 0, "discrete_input": 1, "input": 3, "holding": 4}
_KNOWN: dict[str, SignalSpec] = {s.name: s for s in A7V_ZM44_KES_SIGNALS}
_SIGNAL_NAME = r"^[a-z][a-z0-9_]*/[a-z][a-z0-9_]*$"
#: The stand's Modbus contract: the commands the controller writes over Modbus
#: (drivers/wire_stand.MODBUS_COMMANDS) and the safety inputs.  A map without one of
#: them would load, and the run would then silently not command it, or not see the e-stop.
STAND_MODBUS_SIGNALS: tuple[str, ...] = ("em/enable", "em/speed_setpoint", "valve/px10_reverse", "valve/px06",
                                         "io/estop", "io/guard_closed")

_strict = ConfigDict(extra="forbid", frozen=True)


class Conventions(BaseModel):
    """Addressing and word order of the whole map."""

    model_config = _strict
    addressing: Literal["zero_based"] = Field(
        description="'address' is the 0-based protocol address (the 1-based reference goes in 'ref')")
    word_order: Literal["big", "little"] = Field(
        description="word order of two-register values: 'big' = high word at the lower address")


class Transport(BaseModel):
    """Where the Modbus TCP gateway is and how long to wait for it."""

    model_config = _strict
    host: str = Field(description="IP address of the gateway; the emulator binds exactly this address")
    port: int = Field(ge=0, le=65535, strict=True, description="TCP port (0: any free port, emulator only)")
    timeout_s: float = Field(gt=0, le=30, strict=True, description="connect and response timeout",
                             json_schema_extra={"unit": "s"})
    reconnect_min_s: float = Field(gt=0, le=60, strict=True, description="first back-off after a lost connection",
                                   json_schema_extra={"unit": "s"})
    reconnect_max_s: float = Field(gt=0, le=300, strict=True, description="longest back-off between reconnects",
                                   json_schema_extra={"unit": "s"})

    @field_validator("host")
    @classmethod
    def _ip_literal(cls, v: str) -> str:
        try:
            ipaddress.ip_address(v)
        except ValueError:
            raise ValueError(f"expected an IP address such as 127.0.0.1, got {v!r}") from None
        return v


class RegisterEntry(BaseModel):
    """One signal in one table of one device, as written in the file."""

    model_config = _strict
    signal: Annotated[str, StringConstraints(pattern=_SIGNAL_NAME)] = Field(
        description="canonical node/quantity name")
    si_unit: str | None = Field(None, description="SI unit; only for signals not in drivers/signals.py")
    table: Table = Field(description="coil, discrete_input, holding or input")
    address: int = Field(ge=0, le=65535, strict=True, description="0-based protocol address")
    ref: Annotated[str, StringConstraints(pattern=r"^[0134]\d{4,5}$")] | None = Field(
        None, description="1-based Modicon reference, e.g. '40001' for holding address 0")
    type: DType = Field(description="bool, uint16, int16 or float32")
    unit: str = Field(min_length=1, description="engineering unit of raw * scale + offset")
    scale: float = Field(1.0, gt=0, allow_inf_nan=False, strict=True, description="engineering units per count")
    offset: float = Field(0.0, allow_inf_nan=False, strict=True, description="engineering value at raw 0")
    access: Literal["r", "rw"] = Field(description="r (read only) or rw")
    range: tuple[Annotated[float, Strict()], Annotated[float, Strict()]] = Field(
        description="[min, max] in engineering units")
    description: str = Field(min_length=1, description="what the signal is")
    poll_period_s: float | None = Field(None, gt=0, le=60, strict=True, description="overrides the device's period",
                                        json_schema_extra={"unit": "s"})
    initial: float | None = Field(None, allow_inf_nan=False, strict=True,
                                  description="value at power-up in engineering units (default raw 0)")

    @field_validator("range")
    @classmethod
    def _ordered(cls, v: tuple[float, float]) -> tuple[float, float]:
        if not (math.isfinite(v[0]) and math.isfinite(v[1]) and v[0] < v[1]):
            raise ValueError(f"expected [min, max] with min < max, got {list(v)}")
        return v


class Device(BaseModel):
    """One Modbus node behind the gateway."""

    model_config = _strict
    unit_id: int = Field(ge=1, le=247, strict=True, description="Modbus unit id (1..247)")
    description: str = Field(min_length=1, description="what the device is")
    poll_period_s: float = Field(gt=0, le=60, strict=True, description="poll period of its registers",
                                 json_schema_extra={"unit": "s"})
    registers: list[RegisterEntry] = Field(min_length=1, description="the device's signals")


@dataclass(frozen=True)
class MappedSignal:
    """A checked entry bound to its device: what the poller and the emulator use.

    Attributes:
        name: Canonical signal name.
        device: Device key in the map.
        unit_id: Modbus unit id.
        table: ``coil``, ``discrete_input``, ``holding`` or ``input``.
        address: First protocol address.
        count: Number of coils / registers (2 for float32).
        dtype: ``bool``, ``uint16``, ``int16`` or ``float32``.
        unit: Engineering unit.
        si_unit: SI unit inside the program.
        scale: Engineering units per count.
        offset: Engineering value at raw 0.
        writable: Access is ``rw`` (only coils and holding registers).
        lo: Range minimum in engineering units.
        hi: Range maximum in engineering units.
        poll_period_s: Poll period [s].
        word_order: ``big`` or ``little``.
        description: Text from the map.
    """

    name: str
    device: str
    unit_id: int
    table: str
    address: int
    count: int
    dtype: str
    unit: str
    si_unit: str
    scale: float
    offset: float
    writable: bool
    lo: float
    hi: float
    poll_period_s: float
    word_order: Literal["big", "little"]
    description: str
    initial: float | None = None

    @property
    def end(self) -> int:
        """One past the last address."""
        return self.address + self.count

    @property
    def is_bit(self) -> bool:
        """Coil or discrete input."""
        return self.table in ("coil", "discrete_input")

    @property
    def range_si(self) -> tuple[float, float]:
        """Range in SI units."""
        return to_si(self.lo, self.unit, self.si_unit), to_si(self.hi, self.unit, self.si_unit)

    def in_range(self, si_value: float) -> bool:
        """Whether an SI value lies within the range (1e-9 relative slack for unit round trips)."""
        eng = from_si(si_value, self.unit, self.si_unit)
        slack = 1e-9 * max(1.0, abs(self.hi - self.lo))
        return math.isfinite(eng) and self.lo - slack <= eng <= self.hi + slack

    def clamp(self, si_value: float) -> float:
        """The SI value saturated to the range (a sensor at its end of scale)."""
        lo, hi = self.range_si
        return min(max(float(si_value), lo), hi)

    def encode(self, si_value: float) -> list[int] | list[bool]:
        """SI value → coil state or registers.

        Raises:
            ValueError: Not finite or outside the range.
        """
        if not self.in_range(si_value):
            raise ValueError(f"{self.name}: {si_value!r} {self.si_unit} is outside the range "
                             f"[{self.lo:g}, {self.hi:g}] {self.unit}")
        eng = min(max(from_si(si_value, self.unit, self.si_unit), self.lo), self.hi)
        if self.dtype == "bool":
            return [eng >= 0.5]
        raw: float = (eng - self.offset) / self.scale
        if self.dtype != "float32":
            lo, hi = _RAW_LIMITS[self.dtype]
            raw = int(min(max(round(raw), lo), hi))
        return ModbusTcpClient.convert_to_registers(raw, _DATATYPE[self.dtype], word_order=self.word_order)

    def decode(self, values: Sequence[int] | Sequence[bool]) -> float:
        """Coil state or registers (exactly ``count`` of them) → SI value."""
        if self.dtype == "bool":
            eng = 1.0 if values[0] else 0.0
        else:
            raw = ModbusTcpClient.convert_from_registers(
                list(values), _DATATYPE[self.dtype], word_order=self.word_order)
            eng = float(raw) * self.scale + self.offset  # type: ignore[arg-type]
        return to_si(eng, self.unit, self.si_unit)

    def spec(self) -> SignalSpec:
        """The signal-table entry (kind: command if writable, else measured)."""
        return SignalSpec(self.name, self.si_unit, "command" if self.writable else "measured",
                          self.description)


class RegisterMap(BaseModel):
    """The whole register map file.  Build it with :func:`load_register_map`."""

    model_config = _strict
    document: str = Field(min_length=1, description="title of the register map")
    revision: str = Field(min_length=1, description="revision of the register map")
    conventions: Conventions
    transport: Transport
    devices: dict[Annotated[str, StringConstraints(pattern=r"^[a-z][a-z0-9_]*$")], Device] = Field(
        min_length=1, description="device name -> device")
    _signals: dict[str, MappedSignal] | None = PrivateAttr(None)
    _source: str | None = PrivateAttr(None)

    @property
    def source(self) -> str | None:
        """The file the map was loaded from (for provenance), if any."""
        return self._source

    @property
    def signals(self) -> dict[str, MappedSignal]:
        """``{name: MappedSignal}`` in file order.

        Raises:
            ValueError: The map fails the cross-checks (only for maps not built
                by :func:`load_register_map`, which reports them with lines).
        """
        if self._signals is None:
            problems = check_register_map(self)
            if problems:
                raise ValueError(f"{format_path(problems[0][0])}: {problems[0][1]}")
            self._signals = {s.name: s for s in _bind(self)}
        return self._signals

    def signal(self, name: str) -> MappedSignal:
        """One signal by name.

        Raises:
            KeyError: Not in the map (the message lists the names that are).
        """
        try:
            return self.signals[name]
        except KeyError:
            raise KeyError(f"{name!r} is not in the register map; it has: "
                           f"{', '.join(self.signals)}") from None

    def unit_ids(self) -> list[int]:
        """Unit ids of all devices."""
        return [d.unit_id for d in self.devices.values()]

    def specs(self) -> list[SignalSpec]:
        """Signal-table entries for every signal of the map."""
        return [s.spec() for s in self.signals.values()]

    def with_transport(self, **changes: Any) -> "RegisterMap":
        """A copy with some transport fields changed (validated), e.g. ``port=0``."""
        transport = Transport.model_validate({**self.transport.model_dump(), **changes})
        copy = self.model_copy(update={"transport": transport})
        copy._signals, copy._source = self._signals, self._source
        return copy


def _si_unit(entry: RegisterEntry) -> str:
    known = _KNOWN.get(entry.signal)
    return known.unit if known is not None else (entry.si_unit or "")


def _bind(rmap: RegisterMap) -> Iterator[MappedSignal]:
    for dev_name, dev in rmap.devices.items():
        for e in dev.registers:
            yield MappedSignal(
                name=e.signal, device=dev_name, unit_id=dev.unit_id, table=e.table,
                address=e.address, count=_WIDTH[e.type], dtype=e.type, unit=e.unit,
                si_unit=_si_unit(e), scale=e.scale, offset=e.offset, writable=e.access == "rw",
                lo=e.range[0], hi=e.range[1], poll_period_s=e.poll_period_s or dev.poll_period_s,
                word_order=rmap.conventions.word_order, description=e.description,
                initial=e.initial)


Problem = tuple[tuple[Any, ...], str]


def _check_entry(e: RegisterEntry, loc: tuple[Any, ...]) -> list[Problem]:
    """Checks that need only the entry itself."""
    out: list[Problem] = []
    known = _KNOWN.get(e.signal)
    if known is not None and e.si_unit is not None and normalize_unit(e.si_unit) != normalize_unit(known.unit):
        out.append((loc + ("si_unit",), f"{e.signal} is in {known.unit} (drivers/signals.py), not {e.si_unit}"))
    if known is None and e.si_unit is None:
        out.append((loc + ("signal",), f"{e.signal} is not in drivers/signals.py: give its 'si_unit'"))
    si = _si_unit(e)
    try:
        to_si(1.0, e.unit, si)
    except ValueError as exc:
        out.append((loc + ("unit",), f"unit {e.unit!r} does not fit the signal's SI unit {si!r}: {exc}"))
        return out
    if known is not None:
        want = "rw" if known.kind == "command" else "r"
        if e.access != want:
            out.append((loc + ("access",), f"{e.signal} is a {known.kind} signal: access must be {want}"))
    bit_table = e.table in ("coil", "discrete_input")
    if bit_table != (e.type == "bool"):
        out.append((loc + ("type",), f"a {e.table} holds {'bool' if bit_table else 'uint16, int16 or float32'}"
                    f", not {e.type}"))
    if e.access == "rw" and e.table not in ("coil", "holding"):
        out.append((loc + ("access",), f"a {e.table} cannot be written (only coil and holding are rw)"))
    if e.address + _WIDTH[e.type] - 1 > 65535:
        out.append((loc + ("address",), f"a {e.type} needs {_WIDTH[e.type]} registers: "
                    f"address {e.address} runs past the last register 65535"))
    if e.ref is not None:
        prefix, number = int(e.ref[0]), int(e.ref[1:])
        if prefix != _REF_PREFIX[e.table] or number != e.address + 1:
            want_ref = f"{_REF_PREFIX[e.table]}{e.address + 1:0{max(4, len(e.ref) - 1)}d}"
            out.append((loc + ("ref",), f"reference {e.ref} does not match {e.table} address {e.address} "
                        f"(expected {want_ref}: references are 1-based)"))
    if e.type != "bool":
        lo, hi = _RAW_LIMITS[e.type]
        raws = [(v - e.offset) / e.scale for v in e.range]
        if min(raws) < lo - 0.5 or max(raws) > hi + 0.5:
            out.append((loc + ("range",), f"range {list(e.range)} {e.unit} with scale {e.scale:g} and offset "
                        f"{e.offset:g} needs raw values {min(raws):g}..{max(raws):g}, beyond {e.type} "
                        f"({lo:g}..{hi:g})"))
    elif not (0 <= e.range[0] and e.range[1] <= 1):
        out.append((loc + ("range",), "a bool has range [0, 1]"))
    if e.initial is not None and not (e.range[0] <= e.initial <= e.range[1]):
        out.append((loc + ("initial",), f"initial value {e.initial:g} is outside the range {list(e.range)}"))
    return out


def check_register_map(rmap: RegisterMap) -> list[Problem]:
    """Cross-checks the schema cannot express.

    Overlapping addresses in one table of one device, a two-register value at
    the last register, duplicate signal names and unit ids, references that do
    not match the address, units that do not fit the signal, access that does
    not fit the table or the signal's kind, ranges the type cannot hold.

    Returns:
        ``[(path, message)]``; paths as tuples of keys and indices into the file.
    """
    problems: list[Problem] = []
    seen_names: dict[str, tuple[Any, ...]] = {}
    seen_units: dict[int, str] = {}
    for dev_name, dev in rmap.devices.items():
        dloc: tuple[Any, ...] = ("devices", dev_name)
        if dev.unit_id in seen_units:
            problems.append((dloc + ("unit_id",), f"unit id {dev.unit_id} is already used by "
                             f"device '{seen_units[dev.unit_id]}'"))
        seen_units.setdefault(dev.unit_id, dev_name)
        used: dict[tuple[str, int], tuple[str, tuple[Any, ...]]] = {}
        for i, e in enumerate(dev.registers):
            loc = dloc + ("registers", i)
            if e.signal in seen_names:
                problems.append((loc + ("signal",), f"signal {e.signal} appears twice "
                                 f"(first at {format_path(seen_names[e.signal])})"))
            seen_names.setdefault(e.signal, loc)
            problems.extend(_check_entry(e, loc))
            for a in range(e.address, min(e.address + _WIDTH[e.type], 65536)):
                other = used.get((e.table, a))
                if other is not None:
                    problems.append((loc + ("address",), f"{e.table} address {a} of {e.signal} overlaps "
                                     f"{other[0]} ({format_path(other[1])})"))
                    break
                used[(e.table, a)] = (e.signal, loc)
    return problems


def load_register_map(path: str | PathLike[str], *, required: Sequence[str] = STAND_MODBUS_SIGNALS) -> RegisterMap:
    """Read, validate and cross-check a register map file.

    Args:
        path: The YAML file, e.g. ``config/modbus/a7v_zm44_kes.yaml``.
        required: Signals the map must have (default: the stand's, :data:`STAND_MODBUS_SIGNALS`).

    Returns:
        The map, with its signals bound (``rmap.signals``).

    Raises:
        ConfigError: Naming the file, the line and the field: any schema error
            (via :func:`foundation.config_loader.load_model`), the first cross-check
            failure (further ones are listed in the hint), or a signal of
            ``required`` without a register.
    """
    rmap = load_model(path, RegisterMap)
    problems = check_register_map(rmap)
    if problems:
        _, lines = load_yaml(path)
        (loc, message), rest = problems[0], problems[1:]
        hint = ""
        if rest:
            hint = "\n".join([f"{len(rest)} more error(s):"] + [
                f"  {path}:{lines.line(lc)}: {format_path(lc)}: {msg}" for lc, msg in rest[:10]])
        raise ConfigError(str(path), lines.line(loc), format_path(loc), message, hint)
    names = {e.signal for dev in rmap.devices.values() for e in dev.registers}
    missing = [n for n in required if n not in names]
    if missing:
        _, lines = load_yaml(path)
        raise ConfigError(str(path), lines.line(("devices",)), "devices",
                          f"no register for {', '.join(missing)}",
                          f"the stand needs: {', '.join(required)}")
    rmap._source = str(path)
    rmap._signals = {s.name: s for s in _bind(rmap)}
    return rmap
