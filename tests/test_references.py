"""What the command line points a user at exists: every repository file that a subcommand's
``--help`` names, and every ``docs/<page>.md#<label>`` that a message, docstring or the README
names (issue 29: ``crane study --help`` pointed at a module that had moved)."""

import re
from pathlib import Path

import pytest

from studies.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]
#: A path inside the repository, as help texts write them (``studies/tuning/file.py``).
PATH = re.compile(r"\b((?:studies|controllers|ocp_crane|docs|examples)/[\w./-]+\.(?:py|md|toml|json))\b")
ANCHOR = re.compile(r"\b(docs/\w+\.md)#([\w-]+)")


def _helps():
    sub = next(a for a in build_parser()._actions if a.dest == "command").choices
    for name, parser in sub.items():
        yield name, " ".join(parser.format_help().split())
        for action in parser._actions:  # crane cache adopt, ...
            if isinstance(getattr(action, "choices", None), dict):
                for inner, p in action.choices.items():
                    yield f"{name} {inner}", " ".join(p.format_help().split())


def test_the_pattern_finds_a_moved_module():
    assert PATH.findall("See studies/studyfile.py or examples/*.toml.") == ["studies/studyfile.py"]
    assert not (ROOT / "studies" / "studyfile.py").exists()  # where crane study --help once pointed


# ids "crane-docs", not "docs": a test whose keywords hold a marker's name is skipped by conftest
@pytest.mark.parametrize("command, text", list(_helps()), ids=[f"crane-{c.replace(' ', '-')}" for c, _ in _helps()])
def test_every_file_a_help_names_exists(command, text):
    for path in PATH.findall(text):
        assert (ROOT / path).is_file(), f"crane {command} --help names {path}, which does not exist"


def test_every_docs_anchor_named_in_the_code_and_readme_is_a_label_of_its_page():
    sources = [ROOT / "README.md", *sorted(p for d in ("studies", "controllers", "ocp_crane")
                                           for p in (ROOT / d).rglob("*.py"))]
    found = {}
    for src in sources:
        for page, label in ANCHOR.findall(src.read_text(encoding="utf-8")):
            found.setdefault((page, label), src.relative_to(ROOT))
    assert ("docs/decisions.md", "nmpc") in found  # the scan reads what it should
    for (page, label), src in sorted(found.items()):
        text = (ROOT / page).read_text(encoding="utf-8")
        assert f"\n({label})=\n" in text, f"{src} names {page}#{label}: no '({label})=' label on that page"
