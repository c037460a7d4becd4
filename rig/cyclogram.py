"""Cyclograms: YAML files of typed steps, and the one-line step text form.

A cyclogram (DESIGN.md, "Cyclograms")::

    cyclogram: stand_regimes_ab
    stand: a7v_zm44_kes
    initial: {em/enable: 0, valve/relief_setpoint: "50 bar"}
    steps:
      - name: spin_up_kes2
        action: set
        targets: {em/enable: 1}
        until: "em/speed > 150 rad/s and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s"
        timeout: 30 s
      - "Hold for 2 s"                                    # one-line text form
      - {name: ramp, text: "Ramp em/speed_setpoint to 1450 rpm over 5 s"}

Both forms parse to the same :class:`Step`.  Step text grammar (verbs and
keywords are case-insensitive; conditions as in :mod:`rig.conditions`)::

    Set <sig> to <qty>[, <sig> to <qty> ...] [for <dur> | until <cond> [timeout <dur>]]
    Ramp <sig> to <qty>[, ...] over <dur>
    Hold for <dur>  |  Hold until <cond> [timeout <dur>]
    Wait [for] <dur>

Actions (the runner implements them): ``set`` applies the targets at the
step start, then waits ``duration`` (0 if neither duration nor until is
given) or for ``until``; ``ramp`` moves the targets linearly from their
current values to the end values over ``duration`` (required, > 0); ``hold``
keeps every command until ``duration`` or ``until``; ``wait`` is a hold for a
fixed ``duration``.

An ``until`` step needs a ``timeout`` (the step fails, or with
``on_timeout: next`` goes on, after it) or a ``duration`` (the step ends after
it even if the condition never held); giving both is ambiguous and rejected.
``min_duration`` delays the first check of the condition.

Values are checked against what a command can be (:data:`ON_OFF_COMMANDS` are
0 or 1, ``a7v/displacement_setpoint`` 0..1, setpoints not negative); a
duration, timeout or ``for`` time is at most a week.

Every error is a :class:`~foundation.errors.CyclogramError` naming the file, the line
of the step or key and the field (``steps[3].until``).  The "mode" action and
timed events ("at 32 s: ...") of DESIGN.md are not implemented yet.
"""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from os import PathLike
from pathlib import Path
from typing import Any, Mapping

from drivers.signals import SignalSpec
from rig.conditions import (
    MAX_DURATION_S, Comparison, Condition, GrammarError, Signals, TokenStream, describe_token,
    grammar_error, parse_condition, read_condition, read_duration, read_quantity, read_signal,
    signal_index, unknown_signal_hint,
)
from foundation.config_loader import LineMap, format_path, load_yaml
from foundation.errors import CyclogramError
from foundation.units import parse_quantity

__all__ = [
    "Comparison", "Condition", "Step", "Cyclogram",
    "load_cyclogram", "parse_step_text", "parse_condition", "STEP_EXAMPLES",
]

ACTIONS = ("set", "ramp", "hold", "wait")
STEP_KEYS = ("name", "action", "targets", "duration", "until", "min_duration", "timeout",
             "on_timeout", "description", "text")
TOP_KEYS = ("cyclogram", "stand", "description", "initial", "steps", "bus_in_the_loop")   # the last: rig/bus_hil.py
_TEXT_EXCLUDES = ("action", "targets", "duration", "until")

#: What a command can be set to (SI), whatever the stand file says: switches are 0 or 1, k_hat is a
#: fraction, setpoints are not negative (the KES stand's drive torque is signed: + accelerates the
#: rotor).  The stand's own limits (relief valve maximum, EM speed, drive and brake torque) are checked
#: where the stand config is known.
ON_OFF_COMMANDS = ("em/enable", "valve/relief_active", "valve/px10_reverse", "valve/px06", "drive/enable")
COMMAND_RANGES: dict[str, tuple[float, float]] = {
    "a7v/displacement_setpoint": (0.0, 1.0),
    "valve/relief_setpoint": (0.0, float("inf")),
    "em/speed_setpoint": (0.0, float("inf")),
    "brake/torque_setpoint": (0.0, float("inf")),
    "vacuum/pressure_setpoint": (0.0, float("inf")),
}


def command_value_problem(name: str, value: float) -> str | None:
    """Why ``value`` (SI) cannot be a value of command ``name``; None if it can."""
    if name in ON_OFF_COMMANDS and value not in (0.0, 1.0):
        return f"{name} is a switch: 0 (off) or 1 (on), got {value:g}"
    lo, hi = COMMAND_RANGES.get(name, (-float("inf"), float("inf")))
    if not lo <= value <= hi:
        upper = f" .. {hi:g}" if hi != float("inf") else ""
        return f"{name} must be within {lo:g}{upper} (SI), got {value:g}"
    return None


#: Shown with every step-text parse error.
STEP_EXAMPLES = (
    "Set valve/relief_setpoint to 50 bar, valve/relief_active to 1",
    "Set em/enable to 1 until em/speed > 150 rad/s timeout 30 s",
    "Ramp em/speed_setpoint to 1450 rpm over 5 s",
    "Hold until kes1/speed > 100 rad/s for 1 s timeout 60 s",
    "Wait 2 s",
)


@dataclass(frozen=True)
class Step:
    """One typed step of a cyclogram (all values SI).

    Attributes:
        index: 0-based position in ``steps``.
        name: Unique name within the cyclogram (default ``step<index>``).
        line: Line of the step in its file (0 if parsed from bare text).
        action: ``"set"``, ``"ramp"``, ``"hold"`` or ``"wait"``.
        targets: Command signal → SI value (set: applied at the start;
            ramp: end value).
        duration_s: set/hold/wait: the step's duration [s]; ramp: the ramp
            time [s]; ``None`` for an until-step without a duration.
        until: Condition that ends the step, or ``None``.
        min_duration_s: The condition is not checked before this [s].
        timeout_s: With until: the step times out after this [s]; ``None``
            only if a duration is given.
        on_timeout: ``"fail"`` (the run ends, exit code 1) or ``"next"``.
        description: Free text (a text step defaults to its text).
    """

    index: int
    name: str
    line: int
    action: str
    targets: dict[str, float]
    duration_s: float | None
    until: Condition | None
    min_duration_s: float = 0.0
    timeout_s: float | None = None
    on_timeout: str = "fail"
    description: str = ""


@dataclass(frozen=True)
class Cyclogram:
    """A loaded, checked cyclogram.

    Attributes:
        name: The ``cyclogram:`` name.
        path: The file it came from.
        stand: The stand it is written for (``stand:``).
        description: Free text.
        initial: Command values before the first step (SI).
        steps: The steps, in order.
    """

    name: str
    path: Path
    stand: str
    description: str
    initial: dict[str, float]
    steps: tuple[Step, ...]


@dataclass
class _Draft:
    """A step being assembled; ``where`` maps a step key to its location."""

    action: str | None = None
    targets: dict[str, float] = field(default_factory=dict)
    duration: float | None = None
    until: Condition | None = None
    min_duration: float = 0.0
    timeout: float | None = None
    on_timeout: str | None = None
    where: dict[str, tuple[Any, ...]] = field(default_factory=dict)


class _Errors:
    """Builds CyclogramErrors for one file (with a LineMap) or one bare text."""

    def __init__(self, path: str, lines: LineMap | None, line: int = 0) -> None:
        self.path, self.lines, self.line = path, lines, line

    def line_of(self, loc: tuple[Any, ...]) -> int:
        return self.lines.line(loc) if self.lines is not None else self.line

    def __call__(self, loc: tuple[Any, ...], message: str, hint: str = "") -> CyclogramError:
        return CyclogramError(self.path, self.line_of(loc), format_path(loc), message, hint)


def _command(
    name: Any, sigs: Mapping[str, SignalSpec], err: _Errors, loc: tuple[Any, ...]
) -> SignalSpec:
    """The spec of a command signal, or an error with close matches."""
    if not isinstance(name, str) or name not in sigs:
        raise err(loc, f"unknown signal {name!r}",
                  unknown_signal_hint(str(name), sigs, kinds=("command",)))
    spec = sigs[name]
    if spec.kind != "command":
        better = [n for n in (f"{name}_setpoint",) if n in sigs and sigs[n].kind == "command"]
        hint = f"did you mean '{better[0]}'? " if better else ""
        commands = ", ".join(n for n, s in sigs.items() if s.kind == "command")
        raise err(loc, f"'{name}' is a {spec.kind} signal; only command signals can be set",
                  f"{hint}command signals: {commands}")
    return spec


def _quantity(value: Any, unit: str, err: _Errors, loc: tuple[Any, ...], what: str) -> float:
    if isinstance(value, bool):
        raise err(loc, f"{what}: expected a number or a quantity, got {str(value).lower()} "
                       "(write 1 or 0)")
    try:
        return parse_quantity(value, unit)
    except ValueError as exc:
        raise err(loc, f"{what}: {exc}") from None


def _text(value: Any, err: _Errors, loc: tuple[Any, ...], what: str) -> str:
    if not isinstance(value, str):
        raise err(loc, f"{what} must be a string, got {type(value).__name__} {value!r}")
    return value


def _targets(
    value: Any, sigs: Mapping[str, SignalSpec], err: _Errors, loc: tuple[Any, ...]
) -> dict[str, float]:
    if not isinstance(value, dict):
        raise err(loc, "expected a mapping of command signal to value, e.g. "
                       "{em/enable: 1, valve/relief_setpoint: 50 bar}")
    out: dict[str, float] = {}
    for name, raw in value.items():
        spec = _command(name, sigs, err, loc + (name,))
        out[name] = _quantity(raw, spec.unit, err, loc + (name,), f"value for {name}")
        problem = command_value_problem(name, out[name])
        if problem:
            raise err(loc + (name,), problem)
    return out


def _finish(d: _Draft, err: _Errors, base: tuple[Any, ...], *, index: int, name: str,
            line: int, description: str) -> Step:
    """Check the combination of fields and build the Step."""
    def at(key: str) -> tuple[Any, ...]:
        return d.where.get(key, base)

    def missing(key: str) -> tuple[Any, ...]:  # the step's line, or the text's
        return d.where.get("text", base + (key,))

    for key, value in (("duration", d.duration), ("min_duration", d.min_duration)):
        if value is not None and value < 0:
            raise err(at(key), f"{key} must not be negative (got {value:g} s)")
    for key, value in (("duration", d.duration), ("min_duration", d.min_duration), ("timeout", d.timeout)):
        if value is not None and value > MAX_DURATION_S:
            raise err(at(key), f"{key} of {value:g} s is longer than a week ({MAX_DURATION_S:g} s)")
    if d.timeout is not None and d.timeout <= 0:
        raise err(at("timeout"), f"timeout must be positive (got {d.timeout:g} s)")
    action = d.action
    if action in ("set", "ramp") and not d.targets:
        raise err(at("targets"), f"a {action} step needs targets, e.g. "
                                 "{em/speed_setpoint: 1450 rpm}")
    if action in ("hold", "wait") and d.targets:
        raise err(at("targets"), f"a {action} step has no targets; use 'set' or 'ramp'")
    if action == "ramp":
        if d.duration is None:
            raise err(missing("duration"),
                      "a ramp needs a duration (the ramp time), e.g. 'duration: 5 s'")
        if d.duration <= 0:
            raise err(at("duration"), "the ramp time must be positive (use 'set' for a jump)")
    if action in ("ramp", "wait") and d.until is not None:
        raise err(at("until"), f"a {action} step cannot have 'until'; "
                               "add a 'hold' step with the condition after it")
    if action == "wait" and d.duration is None:
        raise err(missing("duration"), "a wait step needs a duration, e.g. 'Wait 2 s'")
    if action == "hold" and d.duration is None and d.until is None:
        raise err(missing("duration"), "a hold step needs a duration or an until-condition")
    duration = d.duration
    if d.until is None:
        for key, present in (("timeout", d.timeout is not None),
                             ("min_duration", "min_duration" in d.where),
                             ("on_timeout", d.on_timeout is not None)):
            if present:
                raise err(at(key), f"{key} only applies to a step with an 'until' condition")
        if duration is None:
            duration = 0.0  # "Set x to 1": applied, then on to the next step
    else:
        if d.timeout is None and duration is None:
            raise err(at("until"), "an until-condition needs a timeout (the step fails after "
                                   "it) or a duration (the step ends after it anyway)",
                      "e.g. 'timeout: 30 s', or in text: '... until em/speed > 150 rad/s "
                      "timeout 30 s'")
        if d.timeout is not None and duration is not None:
            raise err(at("timeout"), "give either a duration (the step ends after it) or a "
                                     "timeout (the step fails after it), not both")
        limit = d.timeout if d.timeout is not None else duration
        if limit is not None and d.min_duration > limit:
            raise err(at("min_duration"), f"min_duration ({d.min_duration:g} s) is longer than "
                                          f"the step can last ({limit:g} s)")
        if d.on_timeout is not None and d.timeout is None:
            raise err(at("on_timeout"), "on_timeout needs a timeout")
    on_timeout = d.on_timeout or "fail"
    if on_timeout not in ("fail", "next"):
        raise err(at("on_timeout"), f"on_timeout must be 'fail' or 'next', got {on_timeout!r}")
    return Step(index, name, line, action or "", dict(d.targets), duration, d.until,
                d.min_duration, d.timeout, on_timeout, description)


def _read_assignments(
    ts: TokenStream, sigs: Mapping[str, SignalSpec], verb: str
) -> dict[str, float]:
    out: dict[str, float] = {}
    while True:
        pos = ts.pos
        spec = read_signal(ts, sigs, f"a command signal after '{verb}'")
        if spec.kind != "command":
            better = f"{spec.name}_setpoint"
            raise GrammarError(f"'{spec.name}' is a {spec.kind} signal; only command signals "
                               "can be set", pos,
                               f"did you mean '{better}'?" if better in sigs else "")
        if spec.name in out:
            raise GrammarError(f"'{spec.name}' is given twice", pos)
        ts.expect_word("to", f"after '{spec.name}'")
        at = ts.pos
        out[spec.name] = read_quantity(ts, spec.unit, f"value for {spec.name}", sigs)
        problem = command_value_problem(spec.name, out[spec.name])
        if problem:
            raise GrammarError(problem, at)
        if ts.peek() is None or ts.peek().kind != ",":  # type: ignore[union-attr]
            return out
        ts.next()


def _parse_text(text: str, sigs: Mapping[str, SignalSpec]) -> _Draft:
    """Step text → draft (raises GrammarError)."""
    ts = TokenStream(text)
    verb_tok = ts.next()
    verb = verb_tok.lower if verb_tok is not None and verb_tok.kind == "word" else ""
    d = _Draft(action=verb)
    if verb not in ACTIONS:
        close = difflib.get_close_matches(verb, ACTIONS, n=1)
        better = f" (did you mean '{close[0].capitalize()}'?)" if close else ""
        raise GrammarError(f"a step starts with Set, Ramp, Hold or Wait, not "
                           f"{describe_token(verb_tok)}{better}", 0)
    if verb in ("set", "ramp"):
        d.targets = _read_assignments(ts, sigs, verb_tok.text)  # type: ignore[union-attr]
    if verb == "ramp":
        ts.expect_word("over", "and the ramp time after the target values")
        d.duration = read_duration(ts, "the ramp time")
    elif verb == "wait":
        if ts.at_word("for"):
            ts.next()
        d.duration = read_duration(ts, "the wait time")
    elif ts.at_word("for"):
        ts.next()
        d.duration = read_duration(ts, "the step duration")
    elif ts.at_word("until"):
        ts.next()
        d.until = read_condition(ts, sigs, stop=("timeout",))
        if ts.at_word("timeout"):
            ts.next()
            d.timeout = read_duration(ts, "the timeout")
    elif verb == "hold":
        raise GrammarError(f"expected 'for' or 'until' after 'Hold', got "
                           f"{describe_token(ts.peek())}", ts.pos)
    tok = ts.peek()
    if tok is not None:
        follow = "the end of the step"
        if verb == "set" and d.duration is None and d.until is None:
            follow = "',', 'for', 'until' or " + follow
        raise GrammarError(f"unexpected {tok.text!r}; expected {follow}", tok.pos)
    return d


def parse_step_text(
    text: str,
    signals: Signals,
    *,
    line: int = 0,
    index: int = 0,
    path: str | PathLike[str] = "<text>",
    name: str | None = None,
    description: str | None = None,
    field: str | None = None,
) -> Step:
    """Parse a one-line step such as ``"Ramp em/speed_setpoint to 1450 rpm over 5 s"``.

    Args:
        text: The step text (grammar in the module docstring).
        signals: The stand's signal table.
        line: Line of the text in its file (for errors and ``Step.line``).
        index: Position of the step in the cyclogram.
        path: The file, for errors.
        name: Step name (default ``step<index>``).
        description: Description (default: the text).
        field: Field named in errors (default ``steps[<index>]``).

    Returns:
        The typed step.

    Raises:
        CyclogramError: The text does not parse or breaks a step rule; the
            hint shows where and gives valid examples.
    """
    sigs = signal_index(signals)
    where = field if field is not None else f"steps[{index}]"
    if not isinstance(text, str):
        raise CyclogramError(str(path), line, where, f"a step text must be a string, got {text!r}")
    try:
        draft = _parse_text(text, sigs)
    except GrammarError as exc:
        raise grammar_error(exc, text, str(path), line, where, STEP_EXAMPLES) from None
    err = _Errors(str(path), None, line)
    loc = (where,) if field is not None else ("steps", index)
    try:
        return _finish(draft, err, loc, index=index, name=name or f"step{index}", line=line,
                       description=text.strip() if description is None else description)
    except CyclogramError as exc:
        examples = [exc.hint, "valid examples:", *(f"  {e}" for e in STEP_EXAMPLES)]
        hint = "\n".join(filter(None, examples))
        raise CyclogramError(exc.path, exc.line, where, exc.message, hint) from None


def _step_from_mapping(raw: dict[Any, Any], sigs: Mapping[str, SignalSpec], err: _Errors,
                       path: str, index: int) -> Step:
    base: tuple[Any, ...] = ("steps", index)
    for key in raw:
        if key not in STEP_KEYS:
            close = difflib.get_close_matches(str(key), STEP_KEYS, n=2)
            hint = ("did you mean " + " or ".join(f"'{c}'" for c in close) + "? ") if close else ""
            raise err(base + (key,), f"unknown step key {key!r}",
                      f"{hint}allowed keys: {', '.join(STEP_KEYS)}")
    line = err.line_of(base)
    name = _text(raw.get("name", f"step{index}"), err, base + ("name",), "name")
    if not name.strip():
        raise err(base + ("name",), "the step name must not be empty")
    description = _text(raw.get("description", ""), err, base + ("description",), "description")
    if "text" in raw:
        for key in _TEXT_EXCLUDES:
            if key in raw:
                raise err(base + (key,), f"'{key}' cannot be given together with 'text' "
                          "(the text already says the action, targets, duration and "
                          "condition); remove one of them")
        text_loc = base + ("text",)
        text = _text(raw["text"], err, text_loc, "text")
        try:
            draft = _parse_text(text, sigs)
        except GrammarError as exc:
            raise grammar_error(exc, text, path, err.line_of(text_loc),
                                format_path(text_loc), STEP_EXAMPLES) from None
        draft.where = {k: text_loc for k in ("text", *_TEXT_EXCLUDES, "timeout")}
        if "description" not in raw:
            description = text.strip()
        if "timeout" in raw and draft.timeout is not None:
            raise err(base + ("timeout",), "the timeout is given both in 'text' and in 'timeout'")
    else:
        draft = _Draft()
        if "action" not in raw:
            raise err(base + ("action",), "missing 'action' (one of set, ramp, hold, wait) "
                                          "or 'text'", "valid step texts:\n" +
                      "\n".join(f"  {e}" for e in STEP_EXAMPLES))
        action = _text(raw["action"], err, base + ("action",), "action").strip().lower()
        if action not in ACTIONS:
            close = difflib.get_close_matches(action, ACTIONS, n=1)
            raise err(base + ("action",), f"unknown action {raw['action']!r}; expected one of "
                      f"{', '.join(ACTIONS)}", f"did you mean '{close[0]}'?" if close else "")
        draft.action = action
        if "targets" in raw:
            draft.targets = _targets(raw["targets"], sigs, err, base + ("targets",))
        if "duration" in raw:
            draft.duration = _quantity(raw["duration"], "s", err, base + ("duration",), "duration")
        if "until" in raw:
            loc = base + ("until",)
            cond = _text(raw["until"], err, loc, "until (a condition text)")
            draft.until = parse_condition(cond, sigs, line=err.line_of(loc), path=path,
                                          field=format_path(loc))
    for key in ("min_duration", "timeout"):
        if key in raw:
            value = _quantity(raw[key], "s", err, base + (key,), key)
            setattr(draft, key, value)
    if "on_timeout" in raw:
        draft.on_timeout = _text(raw["on_timeout"], err, base + ("on_timeout",), "on_timeout")
    draft.where.update({k: base + (k,) for k in raw if k != "text"})
    return _finish(draft, err, base, index=index, name=name, line=line, description=description)


def load_cyclogram(
    path: str | PathLike[str],
    signals: Signals,
) -> Cyclogram:
    """Load and check a cyclogram file against a stand's signal table.

    Args:
        path: The YAML file.
        signals: The stand's signals; targets must be commands, conditions
            may test any signal.

    Returns:
        The cyclogram, all values in SI.

    Raises:
        CyclogramError: Anything wrong, with file, line and field.
    """
    sigs = signal_index(signals)
    name = str(path)
    data, lines = load_yaml(path, error_cls=CyclogramError)
    err = _Errors(name, lines)
    if "scenario" in data and "cyclogram" not in data:
        raise err(("vehicle",), "a file with 'scenario:' is a bus scenario and needs 'vehicle:' at the top",
                  "e.g. 'vehicle: city_bus'; a stand cyclogram starts with 'cyclogram:' and 'stand:'")
    for key in data:
        if key not in TOP_KEYS:
            close = difflib.get_close_matches(str(key), TOP_KEYS, n=2)
            hint = ("did you mean " + " or ".join(f"'{c}'" for c in close) + "? ") if close else ""
            raise err((key,), f"unknown key {key!r}", f"{hint}allowed keys: {', '.join(TOP_KEYS)}")
    for key in ("cyclogram", "stand", "steps"):
        if key not in data:
            raise err((key,), f"missing required key '{key}'")
    title = _text(data["cyclogram"], err, ("cyclogram",), "cyclogram (the name)")
    stand = _text(data["stand"], err, ("stand",), "stand")
    for key, text in (("cyclogram", title), ("stand", stand)):
        if not text.strip():
            raise err((key,), f"'{key}' must not be empty")
    description = _text(data.get("description", ""), err, ("description",), "description")
    initial = _targets(data.get("initial", {}), sigs, err, ("initial",))
    raw_steps = data["steps"]
    if not isinstance(raw_steps, list) or not raw_steps:
        raise err(("steps",), "steps must be a non-empty list of steps",
                  "valid step texts:\n" + "\n".join(f"  {e}" for e in STEP_EXAMPLES))
    steps: list[Step] = []
    seen: dict[str, int] = {}
    for i, raw in enumerate(raw_steps):
        loc = ("steps", i)
        if isinstance(raw, str):
            step = parse_step_text(raw, sigs, line=err.line_of(loc), index=i, path=name)
        elif isinstance(raw, dict):
            step = _step_from_mapping(raw, sigs, err, name, i)
        else:
            raise err(loc, f"a step is a mapping or a one-line text, got {raw!r}",
                      "valid step texts:\n" + "\n".join(f"  {e}" for e in STEP_EXAMPLES))
        if step.name in seen:
            raise err(loc + ("name",), f"duplicate step name {step.name!r} "
                                       f"(also steps[{seen[step.name]}])")
        seen[step.name] = i
        steps.append(step)
    return Cyclogram(title, Path(path), stand, description, initial, tuple(steps))
