"""The README and docs/*.md: every relative link resolves and every cited test exists (unit tier, no processes)."""

from __future__ import annotations

import ast
import re
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]

# [text](target) outside code; an image's ![alt](target) has the same shape.
_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")
_FENCE = re.compile(r"^(```|~~~)")
_HEADING = re.compile(r"^#{1,6}\s+(.*?)\s*#*\s*$")
# A cited test: `tests/test_x.py::test_name`, `::test_name` after such a file, or a bare `test_name` in backticks.
_CITED_FILE = re.compile(r"tests/(?:[\w/]+/)?test_\w+\.py")
_CITATION = re.compile(r"(tests/(?:[\w/]+/)?test_\w+\.py)?::(test_\w+)|`(test_\w+)`")


def _prose_lines(path: Path) -> list[str]:
    """The file's lines outside fenced code blocks (code is quoted, not linked or cited)."""
    lines, fenced = [], False
    for line in path.read_text(encoding="utf-8").splitlines():
        if _FENCE.match(line.strip()):
            fenced = not fenced
            continue
        if not fenced:
            lines.append(line)
    return lines


def github_slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped (letters of any script kept), spaces → '-'."""
    text = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", heading)  # a link in a heading anchors on its text
    return re.sub(r"[^\w\- ]", "", text.strip().lower()).replace(" ", "-")


@cache
def anchors(path: Path) -> frozenset[str]:
    """Every anchor GitHub gives the headings of a Markdown file (repeats get -1, -2, …)."""
    seen: dict[str, int] = {}
    out = set()
    for line in _prose_lines(path):
        match = _HEADING.match(line)
        if match is None:
            continue
        slug = github_slug(match.group(1))
        count = seen.get(slug, 0)
        seen[slug] = count + 1
        out.add(slug if count == 0 else f"{slug}-{count}")
    return frozenset(out)


def link_problems(path: Path) -> list[str]:
    """Relative links of one Markdown file that do not resolve to a file (and an #anchor to a heading)."""
    problems = []
    for line in _prose_lines(path):
        for target in _LINK.findall(line):
            if re.match(r"^[a-z][a-z0-9+.-]*:", target):  # https:, mailto:, …
                continue
            file_part, _, anchor = target.partition("#")
            resolved = (path.parent / file_part).resolve() if file_part else path
            if not resolved.exists():
                problems.append(f"{path.name}: {target} (no such file)")
            elif anchor and (resolved.suffix != ".md" or anchor not in anchors(resolved)):
                problems.append(f"{path.name}: {target} (no such heading)")
    return problems


@cache
def defined_tests(test_file: Path) -> frozenset[str]:
    """The test functions of a test file, from its syntax tree: `def test_*` at module level and in classes."""
    tree = ast.parse(test_file.read_text(encoding="utf-8"))
    names = set()
    for node in tree.body:
        bodies = node.body if isinstance(node, ast.ClassDef) else [node]
        for item in bodies:
            if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)) and item.name.startswith("test_"):
                names.add(item.name)
    return frozenset(names)


def all_defined_tests() -> frozenset[str]:
    return frozenset().union(*(defined_tests(p) for p in sorted((ROOT / "tests").rglob("test_*.py"))))


def citation_problems(path: Path) -> list[str]:
    """Test files and test names a Markdown file cites that the test suite does not have."""
    problems: list[str] = []
    last_file: str | None = None
    for line in _prose_lines(path):
        for cited in _CITED_FILE.findall(line):
            if not (ROOT / cited).is_file():
                problems.append(f"{path.name}: {cited} (no such test file)")
        for file_part, qualified, bare in _CITATION.findall(line):
            if bare:
                if bare not in all_defined_tests():
                    problems.append(f"{path.name}: {bare} (no such test)")
                continue
            last_file = file_part or last_file
            if last_file is None:
                problems.append(f"{path.name}: ::{qualified} (no test file before it)")
            elif (ROOT / last_file).is_file() and qualified not in defined_tests(ROOT / last_file):
                problems.append(f"{path.name}: {last_file}::{qualified} (no such test)")
    return problems


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_relative_link_resolves_to_a_file_and_heading(doc: Path) -> None:
    assert link_problems(doc) == []


@pytest.mark.parametrize("doc", DOCS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_every_cited_test_name_exists_in_the_test_files(doc: Path) -> None:
    assert citation_problems(doc) == []


def test_the_readme_is_a_guide_of_at_most_200_lines() -> None:
    assert len((ROOT / "README.md").read_text(encoding="utf-8").splitlines()) <= 200


def test_the_slug_follows_github() -> None:
    assert github_slug("Does online ΔK pay off?") == "does-online-δk-pay-off"
    assert github_slug("Flying a real autopilot") == "flying-a-real-autopilot"
    assert github_slug("`fcbridge verify`: recheck a run") == "fcbridge-verify-recheck-a-run"


def test_the_checks_catch_a_broken_link_a_missing_heading_and_a_wrong_test_name(tmp_path: Path) -> None:
    (tmp_path / "other.md").write_text("# A heading\n", encoding="utf-8")
    doc = tmp_path / "doc.md"
    doc.write_text(
        "# Top\n[ok](other.md#a-heading) [self](#top) [web](https://example.org/x)\n"
        "[gone](missing.md) [no anchor](other.md#b-heading)\n"
        "```\n[in code](nowhere.md) tests/test_docs.py::test_not_there\n```\n"
        "`tests/test_docs.py::test_the_slug_follows_github`, `::test_no_such_name`, `test_not_a_test_anywhere`,"
        " `tests/test_nothing_here.py`\n",
        encoding="utf-8",
    )
    assert link_problems(doc) == ["doc.md: missing.md (no such file)", "doc.md: other.md#b-heading (no such heading)"]
    assert citation_problems(doc) == [
        "doc.md: tests/test_nothing_here.py (no such test file)",
        "doc.md: tests/test_docs.py::test_no_such_name (no such test)",
        "doc.md: test_not_a_test_anywhere (no such test)",
    ]
