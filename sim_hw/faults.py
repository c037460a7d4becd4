"""Fault switches of the stand emulator.

A :class:`FaultSwitches` object holds every fault the emulator can inject.
Faults are switched from three places, all ending in the same object:

* config / command line: text specs, one per fault (``rig emulate --fault SPEC``)::

      can_drop=0.1                drop 10 % of the published CAN frames (counted)
      freeze=hst/pressure         the sensor keeps its last value
      bias=hst/pressure:2e5       add 2e5 (SI unit of the signal: Pa) to the sensor
      latency=em/speed:0.02       the sensor reports its value of 0.02 s ago
      modbus_silence              the Modbus server stops answering (clients time out)
      modbus_exception=4          every Modbus request is answered with exception 04
      overpressure                hst/pressure reads FORCED_OVERPRESSURE_FACTOR x the stand's limit
      overspeed                   em/speed reads FORCED_OVERSPEED_FACTOR x the stand's limit
      estop                       the e-stop is pressed (io/estop = 1, the stand goes safe)

  A spec that does not parse raises :class:`foundation.errors.ConfigError` naming
  ``--fault`` and the spec (exit code 2).

* at run time, the DBC's ``TEST_FaultInjection`` frame (id 0x6F0):
  :meth:`FaultSwitches.apply_frame` with the frame's FaultId (value table in
  the DBC: 1 can_drop ... 9 estop, 255 clear all), FaultTarget (index into the
  DBC's target value table, 1 em/speed ... 10 oil/temperature), FaultOn and
  FaultValue (SI).

Sensor faults act on the values the emulator *reports* (CAN and Modbus), not
on the physics: a frozen pressure sensor does not stop the pressure building.
Forced overpressure and overspeed are forced sensor readings too (the
physics is untouched), so the stand's own supervision and the controller's
see the same numbers.

Another stand's emulator subclasses :class:`FaultSwitches` with its own
tables (class attributes ``SENSORS``, ``FLAGS``, ``VALUE_FAULTS``,
``FAULT_IDS``, ``FAULT_TARGETS``, ``FORCED``, ``SWITCHES``, ``EXAMPLES``; see
stands/kes/faults.py); the defaults are the A7V stand's, described above.

Besides its tables (what :meth:`FaultSwitches.filter` works on: the Python
reference path of an emulator), the object keeps its state as arrays for a
compiled iteration (:mod:`sim_hw.emulator_tick`), rewritten under the lock on
every switch: :attr:`FaultSwitches.sensor_state` (a column per sensor of
``SENSORS``, rows :data:`FS_ROWS`: bias, freeze and the value frozen,
latency), :attr:`FaultSwitches.switches` (the attributes named in
``SWITCHES``: a share, 0/1 or a code) and the latency fault's samples
(:attr:`FaultSwitches.history`, a ring per sensor that
:meth:`FaultSwitches.grow_history` doubles when the compiled iteration finds
one half full, so it keeps what the reference's unbounded queue keeps).  The
compiled path keeps the frozen values and the latency samples in the arrays,
the reference in ``freeze`` and ``_history``: one object serves one of the
two paths.

The object is shared between the emulator's receive thread (which switches
faults) and its loop (which applies them); every method takes a lock.
:attr:`FaultSwitches.version` increases on every change so the loop can
notice changes (Modbus switches) without comparing everything.
"""
from __future__ import annotations

import math
import random
import threading
from collections import deque
from typing import Iterable, Mapping

import numpy as np

from foundation.errors import ConfigError

__all__ = ["FaultSwitches", "parse_fault_spec", "FAULT_IDS", "FAULT_TARGETS",
           "FORCED_OVERPRESSURE_FACTOR", "FORCED_OVERSPEED_FACTOR", "SENSORS", "FS_ROWS", "HISTORY_START"]

#: forced readings, as multiples of the stand config's limits
FORCED_OVERPRESSURE_FACTOR = 1.2
FORCED_OVERSPEED_FACTOR = 1.2

#: TEST_FaultId value table of the DBC
FAULT_IDS = {1: "can_drop", 2: "freeze", 3: "bias", 4: "latency", 5: "modbus_silence",
             6: "modbus_exception", 7: "overpressure", 8: "overspeed", 9: "estop", 255: "clear_all"}
#: TEST_FaultTarget value table of the DBC
FAULT_TARGETS = {1: "em/speed", 2: "kes1/speed", 3: "kes2/speed", 4: "hst/pressure",
                 5: "a7v/control_pressure", 6: "a7v/displacement", 7: "a7v/spool_position",
                 8: "a7v/torque", 9: "zm44/torque", 10: "oil/temperature"}
#: sensors a sensor fault may name
SENSORS = tuple(FAULT_TARGETS.values())

_EXAMPLES = ("can_drop=0.1, freeze=hst/pressure, bias=hst/pressure:2e5, latency=em/speed:0.02, "
             "modbus_silence, modbus_exception=4, overpressure, overspeed, estop")
_FLAGS = ("modbus_silence", "overpressure", "overspeed", "estop")
_MODBUS_EXCEPTIONS = (1, 2, 3, 4, 5, 6, 8, 10, 11)
_MAX_LATENCY_S = 5.0
#: rows of :attr:`FaultSwitches.sensor_state` (0/1 flags and SI values, one column per sensor)
FS_ROWS = ("bias_on", "bias", "freeze_on", "frozen_set", "frozen", "latency_on", "delay")
(FS_BIAS_ON, FS_BIAS, FS_FREEZE_ON, FS_FROZEN_SET, FS_FROZEN, FS_LATENCY_ON, FS_DELAY) = range(len(FS_ROWS))
#: samples per sensor the latency rings start with (doubled when one is half full)
HISTORY_START = 1024


def _bad(spec: str, why: str, examples: str = _EXAMPLES) -> ConfigError:
    return ConfigError("<args>", None, "--fault", f"{spec!r}: {why}", f"valid faults: {examples}")


def _number(spec: str, text: str, what: str, examples: str = _EXAMPLES) -> float:
    try:
        v = float(text)
    except ValueError:
        raise _bad(spec, f"{what} must be a number, got {text!r}", examples) from None
    if not math.isfinite(v):
        raise _bad(spec, f"{what} must be finite, got {text!r}", examples)
    return v


def _sensor(spec: str, name: str, sensors: tuple[str, ...] = SENSORS, examples: str = _EXAMPLES) -> str:
    if name not in sensors:
        raise _bad(spec, f"unknown sensor {name!r}; sensors: {', '.join(sensors)}", examples)
    return name


def parse_fault_spec(spec: str, *, sensors: tuple[str, ...] | None = None, flags: tuple[str, ...] | None = None,
                     values: Mapping[str, tuple[float, float]] | None = None,
                     examples: str | None = None) -> tuple[str, str | None, float]:
    """Parse one fault spec into ``(kind, sensor or None, value)``.

    Args:
        spec: The text, e.g. ``"bias=hst/pressure:2e5"``.
        sensors: Sensors a sensor fault may name (default the A7V stand's, :data:`SENSORS`).
        flags: Faults without a value (default the A7V stand's).
        values: Further faults of the form ``kind=number``, with their ``(lowest, highest)`` value.
        examples: The list of valid faults shown in errors.

    Raises:
        ConfigError: Unknown fault, missing or malformed argument, value out
            of range (``--fault`` named as the field).
    """
    if sensors is not None or flags is not None or values or examples is not None:
        return _parse(spec, SENSORS if sensors is None else tuple(sensors), _FLAGS if flags is None else tuple(flags),
                      dict(values or {}), _EXAMPLES if examples is None else examples)
    return _parse(spec, SENSORS, _FLAGS, {}, _EXAMPLES)


def _parse(spec: str, sensors: tuple[str, ...], flags: tuple[str, ...], values: Mapping[str, tuple[float, float]],
           examples: str) -> tuple[str, str | None, float]:
    def bad(why: str) -> ConfigError:
        return _bad(spec, why, examples)

    text = spec.strip()
    kind, eq, arg = text.partition("=")
    kind = kind.strip()
    arg = arg.strip()
    if kind in flags:
        if eq:
            raise bad(f"{kind} takes no value")
        return kind, None, 1.0
    if not eq or not arg:
        if kind in ("can_drop", "freeze", "bias", "latency", "modbus_exception"):
            raise bad(f"{kind} needs a value, e.g. {_example(kind, sensors)}")
        if kind in values:
            raise bad(f"{kind} needs a value within {values[kind][0]:g}..{values[kind][1]:g}, "
                      f"e.g. {kind}={values[kind][1]:g}")
        raise bad(f"unknown fault {kind!r}")
    if kind in values:
        lo, hi = values[kind]
        v = _number(spec, arg, f"the {kind} value", examples)
        if not lo <= v <= hi:
            raise bad(f"the {kind} value must be within {lo:g}..{hi:g}, got {v:g}")
        return kind, None, v
    if kind == "can_drop":
        v = _number(spec, arg, "the drop fraction", examples)
        if not 0.0 <= v <= 1.0:
            raise bad(f"the drop fraction must be within 0..1, got {v:g}")
        return kind, None, v
    if kind == "modbus_exception":
        v = _number(spec, arg, "the exception code", examples)
        if v != int(v) or int(v) not in _MODBUS_EXCEPTIONS:
            raise bad(f"exception code must be one of {_MODBUS_EXCEPTIONS}, got {arg}")
        return kind, None, float(int(v))
    if kind == "freeze":
        return kind, _sensor(spec, arg, sensors, examples), 1.0
    if kind in ("bias", "latency"):
        name, colon, value = arg.partition(":")
        if not colon:
            raise bad(f"{kind} needs SENSOR:VALUE, e.g. {_example(kind, sensors)}")
        sensor = _sensor(spec, name.strip(), sensors, examples)
        v = _number(spec, value.strip(), f"the {kind}", examples)
        if kind == "latency" and not 0.0 <= v <= _MAX_LATENCY_S:
            raise bad(f"the latency must be within 0..{_MAX_LATENCY_S:g} s, got {v:g}")
        return kind, sensor, v
    raise bad(f"unknown fault {kind!r}")


def _example(kind: str, sensors: tuple[str, ...] = SENSORS) -> str:
    if sensors is not SENSORS:
        return {"can_drop": "can_drop=0.1", "freeze": f"freeze={sensors[0]}", "bias": f"bias={sensors[0]}:1",
                "latency": f"latency={sensors[0]}:0.02", "modbus_exception": "modbus_exception=4"}[kind]
    return {"can_drop": "can_drop=0.1", "freeze": "freeze=hst/pressure", "bias": "bias=hst/pressure:2e5",
            "latency": "latency=em/speed:0.02", "modbus_exception": "modbus_exception=4"}[kind]


def load_fault_file(path: str, parse=None) -> list[str]:
    """Fault switches from a YAML file: ``faults: [can_drop=0.1, freeze=hst/pressure, ...]``.

    Every entry is checked with ``parse`` (default :func:`parse_fault_spec`; another
    stand's: e.g. ``KesFaultSwitches.parse``); a bad one is a ConfigError naming the
    file, the entry's line and ``faults[i]``.
    """
    parse = parse_fault_spec if parse is None else parse
    from foundation.config_loader import load_yaml

    data, lines = load_yaml(path)
    extra = set(data) - {"faults"}
    if extra:
        key = sorted(extra)[0]
        raise ConfigError(str(path), lines.line((key,)), key, "unknown key; the file has one list, 'faults'")
    specs = data.get("faults")
    if not isinstance(specs, list):
        raise ConfigError(str(path), lines.root_line, "faults", "expected a list of fault specs")
    for i, spec in enumerate(specs):
        if not isinstance(spec, str):
            kind = {dict: "a mapping", list: "a list", type(None): "nothing"}.get(type(spec), type(spec).__name__)
            raise ConfigError(str(path), lines.line(("faults", i)), f"faults[{i}]",
                              f"a fault spec is a text such as 'freeze=hst/pressure', got {kind} {spec!r}",
                              f"valid faults: {_EXAMPLES}")
        try:
            parse(str(spec))
        except ConfigError as exc:
            raise ConfigError(str(path), lines.line(("faults", i)), f"faults[{i}]", exc.message, exc.hint) from None
    return [str(s) for s in specs]


class FaultSwitches:
    """All fault switches of one emulator (thread-safe).

    Args:
        specs: Fault specs to switch on at start (see the module docstring).
        seed: Seed of the frame-drop random generator (reproducible drops).

    Raises:
        ConfigError: A spec does not parse.
    """

    #: sensors a sensor fault may name
    SENSORS: tuple[str, ...] = SENSORS
    #: faults without a value (on/off)
    FLAGS: tuple[str, ...] = _FLAGS
    #: faults ``kind=number`` beyond the generic ones, with their (lowest, highest) value; see :meth:`value`
    VALUE_FAULTS: Mapping[str, tuple[float, float]] = {}
    #: TEST_FaultId and TEST_FaultTarget value tables of the DBC
    FAULT_IDS: Mapping[int, str] = FAULT_IDS
    FAULT_TARGETS: Mapping[int, str] = FAULT_TARGETS
    #: forced readings: flag -> (the sensor it forces, which limit of :meth:`filter` scales it, the factor)
    FORCED: Mapping[str, tuple[str, str, float]] = {
        "overpressure": ("hst/pressure", "pressure_limit", FORCED_OVERPRESSURE_FACTOR),
        "overspeed": ("em/speed", "speed_limit", FORCED_OVERSPEED_FACTOR)}
    #: the switches kept in :attr:`switches` for a compiled iteration (attributes of this object)
    SWITCHES: tuple[str, ...] = ("can_drop", "modbus_silence", "modbus_exception", "overpressure", "overspeed",
                                 "estop")
    #: the valid faults, for error messages
    EXAMPLES: str = _EXAMPLES

    @classmethod
    def parse(cls, spec: str) -> tuple[str, str | None, float]:
        """:func:`parse_fault_spec` with this class's tables."""
        if cls.SENSORS is SENSORS and cls.FLAGS is _FLAGS and not cls.VALUE_FAULTS:
            return parse_fault_spec(spec)
        return parse_fault_spec(spec, sensors=cls.SENSORS, flags=cls.FLAGS, values=cls.VALUE_FAULTS,
                                examples=cls.EXAMPLES)

    def __init__(self, specs: Iterable[str] = (), *, seed: int | None = None) -> None:
        self._lock = threading.Lock()
        #: held by a compiled iteration while it reads and writes the arrays
        self.lock = self._lock
        n = len(self.SENSORS)
        self.sensor_state = np.zeros((len(FS_ROWS), n))
        self.switches = np.zeros(len(self.SWITCHES))
        #: latency samples: ``history[0, i]`` times [s], ``history[1, i]`` values of sensor ``i``, a ring;
        #: ``history_pos[0, i]`` the oldest sample's slot, ``history_pos[1, i]`` the samples kept
        self.history = np.zeros((2, n, HISTORY_START))
        self.history_pos = np.zeros((2, n), dtype=np.int64)
        self._rng = random.Random(seed)
        self.version = 0
        self.can_drop = 0.0
        self.freeze: dict[str, float | None] = {}
        self.bias: dict[str, float] = {}
        self.latency: dict[str, float] = {}
        self._history: dict[str, deque[tuple[float, float]]] = {}
        self.modbus_silence = False
        self.modbus_exception = 0
        self.overpressure = False
        self.overspeed = False
        self.estop = False
        for flag in self.FLAGS:
            setattr(self, flag, False)
        self.values: dict[str, float] = {}
        parsed = [self.parse(s) for s in specs]  # all or nothing
        for kind, target, value in parsed:
            self.set(kind, True, target, value)

    # ------------------------------------------------------------------ switching
    def set(self, kind: str, on: bool, target: str | None = None, value: float = 1.0) -> None:
        """Switch one fault on or off (``kind`` as in the specs, or ``clear_all``).

        Raises:
            ValueError: Unknown kind, or a sensor fault without a known target.
        """
        with self._lock:
            refreeze = kind == "freeze" and on and target not in self.freeze   # the reference: setdefault(None)
            self._set(kind, on, target, value)
            self._sync_arrays(target if refreeze else None)
            self.version += 1

    def _sync_arrays(self, refrozen: str | None) -> None:
        """The arrays as the tables say now (``refrozen``: a sensor frozen anew takes its next value)."""
        st = self.sensor_state
        for i, name in enumerate(self.SENSORS):
            st[FS_BIAS_ON, i] = 1.0 if name in self.bias else 0.0
            st[FS_BIAS, i] = self.bias.get(name, 0.0)
            frozen = name in self.freeze
            st[FS_FREEZE_ON, i] = 1.0 if frozen else 0.0
            if not frozen or name == refrozen:
                st[FS_FROZEN_SET, i] = 0.0                                  # frozen at the next value seen
            lat = name in self.latency
            st[FS_LATENCY_ON, i] = 1.0 if lat else 0.0
            st[FS_DELAY, i] = self.latency.get(name, 0.0)
            if not lat:
                self.history_pos[:, i] = 0                                   # the reference: _history.pop
        for j, name in enumerate(self.SWITCHES):
            self.switches[j] = float(getattr(self, name))

    def grow_history(self) -> None:
        """Double the latency rings (a compiled iteration asks when one is half full), samples kept in order."""
        with self._lock:
            old, pos = self.history, self.history_pos
            cap = old.shape[2]
            new = np.zeros((2, old.shape[1], 2 * cap))
            for i in range(old.shape[1]):
                first, count = int(pos[0, i]), int(pos[1, i])
                new[:, i, :count] = old[:, i, (first + np.arange(count)) % cap]
                pos[0, i] = 0
            self.history = new

    def _set(self, kind: str, on: bool, target: str | None, value: float) -> None:
        if kind == "clear_all":
            self.can_drop, self.modbus_exception = 0.0, 0
            self.freeze.clear(), self.bias.clear(), self.latency.clear(), self._history.clear()
            self.modbus_silence = self.overpressure = self.overspeed = self.estop = False
            for flag in self.FLAGS:
                setattr(self, flag, False)
            self.values.clear()
        elif kind == "can_drop":
            self.can_drop = min(max(float(value), 0.0), 1.0) if on else 0.0
        elif kind in ("freeze", "bias", "latency"):
            if target not in self.SENSORS:
                raise ValueError(f"{kind}: unknown sensor {target!r}")
            table = getattr(self, kind)
            if not on:
                table.pop(target, None)
                if kind == "latency":
                    self._history.pop(target, None)
            elif kind == "freeze":
                table.setdefault(target, None)   # frozen at the next value seen
            elif kind == "latency":
                table[target] = min(max(float(value), 0.0), _MAX_LATENCY_S)
            else:
                table[target] = float(value)
        elif kind == "modbus_exception":
            self.modbus_exception = int(value) if on else 0
        elif kind in self.FLAGS:
            setattr(self, kind, bool(on))
        elif kind in self.VALUE_FAULTS:
            lo, hi = self.VALUE_FAULTS[kind]
            if on:
                self.values[kind] = min(max(float(value), lo), hi)
            else:
                self.values.pop(kind, None)
        else:
            raise ValueError(f"unknown fault {kind!r}")

    def apply_spec(self, spec: str) -> None:
        """Switch on the fault of one spec (ConfigError if it does not parse)."""
        kind, target, value = self.parse(spec)
        self.set(kind, True, target, value)

    def apply_frame(self, values: Mapping[str, float]) -> str:
        """Apply a decoded TEST_FaultInjection frame.

        Args:
            values: ``{"test/fault_id", "test/fault_target", "test/fault_on", "test/fault_value"}``.

        Returns:
            A short description of what was switched (for the log).

        Raises:
            ValueError: Unknown fault id, or a sensor fault with an unknown target.
        """
        fid = int(values["test/fault_id"])
        if fid == 0:
            return "none"
        kind = self.FAULT_IDS.get(fid)
        if kind is None:
            raise ValueError(f"unknown TEST_FaultId {fid}")
        target = self.FAULT_TARGETS.get(int(values["test/fault_target"]))
        on = bool(values["test/fault_on"])
        value = float(values["test/fault_value"])
        if kind == "modbus_exception" and on and int(value) not in _MODBUS_EXCEPTIONS:
            raise ValueError(f"modbus_exception: code {value:g} is not a Modbus exception code")
        self.set(kind, on, target, value)
        return f"{kind}{'' if target is None else ' ' + target} {'on' if on else 'off'}" + (
            f" ({value:g})" if (kind in ("can_drop", "bias", "latency", "modbus_exception")
                                or kind in self.VALUE_FAULTS) and on else "")

    def value(self, kind: str) -> float:
        """The value of a ``VALUE_FAULTS`` fault that is on, else 0 (healthy)."""
        return self.values.get(kind, 0.0)

    # ------------------------------------------------------------------ applying
    def drop_frame(self) -> bool:
        """Whether the next published frame is to be dropped (draws a random number)."""
        p = self.can_drop
        return p > 0.0 and (p >= 1.0 or self._rng.random() < p)

    def filter(self, t: float, values: dict[str, float], *, pressure_limit: float = math.inf,
               speed_limit: float = math.inf) -> dict[str, float]:
        """Apply the sensor faults to measured values, in place.

        Order: latency (the value of ``latency`` seconds ago), freeze (the
        first value seen after switching on), bias, then the forced readings.

        Args:
            t: Time of the values [s] (monotonic, e.g. model time).
            values: ``{sensor: SI value}``; sensors missing from it are skipped.
            pressure_limit: The stand's pressure limit [Pa] (forced overpressure).
            speed_limit: The stand's speed limit [rad/s] (forced overspeed; the EM's on the A7V
                stand, the rotor's overspeed trip on the KES stand, see :attr:`FORCED`).

        Returns:
            ``values``.
        """
        with self._lock:
            for name, delay in self.latency.items():
                if name not in values:
                    continue
                hist = self._history.setdefault(name, deque())
                hist.append((t, values[name]))
                while len(hist) > 1 and hist[1][0] <= t - delay + 1e-9:   # 1 ns slack for float times
                    hist.popleft()
                values[name] = hist[0][1]
            for name, frozen in self.freeze.items():
                if name in values:
                    if frozen is None:
                        self.freeze[name] = values[name]
                    else:
                        values[name] = frozen
            for name, b in self.bias.items():
                if name in values:
                    values[name] += b
            limits = {"pressure_limit": pressure_limit, "speed_limit": speed_limit}
            for flag, (sensor, limit, factor) in self.FORCED.items():
                if getattr(self, flag, False) and sensor in values:
                    values[sensor] = factor * limits[limit]
        return values

    def describe(self) -> dict[str, object]:
        """The switches that are on, as a JSON-friendly dict."""
        with self._lock:
            out: dict[str, object] = {}
            if self.can_drop:
                out["can_drop"] = self.can_drop
            if self.freeze:
                out["freeze"] = sorted(self.freeze)
            if self.bias:
                out["bias"] = dict(self.bias)
            if self.latency:
                out["latency"] = dict(self.latency)
            if self.modbus_exception:
                out["modbus_exception"] = self.modbus_exception
            for flag in self.FLAGS:
                if getattr(self, flag):
                    out[flag] = True
            out.update(self.values)
            return out
