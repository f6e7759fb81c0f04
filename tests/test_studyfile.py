"""Study files: the shipped examples validate; each bad file is one line and runs nothing."""

import json
from pathlib import Path

import pytest

from studies.cli import main
from studies.experiment import StudyFileError, load_study_file

EXAMPLES = sorted(p for p in (Path(__file__).parent.parent / "examples").glob("*.toml")
                  if not p.name.startswith(("tune_", "train_")))  # tests/test_tune_cli.py, tests/test_train.py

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
    ("draws = 2", "draws = 0", ["[study]", "draws = 0", "not allowed", "[1, 100000]"]),
    # oversize and hostile values: one line each, before anything runs
    ("draws = 2", "draws = 1000000000", ["draws = 1000000000", "[1, 100000]"]),
    ("duration = 2.0", "duration = 1e7", ["duration = 10000000.0", "at most 100000 periods"]),
    ("duration = 2.0", "duration = 1" + "0" * 400, ["duration = <integer of 401 digits>", "64 bits"]),
    ("seed = 1", "seed = 1" + "0" * 30, ["seed = <integer of 31 digits>", "64 bits"]),
    ("resamples = 200", "resamples = 1000000000", ["resamples = 1000000000", "[100, 100000]"]),
    ('kind = "serial"', 'kind = "serial"\nworkers = 10000000000', ["workers = 10000000000", "[1, 256]"]),
    ('scenarios = ["random"]', 'scenarios = ["random", "random-v1"]', ["repeat a scenario", "random-v1"]),
    ("gains = { Kp = 450.0 }", 'gains = { anti_windup = "no" }', ["'pid' gains", "anti_windup = 'no'",
                                                                   "true or false"]),
    ("gains = { Kp = 450.0 }", "gains = { Kp = 1979-05-27 }", ["gains", "Kp", "dates and times"]),
    ("gains = { Kp = 450.0 }", "gains = { Kp = 1e300 }", ["Kp = 1e+300", "<= 1e+12"]),
    ('output = "out"', 'output = "../elsewhere"', ['output = "../elsewhere"', "inside the study file's folder"]),
    ('output = "out"', 'output = "/etc/crane"', ['output = "/etc/crane"', "inside the study file's folder"]),
    ('output = "out"', 'output = "a/../../b"', ["inside the study file's folder"]),
    ('name = "t"', 'name = "../../evil"', ['name = "../../evil"', "plain name"]),
    ("n_modes = 2", "n_modes = 2\nc = 1e308", ["[plant]", "c = 1e+308", "<= 1e+07"]),
    ("n_modes = 2", "n_modes = 2\nm_t = " + "9" * 500, ["[plant]", "m_t", "64 bits"]),
    ("seed = 1", "seed = -3", ["seed = -3", ">= 0"]),
    ('output = "out"', 'output = ""', ['output = ""', "must name a folder"]),
    ('scenarios = ["random"]', 'scenarios = "random"', ['scenarios = "random"', "an array of strings"]),
    ("gains = { Kp = 450.0 }", 'gains = { Kp = "high" }', ["'pid' gains", "Kp = 'high'"]),
    ("C_a = { low = 0.6, high = 1.0 }", "C_a = 0.8", ["[parameters]", "C_a = 0.8", "wrong type"]),
    ("seed = 1", 'seed = 1\nintegrator = "euler"', ['integrator = "euler"', "etdrk4, rk4"]),
    ("seed = 1", 'seed = 1\nscenario_seeds = "yes"', ['scenario_seeds = "yes"', "true or false"]),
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
    ('kind = "serial"', 'kind = "serial"\nworkers = 0', ["[executor]", "workers = 0", "[1, 256]"]),
    ('baseline = "pid"\nresamples', 'baseline = "lqr"\nresamples', ["[statistics]", 'baseline = "lqr"', "pid, pid2"]),
    ("resamples = 200", "resamples = 5", ["resamples = 5", "[100, 100000]"]),
    ('metric = "mse", controller', 'metric = "tip_rms", controller', ["claims", 'metric = "tip_rms"']),
    ("min_reduction = 0.1", "min_reduction = 1.5", ["min_reduction = 1.5"]),
    ("[executor]", "[exector]", ["top level", "'exector'", "did you mean 'executor'"]),
    ('name = "t"', 'name = "t', ["not valid TOML"]),
]


@pytest.mark.parametrize("path", EXAMPLES, ids=[p.name for p in EXAMPLES])
def test_examples_validate(path):
    study = load_study_file(path)
    # the shipped examples name no output: the working directory's results/study/<name>
    assert study.campaign.n_runs >= 2 and study.output == Path("results", "study", study.campaign.name)


def test_good_file_gives_the_campaign(tmp_path):
    (tmp_path / "good.toml").write_text(GOOD)
    study = load_study_file(tmp_path / "good.toml")
    c = study.campaign
    assert (c.draws, c.seed, c.labels, c.plant) == (2, 1, ("pid", "pid2"), {"n_modes": 2})
    assert [(p.name, p.scale) for p in c.parameters] == [("C_a", "linear"), ("EI", "log")]
    assert study.executor.kind == "serial" and study.statistics.resamples == 200
    assert study.output == tmp_path / "out"
    assert study.statistics.claims[0].controller == "pid2"
    assert c.scenario_seeds is False


def test_scenario_seeds_give_each_scenario_its_own_run_seeds(tmp_path):
    from studies.experiment import get_scenario

    (tmp_path / "good.toml").write_text(GOOD)
    (tmp_path / "own.toml").write_text(GOOD.replace("seed = 1", "seed = 1\nscenario_seeds = true", 1))
    c = load_study_file(tmp_path / "own.toml").campaign
    assert c.scenario_seeds is True
    assert c.run_seeds("random") == get_scenario("random").run_seeds(c.draws)  # as run_study seeds them
    assert c.run_seeds("random") != load_study_file(tmp_path / "good.toml").campaign.run_seeds("random")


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
    assert not any(r.startswith("#") for r in runs) and len(runs) == 1 + 4  # header + 2 controllers x 2 draws
    assert json.loads((out / "runs.units.json").read_text())["provenance"]["campaign"] == "t"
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


def test_dask_address_in_a_study_file_is_not_used_without_confirmation(tmp_path, capsys):
    import socket

    with socket.socket() as server:
        server.bind(("127.0.0.1", 0))
        server.listen()
        server.settimeout(0.3)
        port = server.getsockname()[1]
        text = GOOD.replace('kind = "serial"', f'kind = "dask"\naddress = "tcp://127.0.0.1:{port}"')
        (tmp_path / "remote.toml").write_text(text)
        assert main(["study", str(tmp_path / "remote.toml"), "--quiet", "--no-figures"]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "--trust-address" in err and f"127.0.0.1:{port}" in err
        with pytest.raises(socket.timeout):
            server.accept()  # nobody connected
        assert not (tmp_path / "out").exists()
        assert main(["study", str(tmp_path / "remote.toml"), "--check"]) == 0  # validating is fine


_LONG = GOOD.replace("draws = 2", "draws = 200").replace("duration = 2.0", "duration = 20.0") \
    .replace('kind = "serial"', 'kind = "local"\nworkers = 2')


def _descendants(pid: int) -> set[int]:
    parents = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parents[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                pass
    out, todo = set(), [pid]
    while todo:
        p = todo.pop()
        kids = [c for c, pp in parents.items() if pp == p]
        out.update(kids)
        todo.extend(kids)
    return out


def _alive(pids) -> set[int]:
    alive = set()
    for p in pids:
        try:
            state = Path(f"/proc/{p}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        if state != "Z":
            alive.add(p)
    return alive


@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM"])
def test_killed_study_leaves_no_process_behind(tmp_path, sig):
    import os
    import signal
    import subprocess
    import sys
    import time

    (tmp_path / "long.toml").write_text(_LONG)
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parent.parent))
    proc = subprocess.Popen([sys.executable, "-m", "studies.cli", "study", str(tmp_path / "long.toml"),
                             "--no-figures"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env)
    try:
        line = b""
        deadline = time.monotonic() + 90
        while b"stored" not in line and time.monotonic() < deadline and proc.poll() is None:
            line = proc.stderr.readline()  # workers are running once a chunk is stored
        kids = _descendants(proc.pid)
        assert len(kids) >= 2, "the workers must be running when the study is killed"
        os.kill(proc.pid, getattr(signal, sig))
        proc.wait(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if sig == "SIGTERM":
        assert proc.returncode == 130, proc.stderr.read().decode()[-500:]
        assert b"run the same command again to resume" in proc.stderr.read()
    deadline = time.monotonic() + 5
    while _alive(kids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not _alive(kids), f"orphans after {sig}: {_alive(kids)}"


def test_oversize_command_line_values_are_one_line_within_two_seconds(tmp_path, capsys):
    import time

    (tmp_path / "good.toml").write_text(GOOD)
    huge = GOOD.replace("draws = 2", "draws = 100000").replace("chunk_size = 1", "chunk_size = 100000") \
        .replace("duration = 2.0", "duration = 10000.0")
    (tmp_path / "huge.toml").write_text(huge)
    cases = [
        (["study", str(tmp_path / "good.toml"), "--workers", "10000000000"], "[1, 256]"),
        (["study", str(tmp_path / "huge.toml"), "--check"], "GiB are available"),
        (["study", str(tmp_path / "good.toml"), "--output", str(tmp_path / "good.toml")], "good.toml"),
        (["study", str(tmp_path / "good.toml"), "--output", "/dev/null/x"], "/dev/null"),
    ]
    for argv, words in cases:
        start = time.perf_counter()
        assert main(argv) == 2, argv
        assert time.perf_counter() - start < 2.0, argv
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and words in err, (argv, err)
    for argv in (["simulate", "--controller", "pid", "--scenario", "low", "--seed-index", "10" * 30],
                 ["compare", "--seeds", "1000000000"]):
        start = time.perf_counter()
        with pytest.raises(SystemExit) as exit_:
            main(argv)
        assert exit_.value.code == 2 and time.perf_counter() - start < 2.0
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "is not allowed" in err, err


def test_seed_index_simulates_that_seed_alone():
    from studies.experiment import get_scenario
    from studies.run import run_study

    far = run_study(["pid"], ["low"], seed_indices=[1_000_000_000])
    assert list(far.runs["draw"]) == [0] and len(far.series) == 1
    assert list(far.runs["seed"]) == get_scenario("low").run_seeds(indices=[1_000_000_000])
    both = run_study(["pid"], ["none"], n_seeds=3)
    alone = run_study(["pid"], ["none"], seed_indices=[2])
    assert int(alone.runs["seed"].iloc[0]) == int(both.runs["seed"].iloc[2])
    assert float(alone.runs["mse"].iloc[0]) == float(both.runs["mse"].iloc[2])
