"""Several workers on one study (issue 28, must show 1): started at once on a fresh shared storage,
one killed mid-trial; the study ends with exactly the planned trials, none repeating another's
parameters, the dead worker's trial failed and its parameters run again.

The default test runs three processes on one journal file with a known, cheap evaluation (it
sleeps, so the kill lands mid-trial); the ``slow`` ones run three real ``crane tune`` processes
on a journal file and on a PostgreSQL server that the test starts in a temporary folder.
"""

import json
import os
import re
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
    def after(info):  # workers take turns on the study: until the victim has its trial, give it a chance
        mine.append(info)
        if not os.path.exists({marker!r}):
            time.sleep(0.3)
    open({go!r} + ".ready-" + str(os.getpid()), "w").close()
    while not os.path.exists({go!r}):  # every worker starts at the same moment
        time.sleep(0.01)
    run_trials(tuning, "pid", 0, "single", {url!r}, evaluate=evaluate, on_trial=after, poll=0.1)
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


def _tally(where: str, trials, planned: int, ended: float):
    """Print planned / completed / repeated / lost of a study's ``trials`` (for the record: run with
    ``-s``); returns its complete, killed (failed, not surplus) and surplus trials."""
    done = [t for t in trials if t.state.name == "COMPLETE"]
    surplus = [t for t in trials if t.state.name == "FAIL" and t.user_attrs.get("surplus")]
    failed = [t for t in trials if t.state.name == "FAIL" and t not in surplus]
    repeated = len(done) - len({tuple(sorted(t.params.items())) for t in done})
    lost = planned - len({d.user_attrs.get("slot") for d in done})
    again = sum("rerun_of" in d.user_attrs or "redraw_of" in d.user_attrs for d in done)
    print(f"\n3 workers on {where}, one SIGKILLed: planned {planned}, completed {len(done)}, repeated {repeated}, "
          f"lost {lost}; killed trials failed {len(failed)}, their slots run again {again}; surplus asks "
          f"{len(surplus)}; the survivors ended {ended:.1f} s after the kill")
    return done, failed, surplus


def _kill_all(procs):
    for p in procs:
        if p.poll() is None:
            p.kill()


def _kill_first_and_collect(procs, timeout):
    """SIGKILL the first process, wait for the others (killed if still running after ``timeout`` s);
    their ``(stdout, stderr)``, each having exited 0."""
    try:
        procs[0].send_signal(signal.SIGKILL)
        procs[0].wait(10)
        outs = [p.communicate(timeout=timeout) for p in procs[1:]]
    finally:
        _kill_all(procs)
    assert [p.returncode for p in procs[1:]] == [0, 0], [err[-2000:] for _, err in outs]
    return outs


def test_three_workers_started_at_once_on_a_fresh_journal_end_at_the_plan_with_one_killed(tmp_path):
    _three_workers_one_killed(tmp_path, journal_url(tmp_path / "shared.journal"))


def _three_workers_one_killed(tmp_path, url):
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
    except BaseException:
        _kill_all(procs)
        raise
    killed = time.time()
    outs = _kill_first_and_collect(procs, 120)
    ended = time.time() - killed
    tuning = small_tuning(trials=TRIALS)
    storage = open_storage(url)
    assert [s.study_name for s in optuna.get_all_study_summaries(storage)] == [study_name(tuning, "pid", 0, "single")]
    trials = optuna.load_study(study_name=study_name(tuning, "pid", 0, "single"), storage=storage).trials
    where = "a journal file" if url.startswith("journal:") else "PostgreSQL"
    done, failed, surplus = _tally(f"{where} (run_trials, {TRIALS} trials)", trials, TRIALS, ended)
    # exactly the planned trials, one default, no parameters twice (surplus: asked past the plan in a race)
    assert len(done) == TRIALS and len(trials) == TRIALS + 1 + len(surplus) and len(failed) == 1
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
    assert sum(counts) + victim == TRIALS  # (taking turns, one survivor may have run them all after the kill)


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


def test_on_a_process_pool_the_workers_share_the_studies_and_repeat_the_serial_trials(tmp_path):
    """The workers take trials of both studies in turn: each study's trials are the serial run's,
    bit for bit, one per slot."""
    from studies.run import LocalExecutor
    from studies.tuning.results import run_tuning

    tuning = small_tuning(trials=6)

    def trials(folder):
        return {job: [(t.user_attrs["slot"], t.params, t.value) for t in sorted(
                    optuna.load_study(study_name=study_name(tuning, *job), storage=open_storage(url)).trials,
                    key=lambda t: t.user_attrs["slot"]) if t.state.name == "COMPLETE"]
                for job, url in storage_urls(tuning, folder).items()}

    from studies.tuning.results import storage_urls

    run_tuning(tuning, tmp_path / "serial", heldout=False)
    with LocalExecutor(2) as ex:
        pooled = run_tuning(tuning, tmp_path / "pooled", executor=ex, heldout=False)
    serial = trials(tmp_path / "serial")
    assert trials(tmp_path / "pooled") == serial and pooled.summary["trials_run"] == 12
    for rows in serial.values():
        assert [slot for slot, _, _ in rows] == list(range(6))
    assert 0 < pooled.summary["eval_time"] <= sum(pooled.summary["study_times"].values())


def test_a_trial_asked_past_the_plan_by_a_racing_worker_is_surplus(tmp_path):
    """Two workers that both saw one slot left both ask: the later-numbered trial is past the plan."""
    from studies.tuning.trials import _surplus

    study = optuna.create_study(study_name="s", storage=open_storage(journal_url(tmp_path / "s.journal")))
    study.tell(study.ask(), 1.0)
    study.tell(study.ask(), state=optuna.trial.TrialState.FAIL)  # abandoned: holds no slot
    mine, theirs = study.ask(), study.ask()  # both saw 1 of 2 slots left
    assert not _surplus(study, mine.number, 2) and _surplus(study, theirs.number, 2)
    assert not _surplus(study, theirs.number, 3)


@pytest.mark.filterwarnings("ignore:Heartbeat of storage:UserWarning")  # Optuna's, on ask(): we beat ourselves
def test_a_database_trial_without_heartbeat_for_the_grace_period_is_failed_and_its_parameters_enqueued(tmp_path):
    """Another host's worker cannot be asked whether it lives: its trial's heartbeats tell."""
    from studies.tuning.schedule import Heartbeat, reclaim_stale

    storage = open_storage(f"sqlite:///{tmp_path / 'hb.db'}", heartbeat=(1, 2))
    study = optuna.create_study(study_name="hb", storage=storage)
    alive, dead = study.ask(), study.ask()
    for t in (alive, dead):
        t.set_user_attr("worker", "elsewhere:1:1")  # not this host: only heartbeats judge it
        t.suggest_float("x", 0.0, 1.0)
    storage.record_heartbeat(dead._trial_id)  # one beat, then silence
    with Heartbeat(storage, alive._trial_id):
        time.sleep(3.5)
        found = reclaim_stale(study, storage, ["x"])
    assert found == [(dead.number, dead.number, "elsewhere:1:1", True)]
    states = {t.number: t.state.name for t in study.trials}
    assert states[alive.number] == "RUNNING" and states[dead.number] == "FAIL"
    (again,) = [t for t in study.trials if t.state.name == "WAITING"]
    assert study._storage.get_trial(again._trial_id).system_attrs["fixed_params"] == dead.params
    assert again.user_attrs == {"slot": dead.number, "rerun_of": dead.number}
    assert reclaim_stale(study, storage, ["x"]) == []  # failed once, by one worker


def test_a_trial_its_worker_never_signed_is_orphaned_after_the_grace_period(tmp_path):
    """A worker killed between asking a trial and writing its name leaves a running trial with no
    pid to look up (and, in a database, no heartbeat yet): once old enough it is failed too."""
    from studies.tuning.schedule import reclaim_stale

    storage = open_storage(journal_url(tmp_path / "u.journal"))
    study = optuna.create_study(study_name="u", storage=storage)
    lost = study.ask()
    assert reclaim_stale(study, storage, ["x"]) == []  # just asked: its worker may be writing its name
    assert reclaim_stale(study, storage, ["x"], unclaimed_after=0.0) == [(lost.number, lost.number, "unknown", False)]
    failed, again = study.trials  # nothing drawn: its slot queued again, to be drawn anew
    assert failed.state.name == "FAIL" and again.state.name == "WAITING" and not again.params
    assert again.user_attrs == {"slot": lost.number, "redraw_of": lost.number}


# -- slow: a real PostgreSQL server, real `crane tune` processes ----------------------------------------
def _pg_bin():
    import glob

    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    return Path(found[-1]).parent if found else None


@pytest.fixture(scope="module")
def postgres():
    """A PostgreSQL server in a temporary folder on 127.0.0.1 (a free port), its database ``tuning``;
    skipped where Debian's server binaries or the psycopg driver are absent."""
    import shutil
    import socket

    bin_ = _pg_bin()
    if bin_ is None:
        pytest.skip("no PostgreSQL server binaries under /usr/lib/postgresql/*/bin (apt-get install postgresql)")
    psycopg = pytest.importorskip("psycopg", reason="the postgres extra is not installed (pip install -e '.[postgres]')")
    import tempfile

    folder = Path(tempfile.mkdtemp(prefix="crane-pg-"))  # not under pytest's 0700 root folder: the server user enters it
    run_as = []
    if os.geteuid() == 0:  # the server refuses to run as root: run it as Debian's postgres user
        import pwd

        try:
            pw = pwd.getpwnam("postgres")
        except KeyError:
            pytest.skip("running as root and there is no postgres user to run the server as")
        os.chown(folder, pw.pw_uid, pw.pw_gid)
        run_as = ["runuser", "-u", "postgres", "--"]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    data = folder / "data"
    made = subprocess.run(run_as + [str(bin_ / "initdb"), "-D", str(data), "-U", "crane", "-A", "trust", "--no-sync",
                                    "-E", "UTF8"], capture_output=True, text=True)
    if made.returncode:
        shutil.rmtree(folder, ignore_errors=True)
        pytest.fail(f"initdb failed: {made.stderr.strip()[-500:]}")
    opts = f"-c listen_addresses=127.0.0.1 -p {port} -k {folder} -c fsync=off"
    subprocess.run(run_as + [str(bin_ / "pg_ctl"), "-D", str(data), "-o", opts, "-l", str(folder / "log"), "-w",
                             "start"], check=True, capture_output=True)
    try:
        with psycopg.connect(f"postgresql://crane@127.0.0.1:{port}/postgres", autocommit=True) as con:
            con.execute("CREATE DATABASE tuning")
        yield f"postgresql://crane@127.0.0.1:{port}/tuning"
    finally:
        subprocess.run(run_as + [str(bin_ / "pg_ctl"), "-D", str(data), "-m", "immediate", "stop"],
                       capture_output=True)
        shutil.rmtree(folder, ignore_errors=True)


def test_three_workers_started_at_once_on_a_fresh_postgresql_database_end_at_the_plan_with_one_killed(
        tmp_path, postgres):
    _three_workers_one_killed(tmp_path, postgres)


_TINY = """
[tuning]
name = "shared"
controllers = ["pid"]
trials = 8
seeds = [0]

[parameters]
C_d = { low = 0.6, high = 1.0 }

[training]
scenarios = ["none"]
draws = 4
seed = 11
duration = 20.0

[heldout]
scenarios = ["none", "random"]
draws = 2
seed = 12
duration = 5.0

[objective]
terms = { mse = 1.0 }

[statistics]
resamples = 200
claims = "none"
"""


def _crane_tune(tmp_path, out, storage=None):
    """The ``crane tune`` command line of the tiny tuning file into ``out``, and its environment."""
    (tmp_path / "tiny.toml").write_text(_TINY)
    cmd = [sys.executable, "-m", "studies.cli", "tune", str(tmp_path / "tiny.toml"), "--output", str(out),
           "--no-figures"] + (["--storage", storage] if storage else [])
    return cmd, {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}


def _three_crane_tune_one_killed(tmp_path, storage=None):
    """Three ``crane tune`` processes on one file and output folder, started together; the first to
    finish a trial is killed just after (while it runs its next one, most likely: the workers
    take turns on the study, and the one that just told a trial asks the next)."""
    import threading

    out = tmp_path / "out"
    cmd, env = _crane_tune(tmp_path, out, storage)
    procs = [subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(3)]
    first, errs = [], [[] for _ in procs]
    told = threading.Event()

    def watch(i):
        for line in procs[i].stderr:
            errs[i].append(line)
            if " trial " in line and not told.is_set():
                first.append(i)
                told.set()

    watchers = [threading.Thread(target=watch, args=(i,), daemon=True) for i in range(3)]
    for w in watchers:
        w.start()
    try:
        assert told.wait(300), ["".join(e) for e in errs]
        time.sleep(0.05)
        victim = procs[first[0]]
        victim.send_signal(signal.SIGKILL)
        victim.wait(10)
        killed = time.time()
        outs = []
        for i, p in enumerate(procs):  # the watchers read every stderr to its end; stdout is a few lines
            if p is not victim:
                p.wait(600)
                watchers[i].join(10)
                outs.append((p.stdout.read(), "".join(errs[i])))
    finally:
        _kill_all(procs)
    assert [p.returncode for p in procs if p is not victim] == [0, 0], [err[-2000:] for _, err in outs]
    procs.insert(0, procs.pop(first[0]))  # the victim first
    ended = time.time() - killed
    from studies.tuning import load_tuning_file
    from studies.tuning.results import storage_urls

    tuning = load_tuning_file(tmp_path / "tiny.toml").tuning
    (url,) = set(storage_urls(tuning, out, storage).values())
    trials = optuna.load_study(study_name=study_name(tuning, "pid", 0, "single"), storage=open_storage(url)).trials
    where = "a journal file" if storage is None else "PostgreSQL"
    done, failed, _ = _tally(f"{where} (crane tune, {tuning.trials} trials)", trials, tuning.trials, ended)
    assert len(done) == tuning.trials and len({tuple(sorted(t.params.items())) for t in done}) == tuning.trials
    names = set(tuning.space("pid").names)
    for t in failed:  # killed mid-trial: its parameters run again; killed while drawing them: its slot drawn again
        again = [d for d in done if t.number in (d.user_attrs.get("rerun_of"), d.user_attrs.get("redraw_of"))]
        assert len(again) == 1 and ("rerun_of" in again[0].user_attrs) == (set(t.params) == names), t.number
        assert set(t.params) != names or again[0].params == t.params
    assert sorted(d.user_attrs["slot"] for d in done) == list(range(tuning.trials))
    # one judgement under the lease, written by one of the survivors (the other waited for it), unless a
    # survivor started so late that it found the plan complete: that one judges again, as any re-run does
    ran = [int(re.search(r"^tuned in [\d.]+ s: (\d+) trials", o, re.M).group(1)) for o, _ in outs]
    judged = [o for o, _ in outs if "wrote " in o]
    waited = [o for o, _ in outs if "another worker" in o]
    assert len(judged) + len(waited) == 2 and judged, [o + e[-1500:] for o, e in outs]
    assert len(judged) == 1 or 0 in ran, [o + e[-1500:] for o, e in outs]
    assert (out / "summary.md").is_file() and not list(out.glob(".judgement-*"))
    victim = sum(t.user_attrs["worker"].split(":")[1] == str(procs[0].pid) for t in done)
    assert sum(ran) + victim == tuning.trials
    return failed


_CLAIMER = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {root!r})
    from studies.tuning import load_tuning_file
    from studies.tuning.results import judgement_lease, storage_urls
    from studies.tuning.trials import create_studies
    tuning = load_tuning_file({toml!r}).tuning
    urls = storage_urls(tuning, {out!r})
    create_studies(tuning, urls)
    assert judgement_lease(tuning, urls).acquire()
    print("claimed", flush=True)
    time.sleep(600)
""")


@pytest.mark.slow  # two `crane tune` runs and a claimer, ~25 s; the lease alone is tested in the default suite
def test_a_survivor_takes_over_the_judgement_of_a_killed_claimer_and_writes_the_uninterrupted_results(tmp_path):
    """A worker holds the judgement of a plan and is SIGKILLed while another ``crane tune`` waits for
    it: the survivor takes the lease over and writes the results, the files of an uninterrupted run."""
    import threading

    alone, shared = tmp_path / "alone", tmp_path / "shared"
    cmd, env = _crane_tune(tmp_path, alone)
    first = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert first.returncode == 0 and "wrote " in first.stdout, first.stderr[-2000:]
    (shared / "tuning").mkdir(parents=True)
    claimer = subprocess.Popen([sys.executable, "-c", _CLAIMER.format(root=str(ROOT), toml=str(tmp_path / "tiny.toml"),
                                                                     out=str(shared))],
                               env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    survivor = None
    try:
        assert claimer.stdout.readline().strip() == "claimed", claimer.communicate(timeout=60)[1][-2000:]
        survivor = subprocess.Popen(_crane_tune(tmp_path, shared)[0], env=env, stdout=subprocess.PIPE,
                                    stderr=subprocess.PIPE, text=True)
        waiting, err = threading.Event(), []

        def watch():
            for line in survivor.stderr:
                err.append(line)
                if "waiting for it" in line:
                    waiting.set()

        watcher = threading.Thread(target=watch, daemon=True)
        watcher.start()
        assert waiting.wait(300), "".join(err)[-3000:]
        claimer.kill()
        claimer.wait(10)
        survivor.wait(300)  # its few stdout lines fit the pipe; stderr is the watcher's alone
        out = survivor.stdout.read()  # (communicate() would race the watcher for stderr's lines)
        watcher.join(60)
    finally:
        _kill_all([p for p in (claimer, survivor) if p is not None])
    assert survivor.returncode == 0 and "wrote " in out, "".join(err)[-3000:]
    assert any("judging it here" in line for line in err), "".join(err)[-3000:]
    files = sorted(p.relative_to(alone) for p in alone.rglob("*") if p.is_file() and "tuning" not in p.parts)
    assert files and files == sorted(p.relative_to(shared) for p in shared.rglob("*")
                                     if p.is_file() and "tuning" not in p.parts)
    for f in files:
        assert (alone / f).read_bytes() == (shared / f).read_bytes(), f


def test_three_crane_tune_processes_on_one_output_folder_share_its_journal(tmp_path):
    # three `crane tune` processes as a user starts them, one killed (about 8 s: in the default suite)
    _three_crane_tune_one_killed(tmp_path)


@pytest.mark.slow
def test_three_crane_tune_processes_share_a_postgresql_database(tmp_path, postgres):
    _three_crane_tune_one_killed(tmp_path, postgres)


def test_a_judgement_lease_is_taken_over_when_its_holder_is_gone_and_never_while_it_lives(tmp_path):
    """Generation k of the lease is held; another worker waits while its holder lives and beats, takes
    generation k + 1 when the holder's process is gone, its beat is older than the grace period (another
    host) or it gave the lease up; a judged lease ends every waiter without judging."""
    import threading

    from studies.tuning.schedule import JudgementLease

    storage = open_storage(journal_url(tmp_path / "lease.journal"))

    def held_by(name, claimer, beat):
        sid = storage.create_new_study([optuna.study.StudyDirection.MINIMIZE], name)
        storage.set_study_user_attr(sid, "claimer", claimer)
        storage.set_study_user_attr(sid, "beat", beat)
        return sid

    def lease(base, **kw):
        return JudgementLease(storage, base, poll=0.02, grace=5.0, **kw)

    # a live holder on another host, beating: the waiter waits, and takes over once its beat is stale
    sid = held_by("a-g0", "elsewhere:123:456", time.time())
    said, got = [], []
    waiter = threading.Thread(target=lambda: got.append(lease("a", say=said.append).acquire()), daemon=True)
    waiter.start()
    time.sleep(0.3)
    assert waiter.is_alive() and not got and "waiting for it" in said[0]
    storage.set_study_user_attr(sid, "beat", time.time() - 10.0)  # no beat for longer than the grace period
    waiter.join(5)
    assert got == [True] and "judging it here" in said[-1]
    # a holder on this host whose process is gone (a pid that exists no more): taken over at once
    import socket

    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    held_by("b-g0", f"{socket.gethostname()}:{dead.stdout.strip()}:1", time.time())
    taken = lease("b")
    assert taken.acquire() and taken.generation == 1
    # judged: a later worker does not judge; given up without judging: the next one takes it over
    taken.done()
    assert lease("b").acquire() is False
    given_up = lease("c")
    assert given_up.acquire() and given_up.generation == 0
    given_up.release()
    again = lease("c")
    assert again.acquire() and again.generation == 1
    again.done()
    again.release()  # nothing after done: still judged
    assert lease("c").acquire() is False
