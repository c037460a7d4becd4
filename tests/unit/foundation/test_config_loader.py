"""YAML config loading with line numbers (foundation.config_loader) and foundation.errors.

The property tests write YAML with their own tiny emitter that records the
line of every key and item as it writes them, so the expected line numbers
do not come from the loader under test.
"""
import hashlib
import json
import pickle
import string

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from pydantic import BaseModel, ConfigDict, Field

from foundation.config_loader import LineMap, format_path, load_model, load_yaml, sha256_file
from foundation.errors import (
    CheckFailed, ConfigError, CyclogramError, DriverError, RigError, SafetyTrip, exit_code_for,
)


class A7V(BaseModel):
    model_config = ConfigDict(extra="forbid")
    displacement_max_cm3: float = Field(gt=0, le=1000, description="maximum displacement",
                                        json_schema_extra={"unit": "cm^3"})
    k_min: float = Field(ge=0.0, le=1.0, description="minimum relative displacement")
    spool_count: int = Field(ge=1, le=8)


class Limit(BaseModel):
    model_config = ConfigDict(extra="forbid")
    signal: str
    max_value: float = Field(gt=0)
    persistence_s: float = Field(default=0.1, ge=0, json_schema_extra={"unit": "s"})


class Stand(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    a7v: A7V
    limits: list[Limit]
    tags: list[str] = []


VALID = {
    "name": "a7v_zm44_kes",
    "a7v": {"displacement_max_cm3": 107.0, "k_min": 0.2, "spool_count": 2},
    "limits": [{"signal": "em/speed", "max_value": 160.0},
               {"signal": "hst/pressure", "max_value": 3.5e7, "persistence_s": 0.05}],
    "tags": ["lab", "ci"],
}
HEADER = "# stand config written by the test\n"


def emit(doc):
    """Block-style YAML for nested dicts/lists; returns (text, {path: line})."""
    out, lines = [], {}

    def scalar(v):
        if isinstance(v, bool):
            return "true" if v else "false"
        if v is None:
            return "null"
        if isinstance(v, (int, float)):
            return repr(v)
        if isinstance(v, dict):
            return "{}"
        if isinstance(v, list):
            return "[]"
        return json.dumps(v)

    def entry(key, value, lead, col, path):
        lines[path + (key,)] = len(out) + 1 + HEADER.count("\n")
        if isinstance(value, (dict, list)) and value:
            out.append(f"{lead}{key}:")
            node(value, col + 2, path + (key,))
        else:
            out.append(f"{lead}{key}: {scalar(value)}")

    def node(value, col, path):
        pad = " " * col
        if isinstance(value, dict):
            for key, item in value.items():
                entry(key, item, pad, col, path)
            return
        for i, item in enumerate(value):
            lines[path + (i,)] = len(out) + 1 + HEADER.count("\n")
            if isinstance(item, dict) and item:
                for j, (key, sub) in enumerate(item.items()):
                    entry(key, sub, pad + ("- " if j == 0 else "  "), col + 2, path + (i,))
            elif isinstance(item, list) and item:
                out.append(f"{pad}- {json.dumps(item)}")  # flow style
            else:
                out.append(f"{pad}- {scalar(item)}")

    node(doc, 0, ())
    return HEADER + "\n".join(out) + "\n", lines


def write(tmp_path, text, name="stand.yaml"):
    path = tmp_path / name
    path.write_text(text, encoding="utf-8")
    return path


def expected_field(path):
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p)
                   for i, p in enumerate(path))


# --- errors ---------------------------------------------------------------

def test_config_error_formats_path_line_field_and_hint():
    err = ConfigError("s.yaml", 12, "a7v.k_min", "must be <= 1", "hint: use 0.2..1")
    assert str(err) == "s.yaml:12: a7v.k_min: must be <= 1\nhint: use 0.2..1"
    assert str(ConfigError("s.yaml", None, "", "file not found")) == "s.yaml: file not found"


def test_exit_codes_follow_the_design():
    assert ConfigError.exit_code == 2 and CyclogramError.exit_code == 2
    assert DriverError.exit_code == 3
    assert SafetyTrip.exit_code == 1 and CheckFailed.exit_code == 1
    assert issubclass(CyclogramError, ConfigError) and issubclass(ConfigError, RigError)
    assert exit_code_for(DriverError("bus off")) == 3
    assert exit_code_for(KeyError("x")) == 1


def test_errors_survive_pickling():
    err = pickle.loads(pickle.dumps(CyclogramError("c.yaml", 3, "steps[1].until", "bad", "h")))
    assert (type(err), err.line, err.field, err.hint) == (CyclogramError, 3, "steps[1].until", "h")
    trip = pickle.loads(pickle.dumps(SafetyTrip("p_A high", cause="hst/pressure>max",
                                                values={"hst/pressure": 4e7})))
    assert trip.cause == "hst/pressure>max" and trip.values == {"hst/pressure": 4e7}


# --- load_yaml ------------------------------------------------------------

def test_lines_of_keys_and_items_are_recorded(tmp_path):
    text, lines = emit(VALID)
    data, linemap = load_yaml(write(tmp_path, text))
    assert data == VALID
    for path, line in lines.items():
        assert linemap.get(path) == line, path
    assert linemap.line(("limits", 1, "nope")) == lines[("limits", 1)]
    assert linemap.root_line == 2


def test_duplicate_key_is_rejected_with_both_lines(tmp_path):
    path = write(tmp_path, "name: x\na7v:\n  k_min: 0.2\n  k_min: 0.3\n")
    with pytest.raises(ConfigError) as info:
        load_yaml(path)
    assert (info.value.line, info.value.field) == (4, "a7v.k_min")
    assert "duplicate key" in info.value.message and "line 3" in info.value.message


def test_duplicate_top_level_key_is_rejected(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_yaml(write(tmp_path, "a: 1\nb: 2\na: 3\n"))
    assert (info.value.line, info.value.field) == (3, "a")


def test_yaml_syntax_error_reports_its_line(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_yaml(write(tmp_path, "name: x\nlimits: [1, 2\ntags: []\n"))
    assert info.value.line == 3
    assert "YAML syntax error" in info.value.message


def test_bad_indentation_reports_its_line(tmp_path):
    with pytest.raises(ConfigError) as info:
        load_yaml(write(tmp_path, "a7v:\n  k_min: 0.2\n   spool_count: 2\n"))
    assert info.value.line == 3


@pytest.mark.parametrize(("text", "words"), [
    ("", "empty"), ("# only a comment\n", "empty"), ("- 1\n- 2\n", "mapping"),
    ("just text\n", "mapping"), ("a: 1\n---\nb: 2\n", "single document"),
    ("a: !!python/object/apply:os.system ['true']\n", "YAML"),
    ("? [1, 2]\n: x\n", "plain name"),
])
def test_unusable_documents_are_config_errors(tmp_path, text, words):
    with pytest.raises(ConfigError, match=words):
        load_yaml(write(tmp_path, text))


def test_missing_file_and_directory(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_yaml(tmp_path / "nope.yaml")
    with pytest.raises(ConfigError, match="cannot read"):
        load_yaml(tmp_path)


def test_non_utf8_file_reports_the_line(tmp_path):
    path = tmp_path / "latin1.yaml"
    path.write_bytes(b"name: x\ncomment: caf\xe9\n")
    with pytest.raises(ConfigError) as info:
        load_yaml(path)
    assert info.value.line == 2 and "UTF-8" in info.value.message


def test_yaml_12_scalars(tmp_path):
    data, _ = load_yaml(write(tmp_path, "a: on\nb: yes\nc: 1e-3\nd: 010\ne: 1:30\n"
                                        "f: 2024-01-01\ng: true\nh: 0x1F\ni: -.5\n"))
    assert data == {"a": "on", "b": "yes", "c": 0.001, "d": 10, "e": "1:30",
                    "f": "2024-01-01", "g": True, "h": 31, "i": -0.5}


def test_merge_keys_work_and_are_not_duplicates(tmp_path):
    data, lines = load_yaml(write(tmp_path, "base: &b {k_min: 0.2, spool_count: 2}\n"
                                            "a7v:\n  <<: *b\n  spool_count: 3\n"))
    assert data["a7v"] == {"k_min": 0.2, "spool_count": 3}
    assert lines.get(("a7v", "spool_count")) == 4
    assert lines.get(("a7v", "k_min")) == 1


def test_alias_bomb_is_refused(tmp_path):
    rows = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"]
    rows += [f"a{i}: &a{i} [{', '.join([f'*a{i - 1}'] * 10)}]" for i in range(1, 8)]
    with pytest.raises(ConfigError, match="too large"):
        load_yaml(write(tmp_path, "\n".join(rows) + "\n"))


def test_sha256_file(tmp_path):
    path = tmp_path / "abc.bin"
    path.write_bytes(b"abc")
    assert sha256_file(path) == "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
    big = tmp_path / "big.bin"
    big.write_bytes(b"x" * 200_000)
    assert sha256_file(big) == hashlib.sha256(b"x" * 200_000).hexdigest()


def test_format_path():
    assert format_path(("a7v", "displacement_max_cm3")) == "a7v.displacement_max_cm3"
    assert format_path(("steps", 2, "until")) == "steps[2].until"
    assert format_path(("initial", "em/enable")) == "initial.em/enable"
    assert format_path(()) == ""


def test_line_map_falls_back_to_the_nearest_ancestor():
    lm = LineMap(1, {("a",): 2, ("a", "b"): 3})
    assert lm.line(("a", "b", "c", 0)) == 3 and lm.line(("z",)) == 1 and lm.get(("z",)) is None


# --- load_model -----------------------------------------------------------

def test_valid_file_loads(tmp_path):
    stand = load_model(write(tmp_path, emit(VALID)[0]), Stand)
    assert stand.a7v.displacement_max_cm3 == 107.0 and stand.limits[1].persistence_s == 0.05


def test_out_of_range_names_field_line_description_and_unit(tmp_path):
    doc = json.loads(json.dumps(VALID))
    doc["a7v"]["displacement_max_cm3"] = -5
    text, lines = emit(doc)
    with pytest.raises(ConfigError) as info:
        load_model(write(tmp_path, text, "a7v.yaml"), Stand)
    err = info.value
    assert err.line == lines[("a7v", "displacement_max_cm3")]
    assert err.field == "a7v.displacement_max_cm3"
    assert "greater than 0" in err.message and "got -5" in err.message
    assert "maximum displacement [cm^3]" in err.message
    assert str(err).startswith(f"{tmp_path / 'a7v.yaml'}:{err.line}: a7v.displacement_max_cm3: ")


def test_unknown_key_suggests_the_close_match(tmp_path):
    doc = json.loads(json.dumps(VALID))
    doc["a7v"]["k_mn"] = 0.3
    text, lines = emit(doc)
    with pytest.raises(ConfigError) as info:
        load_model(write(tmp_path, text), Stand)
    assert info.value.line == lines[("a7v", "k_mn")]
    assert "unknown key 'k_mn'" in info.value.message
    assert "did you mean 'k_min'" in info.value.hint


def test_missing_field_points_at_the_parent(tmp_path):
    doc = json.loads(json.dumps(VALID))
    del doc["limits"][1]["max_value"]
    text, lines = emit(doc)
    with pytest.raises(ConfigError) as info:
        load_model(write(tmp_path, text), Stand)
    assert (info.value.line, info.value.field) == (lines[("limits", 1)], "limits[1].max_value")
    assert "missing required field 'max_value'" in info.value.message


def test_all_errors_are_listed_in_the_hint(tmp_path):
    doc = json.loads(json.dumps(VALID))
    doc["a7v"]["k_min"] = 7
    doc["limits"][0]["max_value"] = -1
    text, lines = emit(doc)
    with pytest.raises(ConfigError) as info:
        load_model(write(tmp_path, text), Stand)
    assert info.value.line == lines[("a7v", "k_min")]
    assert f":{lines[('limits', 0, 'max_value')]}: limits[0].max_value:" in info.value.hint


def test_section_keeps_the_prefix_in_the_field(tmp_path):
    doc = json.loads(json.dumps(VALID))
    doc["a7v"]["spool_count"] = 1.5
    text, lines = emit(doc)
    path = write(tmp_path, text)
    with pytest.raises(ConfigError) as info:
        load_model(path, A7V, section="a7v")
    assert (info.value.line, info.value.field) == (lines[("a7v", "spool_count")], "a7v.spool_count")
    with pytest.raises(ConfigError, match="missing section 'a7'") as info:
        load_model(path, A7V, section="a7")
    assert "did you mean 'a7v'" in info.value.hint


# --- properties -----------------------------------------------------------

NAMES = st.text(alphabet=string.ascii_letters + string.digits + " _-/.:#", min_size=1, max_size=12)


@st.composite
def valid_docs(draw):
    limits = []
    for _ in range(draw(st.integers(1, 4))):
        item = {"signal": draw(NAMES), "max_value": draw(st.floats(1e-3, 1e8))}
        if draw(st.booleans()):
            item["persistence_s"] = draw(st.floats(0, 10))
        limits.append(item)
    doc = {"name": draw(NAMES),
           "a7v": {"displacement_max_cm3": draw(st.floats(1.0, 1000.0)),
                   "k_min": draw(st.floats(0.0, 1.0)), "spool_count": draw(st.integers(1, 8))},
           "limits": limits}
    if draw(st.booleans()):
        doc["tags"] = draw(st.lists(NAMES, max_size=3))
    return doc


RANGE = {"displacement_max_cm3": [-1.0, 0.0, 1e4], "k_min": [-0.1, 1.5], "spool_count": [0, 9],
         "max_value": [0.0, -5.0], "persistence_s": [-1.0]}
NUMERIC = {"displacement_max_cm3", "k_min", "spool_count", "max_value", "persistence_s"}
REQUIRED = {"name", "a7v", "limits", "displacement_max_cm3", "k_min", "spool_count", "signal",
            "max_value"}


def mutations(doc):
    """(kind, path, mapping-path-for-unknown) candidates for one document."""
    out = []
    for path in emit(doc)[1]:
        last = path[-1]
        if isinstance(last, str):
            out.append(("wrong_type", path))
            if last in REQUIRED:
                out.append(("missing", path))
            if last in RANGE:
                out.append(("range", path))
        elif path[0] == "limits":
            out.append(("wrong_type", path))
            out.append(("unknown", path))
    out += [("unknown", ()), ("unknown", ("a7v",))]
    return out


def get(doc, path):
    for p in path:
        doc = doc[p]
    return doc


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=valid_docs(), data=st.data())
def test_any_single_mutation_gives_config_error_at_the_right_key(tmp_path, doc, data):
    kind, path = data.draw(st.sampled_from(mutations(doc)))
    doc = json.loads(json.dumps(doc))
    parent = get(doc, path[:-1]) if path else None
    if kind == "wrong_type":
        last = path[-1]
        if last in NUMERIC:
            bad = data.draw(st.sampled_from(["not a number", {"zz": 1}, [1, 2]]
                                            + ([1.5] if last == "spool_count" else [])))
        elif last in ("a7v",) or isinstance(last, int) and path[0] == "limits":
            bad = data.draw(st.sampled_from(["oops", [1, 2], 5]))
        elif last in ("limits", "tags"):
            bad = data.draw(st.sampled_from(["oops", {"zz": 1}, 5]))
        else:  # strings: name, signal, tags items
            bad = data.draw(st.sampled_from([{"zz": 1}, [1, 2], 5, 2.5]))
        parent[last] = bad
    elif kind == "range":
        parent[path[-1]] = data.draw(st.sampled_from(RANGE[path[-1]]))
    elif kind == "missing":
        del parent[path[-1]]
    else:
        target = get(doc, path)
        items = list(target.items())
        at = data.draw(st.integers(0, len(items)))
        items.insert(at, ("zz_unknown_key", data.draw(st.sampled_from([1, "x", [1], {"a": 2}]))))
        target.clear()
        target.update(items)
        path = path + ("zz_unknown_key",)
    text, lines = emit(doc)
    with pytest.raises(ConfigError) as info:
        load_model(write(tmp_path, text), Stand)
    err = info.value
    expected_line = lines[path[:-1]] if kind == "missing" and len(path) > 1 else (
        2 if kind == "missing" else lines[path])
    assert err.line == expected_line, (kind, path, str(err), text)
    assert err.field == expected_field(path), (kind, path, str(err))
    assert str(err).startswith(f"{tmp_path / 'stand.yaml'}:{expected_line}: {err.field}: ")


EDIT_CHARS = ":-[]{}#&*!|>'\"%@`, \n\t?"


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(doc=valid_docs(), data=st.data())
def test_random_text_edits_never_raise_anything_but_config_error(tmp_path, doc, data):
    text = emit(doc)[0]
    for _ in range(data.draw(st.integers(1, 4))):
        pos = data.draw(st.integers(0, len(text)))
        if data.draw(st.booleans()):
            text = text[:pos] + data.draw(st.text(alphabet=EDIT_CHARS, min_size=1, max_size=3)) + text[pos:]
        else:
            text = text[:pos] + text[pos + data.draw(st.integers(1, 5)):]
    try:
        load_model(write(tmp_path, text), Stand)
    except ConfigError as err:
        assert err.line is None or 1 <= err.line <= text.count("\n") + 2, str(err)
