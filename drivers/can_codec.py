"""The stand's CAN contract: DBC frames <-> canonical signals in SI units.

:class:`CanCodec` loads a DBC file once with cantools and maps every DBC
signal to a canonical ``node/quantity`` name of drivers/signals.py.  The DBC
carries the mapping itself, in each signal's comment::

    CM_ SG_ 256 STAND_EM_Speed "signal: em/speed; EM / A7V shaft speed, ...";
    CM_ SG_ 256 STAND_Speeds_Counter "counter: 4-bit rolling counter, ...";

A ``signal:`` comment names the canonical signal; a ``counter:`` comment marks
the frame's rolling counter, which :meth:`CanCodec.encode` takes and
:meth:`CanCodec.decode` returns separately from the values.  The DBC unit of
a signal ("rpm", "bar", "mm", "Nm", "degC", "-") is converted to the SI unit
of the signal table by foundation.units, so callers only see SI (rad/s, Pa, m, N·m,
K).  Canonical names that are not in the signal table (stand status, fault
flags, the test harness) must be dimensionless.

Encoding and decoding are done by cantools, never by hand.  Ranges are
checked explicitly before encoding (a value more than half a bit outside the
DBC's ``[min|max]`` is a ``ValueError`` naming the signal; within half a bit
it is rounded to the limit), and the loader checks that every range fits the
signal's raw bits, so cantools' unchecked (fast) encoder cannot wrap around.

>>> codec = CanCodec("config/can/a7v_zm44_kes.dbc")            # doctest: +SKIP
>>> msg = codec.encode("STAND_Speeds", {"em/speed": 157.0,      # doctest: +SKIP
...                    "kes1/speed": 0.0, "kes2/speed": 52.3}, counter=7)
>>> codec.decode(msg)                                            # doctest: +SKIP
('STAND_Speeds', {'em/speed': 157.0..., ...}, 7)
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import can
import cantools

from drivers.signals import A7V_ZM44_KES_SIGNALS, SignalSpec
from foundation.errors import ConfigError, DriverError
from foundation.units import accepted_units, normalize_unit, to_si

__all__ = ["CanCodec", "CanSignal", "DecodeError"]

_SIGNAL_TAG = re.compile(r"\s*signal:\s*(?P<name>[^;\s]+)\s*(?:;|$)")
_COUNTER_TAG = re.compile(r"\s*counter\s*(?::|;|$)")
_CANONICAL = re.compile(r"[a-z][a-z0-9_]*/[a-z][a-z0-9_]*\Z")
_LINE = re.compile(r"\bline (\d+)")
_IN_MESSAGE = re.compile(r"\bin message (\w+)")
_BO = re.compile(r"^BO_\s+(-?\w+)\s+(\w+)\s*:")
_STATEMENT = re.compile(r"\b(VAL_|SIG_VALTYPE_|BA_|CM_|SG_MUL_VAL_|BA_DEF_|BA_DEF_DEF_)\s+(\"?[\w ]+?\"?)(?:\"|;|$)")
_QUOTED = re.compile(r"""^(?:DBC: )?"?'(\w+)'"?$""")

#: The stand's CAN contract: canonical signal -> (the frame it is expected in, the node that sends it).
#: A DBC loaded for the default signal table must carry all of them (sent by that node, in a
#: cyclic frame for STAND and RIG), or the emulator and the controller would start and miss a
#: signal at run time.  The test harness frame may be left out as a whole, not in part.
STAND_CAN_SIGNALS: dict[str, tuple[str, str]] = {
    **{n: ("STAND_Speeds", "STAND") for n in ("em/speed", "kes1/speed", "kes2/speed")},
    **{n: ("STAND_Pressures", "STAND") for n in ("hst/pressure", "a7v/control_pressure")},
    **{n: ("STAND_A7V", "STAND") for n in ("a7v/displacement", "a7v/spool_position")},
    **{n: ("STAND_Torques", "STAND") for n in ("a7v/torque", "zm44/torque")},
    "oil/temperature": ("STAND_Temperatures", "STAND"),
    **{n: ("STAND_Status", "STAND") for n in (
        "stand/state", "stand/fault_overpressure", "stand/fault_overspeed", "stand/fault_estop",
        "stand/fault_heartbeat_lost", "stand/fault_sensor")},
    **{n: ("RIG_Command", "RIG") for n in (
        "a7v/displacement_setpoint", "valve/relief_setpoint", "valve/relief_active")},
    "rig/heartbeat": ("RIG_Heartbeat", "RIG"),
    **{n: ("TEST_FaultInjection", "TEST") for n in (
        "test/fault_id", "test/fault_target", "test/fault_on", "test/fault_value")},
}
#: frames the emulator and the controller use by name
STAND_CAN_FRAMES = ("RIG_Command", "RIG_Heartbeat", "STAND_Status")
#: frames that may be left out (a lab DBC without the emulator's test harness); if present, complete
OPTIONAL_CAN_FRAMES = ("TEST_FaultInjection",)
_SG = re.compile(r"^\s+SG_\s+(\w+)")


class DecodeError(DriverError):
    """A received frame does not fit the DBC (unknown id, wrong length, not a data frame).

    Attributes:
        frame_id: The frame's arbitration id.
        length: Its data length in bytes.
    """

    def __init__(self, message: str, frame_id: int = -1, length: int = -1) -> None:
        super().__init__(message)
        self.frame_id = frame_id
        self.length = length

    def __reduce__(self) -> tuple[Any, ...]:
        return (type(self), (str(self), self.frame_id, self.length))


@dataclass(frozen=True)
class CanSignal:
    """One DBC signal as the program sees it.

    Attributes:
        canonical: Canonical name, e.g. ``"em/speed"``.
        frame: DBC message name.
        dbc_name: DBC signal name.
        unit: Unit written in the DBC (``"rpm"``).
        si_unit: Unit of the program (``"rad/s"``).
        minimum_si: Lowest encodable value [si_unit].
        maximum_si: Highest encodable value [si_unit].
        resolution_si: One bit [si_unit]; 0 for float signals.
        is_float: IEEE float signal (SIG_VALTYPE_).
        choices: Value table, raw value -> text (empty if none).
        scale_si: SI per DBC unit (si = dbc * scale_si + offset_si).
        offset_si: See ``scale_si`` [si_unit].
    """

    canonical: str
    frame: str
    dbc_name: str
    unit: str
    si_unit: str
    minimum_si: float
    maximum_si: float
    resolution_si: float
    is_float: bool
    choices: Mapping[int, str] = field(default_factory=dict)
    scale_si: float = 1.0
    offset_si: float = 0.0
    _min_dbc: float = field(default=0.0, repr=False)
    _max_dbc: float = field(default=0.0, repr=False)
    _tol_dbc: float = field(default=0.0, repr=False)


@dataclass(frozen=True)
class _Frame:
    name: str
    frame_id: int
    is_extended: bool
    is_fd: bool
    length: int
    cycle_time_s: float | None
    senders: tuple[str, ...]
    message: Any
    signals: tuple[CanSignal, ...]
    counter: str | None
    counter_modulus: int
    keys: frozenset[str] = frozenset()
    #: per signal: canonical, dbc name, scale_si, offset_si, min, max, tolerance (DBC units)
    plan: tuple[tuple[str, str, float, float, float, float, float], ...] = ()


def _raw_range(sig: Any) -> tuple[float, float]:
    """Physical range the signal's raw bits can hold (DBC units)."""
    if sig.is_float:
        big = 3.4e38 if sig.length == 32 else 1.7e308
        return (-big, big)
    lo_raw, hi_raw = (-(2 ** (sig.length - 1)), 2 ** (sig.length - 1) - 1) if sig.is_signed else (0, 2**sig.length - 1)
    a, b = lo_raw * sig.scale + sig.offset, hi_raw * sig.scale + sig.offset
    return (min(a, b), max(a, b))


class CanCodec:
    """Encode and decode the stand's frames in canonical names and SI units.

    Args:
        path: The DBC file (e.g. ``config/can/a7v_zm44_kes.dbc``).
        specs: The signal table whose names and SI units the DBC maps to;
            default the A7V/ZM44 + KES stand of drivers/signals.py.

        required: Canonical signal -> (expected frame, sending node) the DBC must
            carry; default :data:`STAND_CAN_SIGNALS` for the default signal table,
            none otherwise.

    Raises:
        ConfigError: The file is missing or not a valid DBC (with the line
            always, the field except for syntax errors), or a signal has no
            ``signal:``/``counter:`` comment, an unknown canonical name, a unit
            that does not fit the signal, a range its bits cannot hold or that
            holds one value, or a name used twice; a frame longer than 8 bytes,
            sent by an unknown node, with a negative cycle time, or whose name or
            id is used twice; or the stand's contract (``required``) is not met.
    """

    def __init__(self, path: str | Path, specs: Iterable[SignalSpec] = A7V_ZM44_KES_SIGNALS,
                 required: Mapping[str, tuple[str, str]] | None = None) -> None:
        self.path = Path(path)
        try:
            raw = self.path.read_bytes()
        except OSError as exc:
            raise ConfigError(self.path, None, "", f"cannot read the DBC file: {exc.strerror or exc}") from exc
        text = raw.decode("utf-8", errors="replace")
        self._text_lines = text.splitlines()
        self._lines = self._index_lines(text)
        try:
            raw.decode("cp1252")             # cantools' encoding of DBC files
        except UnicodeDecodeError as exc:
            line = raw[: exc.start].count(b"\n") + 1
            raise ConfigError(self.path, line, self._statement_at(line),
                              f"not a valid DBC file: byte 0x{raw[exc.start]:02x} is not cp1252 text") from None
        try:
            self.db = cantools.database.load_file(self.path, database_format="dbc", strict=True)
        except Exception as exc:  # cantools raises parser, format and value errors
            detail = " ".join(str(exc).split())
            line = _LINE.search(detail)
            where = _IN_MESSAGE.search(detail)
            name = where.group(1) if where else ""
            number = int(line.group(1)) if line else self._lines.get((name,))
            if number is None:           # e.g. "unused VAL_ entries in DBC: VAL_ 16 X", KeyError 'BusType'
                number, name, detail = self._locate(detail)
            raise ConfigError(self.path, number, name, f"not a valid DBC file: {detail}") from exc
        if not self.db.messages:
            raise ConfigError(self.path, self._lines.get(("BU_",), 1), "BO_",
                              "the DBC file defines no messages (BO_)")
        self._specs = {s.name: s for s in specs}
        self._frames: dict[str, _Frame] = {}
        self._by_id: dict[tuple[int, bool], _Frame] = {}
        self._signals: dict[str, CanSignal] = {}
        self.nodes: tuple[str, ...] = tuple(node.name for node in self.db.nodes)
        for message in self.db.messages:
            frame = self._load_frame(message)
            if frame.name in self._frames:
                raise self._error(frame.name, None, f"a second message named {frame.name}")
            other = self._by_id.get((frame.frame_id, frame.is_extended))
            if other is not None:
                raise self._error(frame.name, None, f"frame id 0x{frame.frame_id:X} is already used by {other.name}")
            self._frames[frame.name] = frame
            self._by_id[(frame.frame_id, frame.is_extended)] = frame
        if required is None and specs is A7V_ZM44_KES_SIGNALS:
            required = STAND_CAN_SIGNALS
        self._check_contract(required or {})
    # ----------------------------------------------------------------- loading
    @staticmethod
    def _index_lines(text: str) -> dict[tuple[str, ...], int]:
        """Line numbers of ``BO_`` and ``SG_`` definitions (and ``BU_``), for error messages."""
        lines: dict[tuple[str, ...], int] = {}
        current = ""
        for number, line in enumerate(text.splitlines(), start=1):
            if line.startswith("BU_") and ("BU_",) not in lines:
                lines[("BU_",)] = number
            bo = _BO.match(line)
            if bo:
                current = bo.group(2)
                lines[(current,)] = number
                lines.setdefault(("#" + bo.group(1),), number)     # by frame id, for VAL_ and friends
                continue
            sg = _SG.match(line)
            if sg and current:
                lines[(current, sg.group(1))] = number
            elif line.strip() and not line[0].isspace():
                current = ""
        return lines

    def _statement_at(self, line: int) -> str:
        """The message (``BO_``) or signal a line belongs to, else its keyword: a field for errors."""
        for key, number in self._lines.items():
            if number == line and key != ("BU_",) and not key[0].startswith("#"):
                return ".".join(key)
        text = self._text_lines[line - 1] if 1 <= line <= len(self._text_lines) else ""
        return text.split()[0].rstrip(":") if text.split() else ""

    def _locate(self, detail: str) -> tuple[int, str, str]:
        """Line, field and message for a cantools error that names no line."""
        quoted = _QUOTED.match(detail.strip())
        if quoted:                       # KeyError of an attribute (BA_) without definition (BA_DEF_)
            attr = quoted.group(1)
            for number, text in enumerate(self._text_lines, start=1):
                if re.match(rf'BA_\s+"{re.escape(attr)}"', text):
                    return number, attr, f"attribute '{attr}' is set (BA_) but never defined (BA_DEF_)"
        m = re.search(r"\b(VAL_|SIG_VALTYPE_)\s+(\d+)\s+(\w+)", detail)
        if m:
            pattern = re.compile(rf"^\s*{m.group(1)}\s+{m.group(2)}\s+{re.escape(m.group(3))}\b")
            for number, text in enumerate(self._text_lines, start=1):
                if pattern.match(text):
                    frame = next((k[0] for k, n in self._lines.items() if len(k) == 1 and not k[0].startswith("#")
                                  and n == self._lines.get(("#" + m.group(2),))), m.group(2))
                    return number, f"{frame}.{m.group(3)}", (
                        f"{detail} (no signal {m.group(3)} in the message with id {m.group(2)})")
        return 1, "", detail

    def _check_contract(self, required: Mapping[str, tuple[str, str]]) -> None:
        """Every signal the stand needs is there, in a frame its node sends; named frames exist."""
        first_bo = min((n for k, n in self._lines.items() if len(k) == 1 and k != ("BU_",)), default=1)  # noqa: E501
        if required is STAND_CAN_SIGNALS:
            for frame in STAND_CAN_FRAMES:
                if frame not in self._frames:
                    raise ConfigError(self.path, first_bo, frame,
                                      f"the stand's message {frame} is missing",
                                      "the emulator and the controller use it by name")
        for canonical, (frame, sender) in required.items():
            sig = self._signals.get(canonical)
            if sig is None and frame in OPTIONAL_CAN_FRAMES and frame not in self._frames:
                continue
            line = self._lines.get((frame,), first_bo)
            if sig is None:
                raise ConfigError(self.path, line, frame, f"no signal carries {canonical} "
                                  f"(expected in {frame}, sent by {sender})",
                                  f'add it with a comment CM_ SG_ <id> <name> "signal: {canonical}; ..."')
            senders = self._frames[sig.frame].senders
            if sender not in senders:
                raise self._error(sig.frame, sig.dbc_name, f"{canonical} must be sent by {sender}, "
                                  f"{sig.frame} is sent by {', '.join(senders) or 'no node'}")
            if sender in ("STAND", "RIG") and not self._frames[sig.frame].cycle_time_s:
                raise self._error(sig.frame, None, f"{sig.frame} carries {canonical} but has no cycle time",
                                  f'the stand\'s frames are cyclic: BA_ "GenMsgCycleTime" BO_ '
                                  f"{self._frames[sig.frame].frame_id} <ms>;")

    def _error(self, message_name: str, signal_name: str | None, text: str, hint: str = "") -> ConfigError:
        key = (message_name,) if signal_name is None else (message_name, signal_name)
        where = message_name if signal_name is None else f"{message_name}.{signal_name}"
        return ConfigError(self.path, self._lines.get(key), where, text, hint)

    def _load_frame(self, message: Any) -> _Frame:
        name = message.name
        if message.is_multiplexed():
            raise self._error(name, None, "multiplexed messages are not supported by the rig codec")
        if not message.is_fd and not 0 < message.length <= 8:
            raise self._error(name, None, f"a classic CAN frame has 1 to 8 data bytes, not {message.length}")
        for node in message.senders:
            if node not in self.nodes:
                raise self._error(name, None, f"sender {node!r} is not a node of the DBC (BU_: "
                                  f"{' '.join(self.nodes)})")
        if message.cycle_time is not None and not message.cycle_time >= 0:
            raise self._error(name, None, f"cycle time {message.cycle_time} ms is negative (GenMsgCycleTime)")
        counter: str | None = None
        signals: list[CanSignal] = []
        for sig in message.signals:
            comment = sig.comment or ""
            if _COUNTER_TAG.match(comment):
                if counter is not None:
                    raise self._error(name, sig.name, f"second counter in the message (first: {counter})")
                if sig.is_float or sig.is_signed or sig.scale != 1 or sig.offset != 0:
                    raise self._error(name, sig.name, "a counter must be an unsigned integer with scale 1, offset 0")
                lo = 0 if sig.minimum is None else sig.minimum
                hi = 2 ** sig.length - 1 if sig.maximum is None else sig.maximum
                if not 0 <= lo < hi <= 2 ** sig.length - 1:
                    raise self._error(name, sig.name, f"counter range [{lo:g}|{hi:g}] does not fit its "
                                      f"{sig.length} bits [0|{2 ** sig.length - 1}]")
                counter = sig.name
                continue
            tag = _SIGNAL_TAG.match(comment)
            if tag is None:
                raise self._error(
                    name, sig.name, "comment does not name the canonical signal",
                    f"expected: CM_ SG_ {message.frame_id} {sig.name} \"signal: node/quantity; description\"; "
                    f"or \"counter: ...\" for the rolling counter (got {comment!r})",
                )
            signals.append(self._load_signal(message, sig, tag.group("name")))
        cycle = message.cycle_time
        return _Frame(
            name=name,
            frame_id=message.frame_id,
            is_extended=bool(message.is_extended_frame),
            is_fd=bool(message.is_fd),
            length=message.length,
            cycle_time_s=cycle / 1000.0 if cycle else None,
            senders=tuple(message.senders),
            message=message,
            signals=tuple(signals),
            counter=counter,
            counter_modulus=2 ** message.get_signal_by_name(counter).length if counter else 1,
            keys=frozenset(s.canonical for s in signals),
            plan=tuple((s.canonical, s.dbc_name, s.scale_si, s.offset_si, s._min_dbc, s._max_dbc, s._tol_dbc)
                       for s in signals),
        )

    def _load_signal(self, message: Any, sig: Any, canonical: str) -> CanSignal:
        name = message.name
        if not _CANONICAL.match(canonical):
            raise self._error(name, sig.name, f"canonical name {canonical!r} is not of the form node/quantity")
        if canonical in self._signals:
            first = self._signals[canonical]
            raise self._error(name, sig.name, f"canonical name {canonical!r} already used by {first.frame}.{first.dbc_name}")
        unit = (sig.unit or "").strip()
        spec = self._specs.get(canonical)
        if spec is not None:
            si_unit = spec.unit
        elif normalize_unit(unit) in ("", "-"):
            si_unit = "-"
        else:
            raise self._error(
                name, sig.name, f"{canonical!r} is not in the signal table, so it must be dimensionless (got unit {unit!r})",
                "add it to drivers/signals.py, or use the unit '-'",
            )
        try:
            offset_si = to_si(0.0, unit, si_unit)
            scale_si = to_si(1.0, unit, si_unit) - offset_si
        except ValueError:
            raise self._error(
                name, sig.name, f"unit {unit!r} does not fit {canonical} [{si_unit}]",
                f"accepted units: {', '.join(accepted_units(si_unit))}",
            ) from None
        raw_lo, raw_hi = _raw_range(sig)
        lo = raw_lo if sig.minimum is None else float(sig.minimum)
        hi = raw_hi if sig.maximum is None else float(sig.maximum)
        resolution = 0.0 if sig.is_float else abs(float(sig.scale))
        slack = 1e-9 * max(1.0, abs(raw_lo), abs(raw_hi))
        if lo > hi or lo < raw_lo - slack or hi > raw_hi + slack:
            raise self._error(
                name, sig.name, f"range [{lo:g}|{hi:g}] {unit} does not fit the signal's raw bits "
                f"({sig.length} bit, scale {sig.scale:g}, offset {sig.offset:g}: [{raw_lo:g}|{raw_hi:g}])",
            )
        if sig.is_float and sig.length not in (32, 64):
            raise self._error(name, sig.name, f"a float signal has 32 or 64 bits, not {sig.length}")
        if not sig.is_float and hi - lo < resolution * (1 - 1e-9):
            raise self._error(
                name, sig.name, f"range [{lo:g}|{hi:g}] {unit} holds a single value at {sig.scale:g} "
                f"{unit} per bit", "write the signal's real range ([0|0] means: whatever the bits hold)")
        tol = 0.5 * resolution if resolution else 1e-6 * max(1.0, abs(lo), abs(hi))
        si_bounds = sorted((lo * scale_si + offset_si, hi * scale_si + offset_si))
        out = CanSignal(
            canonical=canonical, frame=name, dbc_name=sig.name, unit=unit, si_unit=si_unit,
            minimum_si=si_bounds[0], maximum_si=si_bounds[1], resolution_si=resolution * abs(scale_si),
            is_float=bool(sig.is_float), choices={int(k): str(v) for k, v in (sig.choices or {}).items()}, scale_si=scale_si, offset_si=offset_si,
            _min_dbc=lo, _max_dbc=hi, _tol_dbc=tol,
        )
        self._signals[canonical] = out
        return out

    # ------------------------------------------------------------------ lookup
    def _frame(self, frame_name: str) -> _Frame:
        try:
            return self._frames[frame_name]
        except KeyError:
            raise ValueError(f"{self.path}: no frame {frame_name!r}; frames: {', '.join(self._frames)}") from None

    def frame_names(self) -> list[str]:
        """All frame (DBC message) names, in file order."""
        return list(self._frames)

    def frames_from(self, node: str) -> list[str]:
        """Names of the frames a node sends (``"STAND"``, ``"RIG"``, ``"TEST"``).

        Raises:
            ValueError: The DBC has no such node.
        """
        if node not in self.nodes:
            raise ValueError(f"{self.path}: no node {node!r}; nodes: {', '.join(self.nodes)}")
        return [f.name for f in self._frames.values() if node in f.senders]

    def cycle_time_s(self, frame_name: str) -> float | None:
        """The frame's ``GenMsgCycleTime`` in seconds; ``None`` for event frames."""
        return self._frame(frame_name).cycle_time_s

    def frame_id(self, frame_name: str) -> int:
        """The frame's arbitration id."""
        return self._frame(frame_name).frame_id

    def frame_signals(self, frame_name: str) -> list[str]:
        """Canonical names carried by a frame (the counter not included)."""
        return [s.canonical for s in self._frame(frame_name).signals]

    def counter_modulus(self, frame_name: str) -> int:
        """Where the frame's rolling counter wraps (16 for 4 bits; 1 if it has none)."""
        return self._frame(frame_name).counter_modulus

    def signals(self) -> list[tuple[str, str]]:
        """Every mapped signal as ``(canonical name, frame name)``."""
        return [(s.canonical, s.frame) for s in self._signals.values()]

    def signal(self, canonical: str) -> CanSignal:
        """The DBC signal carrying ``canonical`` (range, resolution, units).

        Raises:
            KeyError: No frame carries it.
        """
        try:
            return self._signals[canonical]
        except KeyError:
            raise KeyError(f"{self.path}: no DBC signal maps to {canonical!r}") from None

    # -------------------------------------------------------------- the wire
    def encode(self, frame_name: str, values_si: Mapping[str, float], counter: int = 0) -> can.Message:
        """Build a frame from SI values.

        Args:
            frame_name: DBC message name, e.g. ``"RIG_Command"``.
            values_si: ``{canonical name: SI value}`` for exactly the frame's
                signals (:meth:`frame_signals`).
            counter: Rolling counter; taken modulo :meth:`counter_modulus`.

        Returns:
            A :class:`can.Message` with the frame's id and data (timestamp 0;
            the bus stamps it).

        Raises:
            ValueError: Unknown frame, a missing or unexpected signal, a value
                that is not finite or lies outside the DBC range (the message
                names the signal and the range in both units).
        """
        frame = self._frame(frame_name)
        if values_si.keys() != frame.keys:
            self._raise_keys(frame, values_si)
        data: dict[str, float | int] = {}
        for canonical, dbc_name, scale, offset, lo, hi, tol in frame.plan:
            try:
                dbc_value = (values_si[canonical] - offset) / scale
            except TypeError:
                self._raise_range(frame, canonical, values_si[canonical])
            if not lo - tol <= dbc_value <= hi + tol:  # also False for NaN
                self._raise_range(frame, canonical, values_si[canonical])
            data[dbc_name] = lo if dbc_value < lo else hi if dbc_value > hi else dbc_value
        if frame.counter is not None:
            data[frame.counter] = int(counter) % frame.counter_modulus
        payload = frame.message.encode(data, scaling=True, padding=False, strict=False)
        return can.Message(
            arbitration_id=frame.frame_id, is_extended_id=frame.is_extended, is_fd=frame.is_fd,
            data=payload, dlc=len(payload),
        )

    @staticmethod
    def _raise_keys(frame: _Frame, values_si: Mapping[str, float]) -> None:
        missing = sorted(frame.keys - values_si.keys())
        extra = sorted(set(values_si) - frame.keys)
        parts = ([f"missing {', '.join(missing)}"] if missing else []) + (
            [f"not in this frame: {', '.join(extra)}"] if extra else [])
        raise ValueError(f"{frame.name}: {'; '.join(parts)} (frame signals: {', '.join(sorted(frame.keys))})")

    def _raise_range(self, frame: _Frame, canonical: str, value: Any) -> None:
        s = self._signals[canonical]
        unit = s.unit or "-"
        try:
            value = float(value)
        except (TypeError, ValueError):
            raise ValueError(f"{frame.name}.{s.dbc_name} ({canonical}): {value!r} is not a number") from None
        if not math.isfinite(value):
            raise ValueError(f"{frame.name}.{s.dbc_name} ({canonical}): {value!r} is not a finite number")
        dbc_value = (value - s.offset_si) / s.scale_si
        raise ValueError(
            f"{frame.name}.{s.dbc_name} ({canonical}): {value:.6g} {s.si_unit} = {dbc_value:.6g} {unit} "
            f"is outside the DBC range [{s._min_dbc:g}, {s._max_dbc:g}] {unit} "
            f"([{s.minimum_si:.6g}, {s.maximum_si:.6g}] {s.si_unit})"
        )

    def decode(self, msg: can.Message) -> tuple[str, dict[str, float], int | None]:
        """Read a received frame.

        Args:
            msg: A data frame from the bus.

        Returns:
            ``(frame name, {canonical name: SI value}, counter)``; the counter
            is ``None`` for a frame without one.

        Raises:
            DecodeError: Unknown id, a length other than the DBC's, a remote or
                error frame, or data cantools cannot decode.
        """
        data = bytes(msg.data or b"")
        if msg.is_error_frame or msg.is_remote_frame:
            kind = "an error frame" if msg.is_error_frame else "a remote frame"
            raise DecodeError(f"id 0x{msg.arbitration_id:X}: {kind}, not a data frame", msg.arbitration_id, len(data))
        frame = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if frame is None:
            width = "29-bit" if msg.is_extended_id else "11-bit"
            raise DecodeError(f"unknown {width} id 0x{msg.arbitration_id:X} (not in {self.path.name})",
                              msg.arbitration_id, len(data))
        if len(data) != frame.length:
            raise DecodeError(f"{frame.name} (id 0x{frame.frame_id:X}): {len(data)} data bytes, "
                              f"the DBC says {frame.length}", msg.arbitration_id, len(data))
        try:
            raw = frame.message.decode(data, decode_choices=False, scaling=True)
        except Exception as exc:  # cantools.DecodeError and friends
            raise DecodeError(f"{frame.name}: {exc}", msg.arbitration_id, len(data)) from exc
        values = {name: raw[dbc] * scale + offset for name, dbc, scale, offset, _lo, _hi, _tol in frame.plan}
        counter = int(raw[frame.counter]) if frame.counter is not None else None
        return frame.name, values, counter
