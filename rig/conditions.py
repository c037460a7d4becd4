"""The condition grammar of cyclograms: tokenizer and recursive-descent parser.

A condition ends a step when it holds (``until: ...``)::

    condition := term ("and" term)*  |  term ("or" term)*
    term      := operand op quantity ["for" duration]
    operand   := SIGNAL | abs(SIGNAL) | rate(SIGNAL) | abs(rate(SIGNAL))
    op        := "<" | "<=" | ">" | ">="

``rate`` is the time derivative the runner estimates; its threshold is in the
signal's unit per second (``rad/s^2``, ``bar/s``).  ``for 2 s`` means the
comparison must hold continuously for 2 s.  One condition uses one kind of
join: mixing ``and`` and ``or`` is rejected rather than guessed at, and
parentheses for grouping are not part of the grammar (split the step in two).

Text is tokenized by a regular expression and parsed by hand; it is never
passed to ``eval``.  Anything outside the grammar (quotes, ``;``, ``:``,
``[``, attribute access, unknown functions) is a
:class:`~foundation.errors.CyclogramError` that shows where the text went wrong and
a few valid conditions.  The tokens and :class:`TokenStream` are shared with
the one-line step grammar in :mod:`rig.cyclogram`.
"""
from __future__ import annotations

import difflib
import re
from dataclasses import dataclass
from typing import Iterable, Mapping, Sequence

from drivers.signals import SignalSpec, SignalTable
from foundation.errors import CyclogramError
from foundation.units import parse_quantity, rate_unit

__all__ = [
    "Comparison",
    "Condition",
    "parse_condition",
    "signal_index",
    "Signals",
    "GrammarError",
    "Token",
    "describe_token",
    "TokenStream",
    "CONDITION_EXAMPLES",
    "MAX_DURATION_S",
]

#: Shown with every condition parse error.
CONDITION_EXAMPLES = (
    "em/speed > 150 rad/s",
    "hst/pressure >= 200 bar for 0.5 s",
    "em/speed > 1400 rpm and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s",
)

KEYWORDS = frozenset({"and", "or", "for", "until", "timeout", "to", "over", "not", "abs", "rate"})
_OPS = ("<", "<=", ">", ">=")
_FN_NAMES = {"value": "{}", "abs": "abs({})", "rate": "rate({})", "abs_rate": "abs(rate({}))"}


@dataclass(frozen=True)
class Comparison:
    """One term of a condition, e.g. ``abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s``.

    Attributes:
        signal: Canonical signal name, e.g. ``"kes1/speed"``.
        fn: ``"value"``, ``"abs"``, ``"rate"`` (d/dt) or ``"abs_rate"``.
        op: ``"<"``, ``"<="``, ``">"`` or ``">="``.
        threshold: SI value (for rates: SI unit per second).
        hold_s: The comparison must hold continuously this long [s]; 0 means
            as soon as it is true.
    """

    signal: str
    fn: str
    op: str
    threshold: float
    hold_s: float = 0.0

    def operand(self) -> str:
        """The left-hand side as written: ``abs(rate(em/speed))``."""
        return _FN_NAMES[self.fn].format(self.signal)


@dataclass(frozen=True)
class Condition:
    """Terms joined by one kind of join.

    Attributes:
        terms: The comparisons, at least one.
        join: ``"and"`` (all must hold) or ``"or"`` (any).
        text: The condition as written.
    """

    terms: tuple[Comparison, ...]
    join: str
    text: str


@dataclass(frozen=True)
class Token:
    """A token: kind is ``word``, ``op``, ``(``, ``)`` or ``,``; pos/end index the text."""

    kind: str
    text: str
    pos: int
    end: int

    @property
    def lower(self) -> str:
        return self.text.lower()


class GrammarError(Exception):
    """Internal: a parse error at a character position, turned into CyclogramError."""

    def __init__(self, message: str, pos: int, hint: str = "") -> None:
        super().__init__(message)
        self.message, self.pos, self.hint = message, pos, hint


_TOKEN = re.compile(
    r"(?P<ws>\s+)|(?P<op>[<>=!]=|=[<>]|[<>=])|(?P<paren>[()])|(?P<comma>,)"
    r"|(?P<word>[^\s()<>=!,;:'\"`\[\]{}\\#@$&|~?]+)"
)
_NUMBER = re.compile(r"[+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?")


def tokenize(text: str) -> list[Token]:
    """Split text into tokens.

    Raises:
        GrammarError: A character that has no place in a cyclogram.
    """
    tokens: list[Token] = []
    pos = 0
    while pos < len(text):
        m = _TOKEN.match(text, pos)
        if m is None:
            raise GrammarError(f"unexpected character {text[pos]!r}", pos)
        kind = m.lastgroup or ""
        if kind != "ws":
            kind = m.group() if kind == "paren" else {"comma": ","}.get(kind, kind)
            tokens.append(Token(kind, m.group(), m.start(), m.end()))
        pos = m.end()
    return tokens


class TokenStream:
    """A cursor over the tokens of one text."""

    def __init__(self, text: str) -> None:
        self.text = text
        self.tokens = tokenize(text)
        self.i = 0

    def peek(self, ahead: int = 0) -> Token | None:
        j = self.i + ahead
        return self.tokens[j] if j < len(self.tokens) else None

    def next(self) -> Token | None:
        tok = self.peek()
        if tok is not None:
            self.i += 1
        return tok

    @property
    def pos(self) -> int:
        """Character position of the next token (end of text at the end)."""
        tok = self.peek()
        return tok.pos if tok is not None else len(self.text)

    @property
    def last_end(self) -> int:
        return self.tokens[self.i - 1].end if self.i else 0

    def at_word(self, *words: str) -> bool:
        tok = self.peek()
        return tok is not None and tok.kind == "word" and tok.lower in words

    def expect(self, kind: str, what: str) -> Token:
        tok = self.next()
        if tok is None or tok.kind != kind:
            pos = tok.pos if tok else len(self.text)
            raise GrammarError(f"expected {what}, got {describe_token(tok)}", pos)
        return tok

    def expect_word(self, word: str, what: str) -> Token:
        if not self.at_word(word):
            tok = self.peek()
            raise GrammarError(f"expected '{word}' {what}, got {describe_token(tok)}", self.pos)
        return self.next()  # type: ignore[return-value]


def _pos(tok: Token | None, ts: TokenStream) -> int:
    return tok.pos if tok is not None else len(ts.text)


def describe_token(tok: Token | None) -> str:
    """``'x'`` for a token, ``the end of the text`` for None."""
    return "the end of the text" if tok is None else f"{tok.text!r}"


Signals = Iterable[SignalSpec] | SignalTable | Mapping[str, SignalSpec]


def signal_index(signals: Signals) -> dict[str, SignalSpec]:
    """``{name: spec}`` from a sequence of specs, a SignalTable or a mapping."""
    if isinstance(signals, SignalTable):
        return {s.name: s for s in signals.specs}
    if isinstance(signals, Mapping):
        return dict(signals)
    return {s.name: s for s in signals}


def unknown_signal_hint(
    name: str, sigs: Mapping[str, SignalSpec], kinds: Sequence[str] = ()
) -> str:
    """'did you mean ...?' for an unknown name, else the list of known names."""
    pool = [n for n, s in sigs.items() if not kinds or s.kind in kinds]
    lowered = {n.lower(): n for n in pool}
    close = [lowered[name.lower()]] if name.lower() in lowered else []
    close += [c for c in difflib.get_close_matches(name, pool, n=3, cutoff=0.5) if c not in close]
    if close:
        return "did you mean " + " or ".join(f"'{c}'" for c in close) + "?"
    return "known signals: " + ", ".join(pool)


def read_signal(
    ts: TokenStream, sigs: Mapping[str, SignalSpec], what: str = "a signal name"
) -> SignalSpec:
    """Read one signal name; unknown names get a close-match suggestion."""
    tok = ts.next()
    if tok is None or tok.kind != "word":
        raise GrammarError(f"expected {what}, got {describe_token(tok)}", _pos(tok, ts))
    if tok.text in sigs:
        return sigs[tok.text]
    if _NUMBER.match(tok.text):
        raise GrammarError(f"expected {what}, got the number {tok.text!r} (the signal comes "
                           "first: 'em/speed > 150 rad/s', not '150 rad/s < em/speed')", tok.pos)
    if tok.lower in KEYWORDS:
        raise GrammarError(f"expected {what}, got the keyword {tok.text!r}", tok.pos)
    raise GrammarError(f"unknown signal {tok.text!r}", tok.pos, unknown_signal_hint(tok.text, sigs))


def read_quantity(
    ts: TokenStream, unit: str, what: str, sigs: Mapping[str, SignalSpec] | None = None
) -> float:
    """Read ``<number>[ ]<unit>`` and return it in SI (``unit``).

    The unit is the rest of the number's word (``1450rpm``) or the next word
    unless that is a keyword (``to 1 for 2 s``: ``for`` is not a unit).
    """
    tok = ts.next()
    if tok is None or tok.kind != "word":
        raise GrammarError(f"expected {what}, got {describe_token(tok)}", _pos(tok, ts))
    sigs = sigs or {}
    if tok.text in sigs:
        raise GrammarError(f"expected {what}, got the signal {tok.text!r} (a signal can only be "
                           "compared with a number)", tok.pos)
    text = tok.text
    nxt = ts.peek()
    if _NUMBER.fullmatch(tok.text) and nxt is not None and nxt.kind == "word" \
            and nxt.lower not in KEYWORDS and nxt.text not in sigs:
        ts.next()
        text = f"{tok.text} {nxt.text}"
    try:
        return parse_quantity(text, unit)
    except ValueError as exc:
        raise GrammarError(f"{what}: {exc}", tok.pos) from None


#: the longest duration a cyclogram may give (a step, a timeout, a 'for' time): one week
MAX_DURATION_S = 7 * 24 * 3600.0


def read_duration(ts: TokenStream, what: str) -> float:
    """Read a non-negative duration in s (``"2 s"``, ``"300 ms"``), at most :data:`MAX_DURATION_S`."""
    pos = ts.pos
    value = read_quantity(ts, "s", what)
    if value < 0:
        raise GrammarError(f"{what} must not be negative (got {value:g} s)", pos)
    if value > MAX_DURATION_S:
        raise GrammarError(f"{what} of {value:g} s is longer than a week ({MAX_DURATION_S:g} s)", pos)
    return value


def _read_operand(ts: TokenStream, sigs: Mapping[str, SignalSpec]) -> tuple[str, SignalSpec]:
    tok = ts.peek()
    nxt = ts.peek(1)
    if tok is not None and tok.kind == "word" and nxt is not None and nxt.kind == "(":
        if tok.lower == "abs":
            ts.next(), ts.next()
            if ts.at_word("rate"):
                ts.next()
                ts.expect("(", "'(' after 'rate'")
                spec = read_signal(ts, sigs)
                ts.expect(")", "')' to close 'rate('")
                fn = "abs_rate"
            else:
                spec = read_signal(ts, sigs, "a signal name or rate(...) inside abs(...)")
                fn = "abs"
            ts.expect(")", "')' to close 'abs('")
            return fn, spec
        if tok.lower == "rate":
            ts.next(), ts.next()
            if ts.at_word("abs"):
                raise GrammarError("rate(abs(...)) is not supported; write abs(rate(...))", ts.pos)
            spec = read_signal(ts, sigs)
            ts.expect(")", "')' to close 'rate('")
            return "rate", spec
        raise GrammarError(f"unknown function {tok.text!r}; only abs(...), rate(...) and "
                           "abs(rate(...)) are allowed", tok.pos)
    return "value", read_signal(ts, sigs, "a signal name, abs(...) or rate(...)")


def _read_term(ts: TokenStream, sigs: Mapping[str, SignalSpec]) -> Comparison:
    fn, spec = _read_operand(ts, sigs)
    tok = ts.next()
    if tok is None or tok.kind != "op":
        raise GrammarError(f"expected a comparison (<, <=, >, >=) after "
                           f"{_FN_NAMES[fn].format(spec.name)}, got {describe_token(tok)}",
                           _pos(tok, ts))
    if tok.text not in _OPS:
        better = {"=<": " (write '<=')", "=>": " (write '>=')"}.get(tok.text, "")
        raise GrammarError(f"'{tok.text}' is not allowed{better}: measured values are compared "
                           "with <, <=, > or >=, never for equality", tok.pos)
    unit = spec.unit if fn in ("value", "abs") else rate_unit(spec.unit)
    pos = ts.pos
    threshold = read_quantity(ts, unit, f"threshold for {spec.name}", sigs)
    if fn in ("abs", "abs_rate") and threshold < 0:
        raise GrammarError(f"an absolute value is never negative (threshold {threshold:g})", pos)
    hold = 0.0
    if ts.at_word("for"):
        ts.next()
        hold = read_duration(ts, "the 'for' time")
    return Comparison(spec.name, fn, tok.text, threshold, hold)


def read_condition(
    ts: TokenStream, sigs: Mapping[str, SignalSpec], stop: Sequence[str] = ()
) -> Condition:
    """Parse a condition from the cursor up to the end or a ``stop`` keyword."""
    if ts.peek() is None:
        raise GrammarError("expected a condition, got the end of the text", ts.pos)
    start = ts.pos
    terms = [_read_term(ts, sigs)]
    join = ""
    while ts.at_word("and", "or"):
        word = ts.next()
        assert word is not None
        if join and word.lower != join:
            raise GrammarError(
                f"cannot mix 'and' and 'or' in one condition (is it 'a and (b or c)' or "
                f"'(a and b) or c'?); use only '{join}' here, or split the step in two "
                "(parentheses for grouping are not supported)", word.pos)
        join = word.lower
        terms.append(_read_term(ts, sigs))
    tok = ts.peek()
    if tok is not None and tok.lower not in stop:
        allowed = ", ".join(f"'{w}'" for w in ("and", "or", *stop))
        raise GrammarError(f"unexpected {tok.text!r} after a comparison; expected {allowed} "
                           "or the end of the condition", tok.pos)
    return Condition(tuple(terms), join or "and", ts.text[start:ts.last_end])


#: bounds of a condition: its text, its comparisons (each is evaluated every tick), the text echoed in errors
MAX_CONDITION_CHARS = 1000
MAX_CONDITION_TERMS = 16
_ECHO = 120


def grammar_error(
    exc: GrammarError, text: str, path: str, line: int, field: str, examples: Sequence[str]
) -> CyclogramError:
    """CyclogramError for a GrammarError: caret under the text, then examples."""
    lines = []
    if exc.hint:
        lines.append(exc.hint)
    if "\n" not in text:
        lo = max(0, exc.pos - _ECHO // 2)              # a window of the text around the error
        shown = text[lo:lo + _ECHO]
        lines += [f"  {'...' if lo else ''}{shown}{'...' if lo + _ECHO < len(text) else ''}",
                  "  " + " " * (exc.pos - lo + (3 if lo else 0)) + "^"]
    lines.append("valid examples:")
    lines += [f"  {e}" for e in examples]
    return CyclogramError(path, line, field, exc.message, "\n".join(lines))


def parse_condition(
    text: str,
    signals: Signals,
    *,
    line: int = 0,
    path: str = "<text>",
    field: str = "until",
) -> Condition:
    """Parse a condition text.

    Args:
        text: E.g. ``"em/speed > 150 rad/s and abs(rate(em/speed)) < 0.5 rad/s^2 for 1 s"``.
        signals: The stand's signal table (any kind of signal may be tested).
        line: Line of the text in its file, for the error.
        path: The file, for the error.
        field: The field, for the error (e.g. ``"steps[3].until"``).

    Returns:
        The parsed condition; thresholds in SI.

    Raises:
        CyclogramError: The text is not a condition of the grammar, names an
            unknown signal, or uses a unit that does not fit the signal.
    """
    sigs = signal_index(signals)
    if len(text) > MAX_CONDITION_CHARS:
        raise CyclogramError(str(path), line, field, f"a condition of {len(text)} characters "
                             f"(at most {MAX_CONDITION_CHARS})", "split the step, or simplify the condition; "
                             "valid examples:\n" + "\n".join(f"  {e}" for e in CONDITION_EXAMPLES))
    try:
        ts = TokenStream(text)
        cond = read_condition(ts, sigs)
        if len(cond.terms) > MAX_CONDITION_TERMS:
            raise CyclogramError(str(path), line, field, f"a condition of {len(cond.terms)} comparisons "
                                 f"(at most {MAX_CONDITION_TERMS}: each is evaluated every tick)",
                                 "valid examples:\n" + "\n".join(f"  {e}" for e in CONDITION_EXAMPLES))
        return cond
    except GrammarError as exc:
        raise grammar_error(exc, text, str(path), line, field, CONDITION_EXAMPLES) from None
