"""The specifications live in docs/, and everything cites them there.

``docs/model.md``, ``authors.md``, ``sembas.md`` and ``paper.md`` number their sections
(``## 3. Planners``, ``### 3.3 Vector-cost planner``). A citation names a page and a
section: ``docs/model.md §3.3`` anywhere, ``model.md §3.3`` within docs/, a bare ``§3.3``
for a page's own sections, and ``model.md §1.2, §1.3`` continues with the same page. A
page may also be cited by a quoted phrase of it: ``docs/model.md, "Rule sets"``.

These tests fail when a file of the repository points at a path outside it, cites a
specification file the repository does not hold, cites a section no page defines,
quotes a phrase its page does not contain, or links to a file that does not exist.
The one exemption is a docs page's "> History:" note, which says what older code and
commits called the page.
"""

from __future__ import annotations

import re
import subprocess
import sys
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"
#: The specifications the code implements (the other pages document tools).
SPECS = ("model.md", "authors.md", "sembas.md", "paper.md")

#: Paths outside the repository: the specification and reference folders that lay
#: beside it where it was first written, and that machine's checkout directory (spelt in
#: two pieces so that this file holds no such path itself).
OUTSIDE = re.compile(r"\.\./shared|\bshared/(?:spec|ref)\b|/" + "work" + "/")
#: The names those specifications had outside the repository.
OLD_SPEC = re.compile(r"\b(?:MODEL|AUTHORS_RULES|SEMBAS|PAPER_RESULTS)\.md\b")
_SECTION = r"§(\d+(?:\.\d+)*)"
#: A page named, then one or more sections: "model.md §1.2, §1.3 and §2".
CITATION = re.compile(r"\b((?:docs/)?[\w-]+\.md)\)?\s+" + _SECTION
                      + r"((?:(?:,\s*|\s+and\s+|\s+or\s+)" + _SECTION + r")*)")
MORE = re.compile(_SECTION)
BARE = re.compile(_SECTION)
#: A page named, then a quoted phrase of it (source strings escape the quotes).
QUOTED = re.compile(r"\b((?:docs/)?[\w-]+\.md)\)?,?\s+\(?\\?\"([^\"\\]{3,})\\?\"")
HEADING = re.compile(r"^#{2,4} (\d+(?:\.\d+)*)\.? +\S", re.M)
LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")

_SKIP_DIRS = {".git", "build", "dist", "runs", "results", "__pycache__", ".venv", "venv",
              "node_modules", ".mypy_cache", ".ruff_cache", ".pytest_cache"}
_BINARY = {".so", ".pyc", ".png", ".jpg", ".sqlite", ".parquet", ".feather", ".npz", ".gz"}


@cache
def repository_files() -> tuple[str, ...]:
    """Every file of the repository (tracked or new, not ignored), relative, sorted."""
    try:
        out = subprocess.run(["git", "ls-files", "-z", "--cached", "--others",
                              "--exclude-standard"], cwd=ROOT, capture_output=True,
                             check=True, timeout=60).stdout
        names = {n for n in out.decode().split("\0") if n and (ROOT / n).is_file()}
    except (OSError, subprocess.SubprocessError):  # not a git checkout: walk the tree
        names = {p.relative_to(ROOT).as_posix() for p in ROOT.rglob("*")
                 if p.is_file() and not _SKIP_DIRS & set(p.relative_to(ROOT).parts)
                 and not any(part.endswith(".egg-info") for part in p.parts)}
    return tuple(sorted(n for n in names if Path(n).suffix not in _BINARY))


def read_text(name: str) -> str | None:
    try:
        return (ROOT / name).read_text(encoding="utf-8")
    except UnicodeDecodeError:
        return None


@cache
def sections(page: str) -> frozenset[str]:
    """Section numbers a docs page defines (empty when the page does not exist)."""
    path = DOCS / page
    return frozenset(HEADING.findall(path.read_text())) if path.is_file() else frozenset()


def _normal(text: str) -> str:
    return " ".join(text.replace("\\", "").replace("`", "").split()).lower()


@dataclass(frozen=True)
class Problem:
    file: str
    line: int
    what: str

    def __str__(self) -> str:
        return f"{self.file}:{self.line}: {self.what}"


def problems(name: str) -> list[Problem]:
    """What is wrong with the citations and paths in one file of the repository."""
    text = read_text(name)
    if text is None:
        return []
    in_docs = name.startswith("docs/")
    own_page = name[len("docs/"):] if in_docs else None
    found: list[Problem] = []

    def line_of(pos: int) -> int:
        return text.count("\n", 0, pos) + 1

    history = _history_lines(text) if in_docs else set()
    for pattern, what in ((OUTSIDE, "points outside the repository"),
                          (OLD_SPEC, "cites a specification the repository does not hold")):
        for m in pattern.finditer(text):
            if line_of(m.start()) not in history:
                found.append(Problem(name, line_of(m.start()), f"{what}: {m.group(0)!r}"))

    cited_spans: list[range] = []
    for m in CITATION.finditer(text):
        page = _page(m.group(1), name)
        if page is None:
            continue
        cited_spans.append(range(m.start(), m.end()))
        numbers = [m.group(2), *MORE.findall(m.group(3))]
        for number in numbers:
            if number not in sections(page):
                found.append(Problem(name, line_of(m.start()),
                                     f"cites docs/{page} §{number}, which it does not define"))
    if own_page is not None:
        for m in BARE.finditer(text):
            if not any(m.start() in span for span in cited_spans) \
                    and m.group(1) not in sections(own_page):
                found.append(Problem(name, line_of(m.start()),
                                     f"cites §{m.group(1)}, which this page does not define"))
    for m in QUOTED.finditer(text):
        page = _page(m.group(1), name)
        if page is not None and (DOCS / page).is_file() and \
                _normal(m.group(2)) not in _normal((DOCS / page).read_text()):
            found.append(Problem(name, line_of(m.start()),
                                 f"quotes {m.group(2)!r}, which docs/{page} does not contain"))
    if name.endswith(".md"):
        for m in LINK.finditer(text):
            target = m.group(1).split("#", 1)[0]
            if not target or re.match(r"^[a-z]+:", target):
                continue
            if not ((ROOT / name).parent / target).exists():
                found.append(Problem(name, line_of(m.start()), f"links to missing {target}"))
    return found


def _page(cited: str, citing: str) -> str | None:
    """The docs page a citation names, or None when it names no docs page (a file
    elsewhere that happens to end in .md)."""
    if cited.startswith("docs/"):
        return cited[len("docs/"):]
    if citing.startswith("docs/") or (DOCS / cited).is_file():
        return cited
    return None


def _history_lines(text: str) -> set[int]:
    """Line numbers of "> History:" blockquotes (the note and its continuation lines)."""
    lines: set[int] = set()
    inside = False
    for number, line in enumerate(text.splitlines(), start=1):
        inside = line.startswith("> History:") or (inside and line.startswith(">"))
        if inside:
            lines.add(number)
    return lines


def _report(found: list[Problem]) -> str:
    return "\n".join(str(p) for p in found)


# ------------------------------------------------------------------ the docs themselves
@pytest.mark.parametrize("page", SPECS)
def test_specification_sections_are_numbered_in_order(page: str) -> None:
    numbers = HEADING.findall((DOCS / page).read_text())
    assert numbers, f"docs/{page} has no numbered sections"
    previous = [0]
    for number in numbers:
        parts = [int(p) for p in number.split(".")]
        if len(parts) <= len(previous):  # the next sibling of the section at that depth
            expected = previous[:len(parts) - 1] + [previous[len(parts) - 1] + 1]
        else:  # the first child of the previous section
            expected = previous + [1]
        assert parts == expected, (f"docs/{page}: §{number} follows "
                                   f"§{'.'.join(map(str, previous))}")
        previous = parts


def test_docs_cite_only_what_the_repository_holds() -> None:
    pages = [n for n in repository_files() if n == "README.md"
             or (n.startswith("docs/") and n.endswith(".md"))]
    assert {f"docs/{p}" for p in SPECS} <= set(pages)
    found = [p for name in pages for p in problems(name)]
    assert not found, _report(found)


def test_readme_lists_every_docs_page() -> None:
    readme = (ROOT / "README.md").read_text()
    for page in sorted(DOCS.glob("*.md")):
        assert f"](docs/{page.name})" in readme, f"README's Documentation misses {page.name}"


# ------------------------------------------------------------------ everything else
def test_code_cites_only_what_the_repository_holds() -> None:
    skip = {"README.md", "tests/test_docs.py"}
    names = [n for n in repository_files() if n not in skip and not n.startswith("docs/")]
    assert len(names) > 50 and "sim/race.py" in names  # the listing found the tree
    found = [p for name in names for p in problems(name)]
    assert not found, _report(found)


# ------------------------------------------------------------------ the checker itself
def test_the_checker_finds_each_kind_of_problem(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    docs = tmp_path / "docs"
    docs.mkdir()
    (docs / "model.md").write_text(
        "# M\n\n## 1. Track\n\n### 1.1 Constants\n\n## 2. Costs\n\n"
        "See §1.1 and §3; authors.md §1.\n\n"
        "> History: once MODEL.md section 1,\n> and MODEL.md again.\n")
    (docs / "authors.md").write_text(
        "# A\n\n## 1. Costs\n\nmodel.md §1.1, §2 and §2.4, then §1 and §2.\n"
        "[x](missing.md), [y](model.md), [z](https://example.org/x.md)\n")
    outside = "/" + "work" + "/shared"
    (tmp_path / "a.py").write_text(
        '"""docs/model.md §2, docs/model.md\n§9; see MODEL.md.\n'
        f'REF = "../shared/x.json" or "{outside}" or "shared/spec"\n'
        '(docs/model.md, \\"Costs\\") (docs/model.md, \\"Nope\\")"""\n')
    module = sys.modules[__name__]
    monkeypatch.setattr(module, "ROOT", tmp_path)
    monkeypatch.setattr(module, "DOCS", docs)
    sections.cache_clear()
    try:
        assert sections("model.md") == {"1", "1.1", "2"}
        assert [p.what for p in problems("docs/model.md")] == [
            "cites §3, which this page does not define"]
        assert [p.what for p in problems("docs/authors.md")] == [
            "cites docs/model.md §2.4, which it does not define",
            "cites §2, which this page does not define",
            "links to missing missing.md"]
        assert [(p.line, p.what) for p in problems("a.py")] == [
            (3, "points outside the repository: '../shared'"),
            (3, f"points outside the repository: '{outside[:-len('shared')]}'"),
            (3, "points outside the repository: 'shared/spec'"),
            (2, "cites a specification the repository does not hold: 'MODEL.md'"),
            (1, "cites docs/model.md §9, which it does not define"),
            (4, "quotes 'Nope', which docs/model.md does not contain")]
    finally:
        sections.cache_clear()
