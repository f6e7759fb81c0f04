"""The one TOML reader and checker: every file a user may receive (study, tuning, tuned-gains,
robustness) is read within the same limits and refused in the same one-line style."""

from __future__ import annotations

import time

import pytest

from studies.robustness import RobustnessConfig
from studies.experiment import GainsFileError, load_gains_file
from studies.experiment import StudyFileError, load_study_file
from studies.experiment.tomlfile import LIMITS, TomlFileError, nesting
from studies.tuning import TuningFileError, load_tuning_file

#: Every reader of a TOML file and the error it raises (each a TomlFileError).
READERS = {"study": (load_study_file, StudyFileError), "tuning": (load_tuning_file, TuningFileError),
           "gains": (load_gains_file, GainsFileError), "robustness": (RobustnessConfig.from_toml, TomlFileError)}


@pytest.mark.parametrize("text, words", [
    ("x = 1\n" * 200_000, [f"larger than {LIMITS['file_bytes']} bytes"]),
    ("a = " + "[" * 500 + "]" * 500 + "\n", ["nested", "levels deep", f"at most {LIMITS['depth']}"]),
    ("a = " + "{ b = " * 300 + "1" + " }" * 300 + "\n", ["nested", f"at most {LIMITS['depth']}"]),
    ("a" + ".a" * 100_000 + " = 1\n", ["nested 100000 levels deep"]),
    ('[study]\nname = "t"\n' + "[" + "x." * 40 + "y]\n", ["nested", f"at most {LIMITS['depth']}"]),
    ("[a\n", ["not valid TOML"]),
], ids=["size", "arrays", "tables", "dotted-key", "headers", "syntax"])
@pytest.mark.parametrize("kind", list(READERS))
def test_every_file_is_refused_before_parsing_within_two_seconds(tmp_path, kind, text, words):
    read, error = READERS[kind]
    assert issubclass(error, TomlFileError)
    path = tmp_path / "big.toml"
    path.write_text(text)
    start = time.perf_counter()
    with pytest.raises(error) as err:
        read(path)
    assert time.perf_counter() - start < 2.0
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("big.toml: ")
    for w in words:
        assert w in msg, (w, msg)


@pytest.mark.parametrize("kind, text, words", [
    ("study", '[study]\nname = "s"\nseed = 1\ndraws = 2\nscenarios = ["none"]\ncolor = 1\n[[controllers]]\nname = "pid"\n',
     ["[study] unknown key 'color'", "allowed are"]),
    ("tuning", '[tuning]\nname = "t"\ncontrollers = ["pid"]\ntrials = 1\nsampler = 3\n[training]\n[heldout]\n',
     ["[tuning] sampler = 3 has the wrong type: expected a string"]),
    ("gains", 'format = "ocp-crane-tuned-gains-v1"\ncontroller = "pid"\ntrail = 3\n',
     ["top level: unknown key 'trail' (did you mean 'trial'?)"]),
    ("robustness", "[robustness]\nseeds = nan\n", ["[robustness] seeds = nan is not allowed: must be finite"]),
])
def test_one_error_style_names_the_file_the_table_and_the_key(tmp_path, kind, text, words):
    read, error = READERS[kind]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(error) as err:
        read(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("bad.toml: "), msg
    for w in words:
        assert w in msg, (w, msg)


def test_strings_and_comments_do_not_count_as_nesting():
    assert nesting('a = "[[[[[[[.........]"  # {{{{{{{ ....\nb = \'\'\'[[[[\n]]]]\'\'\'\nc = [1.5, [2]]\n') == 2
    assert nesting("[a.b.c]\nx.y = 1\n") == 3
