"""The documentation: README.md stays a front page, and every link in it and in docs/*.md leads somewhere.

* README.md has at most 200 lines (the details live in docs/);
* every markdown link and image in README.md and docs/*.md is relative and resolves to a file inside
  the repository; a ``#anchor`` names a heading of the target file (GitHub's slugs: lowercase,
  punctuation other than ``-`` and ``_`` dropped, spaces to ``-``, ``-1``, ``-2`` ... for repeats);
* no web links, and nothing points at the shared directory the project sits beside (only the
  repository is published).

Links inside fenced code blocks and code spans are not links and are not checked.
"""
from __future__ import annotations

import re
import unicodedata
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
FILES = [README, *DOCS]
OUTSIDE = "../" + "shared"          # the directory beside the checkout; spelled so this file does not name it

README_MAX_LINES = 200

_FENCE = re.compile(r"^ {0,3}(`{3,}|~{3,}).*?^ {0,3}\1[`~]*[ \t]*$", re.M | re.S)
_CODE_SPAN = re.compile(r"(`+)(?:(?!\n[ \t]*\n).)+?\1", re.S)
_TEXT = r"\[(?:[^\[\]]|\[[^\[\]]*\])*\]"
_INLINE_LINK = re.compile(_TEXT + r"\(\s*<?([^()\s<>]*)>?(?:\s+(?:\"[^\"]*\"|'[^']*'))?\s*\)")
_REF_DEF = re.compile(r"^ {0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$", re.M)
_HEADING = re.compile(r"^ {0,3}(#{1,6})[ \t]+(.*?)(?:[ \t]+#+)?[ \t]*$", re.M)
_SCHEME = re.compile(r"^[A-Za-z][A-Za-z0-9+.-]*:")


def _without_code(text: str) -> str:
    """The text with fenced code blocks and code spans blanked (line numbers kept)."""
    blank = lambda m: re.sub(r"[^\n]", " ", m.group(0))  # noqa: E731
    return _CODE_SPAN.sub(blank, _FENCE.sub(blank, text))


def slug(heading: str) -> str:
    """GitHub's anchor for a heading's text."""
    text = re.sub(r"!?\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\([^)]*\)", r"\1", heading)   # a link: its text
    keep = []
    for ch in text.strip().lower():
        cat = unicodedata.category(ch)
        if ch in " -" or cat[0] in "LMN" or cat == "Pc":
            keep.append("-" if ch == " " else ch)
    return "".join(keep)


def anchors(path: Path) -> set[str]:
    """Every heading anchor of a markdown file, repeats numbered the way GitHub numbers them."""
    text = _FENCE.sub("", path.read_text(encoding="utf-8"))
    seen: dict[str, int] = {}
    out = set()
    for m in _HEADING.finditer(text):
        s = slug(m.group(2))
        n = seen.get(s, 0)
        out.add(s if n == 0 else f"{s}-{n}")
        seen[s] = n + 1
    return out


def links(path: Path) -> list[tuple[int, str]]:
    """(line, target) of every inline link, image and reference definition outside code."""
    text = _without_code(path.read_text(encoding="utf-8"))
    found = [(m.start(), m.group(1)) for m in _INLINE_LINK.finditer(text)]
    found += [(m.start(), m.group(1)) for m in _REF_DEF.finditer(text)]
    return sorted((text.count("\n", 0, pos) + 1, target) for pos, target in found)


def _problem(path: Path, target: str) -> str | None:
    if not target:
        return "empty link target"
    if _SCHEME.match(target) or target.startswith("//"):
        return "not a relative link (no web or absolute links in the docs)"
    file_part, _, anchor = target.partition("#")
    if file_part.startswith("/"):
        return "an absolute path"
    dest = (path.parent / file_part).resolve() if file_part else path
    try:
        dest.relative_to(ROOT)
    except ValueError:
        return "outside the repository"
    if not dest.exists():
        return "no such file"
    if anchor:
        if dest.suffix != ".md" or dest.is_dir():
            return "an anchor into a file that is not markdown"
        if anchor not in anchors(dest):
            return f"no heading with the anchor #{anchor} in {dest.relative_to(ROOT)}"
    return None


def test_the_slugs_follow_github():
    assert slug("The energy-recovery map (Fig. 5)") == "the-energy-recovery-map-fig-5"
    assert slug("Bus ↔ stand: `rig scale`") == "bus--stand-rig-scale"
    assert slug("The KES stand's supervisor and safe stop") == "the-kes-stands-supervisor-and-safe-stop"
    assert slug("One tick's data path") == "one-ticks-data-path"
    assert slug("`rig review` and the HTML report") == "rig-review-and-the-html-report"
    assert slug("numba_cache and [the docs](x.md)") == "numba_cache-and-the-docs"


def test_links_in_code_are_not_links(tmp_path):
    md = tmp_path / "x.md"
    md.write_text("# Title\n\n```\n[a](nowhere.md)\n```\n\nsee `[b](nowhere.md)` and [c](#title) and\n"
                  "![d](y.png 'pic')\n\n[e]: z.md\n", encoding="utf-8")
    assert links(md) == [(7, "#title"), (8, "y.png"), (10, "z.md")]
    assert anchors(md) == {"title"}


def test_the_readme_is_a_front_page():
    n = len(README.read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines (at most {README_MAX_LINES}): move details into docs/"


def test_the_docs_exist():
    names = {p.name for p in DOCS}
    assert {"cli.md", "stands.md", "models.md", "safety.md", "logs.md", "benchmarks.md",
            "architecture.md", "realtime.md"} <= names


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_every_link_resolves_inside_the_repository(path):
    bad = [f"{path.relative_to(ROOT)}:{line}: ({target}) {why}"
           for line, target in links(path) if (why := _problem(path, target))]
    assert not bad, "broken links:\n" + "\n".join(bad)


@pytest.mark.parametrize("path", FILES, ids=[str(p.relative_to(ROOT)) for p in FILES])
def test_nothing_points_outside_the_repository(path):
    text = path.read_text(encoding="utf-8")
    hits = [i for i, line in enumerate(text.splitlines(), 1) if OUTSIDE in line]
    assert not hits, f"{path.relative_to(ROOT)} mentions {OUTSIDE} on lines {hits}"
    web = [i for i, line in enumerate(_without_code(text).splitlines(), 1) if re.search(r"\]\(\s*<?https?:", line)]
    assert not web, f"{path.relative_to(ROOT)} has web links on lines {web}"
