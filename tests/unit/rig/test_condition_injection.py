"""Cyclogram conditions are parsed by the grammar of rig.conditions, never evaluated as Python.

Every input here is something ``eval`` would execute or that is no condition
of the grammar: it must be refused with a CyclogramError (a ConfigError,
exit code 2) naming the file, the line and the field -- through
``parse_condition`` and through a cyclogram file loaded by
``rig.cyclogram.load_cyclogram`` (``until:``, the one-line text form) -- and
the marker file the payloads would create must never appear.  No timing is
asserted.
"""
from __future__ import annotations

import sys
from pathlib import Path

import pytest
import yaml

from drivers.signals import A7V_ZM44_KES_SIGNALS as SIGNALS
from rig.conditions import parse_condition
from rig.cyclogram import load_cyclogram, parse_step_text
from foundation.errors import ConfigError, CyclogramError


def payloads(marker: Path) -> dict[str, str]:
    """Injection attempts, each of which would create ``marker`` if it were executed."""
    m = str(marker)
    return {
        "import_call": f"__import__('os').system('touch {m}')",
        "statement_after_condition": f"em/speed > 1; import os; os.system('touch {m}')",
        "newline_statement": f"em/speed > 1 rad/s\nimport os; os.system('touch {m}')",
        "lambda": f"(lambda: __import__('os').system('touch {m}'))() > 0",
        "lambda_as_threshold": f"em/speed > (lambda: open('{m}', 'w'))()",
        "attribute_access": "em/speed.__class__.__mro__ > 1",
        "dunder_chain": f"().__class__.__base__.__subclasses__() > 1 and open('{m}', 'w')",
        "f_string": f"f'{{open(\"{m}\", \"w\")}}' > 1",
        "backticks": f"`touch {m}` > 1",
        "eval": f"eval(\"open('{m}', 'w')\") > 1",
        "exec": f"exec(\"open('{m}', 'w')\")",
        "compile": "compile('1', 'x', 'eval') > 1",
        "getattr": f"getattr(__builtins__, 'open')('{m}', 'w') > 1",
        "subscript": "em/speed[0] > 1",
        "walrus": "(x := 1) > 0",
        "shell_substitution": f"em/speed > $(touch {m})",
        "comment_smuggling": f"em/speed > 1 rad/s # ; open('{m}', 'w')",
        "semicolon_only": "em/speed > 1;",
        "unknown_function": f"system('touch {m}') > 1",
        "method_on_rate": "rate(em/speed).real > 1",
        "format_braces": "{em/speed} > 1",
        "null_byte": "em/speed > 1\x00",
        "deeply_nested_abs": "abs(" * 5000 + "em/speed" + ")" * 5000 + " > 1",
        "deeply_nested_parens": "(" * 5000 + "em/speed > 1" + ")" * 5000,
        "long_garbage": "x" * 200_000,
        "long_number": "em/speed > " + "9" * 100_000 + " rad/s",
    }


@pytest.fixture
def marker(tmp_path):
    return tmp_path / "INJECTED"


def _cases():
    return sorted(payloads(Path("/nonexistent")).keys())


@pytest.mark.parametrize("case", _cases())
def test_parse_condition_refuses_injection_with_file_line_and_field(case, marker):
    text = payloads(marker)[case]
    with pytest.raises(CyclogramError) as err:
        parse_condition(text, SIGNALS, line=12, path="plan.yaml", field="steps[3].until")
    e = err.value
    assert isinstance(e, ConfigError) and e.exit_code == 2
    assert (e.path, e.line, e.field) == ("plan.yaml", 12, "steps[3].until")
    assert str(e).startswith("plan.yaml:12: steps[3].until: ")
    assert "valid examples" in str(e)
    assert not marker.exists()


@pytest.mark.parametrize("case", _cases())
def test_step_text_refuses_injection_in_its_until(case, marker):
    text = f"Hold until {payloads(marker)[case]} timeout 5 s"
    with pytest.raises(CyclogramError) as err:
        parse_step_text(text, SIGNALS, line=4, path="plan.yaml", field="steps[0]")
    assert (err.value.path, err.value.line) == ("plan.yaml", 4)
    assert err.value.field.startswith("steps[0]")
    assert not marker.exists()


def _cyclogram(steps: list) -> dict:
    return {"cyclogram": "injection", "stand": "a7v_zm44_kes", "steps": steps}


def _line_of(text: str, needle: str) -> int:
    lines = [i for i, line in enumerate(text.splitlines(), start=1) if needle in line]
    assert lines, needle
    return lines[0]


@pytest.mark.parametrize("form", ["until", "text", "one_line"])
@pytest.mark.parametrize("case", _cases())
def test_cyclogram_file_refuses_injection_naming_file_line_and_field(case, form, marker, tmp_path):
    cond = payloads(marker)[case]
    ok = {"name": "first", "action": "set", "targets": {"em/enable": 1}, "duration": "1 s"}
    if form == "until":
        bad = {"name": "bad_step", "action": "hold", "until": cond, "timeout": "5 s"}
    elif form == "text":
        bad = {"name": "bad_step", "text": f"Hold until {cond} timeout 5 s"}
    else:
        bad = f"Hold until {cond} timeout 5 s"
    path = tmp_path / "plan.yaml"
    text = yaml.safe_dump(_cyclogram([ok, bad]), sort_keys=False, width=sys.maxsize, allow_unicode=False)
    path.write_text(text)
    with pytest.raises(CyclogramError) as err:
        load_cyclogram(path, SIGNALS)
    e = err.value
    assert e.path == str(path) and e.exit_code == 2
    assert e.field.startswith("steps[1]"), e.field
    needle = {"until": "until:", "text": "text:", "one_line": "Hold until"}[form]
    # the step's line or the line of its key (a long scalar may be folded over several lines)
    step_line = _line_of(text, "bad_step") if form != "one_line" else _line_of(text, needle)
    assert e.line is not None and step_line <= e.line <= _line_of(text, needle), (e.line, step_line)
    assert not marker.exists()


@pytest.mark.parametrize("tag", [
    "!!python/object/apply:os.system [\"touch {m}\"]",
    "!!python/object/new:subprocess.Popen [[\"touch\", \"{m}\"]]",
    "!!python/name:os.system",
])
def test_python_yaml_tags_in_a_cyclogram_are_refused_before_anything_runs(tag, marker, tmp_path):
    path = tmp_path / "plan.yaml"
    path.write_text("cyclogram: injection\nstand: a7v_zm44_kes\nsteps:\n"
                    "  - name: bad\n    action: hold\n"
                    f"    until: {tag.format(m=marker)}\n    timeout: 5 s\n")
    with pytest.raises(ConfigError) as err:
        load_cyclogram(path, SIGNALS)
    assert err.value.path == str(path) and err.value.exit_code == 2
    assert err.value.line == 6
    assert not marker.exists()


def test_valid_conditions_still_parse():
    c = parse_condition("em/speed > 1400 rpm and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s", SIGNALS)
    assert [t.fn for t in c.terms] == ["value", "abs_rate"] and c.join == "and"


def test_a_condition_of_thousands_of_terms_is_refused():
    text = " and ".join(["em/speed > 1 rad/s"] * 5000)        # ~100 kB, 5000 comparisons per tick
    with pytest.raises(CyclogramError):
        parse_condition(text, SIGNALS, line=1, path="plan.yaml", field="steps[0].until")


def test_a_condition_of_seventeen_terms_is_refused_and_sixteen_taken():
    sixteen = " and ".join(["em/speed > 1 rad/s"] * 16)
    assert len(parse_condition(sixteen, SIGNALS, line=1, path="plan.yaml", field="u").terms) == 16
    with pytest.raises(CyclogramError, match="17 comparisons"):
        parse_condition(sixteen + " and em/speed > 1 rad/s", SIGNALS, line=1, path="plan.yaml", field="u")
