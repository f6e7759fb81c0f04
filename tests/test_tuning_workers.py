"""Several workers on one study (issue 28, must show 1): started at once on a fresh shared storage,
one killed mid-trial; the study ends with exactly the planned trials, none repeating another's
parameters, the dead worker's trial failed and its parameters run again.

The default test runs three processes on one journal file with a known, cheap evaluation (it
sleeps, so the kill lands mid-trial); the ``slow`` ones run three real ``crane tune`` processes
on a journal file and on a PostgreSQL server that the test starts in a temporary folder.
"""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import optuna
import pytest

from studies.tuning.storage import journal_url, open_storage
from studies.tuning.trials import study_name

sys.path.insert(0, str(Path(__file__).parent))
from test_tuning import small_tuning  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
TRIALS = 12

_WORKER = textwrap.dedent("""
    import json, os, sys, time
    sys.path.insert(0, {root!r}); sys.path.insert(0, {tests!r})
    from test_tuning import small_tuning, summary
    from studies.tuning import run_trials
    tuning = small_tuning(trials={trials})
    victim = {victim!r}
    calls = []
    def evaluate(c, g):
        calls.append(1)
        with open({log!r}, "a") as f:  # one line per evaluation, from every worker
            f.write(json.dumps(sorted(g.items())) + "\\n")
        if victim and len(calls) == 1:  # this worker's first trial: its parameters stored, then it dies
            open({marker!r}, "w").close()
            time.sleep(120)
        time.sleep(0.25)
        return summary((g.get("Kp", 450.0) / 450.0 - 1.3) ** 2 + (g.get("Kd", 450.0) / 450.0 - 0.7) ** 2)
    mine = []
    open({go!r} + ".ready-" + str(os.getpid()), "w").close()
    while not os.path.exists({go!r}):  # every worker starts at the same moment
        time.sleep(0.01)
    run_trials(tuning, "pid", 0, "single", {url!r}, evaluate=evaluate, on_trial=mine.append, poll=0.1)
    print(json.dumps({{"pid": os.getpid(), "trials": len(mine)}}))
""")


def _start_workers(tmp_path, url, n=3):
    log, marker, go = tmp_path / "evaluations.log", tmp_path / "marker", tmp_path / "go"
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    procs = []
    for i in range(n):
        script = _WORKER.format(root=str(ROOT), tests=str(ROOT / "tests"), trials=TRIALS, victim=i == 0,
                                log=str(log), marker=str(marker), go=str(go), url=url)
        procs.append(subprocess.Popen([sys.executable, "-c", script], env=env, stdout=subprocess.PIPE,
                                      stderr=subprocess.PIPE, text=True))
    return procs, log, marker, go


def test_three_workers_started_at_once_on_a_fresh_journal_end_at_the_plan_with_one_killed(tmp_path):
    url = journal_url(tmp_path / "shared.journal")
    procs, log, marker, go = _start_workers(tmp_path, url)
    try:
        deadline = time.time() + 120
        while len(list(tmp_path.glob("go.ready-*"))) < len(procs):  # every worker imported and waiting
            assert all(p.poll() is None for p in procs) and time.time() < deadline
            time.sleep(0.02)
        go.touch()
        deadline = time.time() + 120
        while not marker.exists():
            assert procs[0].poll() is None, procs[0].communicate()[1]
            assert time.time() < deadline
            time.sleep(0.02)
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        outs = [p.communicate(timeout=120) for p in procs[1:]]
    finally:
        for p in procs:
            if p.poll() is None:
                p.kill()
    assert [p.returncode for p in procs[1:]] == [0, 0], [err for _, err in outs]
    tuning = small_tuning(trials=TRIALS)
    storage = open_storage(url)
    assert [s.study_name for s in optuna.get_all_study_summaries(storage)] == [study_name(tuning, "pid", 0, "single")]
    trials = optuna.load_study(study_name=study_name(tuning, "pid", 0, "single"), storage=storage).trials
    done = [t for t in trials if t.state.name == "COMPLETE"]
    failed = [t for t in trials if t.state.name == "FAIL"]
    # exactly the planned trials, one default, no parameters twice
    assert len(done) == TRIALS and len(trials) == TRIALS + 1 and len(failed) == 1
    assert sum(bool(t.user_attrs.get("default")) for t in done) == 1
    assert len({tuple(sorted(t.params.items())) for t in done}) == TRIALS
    # the killed worker's trial was failed, and its parameters run again in its slot
    (dead,) = failed
    (rerun,) = [t for t in done if t.user_attrs.get("rerun_of") == dead.number]
    assert rerun.params == dead.params and rerun.user_attrs["slot"] == dead.user_attrs["slot"]
    assert sorted(t.user_attrs["slot"] for t in done) == list(range(TRIALS))
    # one survivor failed it, and said so naming it
    warned = [err for _, err in outs if f"(number {dead.number}) was orphaned by worker" in err]
    assert len(warned) == 1, [err for _, err in outs]
    # every evaluation once, except the killed one (evaluated again by its re-run)
    evaluated = [tuple(map(tuple, json.loads(line))) for line in log.read_text().splitlines()]
    assert len(evaluated) == TRIALS + 1 and len(set(evaluated)) == TRIALS
    # each worker counts its own trials: they add up to the plan with the victim's completed ones
    counts = [json.loads(out.splitlines()[-1])["trials"] for out, _ in outs]
    victim = sum(t.user_attrs["worker"].split(":")[1] == str(procs[0].pid) for t in done)
    assert sum(counts) + victim == TRIALS and all(c >= 1 for c in counts)


class _ClusterStandIn:
    """An executor that calls itself a Dask cluster and records what it is given to run."""

    kind = "dask"

    def __init__(self):
        self.calls = []

    def map_unordered(self, fn, items):
        items = list(items)
        self.calls.append((fn, items))
        for i, item in enumerate(items):
            yield i, fn(item)


def test_on_a_dask_cluster_the_storage_stays_in_the_client_and_the_workers_only_run_closed_loops(tmp_path):
    """The storage's path must never reach a worker (its folder may not exist there)."""
    import pickle

    from studies.tuning.results import run_tuning, tune_job

    tuning = small_tuning(controllers=("pid", "hsmc"), trials=2)
    ex = _ClusterStandIn()
    result = run_tuning(tuning, tmp_path / "out", executor=ex, heldout=False)
    assert result.summary["trials_run"] == 4 and len(ex.calls) >= 4  # each trial's campaign went to the cluster
    for fn, items in ex.calls:
        assert fn is not tune_job
        sent = pickle.dumps((fn, items))
        assert b"journal:" not in sent and str(tmp_path).encode() not in sent
