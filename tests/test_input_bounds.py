"""Every input file bounded and checked before any run (issue 26, the medium and low cases).

Each hostile input gives one line on stderr and exit status 2 within 2 s of CPU, and nothing
runs: the functions that would run a campaign, a tuning or a matrix are replaced by ones that
fail the test if called.
"""

import os
import re
import time
from pathlib import Path

import pytest

from studies.cli import main

ROOT = Path(__file__).resolve().parents[1]
TUNE = (ROOT / "examples" / "tune_paper.toml").read_text()
GAINS_HEAD = 'format = "ocp-crane-tuned-gains-v1"\ncontroller = "{c}"\n'


def _tune(line="", sub=None):
    """The shipped tuning file with ``sub = (pattern, replacement)`` applied and ``line`` appended."""
    text = TUNE if sub is None else re.sub(sub[0], lambda m: sub[1], TUNE, count=1, flags=re.M)
    assert sub is None or text != TUNE, f"{sub[0]!r} is not in the shipped tuning file: the case tests nothing"
    return text + ("\n" + line + "\n" if line else "")


def _storage(url):
    return _tune(sub=(r"^\[tuning\]\n", f"[tuning]\nstorage = {url}\n"))


@pytest.fixture
def no_run(monkeypatch):
    """Anything that would start simulating fails the test (the guard of test_cli_first_hour, and the tuning)."""
    import studies.tuning
    from test_cli_first_hour import guard_runs

    def boom(*a, **k):
        raise AssertionError("a tuning started before the input was refused")

    monkeypatch.setattr(studies.tuning, "run_tuning", boom)
    return guard_runs(monkeypatch)


def _files(tmp):
    fifo = tmp / "fifo.toml"
    os.mkfifo(fifo)
    (tmp / "missing").mkdir()
    (tmp / "missing").rmdir()
    return {
        # name: (command line, text of FILE or None, words of the one line)
        "tuning file a FIFO": (["tune", str(fifo), "--check"], None, "not a regular file"),
        "tuning file /dev/zero": (["tune", "/dev/zero", "--check"], None, "not a regular file"),
        "tuning file a folder": (["tune", str(tmp), "--check"], None, "not a regular file"),
        "gains file a FIFO": (["compare", "--gains", str(fifo)], None, "not a regular file"),
        "robustness file a FIFO": (["robustness", str(fifo)], None, "not a regular file"),
        "study file /dev/zero": (["study", "/dev/zero", "--check"], None, "not a regular file"),
        "seeds = [10**400]": (["tune", "FILE", "--check"], _tune(sub=(r"^seeds = .*$", "seeds = [1" + "0" * 400 + "]")),
                              "seeds = [10000000000"),
        "omega high = 1e308": (["tune", "FILE", "--check"], _tune("[space.pid]\nomega = { high = 1e308 }"),
                               "[space.pid] the high corner of the space gives no valid gains"),
        "workers = 1e9": (["tune", "FILE", "--check"], _tune(sub=(r'^kind = "local"$', 'kind = "local"\nworkers = 1000000000')),
                          "workers = 1000000000 is not allowed"),
        "resamples = 1e8": (["tune", "FILE", "--check"], _tune(sub=(r"^resamples = .*$", "resamples = 1e8")),
                            "resamples = 100000000.0 has the wrong type"),
        "trials = 10**12": (["tune", "FILE", "--check"], _tune(sub=(r"^trials = .*$", "trials = 1000000000000")),
                            "trials = 1000000000000 is not allowed"),
        "name with ../": (["tune", "FILE", "--check"], _tune(sub=(r"^name = .*$", 'name = "../../evil"')),
                          'name = "../../evil" is not allowed: must be a plain name'),
        "output = ~/x": (["tune", "FILE", "--check"], _tune(sub=(r"^\[tuning\]\n", '[tuning]\noutput = "~/x"\n')),
                         'output = "~/x" is not allowed'),
        "20,000-part dotted key": (["tune", "FILE", "--check"], "a" + ".a" * 20000 + " = 1\n", "nested 20000 levels"),
        "500 nested arrays": (["tune", "FILE", "--check"], "a = " + "[" * 500 + "]" * 500 + "\n", "nested 500 levels"),
        "gains file without [gains]": (["compare", "--gains", "FILE"], GAINS_HEAD.format(c="pid"),
                                       "missing key 'gains'"),
        "NN-SMC centers of 100,000": (["compare", "--gains", "FILE"], GAINS_HEAD.format(c="nnsmc") + "[gains]\ncenters = ["
                                      + ", ".join(["0.1"] * 100_000) + "]\n", "centers has 100000 values"),
        "robustness --out /dev/null": (["robustness", str(ROOT / "examples" / "robustness" / "quick.toml"), "--out",
                                        "/dev/null"], None, "--out /dev/null is a file, not a folder"),
        "robustness file nested": (["robustness", "FILE"], "[robustness]\na = " + "{x = " * 40 + "1" + "}" * 40,
                                   "nested"),
        "robustness seeds = 10**12": (["robustness", "FILE"], "[robustness]\nseeds = 1000000000000\n",
                                      "seeds = 1000000000000 is not allowed"),
        "robustness plant_modes = 100000": (["robustness", "FILE"], "[robustness]\nplant_modes = 100000\n",
                                            "plant_modes = 100000 is not allowed"),
        "robustness duration = 1e300": (["robustness", "FILE"], "[robustness]\nduration = 1e300\n",
                                        "duration = 1e+300 is not allowed"),
    } | {f"storage {kind}": (["tune", "FILE", "--check"], _storage(url), words) for kind, url, words in [
        ("empty", '""', "must be a database URL"),
        ("unknown scheme", '"foo://x/y"', "has scheme 'foo'"),
        ("http", '"http://example.org/db"', "has scheme 'http'"),
        ("file URL", '"file:///tmp/x.db"', "has scheme 'file'"),
        ("no scheme", '"just-a-name"', "is not a database URL"),
        ("sqlite without a path", '"sqlite://"', "must name an SQLite file"),
        ("sqlite in memory", '"sqlite:///:memory:"', "must name an SQLite file"),
        ("sqlite path in a missing folder", f'"sqlite:///{tmp}/missing/x.db"', "which does not exist"),
        ("sqlite path a folder", f'"sqlite:///{tmp}"', "names the folder"),
        ("a space", '"sqlite:///a b.db"', "without spaces or control characters"),
        ("a newline", '"sqlite:///a\\nb.db"', "without spaces or control characters"),
        ("server without a host", '"postgresql://"', "must name the database server's host"),
        ("port out of range", '"postgresql://u@h:99999/db"', "has port 99999"),
        ("server without a database", '"postgresql://u@h"', "must name the database"),
    ]}


def test_every_hostile_input_is_one_line_and_exit_2_within_2_s_before_any_run(tmp_path, capsys, no_run):
    cases = _files(tmp_path)
    assert sum(k.startswith("storage ") for k in cases) >= 13
    failures = []
    for name, (argv, text, words) in cases.items():
        if text is not None:
            path = tmp_path / f"case-{len(failures)}-{abs(hash(name))}.toml"
            path.write_text(text)
            argv = [str(path) if a == "FILE" else a for a in argv]
        start = time.process_time()
        try:
            code = main(argv)
        except SystemExit as exc:
            code = exc.code
        cpu = time.process_time() - start
        out, err = capsys.readouterr()
        lines = err.strip().splitlines()
        if not (code == 2 and len(lines) == 1 and words in lines[0] and cpu < 2.0):
            failures.append(f"{name}: exit {code}, {cpu:.2f} s CPU, stderr {err.strip()[:300]!r}")
    assert not failures, "\n".join(failures)
    assert no_run == []


def test_the_shipped_examples_still_validate(capsys, no_run):
    assert main(["tune", str(ROOT / "examples" / "tune_paper.toml"), "--check"]) == 0
    assert main(["tune", str(ROOT / "examples" / "tune_paper.toml"), "--check", "--storage",
                 f"sqlite:///{ROOT / 'out-never-written.db'}"]) == 0
    assert not (ROOT / "out-never-written.db").exists()


def test_storage_on_the_command_line_is_checked_like_the_file(tmp_path, capsys):
    assert main(["tune", str(ROOT / "examples" / "tune_paper.toml"), "--check", "--storage",
                 f"sqlite:///{tmp_path}/missing/x.db"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--storage" in err and "does not exist" in err


def test_a_tuning_name_cannot_put_its_database_outside_the_output_folder(tmp_path):
    from studies.tuning.results import storage_urls

    from test_tuning_verify import _tuning

    import dataclasses

    evil = dataclasses.replace(_tuning(), name="../../evil")
    with pytest.raises(ValueError, match="outside"):
        storage_urls(evil, tmp_path)
    (url,) = storage_urls(_tuning(), tmp_path).values()
    assert Path(url[len("journal:"):]).parent == (tmp_path / "tuning").resolve()


def test_nnsmc_centers_are_bounded_by_size():
    from controllers.nnsmc import MAX_CENTERS, NnSmcGains

    assert len(NnSmcGains(centers=tuple(range(MAX_CENTERS))).centers) == MAX_CENTERS
    with pytest.raises(ValueError, match=r"NnSmcGains.centers has 33 values: must have 1 to 32"):
        NnSmcGains(centers=tuple(range(MAX_CENTERS + 1)))


# -- the low items ------------------------------------------------------------------------
def test_every_subcommand_exits_2_on_a_usage_error(capsys):
    from studies.cli import build_parser

    commands = sorted(build_parser()._subparsers._group_actions[0].choices)
    assert {"audit", "study", "tune", "verify", "robustness", "cache"} <= set(commands)
    for command in commands:
        with pytest.raises(SystemExit) as exc:
            main([command, "--no-such-option"])
        assert exc.value.code == 2, command
        assert capsys.readouterr().err.strip().count("\n") <= 1, command  # one line (argparse: usage + error)


def test_crane_tune_handles_sigterm_like_ctrl_c(tmp_path, monkeypatch, capsys):
    import signal

    import studies.tuning
    from test_tune_cli import GOOD

    def killed(*a, **k):  # the tuning gets SIGTERM while it runs
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(5)
        raise AssertionError("SIGTERM was not handled")

    monkeypatch.setattr(studies.tuning, "run_tuning", killed)
    (tmp_path / "t.toml").write_text(GOOD)
    before = signal.getsignal(signal.SIGTERM)
    assert main(["tune", str(tmp_path / "t.toml"), "--quiet"]) == 130
    assert "interrupted: the completed trials are stored" in capsys.readouterr().err
    assert signal.getsignal(signal.SIGTERM) is before  # restored


def test_a_trial_abandoned_by_a_kill_leaves_no_fail_row(monkeypatch):
    import socket
    import subprocess
    import sys

    import optuna

    from studies.tuning.trials import run_trials, study_name, trials_table
    from test_tuning_verify import _summary, _tuning

    tuning = _tuning(trials=2)
    storage = optuna.storages.InMemoryStorage()
    study = optuna.create_study(study_name=study_name(tuning, "pid", 0, "single"), storage=storage)
    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    trial = study.ask()  # killed between ask and suggest: a RUNNING trial without parameters
    trial.set_user_attr("worker", f"{socket.gethostname()}:{dead.pid}")
    run_trials(tuning, "pid", 0, "single", storage, evaluate=lambda c, g: _summary(g.get("Kp", 450.0)))
    table = trials_table(tuning, storage)
    assert list(table["state"]) == ["COMPLETE", "COMPLETE"]
    assert [t.state.name for t in study.get_trials()] == ["FAIL", "COMPLETE", "COMPLETE"]


def test_env_actions_that_are_not_numbers_are_refused():
    pytest.importorskip("gymnasium")
    from studies.interop import CraneEnv

    env = CraneEnv("none-v1")
    env.reset(seed=0)
    for action in ("1", True, [True], ["0.5"], None):
        with pytest.raises(ValueError, match="must be numbers"):
            env.step(action)
    env.step(1.0)
    env.step([1])  # an integer force is a force
