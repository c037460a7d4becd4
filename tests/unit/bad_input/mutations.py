"""Shared machinery of the bad-input property tests (issue 5).

* YAML documents: load a shipped file with the rig's own loader (data plus
  the lines of its keys), mutate the data, dump it again; or mutate the text
  (truncate, insert broken YAML, bytes that are not UTF-8, control
  characters, a duplicate key).
* The CLI in process: :func:`run_cli` calls ``rig.cli.main`` with stdout and
  stderr captured, so hundreds of examples cost milliseconds each.
* :func:`check_config_error` asserts what every bad input must end in:
  exit code 2, one ``rig: error: path:line: field: message`` line, no
  traceback, no output file.

Loaded by the test modules with :func:`load` (pytest runs with
``--import-mode=importlib``, so this directory is not a package).
"""
from __future__ import annotations

import contextlib
import io
import math
import re
import shutil
import tempfile
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Sequence

import yaml
from hypothesis import HealthCheck, settings
from hypothesis import strategies as st

from foundation.config_loader import LineLoader, LineMap, format_path

REPO = Path(__file__).resolve().parents[3]
CONFIG = REPO / "config"
STAND = CONFIG / "stands" / "a7v_zm44_kes.yaml"
VEHICLE = CONFIG / "vehicles" / "city_bus.yaml"
DBC = CONFIG / "can" / "a7v_zm44_kes.dbc"
REGISTER_MAP = CONFIG / "modbus" / "a7v_zm44_kes.yaml"
FAULTS = CONFIG / "faults" / "frozen_pressure.yaml"
CYCLOGRAMS = CONFIG / "cyclograms"
DRIVE_CYCLES = CONFIG / "drive_cycles"

#: the settings of every property test here: reproducible in CI, no deadline
#: (the first example pays for imports), a modest number of examples
SETTINGS = dict(deadline=None, derandomize=True, database=None, print_blob=True,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large,
                                       HealthCheck.filter_too_much])


def prop(max_examples: int):
    """``@settings`` of this suite with ``max_examples``."""
    return settings(max_examples=max_examples, **SETTINGS)


Loc = tuple[Any, ...]


# --------------------------------------------------------------------------- YAML documents
def load_text(text: str) -> tuple[Any, LineMap]:
    """Data and line map of a YAML text, read like the rig reads its files."""
    loader = LineLoader(text)
    try:
        loaded = loader.load_document()
    finally:
        loader.dispose()
    assert loaded is not None
    return loaded


class Raw:
    """A value written into the dumped text as it is (e.g. a 5000-digit integer, ``!!float x``)."""

    def __init__(self, text: str) -> None:
        self.text = text

    def __repr__(self) -> str:
        return f"Raw({self.text[:40]!r})"


def dump(data: Any) -> str:
    """YAML text of ``data`` (block style, keys in order); :class:`Raw` values verbatim."""
    raws: dict[str, str] = {}

    def swap(node: Any) -> Any:
        if isinstance(node, Raw):
            key = f"RAW_PLACEHOLDER_{len(raws)}_X"
            raws[key] = node.text
            return key
        if isinstance(node, dict):
            return {k: swap(v) for k, v in node.items()}
        if isinstance(node, list):
            return [swap(v) for v in node]
        return node

    text = yaml.safe_dump(swap(data), sort_keys=False, allow_unicode=True, width=1 << 20,
                          default_flow_style=False)
    for key, raw in raws.items():
        text = text.replace(key, raw)
    return text


def dump_with_lines(data: Any) -> tuple[str, LineMap]:
    """The dumped text and the lines of its keys (Raw values replaced by placeholders for the lines)."""
    text = dump(data)
    placeholder = yaml.safe_dump(_placeholders(data), sort_keys=False, allow_unicode=True,
                                 width=1 << 20, default_flow_style=False)
    return text, load_text(placeholder)[1]


def _placeholders(node: Any) -> Any:
    if isinstance(node, Raw):
        return "raw_value"
    if isinstance(node, dict):
        return {k: _placeholders(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_placeholders(v) for v in node]
    return node


def get(data: Any, loc: Loc) -> Any:
    for part in loc:
        data = data[part]
    return data


def paths(data: Any, loc: Loc = ()) -> Iterable[tuple[Loc, Any]]:
    """Every (path, value) below ``data`` (containers and leaves, depth first)."""
    if isinstance(data, dict):
        for k, v in data.items():
            yield loc + (k,), v
            yield from paths(v, loc + (k,))
    elif isinstance(data, list):
        for i, v in enumerate(data):
            yield loc + (i,), v
            yield from paths(v, loc + (i,))


def leaves(data: Any) -> list[Loc]:
    return [p for p, v in paths(data) if not isinstance(v, (dict, list))]


def mappings(data: Any) -> list[Loc]:
    out = [()] if isinstance(data, dict) else []
    return out + [p for p, v in paths(data) if isinstance(v, dict)]


def replaced(data: Any, loc: Loc, value: Any) -> Any:
    """A deep copy of ``data`` with the value at ``loc`` replaced."""
    new = _copy(data)
    get(new, loc[:-1])[loc[-1]] = value
    return new


def deleted(data: Any, loc: Loc) -> Any:
    new = _copy(data)
    del get(new, loc[:-1])[loc[-1]]
    return new


def inserted(data: Any, loc: Loc, key: str, value: Any, at: int) -> Any:
    """A copy with ``key: value`` inserted into the mapping at ``loc`` as its ``at``-th key."""
    new = _copy(data)
    target = get(new, loc)
    items = list(target.items())
    items.insert(min(at, len(items)), (key, value))
    target.clear()
    target.update(items)
    return new


def _copy(node: Any) -> Any:
    if isinstance(node, dict):
        return {k: _copy(v) for k, v in node.items()}
    if isinstance(node, list):
        return [_copy(v) for v in node]
    return node


#: values that no numeric field of the rig accepts
BAD_NUMBERS: tuple[Any, ...] = (
    "abc", "", True, False, math.nan, math.inf, -math.inf, -1e9, 1e300, 10 ** 400,
    Raw("9" * 5000), Raw("!!float abc"), Raw("*no_such_anchor"), [1, 2], {"a": 1},
    "3.0 furlong", "12 parsec",
)
#: values that no text field of the rig accepts
BAD_TEXTS: tuple[Any, ...] = (5, 2.5, True, math.nan, [1, 2], {"a": 1}, Raw("*no_such_anchor"))


# --------------------------------------------------------------------------- text mutations
#: lines that are not YAML wherever they stand at the start of a key line
GARBAGE_LINES = (
    "key: [unclosed, list",
    "key: {unclosed: mapping",
    "\tkey: 1",
    "*no_such_anchor",
    "{{",
    "key: value: other",
    '"unterminated: string',
    "bad: !!python/object/apply:os.system ['true']",
    "bad: !!float not_a_float",
    "]",
    "key: 1\n key2: 2",
    "@at: 1",
    "%directive 1",
)
#: bytes that are not UTF-8, and characters YAML does not allow
BAD_BYTES = (b"\xff", b"\xfe\xff", b"\xc3\x28", b"\x80", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80",
             b"\x00", b"\x07", b"\x1b[31m", b"\x7f")

_KEY_LINE = re.compile(r"^(?P<indent> *)(?P<key>[A-Za-z_][\w/]*) *:(?: |$)")


def key_lines(text: str) -> list[int]:
    """0-based indices of lines that start with a plain ``key:`` (no dash, no block-scalar text)."""
    lines = text.split("\n")
    out = []
    block_indent: int | None = None
    for i, line in enumerate(lines):
        stripped = line.strip()
        indent = len(line) - len(line.lstrip(" "))
        if block_indent is not None:
            if stripped and indent <= block_indent:
                block_indent = None
            else:
                continue
        m = _KEY_LINE.match(line)
        if m:
            out.append(i)
            rest = line[m.end():].split(" #")[0].strip()
            if rest in (">", "|", ">-", "|-", ">+", "|+"):
                block_indent = indent
    return out


def insert_line(text: str, index: int, new: str) -> str:
    """Insert ``new`` before line ``index`` with that line's indentation."""
    lines = text.split("\n")
    indent = len(lines[index]) - len(lines[index].lstrip(" "))
    pad = " " * indent
    lines.insert(index, "\n".join(pad + part for part in new.split("\n")))
    return "\n".join(lines)


def duplicate_line(text: str, index: int) -> str:
    lines = text.split("\n")
    line = lines[index]
    m = _KEY_LINE.match(line)
    assert m, line
    # a nested block under the key would be ambiguous: duplicate the key with its scalar value
    rest = line[m.end():].split(" #")[0].strip() or "1"
    lines.insert(index + 1, f"{m.group('indent')}{m.group('key')}: {rest}")
    return "\n".join(lines)


def byte_offset_of_line(raw: bytes, index: int) -> int:
    """Byte offset where 0-based line ``index`` starts."""
    pos = 0
    for _ in range(index):
        pos = raw.index(b"\n", pos) + 1
    return pos


@dataclass(frozen=True)
class TextEdit:
    """One text mutation, drawn small (so a failing example prints short) and applied by :meth:`apply`."""

    kind: str            # truncate, garbage, bytes, duplicate
    line: int            # 0-based line (truncate: byte offset)
    what: Any = None     # the garbage line, the bytes, or the offset within the line

    def apply(self, text: str) -> bytes:
        raw = text.encode()
        if self.kind == "truncate":
            return raw[: self.line]
        if self.kind == "garbage":
            return insert_line(text, self.line, self.what).encode()
        if self.kind == "bytes":
            junk, offset = self.what
            start = byte_offset_of_line(raw, self.line)
            end = raw.find(b"\n", start)
            end = len(raw) if end < 0 else end
            at = start + min(offset, end - start)
            return raw[:at] + junk + raw[at:]
        return duplicate_line(text, self.line).encode()


@st.composite
def text_mutation(draw, text: str, *, cut_from: int, cut_to: int,
                  kinds: Sequence[str] = ("truncate", "garbage", "bytes", "duplicate")) -> TextEdit:
    """A :class:`TextEdit` that breaks ``text``.

    ``cut_from``/``cut_to``: byte range in which a truncation surely removes something
    the file needs (the caller knows the format).
    """
    kind = draw(st.sampled_from(kinds))
    if kind == "truncate":
        return TextEdit(kind, draw(st.integers(cut_from, cut_to - 1)))
    index = draw(st.sampled_from(key_lines(text)))
    if kind == "garbage":
        return TextEdit(kind, index, draw(st.sampled_from(GARBAGE_LINES)))
    if kind == "bytes":
        return TextEdit(kind, index, (draw(st.sampled_from(BAD_BYTES)), draw(st.integers(0, 40))))
    return TextEdit(kind, index)


# --------------------------------------------------------------------------- the CLI in process
@dataclass
class CliResult:
    code: int | str
    stdout: str
    stderr: str


def run_cli(argv: Sequence[str]) -> CliResult:
    """``rig ARGV`` in this process; ``code`` is the exit code, or ``"traceback"``."""
    from rig.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code: int | str = main(list(argv))
        except SystemExit as exc:          # argparse
            code = exc.code if isinstance(exc.code, int) else 2
        except BaseException:  # noqa: BLE001 - exactly what must never happen
            code = "traceback"
            err.write(traceback.format_exc())
    return CliResult(code, out.getvalue(), err.getvalue())


_ERROR_LINE = re.compile(r"^rig: error: (?P<rest>.*)$")


def check_config_error(res: CliResult, path: Path, *, n_lines: int, field: str | None = None,
                       related: Loc | None = None, allow_no_field: bool = False,
                       context: Any = None) -> tuple[int, str]:
    """Assert exit code 2 and ``rig: error: PATH:LINE: FIELD: message``; returns (line, field)."""
    where = f"\n--- input: {context!r}\n--- stdout:\n{res.stdout}\n--- stderr:\n{res.stderr}"
    assert res.code == 2, f"exit code {res.code}, expected 2{where}"
    assert "Traceback" not in res.stderr, where
    first = res.stderr.splitlines()[0] if res.stderr else ""
    m = _ERROR_LINE.match(first)
    assert m, f"not a 'rig: error:' line{where}"
    rest = m.group("rest")
    prefix = f"{path}:"
    assert rest.startswith(prefix), f"the message does not name {path}{where}"
    rest = rest[len(prefix):]
    lm = re.match(r"(?P<line>\d+): (?P<tail>.*)$", rest)
    assert lm, f"the message names no line{where}"
    line = int(lm.group("line"))
    assert 1 <= line <= n_lines + 1, f"line {line} is outside the file ({n_lines} lines){where}"
    tail = lm.group("tail")
    fm = re.match(r"(?P<field>[^\s:][^:]*?|\S+?): (?P<msg>.+)$", tail)
    got_field = fm.group("field") if fm else ""
    if not allow_no_field:
        assert fm and got_field and " " not in got_field, f"the message names no field{where}"
    if field is not None:
        assert got_field == field, f"field {got_field!r}, expected {field!r}{where}"
    if related is not None:
        assert is_related(got_field, related), f"field {got_field!r} is not about {format_path(related)!r}{where}"
    return line, got_field


def is_related(field: str, loc: Loc) -> bool:
    """The reported field is the mutated path, one of its ancestors below the top, or below it.

    ``steps[2].timeout`` and ``steps[2].until`` are related (the same step);
    ``steps[2]`` and ``steps[3]`` are not; for a top-level key only that key.
    """
    want = format_path(loc)
    if field == want or field.startswith(want + ".") or field.startswith(want + "["):
        return True
    anchor = format_path(loc[:2]) if len(loc) >= 2 and isinstance(loc[1], int) else format_path(loc[:1])
    return field == anchor or field.startswith(anchor + ".") or field.startswith(anchor + "[")


class Workdir:
    """A fresh directory per example under one base (hypothesis reuses the test's fixtures)."""

    def __init__(self) -> None:
        self.base = Path(tempfile.mkdtemp(prefix="rig-bad-input-"))
        self.n = 0

    def new(self) -> Path:
        self.n += 1
        d = self.base / f"ex{self.n:04d}"
        d.mkdir()
        return d

    def close(self) -> None:
        shutil.rmtree(self.base, ignore_errors=True)


def assert_nothing_written(out_dir: Path, context: Any = None) -> None:
    """The run's output directory was not even created (nothing started)."""
    assert not out_dir.exists(), f"{out_dir} was created: {sorted(p.name for p in out_dir.iterdir())} ({context!r})"


def n_lines(raw: bytes | str) -> int:
    text = raw.decode("utf-8", "replace") if isinstance(raw, bytes) else raw
    return text.count("\n") + 1


def write(path: Path, content: bytes | str) -> Path:
    if isinstance(content, str):
        content = content.encode()
    path.write_bytes(content)
    return path

