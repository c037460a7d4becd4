"""Cyclogram files, step texts and conditions (rig.cyclogram, rig.conditions).

Expected line numbers are found by searching the test's own YAML text for a
unique marker, not taken from the loader.
"""
import dataclasses
import math
import textwrap

import pytest
from hypothesis import given, settings, strategies as st

from drivers.signals import A7V_ZM44_KES_SIGNALS as SIGNALS
from rig.cyclogram import (
    Comparison, Condition, Step, load_cyclogram, parse_condition, parse_step_text,
)
from foundation.errors import ConfigError, CyclogramError

RPM = 2 * math.pi / 60

EXAMPLE = """\
cyclogram: stand_regimes_ab
stand: a7v_zm44_kes
description: "regimes A and B"
initial: {em/enable: 0, valve/relief_active: 0, valve/relief_setpoint: "50 bar", valve/px06: 1}
steps:
  - name: spin_up_kes2
    action: set
    targets: {em/enable: 1, valve/relief_active: 0}
    until: "em/speed > 150 rad/s and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s"
    timeout: 30 s
    description: "EM spins KES2 up with the relief valve fully open"
  - "Hold for 2 s"
  - name: ramp_example
    text: "Ramp em/speed_setpoint to 1450 rpm over 5 s"
  - Wait 300 ms
  - text: Hold until kes1/speed < 10 rad/s timeout 2 min
    on_timeout: next
    min_duration: 5 s
"""


def write(tmp_path, text, name="cyc.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text), encoding="utf-8")
    return path


def line_of(text, marker):
    """1-based line of the only line of text containing marker."""
    hits = [i + 1 for i, row in enumerate(textwrap.dedent(text).splitlines()) if marker in row]
    assert len(hits) == 1, (marker, hits)
    return hits[0]


def steps_doc(*steps):
    """A minimal valid cyclogram around the given step lines (already indented)."""
    return "cyclogram: t\nstand: a7v_zm44_kes\nsteps:\n" + "\n".join(steps) + "\n"


def load_error(tmp_path, text):
    with pytest.raises(CyclogramError) as info:
        load_cyclogram(write(tmp_path, text), SIGNALS)
    return info.value


def same_step(a: Step, b: Step) -> bool:
    strip = dict(line=0, name="", description="", index=0)
    return dataclasses.replace(a, **strip) == dataclasses.replace(b, **strip)


# --- the example file -----------------------------------------------------

def test_example_loads_with_si_values_and_lines(tmp_path):
    cyc = load_cyclogram(write(tmp_path, EXAMPLE), SIGNALS)
    assert (cyc.name, cyc.stand) == ("stand_regimes_ab", "a7v_zm44_kes")
    assert cyc.initial == {"em/enable": 0.0, "valve/relief_active": 0.0,
                           "valve/relief_setpoint": 5e6, "valve/px06": 1.0}
    spin, hold, ramp, wait, coast = cyc.steps
    assert spin.line == line_of(EXAMPLE, "name: spin_up_kes2")
    assert spin.until == Condition(
        (Comparison("em/speed", "value", ">", 150.0, 0.0),
         Comparison("em/speed", "abs_rate", "<", 0.5, 1.0)),
        "and", "em/speed > 150 rad/s and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s")
    assert (spin.timeout_s, spin.duration_s, spin.on_timeout) == (30.0, None, "fail")
    assert (hold.action, hold.duration_s, hold.name) == ("hold", 2.0, "step1")
    assert hold.line == line_of(EXAMPLE, '"Hold for 2 s"')
    assert ramp.name == "ramp_example" and ramp.action == "ramp"
    assert ramp.targets["em/speed_setpoint"] == pytest.approx(1450 * RPM, rel=1e-12)
    assert wait.duration_s == pytest.approx(0.3)
    assert (coast.timeout_s, coast.on_timeout, coast.min_duration_s) == (120.0, "next", 5.0)
    assert [s.index for s in cyc.steps] == [0, 1, 2, 3, 4]


# --- text form == YAML form -----------------------------------------------

PAIRS = [
    ("Set em/enable to 1, valve/relief_active to 0 until em/speed > 150 rad/s and "
     "abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s timeout 30 s",
     """    action: set
    targets: {em/enable: 1, valve/relief_active: 0}
    until: "em/speed > 150 rad/s and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s"
    timeout: 30 s"""),
    ("Ramp em/speed_setpoint to 1450 rpm over 5 s",
     "    action: ramp\n    targets: {em/speed_setpoint: 1450 rpm}\n    duration: 5 s"),
    ("Hold for 2 s", "    action: hold\n    duration: 2"),
    ("hold until hst/pressure >= 200 bar for 500 ms or oil/temperature > 60 degC timeout 1 min",
     "    action: hold\n    until: hst/pressure >= 200 bar for 500 ms or oil/temperature > 60 degC\n"
     "    timeout: 60 s"),
    ("Wait 300 ms", "    action: wait\n    duration: 0.3"),
    ("Set valve/relief_setpoint to 50 bar", "    action: set\n"
     "    targets: {valve/relief_setpoint: 5.0e+6}"),
    ("SET a7v/displacement_setpoint TO 1.0 FOR 3 s",
     "    action: set\n    targets: {a7v/displacement_setpoint: 100 %}\n    duration: 3000 ms"),
]


@pytest.mark.parametrize(("text", "mapping"), PAIRS)
def test_text_and_yaml_forms_give_the_same_step(tmp_path, text, mapping):
    from_text = parse_step_text(text, SIGNALS)
    doc = steps_doc("  - name: a\n" + mapping, f"  - {text!r}".replace("'", '"'))
    cyc = load_cyclogram(write(tmp_path, doc), SIGNALS)
    assert same_step(cyc.steps[0], from_text), (cyc.steps[0], from_text)
    assert same_step(cyc.steps[1], from_text)
    assert from_text.description == text


def test_set_without_duration_or_until_lasts_zero_seconds():
    step = parse_step_text("Set em/enable to 1", SIGNALS)
    assert (step.duration_s, step.until, step.targets) == (0.0, None, {"em/enable": 1.0})


# --- mistakes in files ----------------------------------------------------

def test_unknown_step_key_names_line_and_suggests(tmp_path):
    doc = steps_doc("  - action: hold", "    until: em/speed > 1", "    timout: 30 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "timout"), "steps[0].timout")
    assert "did you mean 'timeout'" in err.hint


def test_unknown_top_level_key(tmp_path):
    doc = steps_doc("  - Wait 1 s") + "stpes: []\n"
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "stpes"), "stpes")


def test_missing_top_level_key(tmp_path):
    err = load_error(tmp_path, "cyclogram: t\nsteps: [Wait 1 s]\n")
    assert (err.line, err.field) == (1, "stand")


def test_missing_action_points_at_the_step(tmp_path):
    doc = steps_doc("  - Wait 1 s", "  - name: oops", "    duration: 2 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "name: oops"), "steps[1].action")


@pytest.mark.parametrize(("row", "field"), [
    ("    targets: [em/enable, 1]", "steps[0].targets"),
    ("    duration: [1, 2]", "steps[0].duration"),
    ("    until: 150", "steps[0].until"),
    ("    name: 7", "steps[0].name"),
    ("    targets: {em/enable: true}", "steps[0].targets.em/enable"),
    ("    targets: {em/enable: fast}", "steps[0].targets.em/enable"),
])
def test_wrong_types_name_the_key(tmp_path, row, field):
    doc = steps_doc("  - action: set", row)
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, row.strip()), field), str(err)


def test_pressure_in_rpm_is_a_unit_mismatch(tmp_path):
    doc = steps_doc("  - action: set", "    targets:", "      em/enable: 1",
                    "      valve/relief_setpoint: 50 rpm")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "50 rpm"), "steps[0].targets.valve/relief_setpoint")
    assert "bar" in err.message and "rpm" in err.message


def test_unit_mismatch_in_text_step(tmp_path):
    doc = steps_doc("  - Wait 1 s", "  - Set valve/relief_setpoint to 50 rpm")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "50 rpm"), "steps[1]")
    assert "accepted units" in err.message


def test_unknown_signal_suggests_close_names(tmp_path):
    doc = steps_doc("  - action: set", "    targets: {em/enabel: 1}")
    err = load_error(tmp_path, doc)
    assert err.field == "steps[0].targets.em/enabel" and "'em/enable'" in err.hint
    doc = steps_doc("  - action: hold", "    until: kes1/sped > 3 rad/s", "    timeout: 3 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "until"), "steps[0].until")
    assert "unknown signal 'kes1/sped'" in err.message and "'kes1/speed'" in err.hint


def test_measured_signal_is_not_a_target(tmp_path):
    doc = steps_doc("  - action: set", "    targets: {em/speed: 100}")
    err = load_error(tmp_path, doc)
    assert "measured" in err.message and "em/speed_setpoint" in err.hint


def test_ramp_without_duration(tmp_path):
    doc = steps_doc("  - Wait 1 s", "  - action: ramp", "    targets: {em/speed_setpoint: 1450 rpm}")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "action: ramp"), "steps[1].duration")
    with pytest.raises(CyclogramError, match="expected 'over'"):
        parse_step_text("Ramp em/speed_setpoint to 1450 rpm", SIGNALS)


def test_until_without_timeout_or_duration(tmp_path):
    doc = steps_doc("  - action: hold", "    until: em/speed > 150 rad/s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "until"), "steps[0].until")
    assert "timeout" in err.message
    with pytest.raises(CyclogramError, match="timeout"):
        parse_step_text("Hold until em/speed > 150 rad/s", SIGNALS)


@pytest.mark.parametrize(("rows", "key"), [
    (("  - action: hold", "    duration: -1 s"), "duration"),
    (("  - action: hold", "    until: em/speed > 1", "    timeout: -5 s"), "timeout"),
    (("  - action: hold", "    until: em/speed > 1", "    timeout: 5 s", "    min_duration: -1"),
     "min_duration"),
])
def test_negative_durations(tmp_path, rows, key):
    doc = steps_doc(*rows)
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, f"{key}:"), f"steps[0].{key}")


@pytest.mark.parametrize("text", ["Hold for -2 s", "Wait -1 s", "Ramp em/speed_setpoint to 1 over -1 s",
                                  "Hold until em/speed > 1 for -1 s timeout 2 s"])
def test_negative_durations_in_text(text):
    with pytest.raises(CyclogramError, match="negative|positive"):
        parse_step_text(text, SIGNALS)


def test_mixed_and_or_is_rejected_saying_so(tmp_path):
    doc = steps_doc("  - action: hold",
                    "    until: em/speed > 1 and kes1/speed > 2 or hst/pressure > 3 bar",
                    "    timeout: 5 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "until"), "steps[0].until")
    assert "cannot mix 'and' and 'or'" in err.message


@pytest.mark.parametrize(("rows", "key", "words"), [
    (("  - text: Wait 2 s", "    duration: 3 s"), "duration", "together with 'text'"),
    (("  - action: hold", "    duration: 1 s", "    timeout: 3 s"), "timeout", "only applies"),
    (("  - action: hold", "    until: em/speed > 1", "    duration: 2 s", "    timeout: 3 s"),
     "timeout", "not both"),
    (("  - action: hold", "    until: em/speed > 1", "    timeout: 3 s",
      "    on_timeout: retry"), "on_timeout", "'fail' or 'next'"),
    (("  - action: hold", "    until: em/speed > 1", "    timeout: 3 s",
      "    min_duration: 4 s"), "min_duration", "longer"),
    (("  - action: jump", "    duration: 1 s"), "action", "unknown action"),
    (("  - action: wait", "    until: em/speed > 1", "    duration: 1 s"), "until", "cannot have"),
    (("  - action: hold", "    targets: {em/enable: 1}", "    duration: 1 s"), "targets", "no targets"),
    (("  - text: Hold until em/speed > 1 timeout 2 s", "    timeout: 3 s"), "timeout", "both"),
])
def test_inconsistent_steps(tmp_path, rows, key, words):
    doc = steps_doc(*rows)
    err = load_error(tmp_path, doc)
    assert err.field == f"steps[0].{key}" and err.line == line_of(doc, f"{key}:"), str(err)
    assert words in err.message


def test_duplicate_step_names(tmp_path):
    doc = steps_doc("  - name: a", "    text: Wait 1 s", "  - name: a", "    text: Wait 2 s")
    err = load_error(tmp_path, doc)
    assert err.field == "steps[1].name" and err.line == 6


@pytest.mark.parametrize("steps", ["steps: []", "steps: Wait 1 s", "steps: [5]", "steps: [[Wait 1 s]]"])
def test_steps_must_be_a_list_of_steps(tmp_path, steps):
    err = load_error(tmp_path, f"cyclogram: t\nstand: s\n{steps}\n")
    assert err.line == 3 and err.field.startswith("steps")


def test_yaml_problems_are_cyclogram_errors(tmp_path):
    err = load_error(tmp_path, "cyclogram: t\nstand: s\nstand: t\nsteps: [Wait 1 s]\n")
    assert (err.line, err.field) == (3, "stand")
    err = load_error(tmp_path, "cyclogram: t\nsteps: [Wait 1 s\n")
    assert isinstance(err, ConfigError) and err.exit_code == 2


# --- text and condition grammar -------------------------------------------

INJECTIONS = [
    "__import__('os').system('x')",
    "em/speed > 1; import os",
    "lambda: em/speed > 1",
    "(lambda x: x)(1) > 0",
    "em/speed.__class__ > 1",
    "em/speed > 1 and os.system > 0",
    "em/speed > __import__",
    "em/speed > 1 or [x for x in ()]",
    "em/speed > {1}",
    "em/speed > `1`",
    'em/speed > "1"',
    "em/speed > 1 # comment",
    "not em/speed > 1",
    "em/speed > 1 if True else 0",
]


@pytest.mark.parametrize("text", INJECTIONS)
def test_injection_strings_are_parse_errors(text):
    with pytest.raises(CyclogramError) as info:
        parse_condition(text, SIGNALS, line=4, path="c.yaml", field="steps[0].until")
    assert (info.value.line, info.value.field) == (4, "steps[0].until")
    with pytest.raises(CyclogramError):
        parse_step_text(f"Hold until {text} timeout 1 s", SIGNALS)


def test_injection_in_a_file(tmp_path):
    doc = steps_doc("  - action: hold", "    until: \"__import__('os').system('x')\"",
                    "    timeout: 1 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "until"), "steps[0].until")


def test_parse_errors_show_valid_examples():
    with pytest.raises(CyclogramError) as info:
        parse_step_text("Brake at 1.1 m/s^2 until em/speed < 1 rad/s", SIGNALS, line=7, index=3)
    err = info.value
    assert (err.line, err.field) == (7, "steps[3]")
    assert "valid examples" in err.hint and "Wait 2 s" in err.hint and "Ramp " in err.hint
    with pytest.raises(CyclogramError) as info:
        parse_condition("em/speed >> 3", SIGNALS)
    assert info.value.hint.count("em/speed >") >= 2


def test_caret_points_at_the_problem():
    with pytest.raises(CyclogramError) as info:
        parse_condition("em/speed > 3 rad/s and foo/bar < 1", SIGNALS)
    text_row, caret_row = info.value.hint.splitlines()[1:3]
    assert caret_row.index("^") == text_row.index("foo/bar")


def test_condition_values_are_si():
    cond = parse_condition("hst/pressure > 200 bar for 0.5 s or rate(kes1/speed) < -60 rpm/s",
                           SIGNALS)
    assert cond.join == "or"
    assert cond.terms[0] == Comparison("hst/pressure", "value", ">", 2e7, 0.5)
    assert cond.terms[1].fn == "rate"
    assert cond.terms[1].threshold == pytest.approx(-60 * RPM, rel=1e-12)


UNITS = {"rad/s": [("rad/s", 1.0), ("rpm", RPM)], "Pa": [("bar", 1e5), ("kPa", 1e3)],
         "K": [("K", 1.0)], "N·m": [("N·m", 1.0), ("kN·m", 1e3)], "-": [("", 1.0), ("%", 0.01)],
         "m": [("mm", 1e-3)], "A": [("A", 1.0), ("mA", 1e-3)]}
RATE_UNITS = {"rad/s": [("rad/s^2", 1.0), ("rpm/s", RPM)], "Pa": [("bar/s", 1e5)],
              "K": [("K/s", 1.0)], "N·m": [("N·m/s", 1.0)], "-": [("1/s", 1.0)], "m": [("mm/s", 1e-3)],
              "A": [("A/s", 1.0)]}


@st.composite
def terms(draw):
    spec = draw(st.sampled_from(SIGNALS))
    fn = draw(st.sampled_from(["value", "abs", "rate", "abs_rate"]))
    unit, scale = draw(st.sampled_from((RATE_UNITS if "rate" in fn else UNITS)[spec.unit]))
    value = draw(st.floats(0 if fn.startswith("abs") else -1e4, 1e4, allow_nan=False))
    hold = draw(st.one_of(st.none(), st.floats(0, 100)))
    op = draw(st.sampled_from(["<", "<=", ">", ">="]))
    operand = {"value": "{}", "abs": "abs({})", "rate": "rate({})",
               "abs_rate": "abs(rate({}))"}[fn].format(spec.name)
    text = f"{operand} {op} {value!r} {unit}".rstrip() + (f" for {hold!r} s" if hold is not None else "")
    return text, Comparison(spec.name, fn, op, value * scale, hold or 0.0)


@settings(max_examples=200, deadline=None)
@given(st.lists(terms(), min_size=1, max_size=4), st.sampled_from(["and", "or", "AND"]))
def test_generated_conditions_parse_to_their_terms(items, join):
    text = f" {join} ".join(t for t, _ in items)
    cond = parse_condition(text, SIGNALS)
    assert cond.join == (join.lower() if len(items) > 1 else "and") and cond.text == text
    assert len(cond.terms) == len(items)
    for got, (_, want) in zip(cond.terms, items):
        assert (got.signal, got.fn, got.op) == (want.signal, want.fn, want.op)
        assert got.threshold == pytest.approx(want.threshold, rel=1e-12, abs=1e-12)
        assert got.hold_s == pytest.approx(want.hold_s)


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet="em/sped kes1 abs rate()<>=!.,;:'\"_0123456789 and or for -+", max_size=40))
def test_random_text_never_raises_anything_but_cyclogram_error(text):
    for parse in (lambda t: parse_condition(t, SIGNALS), lambda t: parse_step_text(t, SIGNALS)):
        try:
            parse(text)
        except CyclogramError:
            pass


VOCAB = ["em/speed", "kes1/speed", "hst/pressure", "em/enable", "em/speed_setpoint", "abs", "rate",
         "(", ")", "<", ">=", "==", "and", "or", "for", "until", "timeout", "to", "over", ",",
         "Set", "Ramp", "Hold", "Wait", "1450", "-2", "0.5", "rpm", "bar", "s", "ms", "rad/s^2", "%"]


@settings(max_examples=500, deadline=None)
@given(st.lists(st.sampled_from(VOCAB), max_size=14).map(" ".join))
def test_random_token_sequences_never_raise_anything_but_cyclogram_error(text):
    for parse in (lambda t: parse_condition(t, SIGNALS), lambda t: parse_step_text(t, SIGNALS)):
        try:
            parse(text)
        except CyclogramError as err:
            assert err.field and err.message


def test_error_in_a_named_text_step_points_at_the_text_key(tmp_path):
    doc = steps_doc("  - name: r", "    description: ramp up",
                    "    text: Ramp em/speed_setpoint to 1450 rpm in 5 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "text:"), "steps[0].text")
    doc = steps_doc("  - name: h", "    text: Hold until em/speed > 1 timeout 0 s")
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (line_of(doc, "text:"), "steps[0].text")


def test_initial_values_are_checked_like_targets(tmp_path):
    doc = "cyclogram: t\nstand: s\ninitial:\n  em/enable: 0\n  valve/relief_setpont: 50 bar\n" \
          "steps: [Wait 1 s]\n"
    err = load_error(tmp_path, doc)
    assert (err.line, err.field) == (5, "initial.valve/relief_setpont")
    assert "'valve/relief_setpoint'" in err.hint


def test_signal_table_is_accepted_as_signals():
    from drivers.signals import SignalTable

    step = parse_step_text("Set em/speed_setpoint to 1450 rpm", SignalTable(SIGNALS))
    assert step.targets["em/speed_setpoint"] == pytest.approx(1450 * RPM, rel=1e-12)
