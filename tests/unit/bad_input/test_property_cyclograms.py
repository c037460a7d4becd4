"""Bad stand cyclograms, bus scenarios and drive cycles end in exit code 2 (issue 5).

Mutations of the shipped files (config/cyclograms/stand_regimes_ab.yaml,
stand_smoke.yaml, bus_braking.yaml, bus_fig4_single_cycle.yaml,
bus_sort2.yaml, config/drive_cycles/sort2.yaml and udds.csv) go through
``rig simulate`` and ``rig run --fast`` in process.  Each must exit with 2 and
``rig: error: FILE:LINE: FIELD: message`` naming the mutated field (or, for
rules between fields, another field of the same step), without a traceback
and without creating the output directory.
"""
from __future__ import annotations

import importlib.util
import re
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

STAND_CYCLOGRAMS = ("stand_regimes_ab.yaml", "stand_smoke.yaml")
BUS_SCENARIOS = ("bus_braking.yaml", "bus_fig4_single_cycle.yaml", "bus_sort2.yaml")
TEXTS = {name: (m.CYCLOGRAMS / name).read_text() for name in STAND_CYCLOGRAMS + BUS_SCENARIOS}
DOCS = {name: m.load_text(text) for name, text in TEXTS.items()}

#: commands whose upper limit only the stand config knows (checked nowhere yet: see the report)
_OPEN_ENDED = ("valve/relief_setpoint", "em/speed_setpoint")


@pytest.fixture(scope="module")
def work():
    w = m.Workdir()
    yield w
    w.close()


# --------------------------------------------------------------------------- condition and step texts
_UNIT_SWAP = {"rad/s^2": "bar/s", "rad/s": "bar", "bar": "rpm", "km/h": "bar", "rpm": "bar", "m/s^2": "rpm",
              "ms": "bar", "s": "bar"}
_UNIT_RX = re.compile(r"(?<=\d )(rad/s\^2|rad/s|bar|km/h|rpm|m/s\^2|ms|s)\b")
_NUMBER_RX = re.compile(r"(?<![\w/])\d+(?:\.\d+)?(?![\w/])")
_OP_RX = re.compile(r"(?<=\s)(<=|>=|<|>)(?=\s)")
_SIGNAL_RX = re.compile(r"\b[a-z][a-z0-9_]*/[a-z][a-z0-9_]*\b")


def broken_texts(text: str) -> list[str]:
    """Edits of a condition or step text that the grammar must reject."""
    out = []
    for mt in _UNIT_RX.finditer(text):
        out.append(text[:mt.start()] + _UNIT_SWAP[mt.group()] + text[mt.end():])
    for mt in _NUMBER_RX.finditer(text):
        for bad in ("nan", "1e999", "abc", "-", "("):
            out.append(text[:mt.start()] + bad + text[mt.end():])
    for mt in _OP_RX.finditer(text):
        for bad in ("==", "=", "!=", "=>", "=<"):
            out.append(text[:mt.start()] + bad + text[mt.end():])
    for mt in _SIGNAL_RX.finditer(text):
        out.append(text[:mt.start()] + mt.group() + "x" + text[mt.end():])
        out.append(text[:mt.start()] + "nosuch/signal" + text[mt.end():])
    out += [text + " ;", text + " and", text + " or", text + " for", text + " timeout",
            text + " for -2 s", text + " for 9 days", "(" + text, text + ")", "eval(" + text + ")",
            text.replace(" ", "  and ", 1), text + " 'x'", text[: max(1, len(text) // 2)] + " >"]
    if " and " in text:
        out.append(text.replace(" and ", " or ", 1) + " and em/speed > 1")
    return sorted(set(out) - {text})


# --------------------------------------------------------------------------- stand cyclograms
def _step_required(step: dict) -> list[str]:
    """Keys of a step mapping whose deletion makes it invalid."""
    out = []
    if "text" in step:
        out.append("text")
    elif "action" in step:
        out.append("action")
    if step.get("action") in ("set", "ramp") and "targets" in step:
        out.append("targets")
    if "until" in step and "timeout" in step and "duration" not in step:
        out.append("timeout")
    if "until" in step and ("timeout" in step or "min_duration" in step or "on_timeout" in step):
        out.append("until")
    return out


@st.composite
def stand_cyclogram_mutation(draw, data):
    kind = draw(st.sampled_from(["delete", "unknown", "replace", "replace", "replace", "section", "text"]))
    steps = data["steps"]
    if kind == "delete":
        cands = [(k,) for k in ("cyclogram", "stand", "steps")]
        for i, s in enumerate(steps):
            if isinstance(s, dict):
                cands += [("steps", i, k) for k in _step_required(s)]
                t = s.get("targets")
                if isinstance(t, dict) and len(t) == 1:
                    cands.append(("steps", i, "targets", next(iter(t))))
        loc = draw(st.sampled_from(cands))
        return m.deleted(data, loc), kind, loc
    if kind == "unknown":
        where = draw(st.sampled_from([()] + [("steps", i) for i, s in enumerate(steps) if isinstance(s, dict)]
                                     + [("initial",)] + [("steps", i, "targets") for i, s in enumerate(steps)
                                                        if isinstance(s, dict) and "targets" in s]))
        signal_map = where[-1:] in (("initial",), ("targets",))
        key = draw(st.sampled_from(["em/speed", "em/speedd", "valve/relief", "zz_unknown"] if signal_map else
                                   ["zz_unknown", "durations", "Action", "until_", "bus", "initial_"]))
        existing = list(m.get(data, where))
        if key in existing:
            key += "_x"
        value = draw(st.sampled_from([1, "1 s", [1], {"a": 2}]))
        return m.inserted(data, where, key, value, draw(st.integers(0, len(existing)))), kind, where + (key,)
    if kind == "section":
        loc = draw(st.sampled_from([("steps",), ("initial",)] + [("steps", i) for i in range(len(steps))]
                                   + [("steps", i, "targets") for i, s in enumerate(steps)
                                      if isinstance(s, dict) and "targets" in s]))
        bad = draw(st.sampled_from([5, [1, 2], None, True] + ([] if loc[-1] == "steps" else ["abc"])
                                   + ([[], {}] if loc == ("steps",) else [])))
        return m.replaced(data, loc, bad), kind, loc
    if kind == "text":
        cands = [("steps", i, k) for i, s in enumerate(steps) if isinstance(s, dict)
                 for k in ("until", "text") if k in s]
        cands += [("steps", i) for i, s in enumerate(steps) if isinstance(s, str)]
        loc = draw(st.sampled_from(cands))
        bad = draw(st.sampled_from(broken_texts(m.get(data, loc))))
        return m.replaced(data, loc, bad), kind, loc
    loc = draw(st.sampled_from(m.leaves(data)))
    last = loc[-1]
    if last in ("duration", "timeout", "min_duration"):
        bad = draw(st.sampled_from(m.BAD_NUMBERS + ("-1 s", "5 bar", "1e300 s", "8 days", "200 h")))
    elif len(loc) >= 2 and loc[-2] in ("initial", "targets"):
        pool = [b for b in m.BAD_NUMBERS if not (last in _OPEN_ENDED and b == 1e300)]
        bad = draw(st.sampled_from(pool + ["50 rpm" if last != "em/speed_setpoint" else "50 bar"]))
    elif last == "on_timeout":
        bad = draw(st.sampled_from(["never", "", 5, True]))
    elif last == "action":
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ["", "jump", "Sett", "mode"]))
    else:   # names, descriptions, cyclogram, stand, until/text (as a value)
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ([""] if last in ("name", "cyclogram", "stand",
                                                                         "until", "text") else [])))
    return m.replaced(data, loc, bad), kind, loc


def _stand_argv(command, cyc, out):
    base = [str(cyc), "--out", str(out), "--stand-config", str(m.STAND)]
    return (["simulate", *base, "--quiet"] if command == "simulate" else ["run", *base, "--fast"])


@m.prop(80)
@given(name=st.sampled_from(STAND_CYCLOGRAMS), data=st.data(), command=st.sampled_from(["simulate", "run"]))
def test_stand_cyclogram_mutations_exit_2_naming_the_step_and_field(work, name, data, command):
    doc, kind, loc = data.draw(stand_cyclogram_mutation(DOCS[name][0]))
    text, lines = m.dump_with_lines(doc)
    d = work.new()
    cyc = m.write(d / name, text)
    res = m.run_cli(_stand_argv(command, cyc, d / "out" / "log.mcap"))
    line, field = m.check_config_error(res, cyc, n_lines=m.n_lines(text), related=loc, context=(kind, loc))
    if field == format_path(loc) and kind != "delete":
        assert line == lines.line(loc), res.stderr
    m.assert_nothing_written(d / "out", (kind, loc))


def _cut_before(text: str, key: str) -> tuple[int, int]:
    """From the second key line to the line of top-level ``key``: a cut there loses ``key``."""
    keys = m.key_lines(text)
    lines = text.split("\n")
    raw = text.encode()
    end = next(i for i in keys if lines[i].startswith(f"{key}:"))
    return m.byte_offset_of_line(raw, keys[1]), m.byte_offset_of_line(raw, end)


@m.prop(60)
@given(name=st.sampled_from(STAND_CYCLOGRAMS), data=st.data(), command=st.sampled_from(["simulate", "run"]))
def test_stand_cyclogram_text_mutations_exit_2_with_file_line_and_field(work, name, data, command):
    text = TEXTS[name]
    lo, hi = _cut_before(text, "steps")
    edit = data.draw(m.text_mutation(text, cut_from=lo, cut_to=hi))
    raw = edit.apply(text)
    d = work.new()
    cyc = m.write(d / name, raw)
    res = m.run_cli(_stand_argv(command, cyc, d / "out" / "log.mcap"))
    m.check_config_error(res, cyc, n_lines=m.n_lines(raw), context=edit)
    m.assert_nothing_written(d / "out", edit)


@pytest.mark.parametrize("old, new, field", [
    ("valve/relief_setpoint: 50 bar", "valve/relief_setpoint: -50 bar", "initial.valve/relief_setpoint"),
    ("a7v/displacement_setpoint: 1.0", "a7v/displacement_setpoint: 1.5", "initial.a7v/displacement_setpoint"),
    ("targets: {em/enable: 1}", "targets: {em/enable: 2}", "steps[0].targets.em/enable"),
    ('text: "Set valve/px10_reverse to 1,', 'text: "Set valve/px10_reverse to 0.5,', "steps[3].text"),
    ("timeout: 30 s", "timeout: 8 days", "steps[0].timeout"),
    ("for 2 s", "for 1e9 s", "steps[0].until"),
    ("stand: a7v_zm44_kes", "stand: ''", "stand"),
])
def test_out_of_range_commands_and_durations_are_bad_input(work, old, new, field):
    text = TEXTS["stand_regimes_ab.yaml"]
    assert old in text, old
    text = text.replace(old, new, 1)
    d = work.new()
    cyc = m.write(d / "c.yaml", text)
    res = m.run_cli(_stand_argv("simulate", cyc, d / "out" / "log.mcap"))
    m.check_config_error(res, cyc, n_lines=m.n_lines(text), field=field)
    m.assert_nothing_written(d / "out")


# --------------------------------------------------------------------------- bus scenarios
def _bus_step_required(step: dict) -> list[str]:
    out = ["mode"]
    if "until" not in step:
        out.append("duration")
    elif "duration" not in step:
        out.append("timeout")
    if "until" in step and "timeout" in step:
        out.append("until")
    if step.get("mode") == "III":
        out.append("a_demand")
    return out


@st.composite
def bus_scenario_mutation(draw, data):
    kind = draw(st.sampled_from(["delete", "unknown", "replace", "replace", "replace", "section", "text"]))
    steps = data.get("steps") or []
    if kind == "text" and not any(isinstance(s, dict) and "until" in s for s in steps):
        kind = "replace"
    if kind == "delete":
        cands = [("scenario",), ("vehicle",), ("steps",) if "steps" in data else ("drive_cycle",)]
        cands += [("steps", i, k) for i, s in enumerate(steps) for k in _bus_step_required(s) if k in s]
        loc = draw(st.sampled_from(cands))
        return m.deleted(data, loc), kind, loc
    if kind == "unknown":
        where = draw(st.sampled_from(m.mappings(data)))
        existing = list(m.get(data, where))
        key = draw(st.sampled_from(["zz_unknown", "durations", "Mode", "speed_kmh", "a_demand_"]))
        if key in existing:
            key += "_x"
        value = draw(st.sampled_from([1, "1 s", [1], {"a": 2}]))
        return m.inserted(data, where, key, value, draw(st.integers(0, len(existing)))), kind, where + (key,)
    if kind == "section":
        loc = draw(st.sampled_from([p for p, v in m.paths(data) if isinstance(v, (dict, list))]))
        bad = draw(st.sampled_from([5, "abc", True] + ([[], None] if loc == ("steps",) else [[1, 2]])))
        return m.replaced(data, loc, bad), kind, loc
    if kind == "text":
        loc = draw(st.sampled_from([("steps", i, "until") for i, s in enumerate(steps) if "until" in s]))
        bad = draw(st.sampled_from(broken_texts(m.get(data, loc))))
        return m.replaced(data, loc, bad), kind, loc
    loc = draw(st.sampled_from(m.leaves(data)))
    last = loc[-1]
    if last in ("dt", "duration", "timeout", "min_duration", "a_demand", "speed", "kes_speed", "ice_speed"):
        bad = draw(st.sampled_from(m.BAD_NUMBERS + (None, "1.0 bar", "30 s" if last != "dt" else "1 km/h")))
    elif last == "ice":
        bad = draw(st.sampled_from(["maybe", 2, 0.5, [1], {"a": 1}, ""]))
    elif last == "mode":
        bad = draw(st.sampled_from(["VI", "", 3, "i", None, "Auto"]))
    elif last == "on_timeout":
        bad = draw(st.sampled_from(["never", "", 5]))
    elif last == "vehicle":
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ["", "no_such_bus", "vehicles/nope.yaml"]))
    elif last == "drive_cycle":
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ["", "drive_cycles/nope.csv", "drive_cycles/udds.txt"]))
    else:   # scenario, description, name, until
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ([""] if last in ("scenario", "name", "until") else [])))
    return m.replaced(data, loc, bad), kind, loc


@m.prop(80)
@given(name=st.sampled_from(BUS_SCENARIOS), data=st.data())
def test_bus_scenario_mutations_exit_2_naming_the_field(work, name, data):
    doc, kind, loc = data.draw(bus_scenario_mutation(DOCS[name][0]))
    text, lines = m.dump_with_lines(doc)
    d = work.new()
    sc = m.write(d / name, text)
    res = m.run_cli(["simulate", str(sc), "--out", str(d / "out" / "bus.mcap"), "--quiet"])
    # without both 'steps' and 'drive_cycle' the error names 'steps' (either form would do)
    related = ("steps",) if (kind, loc) == ("delete", ("drive_cycle",)) else loc
    line, field = m.check_config_error(res, sc, n_lines=m.n_lines(text), related=related, context=(kind, loc))
    if field == format_path(loc) and kind != "delete":
        assert line == lines.line(loc), res.stderr
    m.assert_nothing_written(d / "out", (kind, loc))


@m.prop(50)
@given(name=st.sampled_from(BUS_SCENARIOS), data=st.data())
def test_bus_scenario_text_mutations_exit_2_with_file_line_and_field(work, name, data):
    text = TEXTS[name]
    lo, hi = _cut_before(text, "steps" if "steps:" in text else "drive_cycle")
    edit = data.draw(m.text_mutation(text, cut_from=lo, cut_to=hi))
    raw = edit.apply(text)
    d = work.new()
    sc = m.write(d / name, raw)
    res = m.run_cli(["simulate", str(sc), "--out", str(d / "out" / "bus.mcap"), "--quiet"])
    # a broken `vehicle:` line makes the file a stand cyclogram: then the error is about that
    m.check_config_error(res, sc, n_lines=m.n_lines(raw), context=edit)
    m.assert_nothing_written(d / "out", edit)


# --------------------------------------------------------------------------- drive cycles
SORT2_TEXT = (m.DRIVE_CYCLES / "sort2.yaml").read_text()
SORT2_DATA, _ = m.load_text(SORT2_TEXT)
UDDS_TEXT = (m.DRIVE_CYCLES / "udds.csv").read_text()


def _scenario_with_cycle(cycle: Path, d: Path) -> Path:
    text = TEXTS["bus_sort2.yaml"].replace("drive_cycle: drive_cycles/sort2.yaml", f"drive_cycle: {cycle}")
    return m.write(d / "scenario.yaml", text)


@st.composite
def trapezoid_mutation(draw, data):
    kind = draw(st.sampled_from(["delete", "unknown", "replace", "replace", "section"]))
    n = len(data["trapezoids"])
    if kind == "delete":
        loc = draw(st.sampled_from([("drive_cycle",), ("trapezoids",)] + [
            ("trapezoids", i, k) for i in range(n) for k in ("target_speed_kmh", "distance_m", "accel_mps2")]))
        return m.deleted(data, loc), kind, loc
    if kind == "unknown":
        where = draw(st.sampled_from(m.mappings(data)))
        key = draw(st.sampled_from(["zz_unknown", "speed_kmh", "decel", "repeats"]))
        return m.inserted(data, where, key, 1, draw(st.integers(0, 3))), kind, where + (key,)
    if kind == "section":
        loc = draw(st.sampled_from([("trapezoids",)] + [("trapezoids", i) for i in range(n)]))
        bad = draw(st.sampled_from([5, "abc", None, True] + ([[]] if loc == ("trapezoids",) else [[1]])))
        return m.replaced(data, loc, bad), kind, loc
    loc = draw(st.sampled_from(m.leaves(data)))
    value = m.get(data, loc)
    if isinstance(value, str):
        bad = draw(st.sampled_from(list(m.BAD_TEXTS) + ([""] if loc[-1] == "drive_cycle" else [])))
    else:
        bad = draw(st.sampled_from(m.BAD_NUMBERS + ((1.5,) if loc[-1] == "repeat" else ())))
    return m.replaced(data, loc, bad), kind, loc


@m.prop(60)
@given(mut=trapezoid_mutation(SORT2_DATA))
def test_trapezoid_drive_cycle_mutations_exit_2_naming_the_field(work, mut):
    doc, kind, loc = mut
    text, lines = m.dump_with_lines(doc)
    d = work.new()
    cycle = m.write(d / "cycle.yaml", text)
    res = m.run_cli(["simulate", str(_scenario_with_cycle(cycle, d)), "--out", str(d / "out" / "bus.mcap"),
                     "--quiet"])
    line, field = m.check_config_error(res, cycle, n_lines=m.n_lines(text), field=format_path(loc),
                                       context=(kind, loc))
    expected = lines.line(loc[:-1]) if kind == "delete" else lines.line(loc)
    assert line == expected, res.stderr
    m.assert_nothing_written(d / "out", (kind, loc))


@m.prop(30)
@given(data=st.data())
def test_trapezoid_drive_cycle_text_mutations_exit_2(work, data):
    lo, hi = _cut_before(SORT2_TEXT, "trapezoids")
    edit = data.draw(m.text_mutation(SORT2_TEXT, cut_from=lo, cut_to=hi))
    raw = edit.apply(SORT2_TEXT)
    d = work.new()
    cycle = m.write(d / "cycle.yaml", raw)
    res = m.run_cli(["simulate", str(_scenario_with_cycle(cycle, d)), "--out", str(d / "out" / "bus.mcap"),
                     "--quiet"])
    m.check_config_error(res, cycle, n_lines=m.n_lines(raw), context=edit)
    m.assert_nothing_written(d / "out", edit)


_CSV_LINES = UDDS_TEXT.split("\n")
_HEADER = next(i for i, ln in enumerate(_CSV_LINES) if ln and not ln.startswith("#"))
_ROWS = [i for i in range(_HEADER + 1, len(_CSV_LINES)) if _CSV_LINES[i].strip()]


@st.composite
def csv_mutation(draw):
    """(text or bytes, description, expected field or None (any), 1-based line or None)."""
    kind = draw(st.sampled_from(["cell", "cell", "short", "swap", "header", "bytes", "truncate"]))
    lines = list(_CSV_LINES)
    if kind == "cell":
        row = draw(st.sampled_from(_ROWS))
        col = draw(st.integers(0, 1))
        name = ("time_s", "speed_kmh")[col]
        bad = draw(st.sampled_from(["abc", "", "nan", "inf", "-inf", "1e999", "-5", "1e300", "0x10", "5 km/h"]))
        cells = lines[row].split(",")
        if col == 0 and bad in ("1e300",) and row != _ROWS[-1]:
            name = None            # the next row then goes back in time
        cells[col] = bad
        lines[row] = ",".join(cells)
        return "\n".join(lines), (kind, row + 1, col, bad), name, None
    if kind == "short":
        row = draw(st.sampled_from(_ROWS))
        lines[row] = lines[row].split(",")[0]
        return "\n".join(lines), (kind, row + 1), "", row + 1
    if kind == "swap":
        i = draw(st.integers(0, len(_ROWS) - 2))
        a, b = _ROWS[i], _ROWS[i + 1]
        lines[a], lines[b] = lines[b], lines[a]
        return "\n".join(lines), (kind, a + 1), "time_s", b + 1
    if kind == "header":
        bad = draw(st.sampled_from(["time,speed_kmh", "time_s,speed", "time_s,speed_kmh,speed_mps", "",
                                    "speed_kmh", "time_s"]))
        lines[_HEADER] = bad
        return "\n".join(lines), (kind, bad), None, None
    if kind == "bytes":
        row = draw(st.sampled_from(_ROWS))
        junk = draw(st.sampled_from([b"\xff", b"\xc3\x28", b"\x80", b"\x00"]))
        raw = "\n".join(lines).encode()
        start = m.byte_offset_of_line(raw, row)
        at = start + draw(st.integers(0, len(lines[row])))
        return raw[:at] + junk + raw[at:], (kind, row + 1, junk), None, row + 1
    raw = UDDS_TEXT.encode()
    at = draw(st.integers(0, m.byte_offset_of_line(raw, _ROWS[1]) - 1))
    return raw[:at], (kind, at), None, None


@m.prop(60)
@given(mut=csv_mutation())
def test_csv_drive_cycle_mutations_exit_2_with_file_line_and_field(work, mut):
    content, what, field, line = mut
    d = work.new()
    cycle = m.write(d / "cycle.csv", content)
    res = m.run_cli(["simulate", str(_scenario_with_cycle(cycle, d)), "--out", str(d / "out" / "bus.mcap"),
                     "--quiet"])
    # a short row is reported as "FILE:LINE: expected 2 fields (...)": the row is the field
    # (tests/unit/rig/test_drive_cycles.py pins that form)
    got_line, got_field = m.check_config_error(res, cycle, n_lines=m.n_lines(content),
                                               allow_no_field=field == "", context=what)
    if field:
        assert got_field == field, res.stderr
    if line is not None:
        assert got_line == line, res.stderr
    m.assert_nothing_written(d / "out", what)
