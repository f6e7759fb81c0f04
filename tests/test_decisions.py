"""The repository stands on its own: the design decisions live in ``docs/decisions.md``.

Checked both ways: every section (anchor) of the page is cited by at least one docstring of the
code that depends on it, and every citation ``decisions.md#<anchor>`` anywhere in the repository
names an anchor that exists. No file refers to the project-external specification or to files
outside the repository.
"""

from __future__ import annotations

import ast
import os
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "decisions.md"
#: Folders that are not the project's own text (builds, environments, caches, outputs).
SKIP_DIRS = {".git", ".venv", "venv", "__pycache__", "_build", "_generated", "results", ".pytest_cache",
             "node_modules", "build", "dist"}
#: Packages whose docstrings must cite the decisions they depend on.
CODE_DIRS = ("ocp_crane", "controllers", "studies")
# Built so that this file does not contain the words it forbids.
FORBIDDEN = re.compile("|".join(map(re.escape, ("SP" + "EC", "../" + "shared"))))
CITATION = re.compile(r"decisions\.md#([A-Za-z0-9_-]+)")
ANCHOR = re.compile(r"^\(([a-z0-9-]+)\)=\s*$", re.M)


def _repo_files():
    for dirpath, dirnames, filenames in os.walk(ROOT):
        dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.endswith(".egg-info")]
        for name in filenames:
            path = Path(dirpath) / name
            try:
                text = path.read_text(encoding="utf-8")
            except (UnicodeDecodeError, OSError):
                continue  # binary files (images, compiled objects) say nothing
            yield path, text


def _anchors() -> list[str]:
    return ANCHOR.findall(PAGE.read_text(encoding="utf-8"))


def _docstrings(path: Path):
    tree = ast.parse(path.read_text(encoding="utf-8"))
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            doc = ast.get_docstring(node, clean=False)
            if doc:
                yield doc


def test_no_reference_outside_the_repository():
    bad = [f"{p.relative_to(ROOT)}:{i}: {line.strip()}"
           for p, text in _repo_files()
           for i, line in enumerate(text.splitlines(), 1) if FORBIDDEN.search(line)]
    assert not bad, "references to a file outside the repository:\n" + "\n".join(bad)


def test_page_exists_and_every_heading_has_a_stable_anchor():
    text = PAGE.read_text(encoding="utf-8")
    assert "Anti-Disturbance Hierarchical Sliding Mode Controller" in text  # the paper, by title
    assert "Zuo" in text and "Qian" in text  # and authors
    lines = text.splitlines()
    for i, line in enumerate(lines):
        if re.match(r"^#{2,3} ", line):
            assert i > 0 and ANCHOR.match(lines[i - 1]), f"heading without an anchor: {line!r}"
    anchors = _anchors()
    assert len(anchors) == len(set(anchors)) >= 10


def test_every_decision_is_cited_by_a_docstring():
    cited = set()
    for d in CODE_DIRS:
        for path in sorted((ROOT / d).rglob("*.py")):
            for doc in _docstrings(path):
                cited.update(CITATION.findall(doc))
    missing = [a for a in _anchors() if a not in cited]
    assert not missing, f"decisions no docstring cites (add docs/decisions.md#<anchor>): {missing}"


def test_every_citation_names_an_existing_decision():
    anchors = set(_anchors())
    bad = [f"{p.relative_to(ROOT)}: #{a}" for p, text in _repo_files() if p != PAGE
           for a in CITATION.findall(text) if a not in anchors]
    assert not bad, f"citations of sections that do not exist: {bad}"


@pytest.mark.parametrize("text, found", [("x SP" "EC §2 y", True), ("see ../" "shared/paper", True),
                                         ("ControllerSpec", False), ("decisions.md#pid", False)])
def test_the_forbidden_pattern_can_fail(text, found):
    assert bool(FORBIDDEN.search(text)) is found


def test_no_internal_tracker_jargon_in_what_users_read():
    jargon = re.compile(r"\(issue \d+\)|\bissue #?\d+\b", re.I)
    read = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    read += [p for d in CODE_DIRS for p in sorted((ROOT / d).rglob("*.py"))]
    bad = [f"{p.relative_to(ROOT)}:{i}" for p in read
           for i, line in enumerate(p.read_text(encoding="utf-8").splitlines(), 1) if jargon.search(line)]
    assert not bad, f"tracker jargon users cannot follow: {bad}"
