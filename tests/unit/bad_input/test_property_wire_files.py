"""A bad DBC, register map or fault file is a ConfigError naming file, line and field (issue 5).

``rig emulate`` checks ``--duration`` before it loads the DBC and the register
map, and ``rig run`` always takes the shipped ones, so the DBC and the map are
fed to their loaders (:class:`drivers.can_codec.CanCodec`,
:func:`drivers.modbus_map.load_register_map`) -- the functions every command
uses -- and a few known-bad files also to ``rig emulate --duration 0.001``.
Fault files go through ``rig emulate --faults FILE --duration 0`` (loaded
first, before anything starts).

Every DBC error has a line.  A DBC syntax error names no field (the message
quotes the broken text instead; tests/unit/drivers/test_can_codec.py pins
that form); every other DBC error names the message or ``MESSAGE.SIGNAL``.
"""
from __future__ import annotations

import importlib.util
import math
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

from drivers.can_codec import CanCodec  # noqa: E402
from drivers.modbus_map import load_register_map  # noqa: E402
from foundation.config_loader import format_path  # noqa: E402
from foundation.errors import ConfigError  # noqa: E402

DBC_TEXT = m.DBC.read_text()
DBC_LINES = DBC_TEXT.split("\n")
MAP_TEXT = m.REGISTER_MAP.read_text()
MAP_DATA, MAP_LINES = m.load_text(MAP_TEXT)
FAULT_TEXT = m.FAULTS.read_text()


@pytest.fixture(scope="module")
def work():
    w = m.Workdir()
    yield w
    w.close()


def _loader_error(fn, path: Path, what=None) -> ConfigError:
    try:
        fn(path)
    except ConfigError as exc:
        return exc
    except Exception as exc:  # noqa: BLE001
        pytest.fail(f"{type(exc).__name__} instead of a ConfigError: {exc} ({what!r})")
    pytest.fail(f"{path.name} was accepted ({what!r})")


def _check_error(err: ConfigError, path: Path, n_lines: int, *, allow_no_field: bool = False) -> None:
    assert err.exit_code == 2 and err.path == str(path), str(err)
    assert err.line is not None and 1 <= err.line <= n_lines + 1, f"line {err.line}: {err}"
    if not allow_no_field:
        assert err.field and " " not in err.field, f"no field: {err}"
    assert str(err).startswith(f"{path}:{err.line}: "), str(err)


# --------------------------------------------------------------------------- DBC
_SG = re.compile(r"^ SG_ (\w+) : (\d+)\|(\d+)@([01])([+-]) \(([^,]+),([^)]+)\) \[([^|]+)\|([^\]]+)\] \"([^\"]*)\" (\w+)$")
_BO = re.compile(r"^BO_ (\d+) (\w+): (\d+) (\w+)$")
_FLOAT_SIGNALS = {"TEST_FaultValue"}
#: cycle times of the frames the stand needs cyclic (STAND and RIG frames)
_CYCLIC_IDS = {"16", "24", "32", "256", "257", "258", "259", "768"}


def _must_fail_deletions() -> list[int]:
    out = []
    for i, line in enumerate(DBC_LINES):
        sg = _SG.match(line)
        if _BO.match(line) or line.startswith("CM_ SG_") or line == "NS_ :":
            out.append(i)
        elif sg and not sg.group(1).endswith("Counter"):
            out.append(i)
        elif re.match(r'BA_DEF_ (BO_ |SG_ )?"(BusType|DBName|Baudrate|GenMsgCycleTime|GenMsgSendType|'
                      r'GenSigStartValue)"', line):
            out.append(i)
        elif (mt := re.match(r'BA_ "GenMsgCycleTime" BO_ (\d+) ', line)) and mt.group(1) in _CYCLIC_IDS:
            out.append(i)
    return out


_DELETABLE = _must_fail_deletions()
_SG_LINES = [i for i, ln in enumerate(DBC_LINES) if _SG.match(ln)]
_BO_LINES = [i for i, ln in enumerate(DBC_LINES) if _BO.match(ln)]


def _sg_edit(line: str, group: int, value: str) -> str:
    mt = _SG.match(line)
    assert mt
    return line[:mt.start(group)] + value + line[mt.end(group):]


@st.composite
def dbc_mutation(draw):
    """(new text, description)."""
    lines = list(DBC_LINES)
    kind = draw(st.sampled_from(["delete", "garble", "length", "start", "scale", "offset", "range",
                                 "unit", "frame", "comment", "truncate"]))
    if kind == "delete":
        i = draw(st.sampled_from(_DELETABLE))
        del lines[i]
        return "\n".join(lines), (kind, i + 1)
    if kind == "garble":
        i = draw(st.sampled_from(_SG_LINES + _BO_LINES))
        spots = [j for j, ch in enumerate(lines[i]) if ch in ':|@()[],"']
        j = draw(st.sampled_from(spots))
        lines[i] = lines[i][:j] + lines[i][j + 1:] if draw(st.booleans()) else lines[i][:j] + '"' + lines[i][j:]
        return "\n".join(lines), (kind, i + 1, j)
    if kind == "frame":
        i = draw(st.sampled_from(_BO_LINES))
        mt = _BO.match(lines[i])
        other = [_BO.match(DBC_LINES[k]).group(1) for k in _BO_LINES if k != i]
        what = draw(st.sampled_from(["length0", "length9", "length65", "id", "dup_id", "sender", "dup_name"]))
        fid, name, length, sender = mt.groups()
        if what.startswith("length"):
            length = what[6:]
        elif what == "id":
            fid = "99999"
        elif what == "dup_id":
            fid = draw(st.sampled_from(other))
        elif what == "sender":
            sender = "NOBODY"
        else:
            name = draw(st.sampled_from([_BO.match(DBC_LINES[k]).group(2) for k in _BO_LINES if k != i]))
        lines[i] = f"BO_ {fid} {name}: {length} {sender}"
        return "\n".join(lines), (kind, i + 1, what)
    if kind == "comment":
        cms = [i for i, ln in enumerate(lines) if ln.startswith("CM_ SG_") and '"signal: ' in ln]
        i = draw(st.sampled_from(cms))
        what = draw(st.sampled_from(["unknown", "duplicate", "untagged", "bad_name"]))
        mt = re.search(r'"signal: ([^;]+);', lines[i])
        if what == "unknown":
            new = mt.group(1) + "x"
        elif what == "duplicate":
            new = draw(st.sampled_from(sorted({re.search(r'"signal: ([^;]+);', DBC_LINES[k]).group(1)
                                               for k in cms if k != i})))
        elif what == "bad_name":
            new = "EM Speed"
        else:
            lines[i] = lines[i].replace('"signal: ', '"', 1)
            return "\n".join(lines), (kind, i + 1, what)
        lines[i] = lines[i][:mt.start(1)] + new + lines[i][mt.end(1):]
        return "\n".join(lines), (kind, i + 1, what, new)
    if kind == "truncate":
        raw = DBC_TEXT.encode()
        first_bo = m.byte_offset_of_line(raw, _BO_LINES[0])
        last_cm = m.byte_offset_of_line(raw, max(i for i, ln in enumerate(DBC_LINES) if ln.startswith("CM_ SG_")))
        at = draw(st.integers(first_bo - 1, last_cm - 1))
        return DBC_TEXT[:at], (kind, at)
    i = draw(st.sampled_from(_SG_LINES))
    mt = _SG.match(lines[i])
    name = mt.group(1)
    if kind == "length":
        value = draw(st.sampled_from(["0", "65", "200"] + (["16", "8"] if name in _FLOAT_SIGNALS else [])))
        lines[i] = _sg_edit(lines[i], 3, value)
    elif kind == "start":
        lines[i] = _sg_edit(lines[i], 2, draw(st.sampled_from(["64", "99", "1000"])))
    elif kind == "scale":
        if name in _FLOAT_SIGNALS:
            lines[i] = _sg_edit(lines[i], 3, "16")
        else:
            lines[i] = _sg_edit(lines[i], 6, draw(st.sampled_from(["0", "1e30", "1e-30"])))
    elif kind == "offset":
        lines[i] = _sg_edit(lines[i], 7, draw(st.sampled_from(["1e30", "-1e30"]))
                            if name not in _FLOAT_SIGNALS else "0")
        if name in _FLOAT_SIGNALS:
            lines[i] = _sg_edit(lines[i], 3, "8")
    elif kind == "range":
        pool = [("5", "-5"), ("-1e300", "1e300")] + ([] if name in _FLOAT_SIGNALS else
                                                      [("1e30", "1e31"), ("1", "1"), ("-3", "-3")])
        lo, hi = draw(st.sampled_from(pool))
        lines[i] = _sg_edit(_sg_edit(lines[i], 9, hi), 8, lo)
    else:  # unit
        unit = mt.group(10)
        new = "furlong" if unit not in ("-", "") else "rpm"
        if name.endswith("Counter"):
            lines[i] = _sg_edit(lines[i], 5, "-")      # a signed counter
        else:
            lines[i] = _sg_edit(lines[i], 10, new)
    return "\n".join(lines), (kind, i + 1, lines[i])


@m.prop(80)
@given(mut=dbc_mutation())
def test_dbc_mutations_are_config_errors_with_file_line_and_field(work, mut):
    text, what = mut
    path = m.write(work.new() / "stand.dbc", text)
    err = _loader_error(CanCodec, path, what)
    syntax = "Invalid syntax at line" in err.message
    _check_error(err, path, m.n_lines(text), allow_no_field=syntax)


# --------------------------------------------------------------------------- register map
_ENTRIES = [(dev, i) for dev, d in MAP_DATA["devices"].items() for i in range(len(d["registers"]))]
_REQUIRED_SIGNALS = ("em/enable", "em/speed_setpoint", "valve/px10_reverse", "valve/px06", "io/estop",
                     "io/guard_closed")
_ENTRY_OPTIONAL = {"si_unit", "ref", "scale", "offset", "poll_period_s", "initial"}

_BAD_VALUES = {
    "address": [-1, 65536, 70000, 1e6, 1.5, "abc", None, True, "0x10"],
    "type": ["uint32", "float64", "", 5, "BOOL", None],
    "table": ["holding_register", "", 5, "coils"],
    "unit_id": [0, 248, -1, "one", 1.5, True],
    "scale": [0, -1, math.nan, math.inf, "abc", True],
    "offset": [math.nan, math.inf, -math.inf, "abc", 1e30],
    "range": [[1, 0], [0], [0, 1, 2], ["a", 1], [math.nan, 1], [0, math.inf], "0..1", 5, [True, 2]],
    "access": ["w", "", "read", 5],
    "ref": ["99999", "4001", 40001, "x"],
    "signal": ["EM/ENABLE", "em-enable", "", 5, "em/"],
    "unit": ["furlong", "", 5],
    "si_unit": ["bar/s", "furlong"],
    "description": ["", 5, [1]],
    "host": ["localhost", "999.1.1.1", "", 5, "0.0.0.0.1"],
    "port": [-1, 65536, "x", 1.5, True],
    "timeout_s": [0, -1, 1e9, math.nan, "x"],
    "reconnect_min_s": [0, -1, 1e9, math.nan, "x"],
    "reconnect_max_s": [0, -1, 1e9, math.nan, "x"],
    "addressing": ["one_based", ""],
    "word_order": ["middle", "", 5],
    "document": ["", 5],
    "revision": ["", 1.0],
    "poll_period_s": [0, -1, 1e9, math.nan, "x"],
    "initial": [math.nan, math.inf, 1e9, "x"],
}


@st.composite
def map_mutation(draw, data):
    """(data, kind, loc, depth of the path the error must be within)."""
    kind = draw(st.sampled_from(["delete", "unknown", "replace", "replace", "replace", "overlap", "duplicate",
                                 "flip_access", "section"]))
    if kind == "delete":
        cands = [(k,) for k in data if k in ("document", "revision", "conventions", "transport", "devices")]
        cands += [("conventions", k) for k in data["conventions"]] + [("transport", k) for k in data["transport"]]
        for dev, d in data["devices"].items():
            cands += [("devices", dev, k) for k in d]
            for i, e in enumerate(d["registers"]):
                cands += [("devices", dev, "registers", i, k) for k in e if k not in _ENTRY_OPTIONAL]
                if e["signal"] in _REQUIRED_SIGNALS:
                    cands.append(("devices", dev, "registers", i))
        cands += [("devices", dev) for dev, d in data["devices"].items()
                  if any(e["signal"] in _REQUIRED_SIGNALS for e in d["registers"])]
        loc = draw(st.sampled_from(cands))
        return m.deleted(data, loc), kind, loc, 1 if loc[-1] in ("registers",) or len(loc) <= 2 else 4
    if kind == "unknown":
        where = draw(st.sampled_from([w for w in m.mappings(data) if w != ("devices",)] or [()]))
        key = draw(st.sampled_from(["zz_unknown", "adress", "Scale", "bits"]))
        existing = list(m.get(data, where))
        return m.inserted(data, where, key, 1, draw(st.integers(0, len(existing)))), kind, where + (key,), 99
    if kind == "overlap":
        dev = draw(st.sampled_from([d for d, v in data["devices"].items() if len(v["registers"]) > 1]))
        regs = data["devices"][dev]["registers"]
        pairs = [(i, j) for i in range(len(regs)) for j in range(len(regs))
                 if i != j and regs[i]["table"] == regs[j]["table"]]
        i, j = draw(st.sampled_from(pairs))
        new = m.replaced(data, ("devices", dev, "registers", i, "address"), regs[j]["address"])
        new["devices"][dev]["registers"][i].pop("ref", None)
        return new, kind, ("devices", dev), 2
    if kind == "duplicate":
        dev, i = draw(st.sampled_from(_ENTRIES))
        other = draw(st.sampled_from([e["signal"] for d in data["devices"].values() for e in d["registers"]
                                      if e["signal"] != data["devices"][dev]["registers"][i]["signal"]]))
        what = draw(st.sampled_from(["signal", "unit_id"]))
        if what == "unit_id":
            others = [d["unit_id"] for k, d in data["devices"].items() if k != dev]
            return (m.replaced(data, ("devices", dev, "unit_id"), draw(st.sampled_from(others))), kind,
                    ("devices",), 1)
        return m.replaced(data, ("devices", dev, "registers", i, "signal"), other), kind, ("devices",), 1
    if kind == "flip_access":
        dev, i = draw(st.sampled_from(_ENTRIES))
        loc = ("devices", dev, "registers", i, "access")
        return m.replaced(data, loc, "r" if m.get(data, loc) == "rw" else "rw"), kind, loc, 4
    if kind == "section":
        loc = draw(st.sampled_from([p for p, v in m.paths(data) if isinstance(v, (dict, list))]))
        bad = draw(st.sampled_from([5, "abc", None] + ([[]] if loc[-1] == "registers" else [])))
        return m.replaced(data, loc, bad), kind, loc, len(loc)
    loc = draw(st.sampled_from([p for p in m.leaves(data) if p[-1] in _BAD_VALUES
                                or (len(p) > 1 and p[-2] == "range")]))
    if len(loc) > 1 and loc[-2] == "range":
        bad = draw(st.sampled_from([math.nan, math.inf, "abc", None, 1e39, -1e39]))
    else:
        bad = draw(st.sampled_from(_BAD_VALUES[loc[-1]]))
    return m.replaced(data, loc, bad), kind, loc, 4 if loc[0] == "devices" else len(loc)


@m.prop(80)
@given(mut=map_mutation(MAP_DATA))
def test_register_map_mutations_are_config_errors_naming_the_field(work, mut):
    data, kind, loc, depth = mut
    text, lines = m.dump_with_lines(data)
    path = m.write(work.new() / "map.yaml", text)
    err = _loader_error(load_register_map, path, (kind, loc))
    _check_error(err, path, m.n_lines(text))
    anchor = format_path(loc[:depth])
    assert err.field == anchor or err.field.startswith(anchor + ".") or err.field.startswith(anchor + "[") \
        or (kind == "delete" and err.field == "devices"), f"{kind} {format_path(loc)}: {err}"


@m.prop(40)
@given(data=st.data())
def test_register_map_text_mutations_are_config_errors(work, data):
    raw_text = MAP_TEXT.encode()
    keys = m.key_lines(MAP_TEXT)
    lines = MAP_TEXT.split("\n")
    last_required = max(i for i, ln in enumerate(lines) if re.match(r"\s+- signal: (io/guard_closed|io/estop|"
                                                                     r"valve/px06|valve/px10_reverse)$", ln))
    hi = m.byte_offset_of_line(raw_text, last_required) + len(lines[last_required])
    edit = data.draw(m.text_mutation(MAP_TEXT, cut_from=m.byte_offset_of_line(raw_text, keys[1]), cut_to=hi))
    raw = edit.apply(MAP_TEXT)
    path = m.write(work.new() / "map.yaml", raw)
    _check_error(_loader_error(load_register_map, path, edit), path, m.n_lines(raw))


# --------------------------------------------------------------------------- the CLI with a bad DBC or map
@pytest.mark.parametrize("option, old, new", [
    ("--dbc", " SG_ STAND_EM_Speed : 0|16@1- (0.125,0) [-4000|4000] \"rpm\" RIG\n", ""),
    ("--dbc", "BO_ 256 STAND_Speeds: 8 STAND", "BO_ 256 STAND_Speeds: 9 STAND"),
    ("--dbc", '[-4000|4000] "rpm" RIG\n SG_ STAND_KES2', '[1|1] "rpm" RIG\n SG_ STAND_KES2'),
    ("--register-map", "      - signal: em/enable\n", "      - signal: em/enabled\n        si_unit: \"-\"\n"),
    ("--register-map", "address: 2\n        ref: \"30003\"", "address: 1\n        ref: \"30002\""),
    ("--register-map", "    unit_id: 3", "    unit_id: 300"),
])
def test_rig_emulate_with_a_bad_dbc_or_register_map_exits_2_before_starting(work, option, old, new):
    source = DBC_TEXT if option == "--dbc" else MAP_TEXT
    assert old in source, old
    text = source.replace(old, new, 1)
    d = work.new()
    bad = m.write(d / ("bad.dbc" if option == "--dbc" else "bad.yaml"), text)
    res = m.run_cli(["emulate", "--stand-config", str(m.STAND), option, str(bad), "--duration", "0.001",
                     "--modbus-port", "0", "--can-channel", str(d / "can")])
    m.check_config_error(res, bad, n_lines=m.n_lines(text))
    assert not (d / "can").exists()


# --------------------------------------------------------------------------- fault files
_BAD_SPECS = ["freeze=hst/pressur", "freeze", "freeze=", "can_drop=2", "can_drop=-0.1", "can_drop=nan",
              "can_drop=inf", "can_drop=abc", "can_drop", "bias=hst/pressure", "bias=hst/pressure:abc",
              "bias=nosuch:1", "bias=hst/pressure:1e999", "latency=em/speed:10", "latency=em/speed:-1",
              "modbus_exception=7", "modbus_exception=4.5", "modbus_exception=x", "modbus_silence=1",
              "estop=yes", "unknown_fault", "", "=", "overpressure=", "freeze hst/pressure",
              5, 2.5, True, None, [1], {"freeze": "hst/pressure"}]


@st.composite
def fault_file(draw):
    """(bytes, description): a fault file with one thing wrong."""
    kind = draw(st.sampled_from(["spec", "spec", "append", "faults", "unknown", "text"]))
    specs = ["freeze=hst/pressure"]
    if kind == "text":
        lo = FAULT_TEXT.index("faults:") + len("faults:")
        hi = len(FAULT_TEXT.rstrip("\n")) - 1
        edit = draw(m.text_mutation(FAULT_TEXT, cut_from=lo, cut_to=hi))
        return edit.apply(FAULT_TEXT), edit
    if kind == "spec":
        specs = [draw(st.sampled_from(_BAD_SPECS))]
    elif kind == "append":
        specs = specs + ["can_drop=0.1", draw(st.sampled_from(_BAD_SPECS))]
    elif kind == "faults":
        return m.dump({"faults": draw(st.sampled_from([5, "freeze=hst/pressure", {"a": 1}, None, m.Raw("*x")]))}
                      ).encode(), kind
    else:
        key = draw(st.sampled_from(["fault", "zz_unknown", "faults_"]))
        doc = {"faults": specs}
        doc = m.inserted(doc, (), key, ["estop"], draw(st.integers(0, 1)))
        return m.dump(doc).encode(), (kind, key)
    return m.dump({"faults": specs}).encode(), (kind, specs)


@m.prop(50)
@given(mut=fault_file(), command=st.sampled_from(["emulate"]))
def test_fault_file_mutations_exit_2_before_the_emulator_starts(work, mut, command):
    raw, what = mut
    d = work.new()
    path = m.write(d / "faults.yaml", raw)
    res = m.run_cli(["emulate", "--stand-config", str(m.STAND), "--faults", str(path), "--duration", "0",
                     "--modbus-port", "0", "--can-channel", str(d / "can")])
    m.check_config_error(res, path, n_lines=m.n_lines(raw), context=what)
    assert not (d / "can").exists()
