"""Where a tuning's trials live: a journal file per study by default, a database when the user names one.

- **Journal** (the default, ``journal:<path>``): Optuna's :class:`~optuna.storages.JournalStorage`
  on an append-only file, ``<output>/tuning/<study name>.journal`` (:class:`BatchedJournalStorage`).
  A trial costs two appends (:func:`batched`: no ORM, no transaction per attribute): one line
  creating it with its worker, slot and parameters (Optuna's own log of a trial created with
  them: stock Optuna reads the file), a few lines for its result; a process never reads back
  what it appended itself. Several processes on one machine share it:
  appends are serialised by an ``flock`` on ``<file>.lock`` (:class:`FlockLock`), which the kernel
  releases when its holder dies, so a killed worker never leaves a stale lock (Optuna's
  lock-file locks wait out a 30 s grace period), and a line torn by a kill mid-append is cut off
  by the next writer (:class:`RepairingJournalBackend`). Not for a network file system: use a
  database across machines.
- **Database** (``sqlite:///...``, ``postgresql://...``, ``mysql://...``, given on the command line
  or in the tuning file): Optuna's RDB storage with heartbeats (:data:`HEARTBEAT_INTERVAL`,
  :data:`GRACE_PERIOD`), so a trial whose worker died on another machine is found stale.

:func:`creation_lock` serialises the creation of tables and studies (and the enqueued defaults)
between processes: a file lock for journals and SQLite, an advisory lock on the server for
PostgreSQL and MySQL (several workers started at once on a fresh database raced on the schema).

Imports Optuna: import it where a storage is opened, not at package import.
"""

from __future__ import annotations

import contextlib
import enum
import fcntl
import itertools
import json
import os

from optuna.distributions import check_distribution_compatibility, distribution_to_json
from optuna.storages import JournalStorage
from optuna.storages.journal import JournalFileBackend
from optuna.storages.journal._storage import JournalOperation
from optuna.storages.journal._file import BaseJournalFileLock  # the base of Optuna's own file locks (not exported)

__all__ = ["JOURNAL", "HEARTBEAT_INTERVAL", "GRACE_PERIOD", "FlockLock", "RepairingJournalBackend",
           "BatchedJournalStorage",
           "journal_url", "open_storage", "creation_lock", "ask_lock", "batched", "is_journal"]

#: Prefix of a journal storage's URL (``journal:/abs/path/study.journal``); internal, never a user's.
JOURNAL = "journal:"
#: Seconds between a running trial's heartbeats in a database storage.
HEARTBEAT_INTERVAL = 10
#: Seconds without a heartbeat after which a running trial is stale (its worker is taken as dead).
GRACE_PERIOD = 60


def journal_url(path) -> str:
    """The storage URL of the journal file ``path``."""
    return JOURNAL + os.path.abspath(os.fspath(path))


def is_journal(url) -> bool:
    """Whether the storage ``url`` names a journal file (``journal:PATH``), not a database."""
    return isinstance(url, str) and url.startswith(JOURNAL)


def _flock(path: str):
    """An open descriptor of ``path`` (created 0600) holding an exclusive ``flock``."""
    fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _close_own(fd, pid, getpid=os.getpid, close=os.close) -> None:
    """Close ``fd`` if this process (``pid``) opened it (a forked copy leaves its parent's alone).
    The functions are bound here: a ``__del__`` at interpreter exit finds the module's globals gone."""
    if fd is not None and pid == getpid():
        try:
            close(fd)
        except OSError:
            pass


class FlockLock(BaseJournalFileLock):
    """An exclusive ``flock`` on ``<filepath>.lock``: processes of one machine take turns; the
    kernel drops it when the holder exits or is killed.

    The lock file stays open between appends (one ``flock`` call each way, not an open and a
    close per append); a forked or unpickled copy opens its own, since a descriptor shared
    with another process would share its lock too.
    """

    def __init__(self, filepath: str) -> None:
        self._path = filepath + ".lock"
        self._fd = None
        self._pid = None

    def __getstate__(self) -> dict:
        return {"_path": self._path, "_fd": None, "_pid": None}

    def __del__(self, _close=_close_own) -> None:
        _close(self._fd, self._pid)

    def acquire(self) -> bool:
        """Wait for the lock and hold it; True (Optuna's lock interface)."""
        if self._fd is None or self._pid != os.getpid():
            self._fd = os.open(self._path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o600)
            self._pid = os.getpid()
        fcntl.flock(self._fd, fcntl.LOCK_EX)
        return True

    def release(self) -> None:
        """Drop the lock (a no-op when it is not held)."""
        if self._fd is not None and self._pid == os.getpid():
            fcntl.flock(self._fd, fcntl.LOCK_UN)


class RepairingJournalBackend(JournalFileBackend):
    """Optuna's journal file with :class:`FlockLock`, cutting a line torn by a killed writer,
    handing this process's own appends to its reader without reading them back, and writing a
    :meth:`batch` of operations as one append.

    Every writer appends whole lines under the lock, so a last line without its newline was
    left by a writer that died mid-append (its operation never happened); it is truncated
    before the next append, which would otherwise glue a valid line onto it and make the
    journal unreadable.

    An append that finds the file ending where this process's reader stopped (no other writer
    in between) keeps its logs, parsed from the very lines written, and the storage's next read
    gets them from memory: the file is read only for what other processes wrote.

    Appends are not ``fsync``-ed (like SQLite's ``synchronous = NORMAL`` here): a killed process
    loses nothing written, a crash of the machine may lose the last operations, whose trials
    are then run again on resume (a torn last line is cut as above).
    """

    def __init__(self, file_path: str) -> None:
        super().__init__(file_path, lock_obj=FlockLock(file_path))
        self._fd = self._fd_pid = None
        self._read_to = 0  # logs handed to the reader (they end at _log_number_offset[_read_to] when registered)
        self._pending = []  # logs this process appended after those, not yet handed to the reader
        self._batch = None  # the logs of a batch not yet written, with their lines when made, in batch()

    def __del__(self, _close=_close_own) -> None:
        _close(self._fd, self._fd_pid)

    def __getstate__(self) -> dict:  # a descriptor, a batch and the logs kept for a reader are this process's only
        return {**self.__dict__, "_fd": None, "_fd_pid": None, "_read_to": 0, "_pending": [], "_batch": None}

    def read_logs(self, log_number_from: int):
        """The logs from number ``log_number_from`` on (Optuna's reader): this process's own
        appends from memory, the file only past them, and nothing without opening the file when
        it has not grown past what was read (a storage syncs before every get, ~26 times per trial)."""
        pending, self._pending = self._pending, []
        if self._batch is not None:  # the file holds nothing new (the lock is held): the batch so far
            if log_number_from != self._read_to:
                raise RuntimeError(f"journal {self._file_path}: read from log {log_number_from} inside a batch "
                                   f"(its reader is at {self._read_to})")
            self._read_to += len(pending)
            return iter(pending)
        if pending and log_number_from == self._read_to:
            n = self._read_to = log_number_from + len(pending)
            if os.stat(self._file_path).st_size == self._log_number_offset[n]:
                return iter(pending)
            return itertools.chain(pending, self._read_file(n))
        end = self._log_number_offset.get(log_number_from)
        if end is not None and os.stat(self._file_path).st_size == end:
            self._read_to = log_number_from
            return iter(())
        return self._read_file(log_number_from)

    def _read_file(self, n: int):
        self._read_to = n
        for log in super().read_logs(n):
            yield log
            n = self._read_to = n + 1

    def _descriptor(self) -> int:
        """This process's descriptor of the journal (opened once, reopened after a fork)."""
        if self._fd is None or self._fd_pid != os.getpid():
            self._fd = os.open(self._file_path, os.O_RDWR | os.O_CLOEXEC)
            self._fd_pid = os.getpid()
        return self._fd

    def _end(self, fd: int) -> int:
        """The file's end with a torn last line cut off (the lock held)."""
        end = os.fstat(fd).st_size
        if end and os.pread(fd, 1, end - 1) != b"\n":
            end = _last_line_end(fd, end)
            os.ftruncate(fd, end)
        return end

    def _keep(self, logs: list, lines: list) -> None:
        """Keep ``logs`` (their ``lines`` written at the end of what the reader has, nothing between)
        for the reader, and register where each ends."""
        n = self._read_to + len(self._pending)
        offsets = self._log_number_offset
        for line in lines:
            offsets[n + 1] = offsets[n] + len(line)
            n += 1
        self._pending += [_as_read(log, line)[0] for log, line in zip(logs, lines)]

    def append_logs(self, logs) -> None:
        if self._batch is not None:  # written at the batch's end (folded): the reader gets them now
            kept = [_as_read(log) for log in logs]
            self._batch += kept
            self._pending += [log for log, _ in kept]
            return
        lines = [_line(log) for log in logs]
        with _held(self._lock):
            fd = self._descriptor()
            end = self._end(fd)
            own = self._log_number_offset.get(self._read_to + len(self._pending)) == end
            _write(fd, b"".join(lines), end)
        if own:
            self._keep(logs, lines)

    @contextlib.contextmanager
    def batch(self, storage):
        """Hold the journal's lock and write every operation of ``storage`` (this backend's
        :class:`~optuna.storages.JournalStorage`) made inside as one append at the end; yields
        True (False, and no batch, when the file holds a line the reader could not take).

        Nobody else appends meanwhile, so the storage's replay of the batch (from memory) is
        the file's. A trial created inside is written as one creation log holding the
        attributes and parameters set on it next (:func:`_fold`: Optuna's own log of a trial
        created with them, which any reader replays to the same trial), so a reader applies
        one log, not one per parameter. A process killed inside writes nothing of it: its
        operations never happened. Reentrant (an inner batch is the outer one's)."""
        if self._batch is not None:
            yield True
            return
        with _held(self._lock):
            fd = self._descriptor()
            end = self._end(fd)
            with storage._thread_lock:
                storage._sync_with_backend()
                start = self._read_to
                whole = not self._pending and self._log_number_offset.get(start) == end
                if whole:
                    self._batch, first_id = [], len(storage._replay_result._trials)
            if whole:
                clean = False
                try:
                    yield True
                    clean = True
                finally:
                    with storage._thread_lock:  # the storage's other threads append under it
                        logs, self._batch = self._batch, None
                        fold = clean and not self._pending  # every log of the batch replayed here
                        pairs = _fold(logs, first_id, storage._replay_result) if fold else logs
                        lines = [line or _line(log) for log, line in pairs]
                        if fold:  # the reader replayed len(logs) logs: number them as the file's lines
                            storage._replay_result.log_number_read -= len(logs) - len(lines)
                            self._read_to = start + len(lines)
                        offsets = self._log_number_offset
                        for n, line in enumerate(lines, start):
                            offsets[n + 1] = offsets[n] + len(line)
                    _write(fd, b"".join(lines), end)
                return
        yield False


_SCALARS = (str, int, float, bool, type(None))
#: Operations on a trial that :func:`_fold` puts into the log that created it.
_FOLDED = {5: ("params", "param_name", "param_value_internal"), 8: ("user_attrs", "user_attr", None),
           9: ("system_attrs", "system_attr", None)}  # op_code: (field of the creation log, key, value)


def _line(log: dict) -> bytes:
    return (json.dumps(log, separators=(",", ":")) + "\n").encode()


def _as_read(log: dict, line: bytes | None = None) -> tuple:
    """``(log as a reader parses it from its line, the line or None)``: ``json.loads`` of the line
    (made here if not given), or without the round trip when json would give the log back
    equal: plain data (scalars, lists, tuples as lists, dicts with string keys, at any depth),
    enums as ints (``op_code``, ``state``); the containers copied, so the caller's objects are
    not shared."""
    try:
        return _json_copy(log), line
    except _NotPlain:
        line = line or _line(log)
        return json.loads(line), line


class _NotPlain(Exception):
    """A value whose JSON round trip is not a plain copy (a float subclass, a non-string key, ...)."""


def _json_copy(v):
    """``json.loads(json.dumps(v))`` for plain data, without the text (:class:`_NotPlain` otherwise)."""
    t = type(v)
    if t in _SCALARS:
        return v
    if t is dict:
        out = {}
        for k, x in v.items():
            if type(k) is not str:
                raise _NotPlain
            out[k] = _json_copy(x)
        return out
    if t is list or t is tuple:
        return [_json_copy(x) for x in v]
    if isinstance(v, enum.IntEnum):
        return int(v)
    raise _NotPlain


def _fold(logs: list, first_id: int, replay) -> list:
    """The ``(log, line)`` pairs of a batch with every trial created in it (a plain ``CREATE_TRIAL``:
    running, no template) written as one creation log (its line None) holding the parameters,
    user and system attributes then set on it, in order (Optuna's log of a trial created with
    them, as ``enqueue_trial`` writes one). Folding a trial stops at the first other operation
    (or a parameter set twice), so nothing changes order. ``first_id``: the id of the batch's
    first created trial. When the storage ``replay`` lacks a folded parameter (its operation was
    refused inside the batch: a reader skips it), nothing is folded."""
    out, target, trial_id, folded = [], None, first_id - 1, []
    for log, line in logs:
        op = log["op_code"]
        if op == 4:
            trial_id += 1
            if log.keys() == {"op_code", "worker_id", "study_id", "datetime_start"}:
                target = {**log, "distributions": {}, "params": {}, "user_attrs": {}, "system_attrs": {}}
                out.append((target, None))
                folded.append((target, trial_id))
                continue
        elif (target is not None and op in _FOLDED and log.get("trial_id") == trial_id
              and log["worker_id"] == target["worker_id"] and log.get("param_name") not in target["params"]):
            field, key, value = _FOLDED[op]
            if value is None:
                target[field].update(log[key])
            else:
                target[field][log[key]] = log[value]
                target["distributions"][log[key]] = log["distribution"]
            continue
        target = None
        out.append((log, line))
    for log, trial_id in folded:
        trial = replay._trials.get(trial_id)
        if trial is None or not log["params"].keys() <= trial.params.keys():
            return logs
    return out


class BatchedJournalStorage(JournalStorage):
    """Optuna's :class:`~optuna.storages.JournalStorage`, setting a parameter inside a
    :meth:`RepairingJournalBackend.batch` without the JSON round trip of its distribution.

    The log written is Optuna's; this process applies it with the distribution object itself,
    by the rules of Optuna's replay (the trial must be running, the distribution compatible with
    the parameter's first appearance in the study), instead of handing it to the reader and
    parsing the distribution back. Outside a batch, and for every other operation, it is Optuna's."""

    def set_trial_param(self, trial_id: int, param_name: str, param_value_internal: float, distribution) -> None:
        backend = self._backend
        if not isinstance(backend, RepairingJournalBackend) or backend._batch is None:
            return super().set_trial_param(trial_id, param_name, param_value_internal, distribution)
        with self._thread_lock:
            self._sync_with_backend()
            replay = self._replay_result
            log = {"op_code": JournalOperation.SET_TRIAL_PARAM, "worker_id": replay.worker_id, "trial_id": trial_id,
                   "param_name": param_name, "param_value_internal": param_value_internal,
                   "distribution": distribution_to_json(distribution)}
            entry = _as_read(log)
            backend._batch.append(entry)
            backend._read_to += 1  # read by this process's reader: applied here
            replay.log_number_read += 1
            if not replay._trial_exists_and_updatable(trial_id, log):  # raises: the log is this worker's
                return
            study_id = replay._trial_id_to_study_id[trial_id]
            for prev_id in replay._study_id_to_trial_ids[study_id]:
                prev = replay._trials[prev_id]
                if param_name in prev.params:
                    check_distribution_compatibility(prev.distributions[param_name], distribution)
                    break
            trial = _shallow(replay._trials[trial_id])
            distribution = _shallow(distribution)  # the reader's own object, as one parsed from the log
            trial.params = {**trial.params, param_name: distribution.to_external_repr(entry[0]["param_value_internal"])}
            trial.distributions = {**trial.distributions, param_name: distribution}
            replay._trials[trial_id] = trial


def _shallow(obj):
    """``copy.copy(obj)`` for an object whose state is its ``__dict__`` (Optuna's trials and
    distributions: no slots, no copy hooks), without the pickle protocol's detour."""
    out = object.__new__(type(obj))
    out.__dict__.update(obj.__dict__)
    return out


def _write(fd: int, data: bytes, end: int) -> None:
    """Write ``data`` at offset ``end`` of ``fd`` (no fsync: Optuna's backend makes one per append,
    ~6 ms each, ten per trial)."""
    while data:
        n = os.pwrite(fd, data, end)
        data, end = data[n:], end + n


def _last_line_end(fd: int, end: int) -> int:
    """Offset just past the last newline before ``end`` in the file open as ``fd`` (0 if none)."""
    pos = end
    while pos > 0:
        step = min(pos, 65536)
        block = os.pread(fd, step, pos - step)
        i = block.rfind(b"\n")
        if i >= 0:
            return pos - step + i + 1
        pos -= step
    return 0


@contextlib.contextmanager
def _held(lock):
    lock.acquire()
    try:
        yield
    finally:
        lock.release()


@contextlib.contextmanager
def ask_lock(storage):
    """Hold the lock under which one worker at a time asks a trial of a study in ``storage``;
    yields whether there is one.

    A journal file: an ``flock`` on ``<file>.ask.lock`` (one descriptor per process, kept open;
    the kernel drops the lock when its holder dies). Any other storage: no lock, False (two
    workers may then ask at once; :meth:`~studies.tuning.trials.StudyRunner.step` drops the later trial).
    """
    backend = getattr(storage, "_backend", None)
    if not isinstance(backend, RepairingJournalBackend):
        yield False
        return
    lock = backend.__dict__.get("_ask_lock")
    if lock is None:
        lock = backend._ask_lock = FlockLock(backend._file_path + ".ask")
    with _held(lock):
        yield True


@contextlib.contextmanager
def batched(storage):
    """Write the operations made inside as one append when ``storage`` is a journal file
    (:meth:`RepairingJournalBackend.batch`: the journal's lock held throughout); yields whether
    they are. Any other storage: nothing changes, False."""
    backend = getattr(storage, "_backend", None)
    if not isinstance(backend, RepairingJournalBackend):
        yield False
        return
    with backend.batch(storage) as one:
        yield one


def open_storage(url: str, *, created: bool = False, heartbeat: tuple[int, int] | None = None):
    """The Optuna storage at ``url``.

    Parameters
    ----------
    url : str
        ``journal:<path>`` (:func:`journal_url`) or an SQLAlchemy URL.
    created : bool
        A database's tables exist already (made under :func:`creation_lock`): skip the schema
        checks (~2 s).
    heartbeat : (int, int), optional
        A database's heartbeat interval and grace period [s] (default :data:`HEARTBEAT_INTERVAL`,
        :data:`GRACE_PERIOD`).

    SQLite runs in write-ahead-log mode with ``synchronous = NORMAL`` (a commit is not an
    ``fsync``; a killed process loses nothing committed) and waits up to 60 s for another
    worker's lock.
    """
    import optuna

    if is_journal(url):
        return BatchedJournalStorage(RepairingJournalBackend(url[len(JOURNAL):]))
    kw = {}
    if url.startswith("sqlite:///"):
        import sqlite3

        path = url[len("sqlite:///"):]

        def connect():
            conn = sqlite3.connect(path, timeout=60, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            return conn

        kw = {"creator": connect}
    interval, grace = heartbeat or (HEARTBEAT_INTERVAL, GRACE_PERIOD)
    import warnings

    from .schedule import StaleTrials

    with warnings.catch_warnings():  # heartbeats are "experimental" in Optuna
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        args = dict(engine_kwargs=kw, skip_compatibility_check=created, skip_table_creation=created,
                    heartbeat_interval=interval, grace_period=grace)
        try:
            return optuna.storages.RDBStorage(url, heartbeat_stale_trial_callback=StaleTrials(), **args)
        except TypeError:  # Optuna before 4.9 names it failed_trial_callback
            return optuna.storages.RDBStorage(url, failed_trial_callback=StaleTrials(), **args)


#: Key of the advisory lock under which tables and studies are created on a database server.
_ADVISORY_KEY = 0x6372616E65  # "crane"


@contextlib.contextmanager
def creation_lock(url):
    """Hold a lock shared by every process creating tables or studies at ``url``.

    A journal or SQLite file: an ``flock`` on ``<file>.create.lock``; PostgreSQL: a session
    advisory lock, MySQL: ``GET_LOCK`` (both dropped by the server if the holder dies). Any
    other storage (in memory, an opened object): no lock.
    """
    if not isinstance(url, str):
        yield
        return
    path = url[len(JOURNAL):] if is_journal(url) else url[len("sqlite:///"):] if url.startswith("sqlite:///") else None
    if path is not None:
        fd = _flock(path + ".create.lock")
        try:
            yield
        finally:
            os.close(fd)
        return
    import sqlalchemy

    engine = sqlalchemy.create_engine(url, poolclass=sqlalchemy.pool.NullPool)
    backend = engine.dialect.name
    take, drop = {"postgresql": ("SELECT pg_advisory_lock(:k)", "SELECT pg_advisory_unlock(:k)"),
                  "mysql": ("SELECT GET_LOCK(:k, -1)", "SELECT RELEASE_LOCK(:k)")}.get(backend, (None, None))
    try:
        with engine.connect() as conn:
            key = _ADVISORY_KEY if backend == "postgresql" else "ocp-crane-tuning"
            if take:
                conn.execute(sqlalchemy.text(take), {"k": key})
            try:
                yield
            finally:
                if drop:
                    conn.execute(sqlalchemy.text(drop), {"k": key})
    finally:
        engine.dispose()
