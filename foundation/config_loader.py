"""Read YAML config files into validated pydantic models, with line numbers.

Every config file goes through :func:`load_yaml` (raw data plus a
:class:`LineMap`) or :func:`load_model` (a validated, typed object).  Nothing
past this module sees a raw dict.  Errors are :class:`~foundation.errors.ConfigError`
naming the file, the 1-based line of the offending key and the dotted field
path, and saying what was expected::

    config/stands/a7v.yaml:12: a7v.displacement_max_cm3: Input should be
    greater than 0 (got -5). Field: maximum displacement [cm^3]

The YAML dialect is YAML 1.2 "core" rather than PyYAML's YAML 1.1 default,
because the 1.1 rules surprise lab engineers: only ``true``/``false`` are
booleans (``on``, ``yes``, ``no`` stay strings), ``1e-3`` is a float (1.1
reads it as a string), ``010`` is ten and ``1:30`` a string (1.1: octal 8
and sexagesimal 90), dates stay strings.  Duplicate keys, which YAML
silently resolves to the last one, are rejected.  Merge keys (``<<: *x``)
work; lines of merged keys point at the anchor.

Model classes should use ``model_config = ConfigDict(extra="forbid")`` and
declare ``Field(description=..., json_schema_extra={"unit": "bar"})``; the
description and unit are quoted in error messages.
"""
from __future__ import annotations

import collections.abc
import difflib
import hashlib
import re
import types
import typing
from os import PathLike
from pathlib import Path
from typing import Any, Sequence, TypeVar

import pydantic
import yaml
from yaml.events import (AliasEvent, MappingEndEvent, MappingStartEvent, ScalarEvent, SequenceEndEvent,
                         SequenceStartEvent)
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode
from yaml.reader import Reader, ReaderError

from foundation.errors import ConfigError

__all__ = [
    "LineMap",
    "LineLoader",
    "load_yaml",
    "load_model",
    "error_from_validation",
    "format_path",
    "field_at_line",
    "sha256_file",
]

M = TypeVar("M", bound=pydantic.BaseModel)
Loc = tuple[Any, ...]

_MERGE_TAG = "tag:yaml.org,2002:merge"
_MAX_ENTRIES = 1_000_000  # keys + items after alias expansion ("billion laughs")
_MAX_INT_DIGITS = 4000   # below Python's int/str conversion limit (4300)


class LineMap:
    """1-based source lines of the keys and items of one YAML document.

    Paths are tuples of mapping keys and sequence indices, e.g.
    ``("steps", 2, "until")``.  The line of a mapping entry is the line of
    its key; the line of a sequence item is the line where the item starts.

    Args:
        root_line: Line where the top-level mapping starts.
        lines: ``{path: line}``.
    """

    def __init__(self, root_line: int, lines: dict[Loc, int]) -> None:
        self.root_line = root_line
        self._lines = lines

    def get(self, loc: Sequence[Any]) -> int | None:
        """Line of exactly this path, or ``None`` if the path is not in the file."""
        loc = tuple(loc)
        return self.root_line if not loc else self._lines.get(loc)

    def line(self, loc: Sequence[Any]) -> int:
        """Line of this path or of its nearest ancestor that is in the file.

        A missing field therefore reports the line of its parent mapping.
        """
        loc = tuple(loc)
        for n in range(len(loc), 0, -1):
            found = self._lines.get(loc[:n])
            if found is not None:
                return found
        return self.root_line

    def __contains__(self, loc: object) -> bool:
        return isinstance(loc, tuple) and (loc == () or loc in self._lines)

    def __len__(self) -> int:
        return len(self._lines)


class LineLoader(yaml.SafeLoader):
    """SafeLoader with YAML 1.2 core scalars that records lines of keys and items.

    Use :meth:`load_document`; it returns ``(data, LineMap)``.  The loader
    never constructs Python objects beyond plain scalars, lists and dicts.
    """

    yaml_implicit_resolvers = {
        first: [(tag, rx) for tag, rx in resolvers if tag.rsplit(":", 1)[-1] not in
                ("bool", "int", "float", "timestamp")]
        for first, resolvers in yaml.SafeLoader.yaml_implicit_resolvers.items()
    }

    def load_document(self) -> tuple[Any, LineMap] | None:
        """Compose, check and construct the single document of the stream.

        Returns:
            ``(data, LineMap)``, or ``None`` for an empty stream.

        Raises:
            yaml.YAMLError: Syntax error, several documents, unsafe tag.
            _KeyIssue: Duplicate or non-scalar mapping key.
        """
        node = self.get_single_node()
        if node is None:
            return None
        lines: dict[Loc, int] = {}
        self._record(node, (), lines, set())
        data = self.construct_document(node)
        return data, LineMap(node.start_mark.line + 1, lines)

    def _record(self, node: Node, loc: Loc, lines: dict[Loc, int], stack: set[int]) -> None:
        if id(node) in stack:  # a recursive alias: record it once
            return
        if len(lines) > _MAX_ENTRIES:
            raise _KeyIssue(node.start_mark.line + 1, loc, "document too large (alias expansion?)")
        if isinstance(node, SequenceNode):
            stack.add(id(node))
            for i, item in enumerate(node.value):
                lines[loc + (i,)] = item.start_mark.line + 1
                self._record(item, loc + (i,), lines, stack)
            stack.discard(id(node))
        elif isinstance(node, MappingNode):
            stack.add(id(node))
            own: dict[Any, int] = {}
            merged: list[Node] = []
            for key_node, value_node in node.value:
                if key_node.tag == _MERGE_TAG:
                    merged.extend(value_node.value if isinstance(value_node, SequenceNode)
                                  else [value_node])
                    continue
                key = self._key(key_node, loc)
                line = key_node.start_mark.line + 1
                if key in own:
                    raise _KeyIssue(line, loc + (key,),
                                    f"duplicate key {key!r} (first given on line {own[key]})")
                own[key] = line
                lines[loc + (key,)] = line
                self._record(value_node, loc + (key,), lines, stack)
            for source in merged:
                if not isinstance(source, MappingNode):
                    continue  # the constructor reports a bad merge with its line
                for key_node, value_node in source.value:
                    if key_node.tag == _MERGE_TAG or not isinstance(key_node, ScalarNode):
                        continue
                    key = self._key(key_node, loc)
                    if key not in own:
                        own[key] = lines[loc + (key,)] = key_node.start_mark.line + 1
                        self._record(value_node, loc + (key,), lines, stack)
            stack.discard(id(node))

    def _key(self, key_node: Node, loc: Loc) -> Any:
        if not isinstance(key_node, ScalarNode):
            raise _KeyIssue(key_node.start_mark.line + 1, loc,
                            "a mapping key must be a plain name, not a list or a mapping")
        return self.construct_object(key_node)

    def construct_yaml_int(self, node: ScalarNode) -> int:  # type: ignore[override]
        """Decimal (``010`` is ten) or ``0x`` hexadecimal, never octal."""
        text = str(self.construct_scalar(node))
        sign = -1 if text.startswith("-") else 1
        digits = text.lstrip("+-")
        if len(digits) > _MAX_INT_DIGITS:
            raise yaml.constructor.ConstructorError(
                None, None, f"an integer of {len(digits)} digits is too long (at most {_MAX_INT_DIGITS})",
                node.start_mark)
        return sign * (int(digits, 16) if digits.lower().startswith("0x") else int(digits, 10))

    def construct_object(self, node: Node, deep: bool = False) -> Any:
        """PyYAML's constructors raise bare ValueError/KeyError for ``!!float abc``
        and the like: turn them into a ConstructorError with the node's line."""
        try:
            return super().construct_object(node, deep=deep)
        except (ValueError, KeyError, TypeError, OverflowError) as exc:
            tag = str(node.tag).rsplit(":", 1)[-1]
            value = node.value if isinstance(node, ScalarNode) else "..."
            raise yaml.constructor.ConstructorError(
                None, None, f"cannot read {value!r} as {tag} ({type(exc).__name__}: {exc})",
                node.start_mark) from None


LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF"))
LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:int", re.compile(r"^(?:[-+]?[0-9]+|0x[0-9a-fA-F]+)$"), list("-+0123456789"))
LineLoader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(r"^(?:[-+]?(?:[0-9]+\.[0-9]*|\.[0-9]+|[0-9]+(?=[eE]))(?:[eE][-+]?[0-9]+)?"
               r"|[-+]?\.(?:inf|Inf|INF)|\.(?:nan|NaN|NAN))$"),
    list("-+0123456789."))
LineLoader.add_constructor("tag:yaml.org,2002:int", LineLoader.construct_yaml_int)


class _KeyIssue(Exception):
    def __init__(self, line: int, loc: Loc, message: str) -> None:
        super().__init__(message)
        self.line, self.loc, self.message = line, loc, message


def format_path(loc: Sequence[Any]) -> str:
    """Dotted field path: ``("steps", 2, "until")`` → ``"steps[2].until"``."""
    out = ""
    for part in loc:
        if isinstance(part, int) and not isinstance(part, bool):
            out += f"[{part}]"
        else:
            text = str(part)
            if text == "" or re.search(r"[.\[\]\s\"']", text):
                out += f"[{text!r}]"
            else:
                out += ("." if out else "") + text
    return out


def sha256_file(path: str | PathLike[str]) -> str:
    """Hex SHA-256 of a file's bytes (for the provenance record of a log)."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 16), b""):
            digest.update(block)
    return digest.hexdigest()


_KEY_AT_LINE_START = re.compile(
    r"^(?P<indent>[ ]*)(?:-[ ]+)*(?P<key>[^\s#:\-?,\[\]{}&*!|>'\"%@`][^:#]*?)[ ]*:(?:[ ]|$)")


def field_at_line(text: str, line: int) -> Loc:
    """Best guess of the field a broken YAML text was at on a 1-based ``line``.

    For errors that stop the parser (syntax, tabs, undefined aliases, bad
    bytes), where no :class:`LineMap` exists: the key path of the last node
    the parser read on or before ``line``; if ``line`` itself starts with a
    key at the indentation of an enclosing mapping's keys, that key instead;
    if nothing was read before ``line``, the first key from there on.
    Returns ``()`` when the text has no key at all.
    """
    clean = Reader.NON_PRINTABLE.sub("", text)
    # one frame per open mapping or sequence: {"map", "key" (last key read), "want_key",
    # "index" (last item), "col" (column of the key), "is_key" (the container is a complex key)}
    frames: list[dict[str, Any]] = []
    best: list[Any] = []
    best_cols: list[int] = []

    def current() -> tuple[list[Any], list[int]]:
        path, cols = [], []
        for f in frames:
            if f["map"] and f["key"] is not None:
                path.append(f["key"])
                cols.append(f["col"])
            elif not f["map"] and f["index"] >= 0:
                path.append(f["index"])
                cols.append(-1)
        return path, cols

    loader = None
    try:
        loader = LineLoader(clean)
        while True:
            ev = loader.get_event()
            if ev is None or ev.start_mark is None or ev.start_mark.line + 1 > line:
                break
            if isinstance(ev, (ScalarEvent, AliasEvent, MappingStartEvent, SequenceStartEvent)):
                top = frames[-1] if frames else None
                is_key = top is not None and top["map"] and top["want_key"]
                if is_key:
                    top["key"] = ev.value if isinstance(ev, ScalarEvent) else None
                    top["col"] = ev.start_mark.column
                    top["want_key"] = False
                elif top is not None and top["map"]:
                    top["want_key"] = True
                elif top is not None:
                    top["index"] += 1
                if isinstance(ev, (MappingStartEvent, SequenceStartEvent)):
                    if top is not None and top["map"]:
                        top["want_key"] = False      # until the container ends
                    frames.append({"map": isinstance(ev, MappingStartEvent), "key": None,
                                   "want_key": True, "index": -1, "col": -1, "is_key": is_key})
                best, best_cols = current()
            elif isinstance(ev, (MappingEndEvent, SequenceEndEvent)) and frames:
                ended = frames.pop()
                if frames and frames[-1]["map"]:
                    frames[-1]["want_key"] = not ended["is_key"]   # after a complex key: its value
    except Exception:  # noqa: BLE001 - best effort on a text that is known to be broken
        pass
    finally:
        if loader is not None:
            loader.dispose()
    for i, part in enumerate(best):      # a plain scalar run on over lines (broken flow): not a key
        if isinstance(part, str) and (not part.strip() or re.search(r"\s", part.strip())):
            best, best_cols = best[:i], best_cols[:i]
            break
    lines = clean.splitlines()
    if 1 <= line <= len(lines):
        m = _KEY_AT_LINE_START.match(lines[line - 1])
        if m:
            col = m.start("key")
            for i in range(len(best_cols) - 1, -1, -1):
                if best_cols[i] == col:
                    return tuple(best[:i]) + (m.group("key").strip(),)
            if col == 0:
                return (m.group("key").strip(),)
    if not best:                 # nothing read: the nearest key line, downwards first, then upwards
        start = min(max(line - 1, 0), len(lines))
        for text_line in lines[start:] + lines[:start][::-1]:
            m = _KEY_AT_LINE_START.match(text_line)
            if m:
                return (m.group("key").strip(),)
    return tuple(best)


def load_yaml(
    path: str | PathLike[str], *, error_cls: type[ConfigError] = ConfigError
) -> tuple[dict[str, Any], LineMap]:
    """Read a YAML file whose top level is a mapping.

    Args:
        path: The file.
        error_cls: Exception class to raise (e.g. ``CyclogramError``).

    Returns:
        ``(data, lines)``: the mapping and the lines of its keys and items.

    Raises:
        ConfigError: Missing or unreadable file, not UTF-8 or a control
            character, YAML syntax error, a scalar its tag cannot read
            (``!!float abc``, a 5000-digit integer), duplicate key, unsafe tag
            (all with the line and the field the parser was at, see
            :func:`field_at_line`); empty file, several documents, top level
            not a mapping.
    """
    name = str(path)
    try:
        raw = Path(path).read_bytes()
    except FileNotFoundError:
        raise error_cls(name, None, "", "file not found") from None
    except OSError as exc:
        raise error_cls(name, None, "", f"cannot read the file: {exc.strerror or exc}") from None
    try:
        text = raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        line = raw[: exc.start].count(b"\n") + 1
        field = format_path(field_at_line(raw.decode("utf-8-sig", errors="ignore"), line))
        raise error_cls(name, line, field, f"the file is not UTF-8 text (byte 0x{raw[exc.start]:02x} "
                        f"at offset {exc.start})") from None
    loader = None
    try:
        loader = LineLoader(text)          # the reader checks the characters here already
        loaded = loader.load_document()
    except ReaderError as exc:
        # control characters (NUL, BEL, ...): the error has a character position, no mark
        pos = exc.position if isinstance(exc.position, int) else 0
        line = text[:pos].count("\n") + 1
        char = f"U+{exc.character:04X}" if isinstance(exc.character, int) else repr(exc.character)
        raise error_cls(name, line, format_path(field_at_line(text, line)),
                        f"the file contains the control character {char}, which YAML does not allow") from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark is not None else None
        what = exc.problem or exc.context or "invalid YAML"
        if exc.context and exc.problem:
            start = exc.context_mark
            where = ""
            if start is not None and start.line + 1 != line:
                where = f" on line {start.line + 1}"
            what += f" ({exc.context}{where})"
        field = format_path(field_at_line(text, line)) if line else ""
        raise error_cls(name, line, field, f"YAML syntax error: {what}") from None
    except yaml.YAMLError as exc:
        raise error_cls(name, None, "", f"YAML error: {exc}") from None
    except _KeyIssue as exc:
        raise error_cls(name, exc.line, format_path(exc.loc), exc.message) from None
    except RecursionError:
        raise error_cls(name, None, "", "the document is nested too deeply") from None
    finally:
        if loader is not None:
            loader.dispose()
    if loaded is None:
        raise error_cls(name, None, "", "the file is empty; expected a mapping of 'key: value'")
    data, lines = loaded
    if not isinstance(data, dict):
        raise error_cls(name, lines.root_line, "",
                        f"the top level must be a mapping of 'key: value', got {_kind(data)}")
    return data, lines


def load_model(
    path: str | PathLike[str],
    model_cls: type[M],
    *,
    section: str | None = None,
    error_cls: type[ConfigError] = ConfigError,
) -> M:
    """Read a YAML file and validate it (or one top-level section) with a model.

    Args:
        path: The file.
        model_cls: A pydantic model, normally with ``extra="forbid"``.
        section: Validate only ``data[section]`` (error paths keep the prefix).
        error_cls: Exception class to raise.

    Returns:
        The validated model instance.

    Raises:
        ConfigError: Any problem reading the file (see :func:`load_yaml`), a
            missing section, or the first validation error (further errors are
            listed in the hint).
    """
    data, lines = load_yaml(path, error_cls=error_cls)
    prefix: Loc = ()
    if section is not None:
        if section not in data:
            raise error_cls(str(path), lines.root_line, section,
                            f"missing section '{section}'", _suggest(section, data))
        data, prefix = data[section], (section,)
    try:
        return model_cls.model_validate(data)
    except pydantic.ValidationError as exc:
        raise error_from_validation(exc, data, lines, path, model_cls,
                                    prefix=prefix, error_cls=error_cls) from None
    except RecursionError:
        raise error_cls(str(path), None, "", "the document is nested too deeply") from None


def error_from_validation(
    exc: pydantic.ValidationError,
    data: Any,
    lines: LineMap,
    path: str | PathLike[str],
    model_cls: type[pydantic.BaseModel] | None = None,
    *,
    prefix: Loc = (),
    error_cls: type[ConfigError] = ConfigError,
) -> ConfigError:
    """Turn a pydantic ValidationError into a ConfigError with file, line and field.

    Args:
        exc: The validation error.
        data: The data that was validated (to tell real keys from union tags).
        lines: Line map of the whole file.
        path: The file.
        model_cls: The model validated, for field descriptions and allowed keys.
        prefix: Path of ``data`` inside the file (see ``load_model(section=)``).
        error_cls: Exception class to return.

    Returns:
        An exception for the first error; the others are listed in its hint.
    """
    found = [_describe_error(err, data, lines, model_cls, prefix) for err in exc.errors()]
    if not found:
        return error_cls(str(path), lines.root_line, format_path(prefix), str(exc))
    line, field, message, hint = found[0]
    if len(found) > 1:
        more = [f"  {path}:{ln}: {fd}: {msg}" for ln, fd, msg, _ in found[1:11]]
        if len(found) > 11:
            more.append(f"  ... and {len(found) - 11} more")
        hint = "\n".join(filter(None, [hint, f"{len(found) - 1} more error(s):", *more]))
    return error_cls(str(path), line, field, message, hint)


def _describe_error(
    err: Any, data: Any, lines: LineMap, model_cls: type[pydantic.BaseModel] | None, prefix: Loc
) -> tuple[int, str, str, str]:
    """One pydantic error → (line, field, message, hint)."""
    kind = err.get("type", "")
    loc = _resolve(data, tuple(err.get("loc", ())), kind)
    full = prefix + loc
    line = lines.line(full)
    field = format_path(full)
    info = _field_info(model_cls, loc) if model_cls is not None else None
    expected = _expected(info)
    hint = ""
    if kind == "missing" and loc:
        message = f"missing required field '{loc[-1]}'"
    elif kind == "extra_forbidden" and loc:
        allowed = _allowed_keys(model_cls, loc[:-1]) if model_cls is not None else []
        message = f"unknown key '{loc[-1]}'"
        hint = _suggest(str(loc[-1]), allowed)
        expected = ""
    elif kind == "value_error" and _named_field(err.get("msg", ""), full, lines) is not None:
        # a model validator that names the field first ("hst.max_pressure_bar: ...",
        # "ice.rated_speed_rpm must ..."): report that field and its line
        named = _named_field(err.get("msg", ""), full, lines)
        assert named is not None
        field, line = format_path(named), lines.line(named)
        info = _field_info(model_cls, named[len(prefix):]) if model_cls is not None else None
        expected = _expected(info)
        message = _VALUE_ERROR.sub("", err.get("msg", ""))
        stated = _NAMED.match(message)
        if stated is not None and message[stated.end():].strip(" :"):
            message = message[stated.end():].lstrip(" :")
    else:
        message = f"{err.get('msg', 'invalid value')} (got {_short(err.get('input'))})"
    if expected:
        message += f". Field: {expected}"
    return line, field, message, hint


_VALUE_ERROR = re.compile(r"^Value error, ")
_NAMED = re.compile(r"^(?:(?P<dotted>[A-Za-z_]\w*(?:\.[A-Za-z_]\w*)+)\b|(?P<plain>[A-Za-z_]\w*):)")


def _named_field(msg: str, loc: Loc, lines: LineMap) -> Loc | None:
    """The field a model validator's message starts with, if it is in the file below ``loc``."""
    m = _NAMED.match(_VALUE_ERROR.sub("", msg))
    if m is None:
        return None
    parts = tuple((m.group("dotted") or m.group("plain")).split("."))
    for n in range(len(parts), 0, -1):      # the longest part of the path that is in the file
        if tuple(loc) + parts[:n] in lines:
            return tuple(loc) + parts[:n]
    return None


def _resolve(data: Any, loc: Loc, kind: str) -> Loc:
    """Map a pydantic loc onto the data: drop union tags, keep real keys."""
    out: list[Any] = []
    node = data
    for i, part in enumerate(loc):
        last = i == len(loc) - 1
        if isinstance(node, dict):
            if part in node:
                out.append(part)
                node = node[part]
                continue
            match = [k for k in node if str(k) == str(part)]
            if match:
                out.append(match[0])
                node = node[match[0]]
                continue
            if last and kind == "missing":
                out.append(part)
        elif isinstance(node, list) and isinstance(part, int) and 0 <= part < len(node):
            out.append(part)
            node = node[part]
    return tuple(out)


def _candidates(tp: Any) -> list[Any]:
    origin = typing.get_origin(tp)
    if origin is typing.Annotated:
        return _candidates(typing.get_args(tp)[0])
    if origin in (typing.Union, types.UnionType):
        return [c for arg in typing.get_args(tp) for c in _candidates(arg)]
    return [tp]


def _lookup(model: type[pydantic.BaseModel], key: Any) -> Any:
    for name, info in model.model_fields.items():
        if key is not None and key in (name, info.alias, info.validation_alias):
            return info
    return None


def _step_types(types_: list[Any], key: Any) -> tuple[list[Any], Any]:
    """Types at ``key`` below any of ``types_``, and the FieldInfo if a field."""
    out: list[Any] = []
    info = None
    for tp in (c for t in types_ for c in _candidates(t)):
        origin, args = typing.get_origin(tp), typing.get_args(tp)
        if isinstance(tp, type) and issubclass(tp, pydantic.BaseModel):
            found = _lookup(tp, key)
            if found is not None:
                info = info or found
                out.append(found.annotation)
        elif origin in (list, set, frozenset, collections.abc.Sequence) and args:
            out.append(args[0])
        elif origin is tuple and args:
            out.append(args[0] if len(args) == 2 and args[1] is Ellipsis
                       else args[key] if isinstance(key, int) and key < len(args) else Any)
        elif origin in (dict, collections.abc.Mapping) and len(args) == 2:
            out.append(args[1])
    return out, info


def _field_info(model_cls: type[pydantic.BaseModel], loc: Loc) -> Any:
    types_: list[Any] = [model_cls]
    info = None
    for part in loc:
        types_, info = _step_types(types_, part)
    return info


def _allowed_keys(model_cls: type[pydantic.BaseModel], loc: Loc) -> list[str]:
    types_: list[Any] = [model_cls]
    for part in loc:
        types_, _ = _step_types(types_, part)
    keys: list[str] = []
    for tp in (c for t in types_ for c in _candidates(t)):
        if isinstance(tp, type) and issubclass(tp, pydantic.BaseModel):
            keys += [info.alias or name for name, info in tp.model_fields.items()]
    return list(dict.fromkeys(keys))


def _expected(info: Any) -> str:
    if info is None:
        return ""
    extra = info.json_schema_extra if isinstance(info.json_schema_extra, dict) else {}
    unit = extra.get("unit")
    text = info.description or ""
    if unit:
        text = f"{text} [{unit}]" if text else f"in {unit}"
    return text


def _suggest(key: str, allowed: Any) -> str:
    names = [str(k) for k in allowed]
    close = difflib.get_close_matches(key, names, n=3, cutoff=0.6)
    parts = []
    if close:
        parts.append("did you mean " + " or ".join(f"'{c}'" for c in close) + "?")
    if names:
        parts.append("allowed keys: " + ", ".join(names))
    return " ".join(parts)


def _kind(value: Any) -> str:
    return {list: "a list", str: "a string", type(None): "null"}.get(
        type(value), f"a {type(value).__name__}")


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
