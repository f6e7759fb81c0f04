"""A campaign's results on disk: atomic per-chunk files, resume, provenance.

Layout of an output folder::

    manifest.json              campaign name, configuration and its hash, seeds, chunk plan,
                               provenance of every session that wrote into the folder
    chunks/chunk-000017.parquet  the rows of one completed chunk (one row per run, columns), their
                               digest in the file's metadata (:mod:`studies.run.chunkfiles`)
    quarantine/                chunk files that failed verification, moved aside
    verified-chunks.jsonl      the index of verified chunk files (:class:`~studies.run.chunkfiles.VerifiedIndex`)
    .lock                      held by the one process writing into the folder

A chunk file is written to a temporary name in the same folder, flushed, ``fsync``-ed and
renamed over its final name with :func:`os.replace` (atomic on POSIX and Windows), and the
folder is ``fsync``-ed after the rename. A process killed at any instant (even ``SIGKILL``)
therefore leaves only complete chunk files plus, at worst, a stray temporary file that the
next session removes. Restarting reads which chunks exist and runs only the others: nothing
is lost, nothing is run twice, and :meth:`ResultStore.table` checks that no run appears in
two files.

Every chunk file and the manifest carry the configuration hash, so a folder can never mix
two campaigns; :func:`provenance` records the package versions and the code version.

Results may come from someone else or be damaged, so nothing stored is trusted unread. Each
chunk carries an HMAC-SHA256 of its rows, configuration hash and index under **this user's
key** (:func:`chunk_digest`; the key of :func:`ocp_crane.codegen.user_key`, purpose
``"results"``, kept in the user's configuration folder, never in the output folder), and its
rows are **checked against the plan** (:func:`check_rows`: the run indices, scenario and
controller labels, draws, seeds and drawn parameters the plan gives that chunk, their count,
every column and its type) before they are used. A writing store verifies every chunk at
start-up (a chunk file the index vouches for, signed by this key and unchanged since it was
verified, is not read again: see :class:`~studies.run.chunkfiles.VerifiedIndex`; what is read
later must have the SHA-256 of the verified bytes or is verified again): one that is truncated, edited, from another campaign or chunk, not signed by this
user's key (written elsewhere, or by a version before the key) or not the plan's is moved to
``quarantine/``, reported, and run again. A read-only store (``readonly=True``, which never
writes) cannot run anything: it reports a chunk not signed by this key but consistent with the
plan as *unverified* (:attr:`ResultStore.unverified`; ``crane verify --rerun K`` re-runs
chunks to confirm them by evidence) and a damaged or off-plan one as *rejected*
(:attr:`ResultStore.rejected`, and reading it raises). Chunk files without a manifest are
refused (the campaign they belong to is unknown); a writing store holds an exclusive lock on
the folder (``.lock``), so two processes never run into one folder at once. A folder written
before the key (schema 2) resumes by running its chunks again
(docs/decisions.md#stored-results-verified). A folder of JSON chunks (schema 3, before Parquet)
is migrated by the first writing store that opens it: each chunk that verifies is rewritten as
Parquet with the same rows and removed (:attr:`ResultStore.migrated`); a read-only store reads
the JSON chunks as they are.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import sys
import threading
import time
import weakref
from pathlib import Path

from ..experiment.config import config_hash
from ..experiment.tomlfile import read_regular
from .chunkfiles import (CHUNK_SUFFIX, INDEX_NAME, JSON_SUFFIX, ChunkFormatError, VerifiedIndex, columns_of,
                         decode_chunk, decode_json_chunk, encode_chunk, file_identity, sha256_hex)
from .provenance import _fsync_dir, atomic_write_bytes, atomic_write_text, provenance, write_provenance, write_table

__all__ = ["ResultStore", "MemoryStore", "StoreError", "check_rows"]

_CHUNK_PREFIX = "chunk-"
#: 4: chunks are Parquet files, their facts and digest in the file's metadata (schema-3 JSON chunks
#: are migrated by a writing store: verified, rewritten as Parquet, removed);
#: 3: the digest is keyed with the user's key (schema-2 chunks, unkeyed, are foreign: run again);
#: 2: chunks carry a digest (schema-1 chunks are quarantined and run again).
_SCHEMA = 4
#: What the results key signs (:func:`ocp_crane.codegen.user_key`: one key per purpose).
RESULTS_KEY_PURPOSE = "results"
_LOCK_NAME = ".lock"
#: Largest manifest and chunk file read [bytes]: a received folder's files are read bounded, regular
#: files only (a chunk links to /dev/zero, a FIFO: refused at once).
MAX_MANIFEST_BYTES = 16 * 2**20
MAX_CHUNK_BYTES = 256 * 2**20


class StoreError(ValueError):
    """The output folder holds something else (another campaign, duplicate or corrupt rows)."""


def chunk_digest(key: bytes, config_hash_: str, chunk: int, rows: list) -> str:
    """HMAC-SHA256 (hex) of a chunk's rows under ``key``, bound to its campaign and index.

    The rows are serialised canonically (sorted keys, exact floats, NaN as ``NaN``), so a
    changed value, a deleted or added row, or a chunk copied from another campaign or
    another index all change the digest; without the key no one can make a digest that
    verifies (a recomputed unkeyed SHA-256, as schema 2 stored, does not).
    """
    body = json.dumps(rows, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hmac.new(key, f"{config_hash_}\n{int(chunk)}\n{body}".encode(), hashlib.sha256).hexdigest()


def results_key() -> bytes:
    """This user's key for stored results (created on first use; one line if its folder is unsafe).

    Raises
    ------
    StoreError
        The key folder is someone else's or open to others (the message names the fix).
    """
    from ocp_crane.codegen import CacheError, user_key

    try:
        return user_key(RESULTS_KEY_PURPOSE)
    except CacheError as exc:
        raise StoreError(str(exc)) from None


_ROW_BASE = {"run": int, "chunk": int, "scenario": str, "controller": str, "draw": int, "seed": int,
             "status": str, "outcome": str, "params_digest": str, "forcing_digest": str}
_OUTCOMES = frozenset(("ok", "invalid", "diverged", "error"))  # studies.result.Outcome values


def _is_int(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def check_rows(chunk, rows) -> None:
    """Check a chunk's rows against its plan before they are used.

    Parameters
    ----------
    chunk : studies.experiment.plan.Chunk
        The plan's chunk (what :func:`studies.run.pipeline.chunk_runs` makes its rows from).
    rows : list
        The stored (or returned) rows.

    Raises
    ------
    StoreError
        One line naming the first run that differs from the plan: a missing, extra or
        duplicated run, a wrong scenario or controller label, draw, seed or drawn parameter,
        a column missing or added, a value of the wrong type (a metric that is not a number,
        an unknown outcome).
    """
    expected = {}
    for spec, first in zip(chunk.controllers, chunk.first_runs):
        for j, d in enumerate(chunk.draws):
            expected[first + j] = {"chunk": chunk.index, "scenario": chunk.name, "controller": spec.label,
                                   "draw": d, "seed": chunk.seeds[j],
                                   **{f"p_{n}": float(getattr(chunk.params[j], n)) for n in chunk.parameters}}
    columns = set(_ROW_BASE) | {f"p_{n}" for n in chunk.parameters} | set(chunk.metrics)
    if chunk.sensitivity:
        columns |= {"sensitivity", "sensitive"}
    if not isinstance(rows, list) or len(rows) != len(expected):
        raise StoreError(f"holds {len(rows) if isinstance(rows, list) else 'no list of'} rows; the plan gives "
                         f"chunk {chunk.index} {len(expected)} runs")
    seen = set()
    for row in rows:
        if not isinstance(row, dict) or not _is_int(row.get("run")):
            raise StoreError("holds a row without an integer run index")
        run = row["run"]
        if run not in expected or run in seen:
            raise StoreError(f"holds run {run}, {'stored twice' if run in seen else 'not in the plan of this chunk'}")
        seen.add(run)
        if row.keys() != columns:
            odd = sorted(set(row) ^ columns)[:3]
            raise StoreError(f"run {run}: columns differ from the plan's ({', '.join(map(str, odd))})")
        for name, kind in _ROW_BASE.items():
            if not isinstance(row[name], kind) or (kind is int and not _is_int(row[name])):
                raise StoreError(f"run {run}: {name} = {row[name]!r} is not of type {kind.__name__}")
        for name, want in expected[run].items():
            if row[name] != want:
                raise StoreError(f"run {run}: {name} = {row[name]!r}, the plan gives {want!r}")
        if row["outcome"] not in _OUTCOMES:
            raise StoreError(f"run {run}: outcome {row['outcome']!r} is not one of {sorted(_OUTCOMES)}")
        for name in (*chunk.metrics, *(("sensitivity",) if chunk.sensitivity else ())):
            if not _is_number(row[name]):
                raise StoreError(f"run {run}: {name} = {row[name]!r} is not a number")
        if chunk.sensitivity and not isinstance(row["sensitive"], bool):
            raise StoreError(f"run {run}: sensitive = {row['sensitive']!r} is not true or false")


_LOCKS: dict = {}  # lock path -> [FileLock, users]: stores of one folder in one process share it
_LOCKS_GUARD = threading.Lock()


def _acquire(folder: Path):
    from filelock import FileLock, Timeout

    path = str((folder / _LOCK_NAME).resolve())
    with _LOCKS_GUARD:
        entry = _LOCKS.get(path)
        if entry is None:
            lock = FileLock(path, timeout=0)
            try:
                lock.acquire()
            except Timeout:
                raise StoreError(f"{folder} is in use by another process (it holds {path}): wait for it to "
                                 "finish, or choose another output folder") from None
            entry = _LOCKS[path] = [lock, 0]
        entry[1] += 1
    return path


def _release(path: str) -> None:
    with _LOCKS_GUARD:
        entry = _LOCKS.get(path)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] <= 0:
            entry[0].release()
            del _LOCKS[path]


class ResultStore:
    """The output folder of one campaign.

    Parameters
    ----------
    folder : path-like
        Created if missing (unless ``readonly``).
    config : dict
        The study configuration; its hash identifies the campaign.
    n_chunks : int, optional
        Number of chunks in the campaign's plan (default ``len(plan)``).
    plan : sequence of Chunk, optional
        The campaign's chunk plan (:meth:`~studies.experiment.campaign.Campaign.chunks`): every
        chunk's rows are checked against it (:func:`check_rows`) before use. Every campaign
        passes it; only synthetic rows (tests of the layout) go without.
    seeds : dict, optional
        Recorded in the manifest.
    name : str
        Campaign name.
    readonly : bool
        Open existing results without writing anything (no lock, no session record, no
        quarantine). The ``write_*`` methods then raise.

    Attributes
    ----------
    quarantined : list of (int, str, Path)
        Chunks that failed verification at start-up: index, reason, where they were moved.
    unverified : list of (int, str)
        Read-only: chunks consistent with the plan but not signed by this user's key (from
        another user or machine, or edited): index, reason. Their rows are readable.
    rejected : list of (int, str)
        Read-only: chunks that are damaged, another campaign's or chunk's, or not the plan's:
        index, reason. Reading one raises.

    Raises
    ------
    StoreError
        The folder holds a campaign with another configuration hash, chunk files without a
        manifest, or another process is writing into it (one line each).
    OSError
        The folder cannot be created or written.
    """

    def __init__(self, folder, *, config: dict, n_chunks: int | None = None, plan=None, seeds: dict | None = None,
                 name: str = "", readonly: bool = False):
        self.folder = Path(folder)
        self.chunk_dir = self.folder / "chunks"
        self.config = config
        self.config_hash = config_hash(config)
        self.plan = None if plan is None else tuple(plan)
        if n_chunks is None and self.plan is None:
            raise TypeError("ResultStore needs the plan (or, for synthetic rows, n_chunks)")
        self.n_chunks = len(self.plan) if n_chunks is None else int(n_chunks)
        if self.plan is not None and self.n_chunks != len(self.plan):
            raise ValueError(f"n_chunks = {self.n_chunks} but the plan has {len(self.plan)} chunks")
        self.name = name
        self.readonly = bool(readonly)
        self.provenance = provenance(config, seeds=seeds)
        self.quarantined, self.unverified, self.rejected, self.migrated = [], [], [], []
        self._key = results_key()
        self._lock = None
        #: chunk -> SHA-256 of the bytes verified (by key and plan, or read-only unverified): what is read later
        self._verified: dict[int, str] = {}
        #: chunk files verified in full at start-up (the others were vouched for by the index)
        self.verified_in_full = 0
        self._index = VerifiedIndex(self.folder / INDEX_NAME, self._key, self.config_hash)
        self._index.load()
        if self.readonly:
            if not self.manifest_path.exists():
                raise StoreError(f"{self.folder} holds no results (no manifest.json)")
        else:
            self.chunk_dir.mkdir(parents=True, exist_ok=True)
            self._lock = _acquire(self.folder)
            self._finalizer = weakref.finalize(self, _release, self._lock)
        self._open_manifest(seeds)
        if self.readonly:
            self._classify_all()
            return
        for stray in self.chunk_dir.glob(".*.tmp-*"):  # a write interrupted by a kill (we hold the lock)
            stray.unlink(missing_ok=True)
        self._verify_all()

    def close(self) -> None:
        """Release the folder's lock (idempotent; also at garbage collection)."""
        if self._lock is not None:
            self._finalizer()
            self._lock = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    @property
    def manifest_path(self) -> Path:
        """``folder/manifest.json``."""
        return self.folder / "manifest.json"

    def _open_manifest(self, seeds):
        self.other_code_versions = []
        session = {"started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
                   "code_version": self.provenance["code_version"],
                   "packages": self.provenance["packages"], "argv": sys.argv[:]}
        if self.manifest_path.exists():
            try:
                manifest = json.loads(_read_bounded(self.manifest_path, MAX_MANIFEST_BYTES).decode("utf-8"))
                if not isinstance(manifest, dict):
                    raise ValueError("not a JSON object")
            except (OSError, ValueError, RecursionError) as exc:
                raise StoreError(f"{self.manifest_path}: cannot be read ({exc})") from None
            if manifest.get("config_hash") != self.config_hash:
                raise StoreError(
                    f"{self.folder} holds campaign {manifest.get('name')!r} with config hash "
                    f"{str(manifest.get('config_hash'))[:12]}; this study hashes to {self.config_hash[:12]}: "
                    "choose another output folder (or delete that one)")
            sessions = manifest.get("sessions", [])
            earlier = {x.get("code_version") for x in sessions if isinstance(x, dict)} \
                if isinstance(sessions, list) else set()
            #: Code versions of earlier sessions that differ from this one (resuming across a
            #: code change: the chunks record which version wrote them).
            self.other_code_versions = sorted(str(v) for v in earlier if v and v != session["code_version"])
            if self.readonly:
                self.manifest = manifest
                return
            manifest.setdefault("sessions", []).append(session)
        else:
            stored = self._chunk_files()
            if stored:
                raise StoreError(f"{self.folder} holds {len(stored)} chunk file(s) but no manifest.json, so which "
                                 "campaign they belong to is unknown: restore the manifest, or move chunks/ away")
            manifest = {"schema": _SCHEMA, "name": self.name, "config_hash": self.config_hash,
                        "config": self.config, "seeds": dict(seeds or {}), "n_chunks": self.n_chunks,
                        "sessions": [session]}
        self.manifest = manifest
        atomic_write_text(self.manifest_path, json.dumps(manifest, indent=1, sort_keys=True))

    def _chunk_path(self, chunk: int) -> Path:
        return self.chunk_dir / f"{_CHUNK_PREFIX}{chunk:06d}{CHUNK_SUFFIX}"

    def _files_of(self, suffix: str) -> dict[int, Path]:
        out = {}
        if self.chunk_dir.is_dir():
            for p in self.chunk_dir.glob(f"{_CHUNK_PREFIX}*{suffix}"):
                try:
                    out[int(p.name[len(_CHUNK_PREFIX):-len(suffix)])] = p
                except ValueError:
                    continue
        return out

    def _path_of(self, chunk: int) -> Path:
        """The file of a stored chunk: Parquet, else the JSON of before (a read-only store of an old folder)."""
        path = self._chunk_path(chunk)
        if not path.exists():
            legacy = path.with_name(path.name[:-len(CHUNK_SUFFIX)] + JSON_SUFFIX)
            if legacy.exists():
                return legacy
        return path

    def _chunk_files(self) -> dict[int, Path]:
        """Chunk index -> its file: Parquet, else (a folder not yet migrated, read-only) the JSON of before."""
        return {**self._files_of(JSON_SUFFIX), **self._files_of(CHUNK_SUFFIX)}

    def completed(self) -> set[int]:
        """Indices of the chunks whose file exists (verified at start-up)."""
        return set(self._chunk_files())

    def _classify_all(self) -> None:
        """Sort the chunk files of a read-only store into verified, :attr:`unverified` and :attr:`rejected`."""
        self._unverified_ok = set()
        for chunk, path in sorted(self._chunk_files().items()):
            try:
                self._verified[chunk] = self._check_file(chunk, path)
            except _Unsigned as exc:
                self.unverified.append((chunk, str(exc)))
                self._unverified_ok.add(chunk)
                self._verified[chunk] = exc.sha256
            except StoreError as exc:
                self.rejected.append((chunk, str(exc).split(": ", 1)[-1]))

    def _check_file(self, chunk: int, path: Path) -> str:
        """Verify one chunk file, unread if the index vouches for it; the SHA-256 of its verified bytes.

        The index (:class:`~studies.run.chunkfiles.VerifiedIndex`) vouches only for a file whose
        identity (size, mtime, ctime, inode) is the one recorded, under this user's key, when it
        was verified; anything else is read and verified in full (and recorded).

        Raises
        ------
        StoreError
            As :meth:`read_chunk` (:class:`_Unsigned`, with ``sha256``, when only the key fails).
        """
        record = self._index.lookup(path, chunk)
        if record is not None:
            return record["sha256"]
        identity = file_identity(path)  # before reading: a change while reading makes the record stale
        try:
            data = _read_bounded(path, MAX_CHUNK_BYTES)
        except (OSError, ValueError) as exc:
            raise StoreError(f"{path}: cannot be read ({exc})") from None
        sha = sha256_hex(data)
        self.verified_in_full += 1
        try:
            facts, _ = self._verify_bytes(chunk, path, data)
        except _Unsigned as exc:
            exc.sha256 = sha
            raise
        if path.name.endswith(CHUNK_SUFFIX):
            self._index.record(path, chunk, sha, facts.get("digest"), identity)
        return sha

    def _verify_all(self) -> None:
        """Quarantine every chunk file that fails :meth:`read_chunk`, migrate JSON chunks (start-up of a writing store).

        A JSON chunk of the previous format that verifies (key and plan) is rewritten as
        Parquet with the same rows, code version and facts, and then removed (:attr:`migrated`);
        one that fails is quarantined like any other. A kill in between leaves both files:
        the Parquet one is verified, the JSON one removed at the next start.
        """
        parquet, legacy = self._files_of(CHUNK_SUFFIX), self._files_of(JSON_SUFFIX)
        for chunk, path in sorted(parquet.items()):
            try:
                self._verified[chunk] = self._check_file(chunk, path)
            except StoreError as exc:
                self._quarantine(chunk, path, exc)
        for chunk, path in sorted(legacy.items()):
            if self._chunk_path(chunk).exists():  # migrated by a session killed before it removed the JSON
                path.unlink()
                continue
            try:
                facts, rows = self._load_facts(chunk, path)
            except StoreError as exc:
                self._quarantine(chunk, path, exc)
                continue
            self._write(chunk, rows, code_version=facts.get("code_version"),
                        info={**(facts.get("info") if isinstance(facts.get("info"), dict) else {}),
                              "migrated_from": "json"})
            path.unlink()
            self.migrated.append(chunk)
        if self.quarantined or self.migrated:
            _fsync_dir(self.chunk_dir)
        if self.migrated and self.manifest.get("schema") != _SCHEMA:
            self.manifest["schema"] = _SCHEMA
            atomic_write_text(self.manifest_path, json.dumps(self.manifest, indent=1, sort_keys=True))
        names = {self._chunk_path(c).name for c in self._verified}
        if self.verified_in_full or self._index.ignored or self._index.names() != names:
            self._index.rewrite(names)  # one record per verified file: stale, bad and duplicate lines go

    def _quarantine(self, chunk: int, path: Path, exc: StoreError) -> None:
        qdir = self.folder / "quarantine"
        qdir.mkdir(exist_ok=True)
        dest = qdir / f"{path.name}.{time.strftime('%Y%m%dT%H%M%S', time.gmtime())}-{os.getpid()}"
        os.replace(path, dest)
        self.quarantined.append((chunk, str(exc).split(": ", 1)[-1], dest))

    def _check_writable(self):
        if self.readonly:
            raise StoreError(f"{self.folder} was opened read-only")

    def write_chunk(self, chunk: int, rows: list[dict], *, info: dict | None = None) -> None:
        """Atomically write the rows of a completed chunk, with their keyed digest.

        The rows are checked against the plan by whoever computed or received them
        (:func:`studies.run.pipeline.execute_campaign`), not again here.

        Parameters
        ----------
        chunk : int
            Chunk index in the plan.
        rows : list of dict
            One dict of JSON-able scalars per run (NaN allowed).
        info : dict, optional
            Non-result facts (wall time, worker); kept apart from the rows.
        """
        self._check_writable()
        if not 0 <= chunk < self.n_chunks:
            raise StoreError(f"chunk {chunk} is outside the plan [0, {self.n_chunks})")
        self._write(chunk, rows, code_version=self.provenance["code_version"], info=info)

    def _write(self, chunk: int, rows: list[dict], *, code_version, info) -> None:
        """The Parquet file of a chunk, written atomically; its digest over the rows as they read back."""
        try:
            table, stored = columns_of(rows)
        except ChunkFormatError as exc:
            raise StoreError(f"chunk {chunk}: {exc}") from None
        facts = {"schema": _SCHEMA, "chunk": int(chunk), "config_hash": self.config_hash,
                 "code_version": code_version, "info": dict(info or {}),
                 "digest": chunk_digest(self._key, self.config_hash, chunk, stored)}
        data = encode_chunk(table, facts)
        path = self._chunk_path(chunk)
        atomic_write_bytes(path, data)
        sha = sha256_hex(data)
        self._index.append(self._index.record(path, chunk, sha, facts["digest"], file_identity(path)))
        self._verified[chunk] = sha

    def read_chunk(self, chunk: int) -> list[dict]:
        """The rows of one chunk file, verified by key and by plan.

        A read-only store also returns the rows of an :attr:`unverified` chunk (it was told).

        Raises
        ------
        StoreError
            The file is unreadable or truncated, belongs to another campaign or chunk, its rows
            do not match their keyed digest (edited, another user's, or written before the
            key) or are not the plan's.
        """
        path = self._path_of(chunk)
        try:
            return self._load(chunk, path)
        except _Unsigned as exc:
            if self.readonly and chunk in getattr(self, "_unverified_ok", ()):
                return exc.rows
            raise StoreError(f"{path}: {exc}") from None

    def _load(self, chunk: int, path: Path) -> list[dict]:
        """Read and verify ``path`` as chunk ``chunk``; :class:`_Unsigned` if only the key fails."""
        return self._load_facts(chunk, path)[1]

    def _load_facts(self, chunk: int, path: Path) -> tuple[dict, list[dict]]:
        """The facts and verified rows of ``path`` as chunk ``chunk`` (Parquet, or the JSON of before)."""
        if not 0 <= chunk < self.n_chunks:
            raise StoreError(f"{path}: chunk {chunk} is outside the plan [0, {self.n_chunks})")
        try:
            data = _read_bounded(path, MAX_CHUNK_BYTES)
        except (OSError, ValueError) as exc:
            raise StoreError(f"{path}: cannot be read ({exc})") from None
        return self._verify_bytes(chunk, path, data)

    def _verify_bytes(self, chunk: int, path: Path, data: bytes) -> tuple[dict, list[dict]]:
        """Verify a chunk file's bytes by its facts, the plan and the key; its facts and rows."""
        try:
            if path.name.endswith(JSON_SUFFIX):
                doc, rows = decode_json_chunk(data)
            else:
                doc, table = decode_chunk(data)
                rows = table.to_pylist()
        except ChunkFormatError as exc:
            raise StoreError(f"{path}: {exc}") from None
        if doc.get("config_hash") != self.config_hash or doc.get("chunk") != chunk:
            raise StoreError(f"{path}: belongs to config {str(doc.get('config_hash'))[:12]} chunk "
                             f"{doc.get('chunk')}, not to this campaign's chunk {chunk}")
        if self.plan is not None:
            try:
                check_rows(self.plan[chunk], rows)
            except StoreError as exc:
                raise StoreError(f"{path}: not the plan's rows: {exc}") from None
        elif not all(isinstance(r, dict) and _is_int(r.get("run")) for r in rows):
            raise StoreError(f"{path}: holds a row without a run index")
        digest = doc.get("digest")
        if not (isinstance(digest, str)
                and hmac.compare_digest(digest, chunk_digest(self._key, self.config_hash, chunk, rows))):
            raise _Unsigned("not signed by this user's key (written by another user or machine, by a version "
                            "before the key, or edited)", rows)
        return doc, rows

    def rows(self) -> list[dict]:
        """Every stored row, sorted by ``run``.

        Raises
        ------
        StoreError
            If a run appears twice.
        """
        return _sorted_runs(self, self.folder)

    def table(self, columns=None):
        """The stored rows as a DataFrame (one row per run), tagged with the campaign.

        Only the bytes verified at start-up are decoded (each chunk file's SHA-256 is compared
        with the verified one; a file changed since is verified again, and refused if it fails),
        and of them only ``columns``: one chunk's bytes and the columns asked for are in memory
        at a time.

        Parameters
        ----------
        columns : sequence of str, optional
            The row fields to load (``run`` always comes too); default every field.

        Returns
        -------
        pandas.DataFrame
            The row fields plus ``campaign`` and ``config_hash``, sorted by ``run``.

        Raises
        ------
        StoreError
            A run stored twice, or a chunk file that changed since start-up and fails verification.
        """
        want = None if columns is None else list(dict.fromkeys(["run", *columns]))
        return _frame_of(self, [self._chunk_table(c, want) for c in sorted(self.completed())], self.folder)

    def _chunk_table(self, chunk: int, columns):
        """The Arrow table of one stored chunk's verified bytes (only ``columns``, if given)."""
        path = self._path_of(chunk)
        try:
            data = _read_bounded(path, MAX_CHUNK_BYTES)
        except (OSError, ValueError) as exc:
            raise StoreError(f"{path}: cannot be read ({exc})") from None
        if self._verified.get(chunk) != sha256_hex(data):  # changed since it was verified: verify these bytes
            try:
                self._verify_bytes(chunk, path, data)
            except _Unsigned as exc:
                raise StoreError(f"{path}: {exc}") from None
        try:
            if path.name.endswith(JSON_SUFFIX):
                table = columns_of(decode_json_chunk(data)[1])[0]
                return table if columns is None else table.select([c for c in columns if c in table.column_names])
            return decode_chunk(data, columns)[1]
        except ChunkFormatError as exc:
            raise StoreError(f"{path}: {exc}") from None

    def write_table(self, df, filename: str, *, notes: dict | None = None) -> Path:
        """Write a DataFrame as a plain CSV, its units and provenance beside it in a JSON.

        ``statistics.csv`` gets ``statistics.units.json``: ``{"file", "units": {column: unit},
        "provenance": {campaign, config_hash, code_version, packages, **notes}}``
        (:func:`studies.units.write_units`). A long table (a ``metric`` column) gets a ``unit``
        column after it.

        Parameters
        ----------
        df : pandas.DataFrame
        filename : str
            Name inside the output folder.
        notes : dict, optional
            Extra provenance entries (e.g. the statistics settings).

        Returns
        -------
        Path
            The CSV written (atomically).
        """
        self._check_writable()
        return write_table(self.folder / filename, df, name=self.name, provenance=self.provenance, notes=notes)

    def write_provenance(self) -> Path:
        """``folder/provenance.json``: :func:`provenance` of this session."""
        self._check_writable()
        return write_provenance(self.folder, name=self.name, provenance=self.provenance)


def _read_bounded(path: Path, limit: int) -> bytes:
    """The bytes of the regular file ``path``, at most ``limit`` (ValueError beyond; OSError if unreadable)."""
    data = read_regular(path, limit, error=OSError)
    if len(data) > limit:
        raise ValueError(f"larger than {limit >> 20} MiB")
    return data


class _Unsigned(StoreError):
    """A chunk consistent with the plan whose digest is not this user's key's (its rows attached)."""

    def __init__(self, message: str, rows: list):
        super().__init__(message)
        self.rows = rows


def rows_equal(a: list[dict], b: list[dict]) -> bool:
    """Bitwise equality of two row lists (NaN equals NaN)."""
    if len(a) != len(b):
        return False
    for ra, rb in zip(a, b):
        if ra.keys() != rb.keys():
            return False
        for k in ra:
            x, y = ra[k], rb[k]
            if isinstance(x, float) and isinstance(y, float) and math.isnan(x) and math.isnan(y):
                continue
            if x != y:
                return False
    return True


def _sorted_runs(store, where) -> list[dict]:
    """Every row of ``store``'s completed chunks, sorted by ``run``; a run stored twice is a StoreError."""
    rows = []
    for chunk in sorted(store.completed()):
        rows.extend(store.read_chunk(chunk))
    rows.sort(key=lambda r: r["run"])
    runs = [r["run"] for r in rows]
    if len(set(runs)) != len(runs):
        seen, dup = set(), set()
        for r in runs:
            (dup if r in seen else seen).add(r)
        raise StoreError(f"{where}: runs stored twice: {sorted(dup)[:10]}")
    return rows


def _tagged_table(store, columns=None):
    import pandas as pd

    from ..result import Outcome

    rows = store.rows()
    for r in rows:
        if "outcome" not in r:  # a chunk stored before rows recorded their outcome
            r["outcome"] = Outcome.of_status(r["status"]).value
    df = pd.DataFrame(rows)
    if columns is not None:
        df = df[[c for c in dict.fromkeys(["run", *columns]) if c in df.columns]]
    df["campaign"] = store.name
    df["config_hash"] = store.config_hash
    return df


def _frame_of(store, tables: list, where):
    """One DataFrame of the chunks' Arrow tables: sorted by ``run``, a run stored twice refused, tagged."""
    import numpy as np
    import pandas as pd
    import pyarrow as pa

    if not tables or not any(t.num_columns for t in tables):
        df = pd.DataFrame()
    else:
        table = pa.concat_tables(tables, promote_options="permissive")  # int and float chunks of a column: float
        runs = table.column("run").to_numpy()
        order = np.argsort(runs, kind="stable")
        dup = runs[order][1:][np.diff(runs[order]) == 0]
        if len(dup):
            raise StoreError(f"{where}: runs stored twice: {sorted(set(dup.tolist()))[:10]}")
        df = table.take(pa.array(order)).to_pandas()
        if "outcome" not in df.columns and "status" in df.columns:  # chunks stored before rows recorded it
            from ..result import Outcome

            df["outcome"] = [Outcome.of_status(s).value for s in df["status"]]
    df["campaign"] = store.name
    df["config_hash"] = store.config_hash
    return df


class MemoryStore:
    """The chunks of one campaign, kept in this process (nothing is written; nothing resumes).

    The same reading interface as :class:`ResultStore` (``completed``, ``write_chunk``,
    ``read_chunk``, ``rows``, ``table``, ``provenance``), for a campaign run in memory.

    Parameters
    ----------
    config : dict
        The study configuration; its hash tags the table.
    seeds : dict, optional
        Recorded in the provenance.
    name : str
        Campaign name.
    """

    def __init__(self, *, config: dict, seeds: dict | None = None, name: str = ""):
        self.config = config
        self.config_hash = config_hash(config)
        self.name = name
        self.provenance = provenance(config, seeds=seeds)
        self.other_code_versions = []
        self._chunks: dict[int, list[dict]] = {}

    def completed(self) -> set[int]:
        """Indices of the chunks held."""
        return set(self._chunks)

    def write_chunk(self, chunk: int, rows: list[dict], *, info: dict | None = None) -> None:
        """Keep the rows of a completed chunk."""
        self._chunks[int(chunk)] = list(rows)

    def read_chunk(self, chunk: int) -> list[dict]:
        """The rows of one chunk."""
        return list(self._chunks[int(chunk)])

    def rows(self) -> list[dict]:
        """Every row, sorted by ``run``."""
        return _sorted_runs(self, f"campaign {self.name!r}")

    def table(self, columns=None):
        """The rows as a DataFrame tagged with ``campaign`` and ``config_hash`` (only ``columns``, and ``run``, if given)."""
        return _tagged_table(self, columns)
