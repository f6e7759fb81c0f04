"""The index of verified chunks: a resuming store reads only new or changed chunk files, and the
index (untrusted: in the output folder) never makes an unverified chunk count."""

import json
import os
import shutil

import pytest

import studies.run.store
from studies.run.chunkfiles import INDEX_NAME
from studies.run.store import ResultStore, StoreError

from store_files import read_chunk_file, write_chunk_file

CONFIG = {"name": "idx", "draws": 4}
N = 5


def _rows(chunk):
    return [{"run": 2 * chunk + j, "chunk": chunk, "mse": 0.1 * chunk + j / 3, "label": f"c{chunk}"} for j in range(2)]


def _store(folder, **kw):
    return ResultStore(folder, config=CONFIG, n_chunks=N, name="idx", **kw)


@pytest.fixture
def folder(tmp_path):
    with _store(tmp_path / "out") as store:
        for c in range(N):
            store.write_chunk(c, _rows(c))
    return tmp_path / "out"


def _chunk(folder, c):
    return folder / "chunks" / f"chunk-{c:06d}.parquet"


def _tamper_keeping_size_and_mtime(path):
    """Edit one value (same byte count: a digit), then set the old mtime back (the ctime moves: only root sets it)."""
    st = os.stat(path)
    facts, rows = read_chunk_file(path)
    rows[0]["mse"] = -rows[0]["mse"]
    write_chunk_file(path, facts, rows)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))


def test_a_resuming_store_verifies_only_new_or_changed_files(folder):
    with _store(folder) as store:
        assert store.verified_in_full == 0 and store.completed() == set(range(N))
        assert [r["run"] for r in store.rows()] == list(range(2 * N))
    st = os.stat(_chunk(folder, 2))
    os.utime(_chunk(folder, 2), ns=(st.st_atime_ns, st.st_mtime_ns))  # same bytes, same mtime: a new ctime
    with _store(folder) as store:
        assert store.verified_in_full == 1 and not store.quarantined  # re-verified, still good
    with _store(folder) as store:
        assert store.verified_in_full == 0  # and recorded again
    lines = (folder / INDEX_NAME).read_text().splitlines()
    assert sorted(json.loads(x)["file"] for x in lines) == sorted(_chunk(folder, c).name for c in range(N))


def test_a_tampered_chunk_is_verified_in_full_and_quarantined_though_size_and_mtime_are_restored(folder):
    _tamper_keeping_size_and_mtime(_chunk(folder, 1))
    with _store(folder) as store:
        assert store.verified_in_full == 1
        assert [q[0] for q in store.quarantined] == [1]
        assert "not signed by this user's key" in store.quarantined[0][1]


def test_an_edited_or_forged_index_record_is_ignored(folder, monkeypatch):
    path = _chunk(folder, 3)
    _tamper_keeping_size_and_mtime(path)
    st = os.stat(path)
    index = folder / INDEX_NAME
    records = [json.loads(x) for x in index.read_text().splitlines()]
    for r in records:  # the forger makes the record match the tampered file (no key: the MAC is left as it was)
        if r["file"] == path.name:
            r.update(size=st.st_size, mtime_ns=st.st_mtime_ns, ctime_ns=st.st_ctime_ns, ino=st.st_ino)
    index.write_text("".join(json.dumps(r) + "\n" for r in records) + '{"file": "half a line')
    with _store(folder) as store:
        assert store.verified_in_full == 1 and [q[0] for q in store.quarantined] == [3]

    # a record signed by another key (the forger's own index) vouches for nothing
    with _store(folder) as store:
        store.write_chunk(3, _rows(3))
    _tamper_keeping_size_and_mtime(path)
    monkeypatch.setattr(studies.run.store, "results_key", lambda: b"the forger's key".ljust(32, b"\0"))
    with _store(folder) as store:  # under the forger's key every chunk is foreign; it records the tampered file
        assert len(store.quarantined) == N
    monkeypatch.undo()
    shutil.rmtree(folder / "quarantine")
    with _store(folder) as store:
        assert store.completed() == set() and store.verified_in_full == 0  # the forger's index names no file here


def test_a_copied_folder_with_its_index_is_verified_in_full(folder, tmp_path):
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)  # copy2: mtimes kept, new inodes and ctimes
    (copy / ".lock").unlink(missing_ok=True)
    with _store(copy) as store:
        assert store.verified_in_full == N and not store.quarantined


def test_a_readonly_store_uses_the_index_and_writes_nothing(folder):
    before = {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()}
    ro = _store(folder, readonly=True)
    assert ro.verified_in_full == 0 and ro.completed() == set(range(N)) and not ro.rejected
    _tamper_keeping_size_and_mtime(_chunk(folder, 4))
    before[_chunk(folder, 4)] = _chunk(folder, 4).read_bytes()
    ro = _store(folder, readonly=True)
    assert ro.verified_in_full == 1 and [c for c, _ in ro.unverified] == [4]
    assert {p: p.read_bytes() for p in folder.rglob("*") if p.is_file()} == before


def test_a_file_changed_after_start_up_is_not_read_as_verified(folder):
    with _store(folder) as store:
        assert store.verified_in_full == 0
        facts, rows = read_chunk_file(_chunk(folder, 0))
        rows[1]["mse"] = 99.0
        write_chunk_file(_chunk(folder, 0), facts, rows)  # under a running store: its digest no longer matches
        with pytest.raises(StoreError, match="chunk-000000.parquet: not signed by this user's key"):
            store.table()
