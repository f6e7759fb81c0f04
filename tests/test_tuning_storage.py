"""Tuning storage: the journal file (locks, a torn last line), the migration of SQLite tuning folders."""

import json
import os
import sys
from pathlib import Path

import optuna
import pytest

from studies.tuning.results import run_tuning, storage_urls
from studies.tuning.storage import (JOURNAL, RepairingJournalBackend, batched, creation_lock, journal_url,
                                    open_storage)
from studies.tuning.trials import study_name

sys.path.insert(0, str(Path(__file__).parent))
from test_tuning import small_tuning  # noqa: E402


def test_a_line_torn_by_a_killed_writer_is_cut_and_the_journal_stays_readable(tmp_path):
    path = tmp_path / "s.journal"
    backend = RepairingJournalBackend(str(path))
    backend.append_logs([{"op_code": 0, "a": 1}, {"op_code": 0, "a": 2}])
    whole = path.read_bytes()
    with open(path, "ab") as f:  # a writer killed mid-append: half a line, no newline
        f.write(b'{"op_code": 0, "a": ')
    backend.append_logs([{"op_code": 0, "a": 3}])
    assert path.read_bytes() == whole + b'{"op_code":0,"a":3}\n'
    assert [g["a"] for g in RepairingJournalBackend(str(path)).read_logs(0)] == [1, 2, 3]
    # Optuna's own backend glues the next line onto the torn one: that operation is lost, and the
    # journal unreadable once anything follows it
    plain = tmp_path / "p.journal"
    plain.write_bytes(whole + b'{"op_code": 0, "a": ')
    backend = optuna.storages.journal.JournalFileBackend(str(plain))
    backend.append_logs([{"op_code": 0, "a": 3}])
    assert [g["a"] for g in optuna.storages.journal.JournalFileBackend(str(plain)).read_logs(0)] == [1, 2]
    backend.append_logs([{"op_code": 0, "a": 4}])
    with pytest.raises(json.JSONDecodeError):
        list(optuna.storages.journal.JournalFileBackend(str(plain)).read_logs(0))


def test_the_journal_lock_is_exclusive_between_processes_and_dropped_when_its_holder_dies(tmp_path):
    import fcntl
    import signal
    import subprocess
    import time

    path = tmp_path / "s.journal"
    holder = subprocess.Popen([sys.executable, "-c", f"""
import sys; sys.path.insert(0, {str(Path(__file__).parents[1])!r})
from studies.tuning.storage import FlockLock
lock = FlockLock({str(path)!r}); lock.acquire(); print("held", flush=True)  # held while the object lives
import time; time.sleep(60)
"""], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "held"
        fd = os.open(str(path) + ".lock", os.O_RDWR)
        with pytest.raises(BlockingIOError):  # held by the other process
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        holder.send_signal(signal.SIGKILL)
        holder.wait(10)
        t0 = time.monotonic()
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # free at once: no grace period to wait out
        assert time.monotonic() - t0 < 1.0
        os.close(fd)
    finally:
        if holder.poll() is None:
            holder.kill()


def test_creation_lock_serialises_a_journal_or_sqlite_file_and_passes_other_storages(tmp_path):
    import fcntl

    url = journal_url(tmp_path / "s.journal")
    with creation_lock(url):
        fd = os.open(str(tmp_path / "s.journal") + ".create.lock", os.O_RDWR)
        with pytest.raises(BlockingIOError):
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)
    with creation_lock(optuna.storages.InMemoryStorage()):
        pass


def test_an_older_sqlite_tuning_folder_is_copied_into_journals_and_resumes_with_its_trials(tmp_path):
    """The one-time migration: the SQLite studies of tuning/<name>.db are copied (trials, numbers,
    seals), the .db left in place, and the tuning resumes from them."""
    tuning = small_tuning(controllers=("pid",), trials=2)
    out = tmp_path / "out"
    (out / "tuning").mkdir(parents=True)
    name = study_name(tuning, "pid", 0, "single")
    db = out / "tuning" / f"{name}.db"
    run_tuning(tuning, out, storage=f"sqlite:///{db}", heldout=False)  # the layout before journals
    old = optuna.load_study(study_name=name, storage=f"sqlite:///{db}").trials
    lines = []
    result = run_tuning(small_tuning(controllers=("pid",), trials=3), out, heldout=False, progress=lines.append)
    assert any("copied 1 SQLite studies" in line for line in lines)
    (url,) = storage_urls(tuning, out).values()
    assert url.startswith(JOURNAL) and Path(url[len(JOURNAL):]).is_file() and db.is_file()
    new = optuna.load_study(study_name=name, storage=open_storage(url)).trials
    assert [(t.number, t.params, t.values, t.user_attrs["seal"]) for t in new[:2]] == \
        [(t.number, t.params, t.values, t.user_attrs["seal"]) for t in old]
    assert [t.state.name for t in new] == ["COMPLETE"] * 3 and result.summary["trials_run"] == 1


def test_two_backends_on_one_journal_see_each_others_appends_and_a_copy_opens_its_own_descriptors(tmp_path):
    import pickle

    path = tmp_path / "s.journal"
    a, b = RepairingJournalBackend(str(path)), RepairingJournalBackend(str(path))
    a.append_logs([{"op_code": 0, "a": 1}])
    assert [g["a"] for g in b.read_logs(0)] == [1]
    assert list(b.read_logs(1)) == []  # the file has not grown: nothing (and no read)
    a.append_logs([{"op_code": 0, "a": 2}])
    assert [g["a"] for g in b.read_logs(1)] == [2]
    with open(path, "ab") as f:  # a torn line: not a log, and the next append cuts it
        f.write(b'{"op_code": 0, "a": ')
    assert list(b.read_logs(2)) == []
    c = pickle.loads(pickle.dumps(a))  # another process's copy: no descriptor of this one
    assert c._fd is None and c._lock._fd is None
    c.append_logs([{"op_code": 0, "a": 3}])
    assert [g["a"] for g in b.read_logs(2)] == [3]
    assert [g["a"] for g in RepairingJournalBackend(str(path)).read_logs(0)] == [1, 2, 3]


def test_a_batch_is_one_append_and_a_storage_never_reads_back_its_own_appends(tmp_path, monkeypatch):
    """Inside batched() nothing is written; at its end one write holds every operation, and a
    fresh reader of the file replays the same trial. The writing storage itself never opens the
    file to read (its own appends are handed over from memory); another writer's lines it reads."""
    from optuna.storages.journal import JournalFileBackend

    from studies.tuning import storage as module

    path = tmp_path / "s.journal"
    st = open_storage(journal_url(path))
    study = optuna.create_study(study_name="s", storage=st)
    reads, writes = [], []
    read, write = JournalFileBackend.read_logs, module._write
    monkeypatch.setattr(JournalFileBackend, "read_logs", lambda self, n: reads.append(n) or read(self, n))
    monkeypatch.setattr(module, "_write", lambda fd, data, end: writes.append(data) or write(fd, data, end))
    size = path.stat().st_size
    with batched(st) as one:
        trial = study.ask()
        trial.set_user_attr("worker", "w")
        x = trial.suggest_float("x", 0.0, 1.0)
        y = trial.suggest_int("y", 0, 9)
        assert path.stat().st_size == size and study.trials[0].params == {"x": x, "y": y}  # replayed from memory
    assert one and len(writes) == 1 and writes[0].count(b"\n") == 1  # the trial created with its attribute, parameters
    study.tell(trial, x + y)
    assert len(writes) == 2 and path.stat().st_size == size + sum(map(len, writes))
    assert reads == []
    again = optuna.load_study(study_name="s", storage=open_storage(journal_url(path)))
    assert again.trials == study.trials and again.trials[0].user_attrs == {"worker": "w"}
    again.set_user_attr("other", 1)  # another writer: read from the file
    assert study.user_attrs == {"other": 1} and len(reads) == 2  # the other reader's first read, and this one
    with batched(optuna.storages.InMemoryStorage()) as one:  # not a journal: nothing changes
        assert one is False


def test_a_process_killed_inside_a_batch_writes_none_of_it_and_leaves_the_lock_free(tmp_path):
    import subprocess

    path = tmp_path / "s.journal"
    script = f"""
import os, signal, sys; sys.path.insert(0, {str(Path(__file__).parents[1])!r})
import optuna
from studies.tuning.storage import batched, journal_url, open_storage
st = open_storage(journal_url({str(path)!r}))
study = optuna.create_study(study_name="s", storage=st)
t = study.ask(); t.suggest_float("x", 0.0, 1.0); study.tell(t, 1.0)
with batched(st):
    t = study.ask(); t.suggest_float("x", 0.0, 1.0); t.set_user_attr("a", 1)
    os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run([sys.executable, "-c", script], timeout=60)
    assert proc.returncode == -9
    study = optuna.load_study(study_name="s", storage=open_storage(journal_url(path)))
    assert [t.state.name for t in study.trials] == ["COMPLETE"]  # the batch's trial never happened
    study.enqueue_trial({"x": 0.5})  # the lock is free: this append does not wait
    assert len(study.trials) == 2


def test_a_backend_hands_its_own_appends_back_then_reads_another_writers_after_them(tmp_path):
    path = tmp_path / "s.journal"
    a, b = RepairingJournalBackend(str(path)), RepairingJournalBackend(str(path))
    a.append_logs([{"op_code": 0, "a": 1}])
    b.append_logs([{"op_code": 0, "a": 2}])  # after a's, before a reads
    a.append_logs([{"op_code": 0, "a": 3}])  # the file no longer ends at a's reader: read from the file
    assert [g["a"] for g in a.read_logs(0)] == [1, 2, 3]
    a.append_logs([{"op_code": 0, "a": 4}])
    b.append_logs([{"op_code": 0, "a": 5}])
    assert [g["a"] for g in a.read_logs(3)] == [4, 5]  # its own from memory, then b's from the file
    assert [g["a"] for g in RepairingJournalBackend(str(path)).read_logs(0)] == [1, 2, 3, 4, 5]


def test_a_batch_over_a_line_the_reader_could_not_take_is_no_batch(tmp_path):
    path = tmp_path / "s.journal"
    st = open_storage(journal_url(path))
    optuna.create_study(study_name="s", storage=st)
    with open(path, "ab") as f:  # a whole line that is not a log: the reader stops before it
        f.write(b"not a log\n")
    import fcntl

    with batched(st) as one:
        assert one is False
        fd = os.open(str(path) + ".lock", os.O_RDWR)  # the lock is not held meanwhile: another descriptor takes it
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        os.close(fd)


def test_a_batch_writes_a_new_trial_as_one_creation_log_that_stock_optuna_replays_as_its_writer_holds_it(tmp_path):
    """A trial created in a batch is written with its attributes and parameters in its creation log
    (up to the first other operation); an enqueued trial, a batch left by an exception and an
    operation refused inside are written as they were made. Optuna's own storage on the file
    replays every trial equal to the writer's, and so does a fresh one of ours."""
    from optuna.distributions import FloatDistribution
    from optuna.storages.journal import JournalFileBackend

    path = tmp_path / "s.journal"
    st = open_storage(journal_url(path))
    study = optuna.create_study(study_name="s", storage=st)
    sizes = [path.read_bytes().count(b"\n")]

    def lines():
        sizes.append(path.read_bytes().count(b"\n"))
        return sizes[-1] - sizes[-2]

    with batched(st):
        t = study.ask()
        t.set_user_attr("worker", "w")
        t.set_user_attr("nested", {"a": [1, 2.5], "b": None})
        st.set_trial_system_attr(t._trial_id, "s", "x")
        t.suggest_float("x", 0.0, 1.0)
        t.suggest_int("n", 1, 9, log=True)
        t.suggest_categorical("c", [True, "two", 3.0])
    assert lines() == 1
    study.tell(t, 1.0)
    assert lines() == 1
    with batched(st):  # folded up to the state change, which stays a log of its own
        t = study.ask()
        t.suggest_float("x", 0.0, 1.0)
        st.set_trial_user_attr(t._trial_id, "surplus", True)
        st.set_trial_state_values(t._trial_id, optuna.trial.TrialState.FAIL)
    assert lines() == 2
    study.enqueue_trial({"x": 0.5}, user_attrs={"slot": 2})
    lines()
    with batched(st):  # an enqueued trial: popped, not created here
        t = study.ask()
        t.suggest_float("x", 0.0, 1.0)
    assert lines() == 2
    study.tell(t, 2.0)
    lines()
    with batched(st):  # an operation refused inside (another kind of distribution for x): as made
        t = study.ask()
        with pytest.raises(ValueError):
            t.suggest_categorical("x", ["a", "b"])
        t.suggest_float("y", 0.0, 1.0)
    assert lines() == 3 and "x" not in study.trials[-1].params
    with pytest.raises(RuntimeError), batched(st):  # left by an exception: as made
        t = study.ask()
        t.suggest_float("x", 0.0, 1.0)
        raise RuntimeError
    assert lines() == 2
    assert study.trials[1].user_attrs == {"surplus": True} and study.trials[0].system_attrs == {"s": "x"}
    assert study.trials[0].distributions["n"] == optuna.distributions.IntDistribution(1, 9, log=True)
    assert isinstance(study.trials[0].distributions["x"], FloatDistribution)
    stock = optuna.storages.JournalStorage(JournalFileBackend(str(path)))
    assert optuna.load_study(study_name="s", storage=stock).trials == study.trials
    assert optuna.load_study(study_name="s", storage=open_storage(journal_url(path))).trials == study.trials
    other = optuna.load_study(study_name="s", storage=open_storage(journal_url(path)))
    other.enqueue_trial({"x": 0.25})  # another writer after the batches: read from the file
    assert len(study.trials) == 6 and study.trials[-1].state.name == "WAITING"
