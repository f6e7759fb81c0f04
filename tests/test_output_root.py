"""Every command's default output lands under one root, ``results/<command>/`` (issue 29, must show 4)."""

import argparse
import types
from pathlib import Path

from studies.cli import build_parser

ROOT = Path(__file__).resolve().parents[1]

#: Subcommands that write no result (they print, or sign a cache on purpose), and ``crane docs``, which
#: builds the Sphinx site into its build folder: each is listed here so that a new command must be classified.
WRITES_NO_RESULT = {"model": "prints", "cache": "signs a cache folder it is given",
                    "verify": "checks a folder it is given", "docs": "docs/_build/html, the Sphinx build folder"}


def _subcommands():
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _out_action(p):
    return next((a for a in p._actions if {"--out", "--output"} & set(a.option_strings)), None)


def _default_output(name, p, tmp_path):
    """Where ``crane <name>`` writes when given no output option (None: it writes nothing by default)."""
    action = _out_action(p)
    if action is not None and action.default is not None:
        return Path(action.default)
    if name == "simulate":
        from studies.cli.simulate import _output_file

        args = types.SimpleNamespace(out=None, controller=["pid"])
        return _output_file("", args, types.SimpleNamespace(name="none-v1"), "png").parent
    if name == "study":
        from studies.experiment import parse_study_file

        doc = {"study": {"name": "r", "seed": 1, "draws": 2, "scenarios": ["none"]}, "controllers": [{"name": "pid"}]}
        return parse_study_file(doc, base=tmp_path).output
    if name == "tune":
        from studies.tuning.file import load_tuning_file

        text = (ROOT / "examples" / "tune_fast.toml").read_text()
        (tmp_path / "t.toml").write_text(text)
        return load_tuning_file(tmp_path / "t.toml").output
    if name == "train":
        from studies.interop.training import load_train_file

        (tmp_path / "t.toml").write_text((ROOT / "examples" / "train_tiny.toml").read_text())
        return load_train_file(tmp_path / "t.toml").output
    if name == "audit":  # writes audit.md and the runs only with --out
        assert action is not None and action.default is None
        return None
    raise AssertionError(f"crane {name}: its default output is not classified in this test")


def test_every_subcommand_writes_under_results_by_default(tmp_path):
    found = {}
    for name, p in _subcommands().items():
        if name in WRITES_NO_RESULT:
            continue
        found[name] = _default_output(name, p, tmp_path)
    expected = {"compare": "results/compare", "simulate": "results/simulate", "margins": "results/margins",
                "robustness": "results/robustness", "study": "results/study/r", "tune": "results/tune/tune-fast",
                "train": "results/train/train-tiny",
                "audit": None}
    assert {k: (None if v is None else v.as_posix()) for k, v in found.items()} == expected
    # relative to the working directory, never to the file (tmp_path) nor absolute
    assert all(not v.is_absolute() and v.parts[:2] == ("results", k) for k, v in found.items() if v is not None)

    # the shipped study examples (tests/test_studyfile.py::test_examples_validate) and tuning examples name no
    # output: they write under results/ too; tests/test_golden.py checks their config hashes are unchanged
    from studies.tuning.file import load_tuning_file

    for path in sorted((ROOT / "examples").glob("tune_*.toml")):
        assert load_tuning_file(path).output.parts[:2] == ("results", "tune"), path
