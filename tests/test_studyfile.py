"""Study files: the shipped examples validate; each bad file is one line and runs nothing."""

from pathlib import Path

import pytest

from studies.cli import main
from studies.experiment.studyfile import StudyFileError, load_study_file

EXAMPLES = sorted(p for p in (Path(__file__).parent.parent / "examples").glob("*.toml")
                  if not p.name.startswith("tune_"))  # tuning files: tests/test_tune_cli.py

GOOD = """
[study]
name = "t"
seed = 1
draws = 2
scenarios = ["random"]
metrics = ["mse", "chattering_energy"]
output = "out"
chunk_size = 1
duration = 2.0

[plant]
n_modes = 2

[parameters]
C_a = { low = 0.6, high = 1.0 }
EI = { low = 1.2e6, high = 1.8e6, scale = "log" }

[[controllers]]
name = "pid"
gains = { Kp = 450.0 }

[[controllers]]
name = "pid"
label = "pid2"

[executor]
kind = "serial"

[statistics]
baseline = "pid"
resamples = 200
claims = [{ name = "c", metric = "mse", controller = "pid2", baseline = "pid", min_reduction = 0.1 }]
"""

# (text replaced, replacement, words the one-line error must contain)
BAD = [
    ("draws = 2", "drawz = 2", ["[study]", "'drawz'", "did you mean 'draws'", "allowed are"]),
    ("draws = 2", 'draws = "two"', ["[study]", 'draws = "two"', "wrong type", "an integer"]),
    ("draws = 2", "draws = 0", ["[study]", "draws = 0", "not allowed", ">= 1"]),
    ("seed = 1", "seed = -3", ["seed = -3", ">= 0"]),
    ('output = "out"', 'output = ""', ['output = ""', "must name a folder"]),
    ('scenarios = ["random"]', 'scenarios = "random"', ['scenarios = "random"', "an array of strings"]),
    ("gains = { Kp = 450.0 }", 'gains = { Kp = "high" }', ["'pid' gains", "Kp = 'high'"]),
    ("C_a = { low = 0.6, high = 1.0 }", "C_a = 0.8", ["[parameters]", "C_a = 0.8", "wrong type"]),
    ("seed = 1", 'seed = 1\nintegrator = "euler"', ['integrator = "euler"', "etdrk4, rk4"]),
    ("duration = 2.0", "duration = 2.05", ["duration = 2.05", "whole number of periods"]),
    ('scenarios = ["random"]', 'scenarios = ["randon"]', ["scenarios = \"randon\"", "allowed are"]),
    ('metrics = ["mse", "chattering_energy"]', 'metrics = ["mse", "mse2"]', ['metrics = "mse2"', "allowed are"]),
    ('metrics = ["mse", "chattering_energy"]', 'metrics = ["compute_time_mean"]', ["compute_time_mean", "timing"]),
    ("n_modes = 2", "n_modes = 0", ["[plant]", "n_modes = 0", "[1, 30]"]),
    ("n_modes = 2", "n_mode = 2", ["[plant]", "'n_mode'", "did you mean 'n_modes'"]),
    ("C_a = { low = 0.6, high = 1.0 }", "C_a = { low = 1.0, high = 0.6 }", ["[parameters.C_a]", "high = 0.6", "> low"]),
    ("C_a = { low = 0.6, high = 1.0 }", "Ca = { low = 0.6, high = 1.0 }", ["[parameters]", "'Ca'", "'C_a'"]),
    ("C_a = { low = 0.6, high = 1.0 }", "L = { low = 5.0, high = 10.0 }", ["[parameters]", "'L'", "allowed are"]),
    ("C_a = { low = 0.6, high = 1.0 }", "C_a = { low = 0.6, hi = 1.0 }", ["[parameters.C_a]", "'hi'"]),
    ('EI = { low = 1.2e6, high = 1.8e6, scale = "log" }', 'EI = { low = -1.0, high = 1.8e6, scale = "log" }',
     ["[parameters.EI]", "-1.0"]),
    ('name = "pid"\ngains', 'name = "pdi"\ngains', ["[[controllers]] #1", 'name = "pdi"', "must be one of"]),
    ("gains = { Kp = 450.0 }", "gains = { kp = 450.0 }", ["'pid' gains", "no gain 'kp'", "Kp"]),
    ("gains = { Kp = 450.0 }", "gains = { Kp = -4.0 }", ["'pid' gains", "Kp = -4.0", ">= 0"]),
    ('label = "pid2"', 'label = "pid"', ["label = \"pid\"", "unique"]),
    ('label = "pid2"', 'label = "pid2"\noptions = { speed = 2 }', ["'pid2' options", "speed"]),
    ('kind = "serial"', 'kind = "cluster"', ["[executor]", 'kind = "cluster"', "serial, local, dask"]),
    ('kind = "serial"', 'kind = "serial"\nworkers = 0', ["[executor]", "workers = 0", ">= 1"]),
    ('baseline = "pid"\nresamples', 'baseline = "lqr"\nresamples', ["[statistics]", 'baseline = "lqr"', "pid, pid2"]),
    ("resamples = 200", "resamples = 5", ["resamples = 5", ">= 100"]),
    ('metric = "mse", controller', 'metric = "tip_rms", controller', ["claims", 'metric = "tip_rms"']),
    ("min_reduction = 0.1", "min_reduction = 1.5", ["min_reduction = 1.5"]),
    ("[executor]", "[exector]", ["top level", "'exector'", "did you mean 'executor'"]),
    ('name = "t"', 'name = "t', ["not valid TOML"]),
]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_validate(path):
    study = load_study_file(path)
    assert study.campaign.n_runs >= 2 and study.output.is_absolute() is path.is_absolute()


def test_good_file_gives_the_campaign(tmp_path):
    (tmp_path / "good.toml").write_text(GOOD)
    study = load_study_file(tmp_path / "good.toml")
    c = study.campaign
    assert (c.draws, c.seed, c.labels, c.plant) == (2, 1, ("pid", "pid2"), {"n_modes": 2})
    assert [(p.name, p.scale) for p in c.parameters] == [("C_a", "linear"), ("EI", "log")]
    assert study.executor.kind == "serial" and study.statistics.resamples == 200
    assert study.output == tmp_path / "out"
    assert study.statistics.claims[0].controller == "pid2"


@pytest.mark.parametrize("old, new, words", BAD, ids=[b[1].split("\n")[-1][:30] for b in BAD])
def test_bad_file_is_one_line_and_runs_nothing(tmp_path, capsys, old, new, words):
    assert old in GOOD
    path = tmp_path / "bad.toml"
    path.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(StudyFileError) as err:
        load_study_file(path)
    msg = str(err.value)
    assert "\n" not in msg and msg.startswith("bad.toml: ")
    for w in words:
        assert w in msg, (w, msg)
    # the command line: status 2, the same line on stderr, nothing written
    assert main(["study", str(path)]) == 2
    captured = capsys.readouterr()
    assert captured.err.strip() == f"crane study: error: {msg}" and captured.out == ""
    assert not (tmp_path / "out").exists()


def test_missing_file_and_missing_tables(tmp_path):
    with pytest.raises(StudyFileError, match="cannot be read"):
        load_study_file(tmp_path / "nope.toml")
    (tmp_path / "empty.toml").write_text("[study]\nname = 'x'\n")
    with pytest.raises(StudyFileError, match="top level: missing key 'controllers'"):
        load_study_file(tmp_path / "empty.toml")


def test_cli_runs_resumes_and_writes_tables(tmp_path, capsys):
    (tmp_path / "good.toml").write_text(GOOD)
    assert main(["study", str(tmp_path / "good.toml"), "--no-figures", "--quiet"]) == 0
    out = tmp_path / "out"
    for name in ("runs.csv", "statistics.csv", "claims.csv", "provenance.json", "manifest.json"):
        assert (out / name).exists(), name
    runs = (out / "runs.csv").read_text().splitlines()
    assert runs[0] == "# campaign: t" and runs[1].startswith("# config_hash: ")
    assert len([r for r in runs if not r.startswith("#")]) == 1 + 4  # header + 2 controllers x 2 draws
    capsys.readouterr()
    assert main(["study", str(tmp_path / "good.toml"), "--no-figures", "--quiet"]) == 0
    assert "resuming: 2 of 2 chunks already stored" in capsys.readouterr().out


def test_check_validates_and_runs_nothing(tmp_path, capsys):
    (tmp_path / "good.toml").write_text(GOOD)
    assert main(["study", str(tmp_path / "good.toml"), "--check"]) == 0
    assert "4 runs = 1 scenario(s) x 2 controller(s) x 2 draws, 2 chunks" in capsys.readouterr().out
    assert not (tmp_path / "out").exists()


def test_a_dead_worker_is_one_line_and_keeps_the_stored_chunks(tmp_path, capsys, monkeypatch):
    from concurrent.futures.process import BrokenProcessPool

    import studies.run.executors

    class DiesAfterOne(studies.run.executors.SerialExecutor):
        def map_unordered(self, fn, items):
            items = list(items)
            yield 0, fn(items[0])
            raise BrokenProcessPool("A process in the process pool was terminated abruptly")

    monkeypatch.setattr(studies.run.executors, "make_executor", lambda *a, **k: DiesAfterOne())
    (tmp_path / "good.toml").write_text(GOOD)
    assert main(["study", str(tmp_path / "good.toml"), "--quiet", "--no-figures"]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("crane study: error: a worker process died") and "1 of 2 chunks" in err
    assert "\n" not in err
    monkeypatch.undo()
    assert main(["study", str(tmp_path / "good.toml"), "--quiet", "--no-figures"]) == 0
    assert "resuming: 1 of 2 chunks already stored" in capsys.readouterr().out
