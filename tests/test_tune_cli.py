"""``crane tune``: bad tuning files are one line, exit 2, no output; a tiny tuning writes its files;
tuned-gains files feed ``crane compare --gains`` and study files."""

from pathlib import Path

import numpy as np
import pytest

from studies.cli import main
from studies.experiment import GainsFileError, load_gains_file, write_gains_file
from studies.tuning import load_tuning_file

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "tune_paper.toml"

GOOD = """
[tuning]
name = "t"
controllers = ["pid", "hsmc"]
trials = 3
output = "out"
[parameters]
C_d = { low = 0.6, high = 1.0 }
[training]
scenarios = ["none"]
draws = 2
seed = 1
duration = 2.0
[heldout]
scenarios = ["none", "random"]
draws = 3
seed = 2
duration = 2.0
[objective]
terms = { mse = 1.0 }
[space.pid]
omega = { low = 0.5, high = 2.0 }
[executor]
kind = "serial"
[statistics]
resamples = 200
claims = "none"
"""

BAD = [
    ('controllers = ["pid", "hsmc"]', 'controllers = ["pid", "pdi"]', ["[tuning]", "controllers", "'pdi'", "not known"]),
    ("omega = { low = 0.5, high = 2.0 }", "omgea = { low = 0.5, high = 2.0 }",
     ["[space.pid]", "unknown parameter 'omgea'", "allowed are omega"]),
    ("omega = { low = 0.5, high = 2.0 }", "omega = { low = 2.0, high = 0.5 }", ["[space.pid]", "high = 0.5", "> low = 2.0"]),
    ("omega = { low = 0.5, high = 2.0 }", "omega = { low = 0.0, high = 2.0, log = true }",
     ["[space.pid]", "low = 0.0", "log", "cannot touch 0"]),
    ("C_d = { low = 0.6, high = 1.0 }", "C_d = { low = 1.0, high = 0.6 }", ["[parameters.C_d]", "high = 0.6"]),
    ("C_d = { low = 0.6, high = 1.0 }", "C_q = { low = 0.6, high = 1.0 }", ["unknown parameter 'C_q'"]),
    ("trials = 3", "trials = 0", ["[tuning]", "trials = 0", "[1, 1000000]"]),
    ("trials = 3", "trials = -2", ["[tuning]", "trials = -2", "[1, 1000000]"]),
    ("terms = { mse = 1.0 }", "terms = { mse = 1.0, msr = 2.0 }", ["[objective] terms", "'msr'", "allowed are"]),
    ("terms = { mse = 1.0 }", "terms = { mse = 1.0 }\npareto = [\"mse\", \"jerk\"]", ["[objective] pareto", "'jerk'"]),
    ("seed = 2\n", "seed = 1\n", ["[heldout]", "share", "run seed"]),
    ('scenarios = ["none", "random"]', 'scenarios = ["none"]', ["[heldout]", "scenario type out"]),
    ("[space.pid]", "[space.lqr]", ["[space]", "unknown controller 'lqr'"]),
    ('claims = "none"', 'claims = "none"\n[convergence]\nwindow = 0.0', ["[convergence]", "window = 0.0", "(0, 1]"]),
    ('claims = "none"', 'claims = "none"\n[convergence]\npatience = 3', ["[convergence]", "patience"]),
    ("seed = 2\n", "seed = 2\noutside = 1.5\n", ["[heldout]", "outside = 1.5", "[0, 1)"]),
    ("seed = 1\n", "seed = 1\noutside = 0.5\n", ["[training]", "outside"]),
    ("seed = 2\n", "seed = 2\noutside = 0.34\n", ["[heldout]", "draws = 3", "2 draw(s) inside the box and 1 "
                                                 "outside", "at least 2 of each"]),
    ("draws = 3\n", "draws = 1\n", ["[heldout]", "draws = 1", "1 draw per scenario", "at least 2"]),
]


def run_cli(argv, capsys):
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("old, new, words", BAD, ids=[b[1].split("\n")[-1][:30] for b in BAD])
def test_bad_tuning_file_is_one_line_exit_2_and_no_output(tmp_path, capsys, old, new, words):
    assert old in GOOD
    (tmp_path / "bad.toml").write_text(GOOD.replace(old, new, 1))
    code, out, err = run_cli(["tune", str(tmp_path / "bad.toml")], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("crane tune: error: bad.toml:")
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "out").exists()


def test_the_example_validates():
    tf = load_tuning_file(EXAMPLE)
    tu = tf.tuning
    assert tu.controllers == ("pid", "lqr", "hsmc", "nnsmc", "proposed")
    assert tu.training.n_runs == 20 and tu.trials == 60 and len(tu.seeds) == 3
    assert len(tu.claims) == 4


def test_a_tiny_tuning_writes_gains_that_compare_and_study_files_accept(tmp_path, capsys):
    (tmp_path / "t.toml").write_text(GOOD)
    code, out, err = run_cli(["tune", str(tmp_path / "t.toml"), "--no-figures"], capsys)
    assert code == 0, err
    # one line per finished trial as it finishes (serial executor: the studies run here)
    import re

    text = err.replace("\r", "\n")  # the bar redraws itself with carriage returns
    lines = re.findall(r"^  (pid|hsmc) seed 0 trial (\d)/3: objective (\S+), best (\S+) \(trial (\d)\)(.*)$", text, re.M)
    assert [(c, int(k)) for c, k, *_ in lines] == [("pid", 1), ("pid", 2), ("pid", 3), ("hsmc", 1), ("hsmc", 2),
                                                 ("hsmc", 3)]
    assert all(note == ", the defaults" for c, k, *_, note in lines if k == "1")
    for c in ("pid", "hsmc"):  # best so far: the running minimum of the objectives
        values = [float(v) for cc, _, v, *_ in lines if cc == c]
        bests = [float(b) for cc, _, _, b, *_ in lines if cc == c]
        assert np.allclose(bests, np.minimum.accumulate(values), rtol=1e-3)
    folder = tmp_path / "out"
    for name in ("trials.csv", "heldout.csv", "ranking.csv", "summary.md", "tuning"):
        assert (folder / name).exists(), name
    files = sorted((folder / "tuned").glob("*.toml"))
    assert [f.name.split("-")[0] for f in files] == ["hsmc", "pid"]
    tf = load_tuning_file(tmp_path / "t.toml")
    assert all(f.name.endswith(f"-{tf.tuning.config_hash[:12]}.toml") for f in files)
    controller, gains, meta = load_gains_file(files[1])
    assert controller == "pid" and set(gains) <= {"Kp", "Ki", "Kd"} and meta["evaluations"] == 3 * 2
    # a study file takes the tuned gains
    (tmp_path / "s.toml").write_text(f"""
[study]
name = "s"
seed = 3
draws = 2
scenarios = ["none"]
duration = 2.0
metrics = ["mse"]
[[controllers]]
name = "pid"
[[controllers]]
name = "pid"
label = "pid-tuned"
gains_file = "{files[1]}"
""")
    from studies.experiment import load_study_file

    study = load_study_file(tmp_path / "s.toml")
    assert study.campaign.controller("pid-tuned").gains == gains
    code, out, err = run_cli(["compare", "--controllers", "pid", "--scenarios", "none", "--gains", str(files[1]),
                              "--out", str(tmp_path / "cmp"), "--no-figures", "--no-timeseries",
                              "--no-progress"], capsys)
    assert code == 0, err
    assert "pid-tuned" in out


def test_bad_gains_files_name_the_key(tmp_path):
    good = write_gains_file(tmp_path / "g.toml", controller="pid", gains={"Kp": 900.0}, point={"omega": 1.4},
                            meta={"seed": 0})
    assert load_gains_file(good)[:2] == ("pid", {"Kp": 900.0})
    for text, word in ((good.read_text().replace("Kp = 900.0", "Kq = 900.0"), "no gain 'Kq'"),
                       (good.read_text().replace('controller = "pid"', 'controller = "pdi"'), 'controller = "pdi" is not allowed'),
                       (good.read_text().replace("Kp = 900.0", "Kp = -900.0"), "Kp = -900.0"),
                       (good.read_text().replace("-v1", "-v9"), "format")):
        (tmp_path / "bad.toml").write_text(text)
        with pytest.raises(GainsFileError, match=word):
            load_gains_file(tmp_path / "bad.toml")
