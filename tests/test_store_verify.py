"""Stored results verified by key and by plan (issue 26, H4): forged chunks are re-run, ``crane verify``.

A forger without the user's key edits a chunk file and recomputes the digest the store used
to write (an unkeyed SHA-256): each of the eight forgeries below is detected at start-up,
quarantined and run again, and the resumed rows equal an honest run bit for bit.
"""

import copy
import hashlib
import json
import os
import shutil

import pytest

from studies.cli import main
from studies.experiment import Campaign, ControllerSpec, ParameterRange
from studies.run import SerialExecutor, execute_campaign
from studies.run.store import ResultStore, StoreError, check_rows, rows_equal

from store_files import read_chunk_file, write_chunk_file


def _campaign():
    # 3 chunks of 2 draws x 2 controllers, 2 s each: the whole file stays within a few seconds
    return Campaign(name="forge", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="lqr")),
                    scenarios=("random",), parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),),
                    draws=6, seed=3, plant={"n_modes": 2}, duration=2.0, chunk_size=2, metrics=("mse",))


def _unkeyed(config_hash_, chunk, rows):
    """The digest of schema 2 (no key): what anyone can recompute."""
    body = json.dumps(rows, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(f"{config_hash_}\n{int(chunk)}\n{body}".encode()).hexdigest()


def _forge(path, edit):
    facts, rows = read_chunk_file(path)
    edit(rows)
    facts["schema"] = 2
    facts["digest"] = _unkeyed(facts["config_hash"], facts["chunk"], rows)
    write_chunk_file(path, facts, rows)


def _swap_labels(rows):
    a = next(r for r in rows if r["controller"] == "pid")
    b = next(r for r in rows if r["controller"] == "lqr")
    a["controller"], b["controller"] = b["controller"], a["controller"]


def _extra_run(rows):
    extra = copy.deepcopy(rows[0])
    extra["run"] = 10_000
    rows.append(extra)


#: name -> (edit of the rows, caught by the plan check alone: also rejected by a read-only store)
FORGERIES = {
    "changed value": (lambda rows: rows[0].update(mse=rows[0]["mse"] * 0.5), False),
    "mse = NaN": (lambda rows: rows[1].update(mse=float("nan")), False),
    "deleted row": (lambda rows: rows.pop(1), True),
    "extra run outside the plan": (_extra_run, True),
    "swapped controller labels": (_swap_labels, True),
    "changed seed": (lambda rows: rows[0].update(seed=rows[0]["seed"] + 1), True),
    "metric as a string": (lambda rows: rows[0].update(mse="0.001"), True),
    "outcome changed": (lambda rows: rows[0].update(outcome="diverged"), False),
}


@pytest.fixture(scope="module")
def honest(tmp_path_factory):
    c = _campaign()
    folder = tmp_path_factory.mktemp("honest") / "out"
    with ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        execute_campaign(c, store=store, executor=SerialExecutor())
        rows = store.rows()
    return c, folder, rows


def _copy(honest, tmp_path):
    c, folder, rows = honest
    dest = tmp_path / "out"
    shutil.copytree(folder, dest)
    (dest / ".lock").unlink(missing_ok=True)
    return c, dest, rows


def test_each_forgery_with_a_recomputed_unkeyed_digest_is_quarantined_and_rerun(honest, tmp_path):
    c, folder, reference = _copy(honest, tmp_path)
    n = len(c.chunks())
    assert n == 3
    # eight forgeries over three chunks: one folder per forgery, the forged chunk cycling
    for k, (name, (edit, _)) in enumerate(FORGERIES.items()):
        dest = tmp_path / f"f{k}"
        shutil.copytree(folder, dest)
        chunk = k % n
        _forge(dest / "chunks" / f"chunk-{chunk:06d}.parquet", edit)
        with ResultStore(dest, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
            assert [q[0] for q in store.quarantined] == [chunk], name
            assert store.completed() == set(range(n)) - {chunk}, name
            summary = execute_campaign(c, store=store, executor=SerialExecutor()).summary
            assert summary["chunks_run"] == 1, name
            assert rows_equal(store.rows(), reference), name


def test_a_readonly_store_rejects_off_plan_forgeries_and_flags_the_others_unverified(honest, tmp_path):
    c, folder, _ = _copy(honest, tmp_path)
    for k, (name, (edit, off_plan)) in enumerate(FORGERIES.items()):
        dest = tmp_path / f"r{k}"
        shutil.copytree(folder, dest)
        _forge(dest / "chunks" / "chunk-000001.parquet", edit)
        ro = ResultStore(dest, config=c.resolved_config(), plan=c.chunks(), name=c.name, readonly=True)
        assert [x[0] for x in ro.rejected] == ([1] if off_plan else []), name
        assert [x[0] for x in ro.unverified] == ([] if off_plan else [1]), name
        if off_plan:
            with pytest.raises(StoreError):
                ro.read_chunk(1)
        else:
            assert "not signed by this user's key" in ro.unverified[0][1]


def test_rows_a_worker_returns_are_checked_against_the_plan_before_they_are_stored(honest):
    c = honest[0]
    chunk = c.chunks()[0]
    rows = [r for r in honest[2] if r["chunk"] == 0]
    check_rows(chunk, rows)  # the honest rows pass
    for name, (edit, off_plan) in FORGERIES.items():
        forged = copy.deepcopy(rows)
        edit(forged)
        if off_plan:
            with pytest.raises(StoreError):
                check_rows(chunk, forged)


def test_a_folder_written_before_the_key_resumes_by_running_its_chunks_again(honest, tmp_path):
    c, folder, reference = _copy(honest, tmp_path)
    for path in (folder / "chunks").glob("chunk-*.parquet"):  # an unkeyed digest, as schema 2 stored
        _forge(path, lambda rows: None)
    with ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert len(store.quarantined) == 3
        execute_campaign(c, store=store, executor=SerialExecutor())
        assert rows_equal(store.rows(), reference)


def test_crane_verify_confirms_an_honest_folder_and_names_the_forged_chunk(honest, tmp_path, capsys):
    c, folder, _ = _copy(honest, tmp_path)
    assert main(["verify", str(folder), "--rerun", "2", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "3 of 3 chunks stored; 3 signed by your key, 0 unverified (not signed by your key), 0 rejected" in out
    assert "--seed 1 repeats the choice" in out and out.count("identical bit for bit") == 2
    assert "confirmed" in out

    _forge(folder / "chunks" / "chunk-000002.parquet", FORGERIES["changed value"][0])
    assert main(["verify", str(folder), "--rerun", "2"]) == 1  # the unverified chunk is re-run first
    out = capsys.readouterr().out
    assert "1 unverified" in out and "chunk 2: DIFFERS from its re-run (run" in out and "mse stored" in out
    assert "not confirmed: chunk(s) [2]" in out

    _forge(folder / "chunks" / "chunk-000000.parquet", FORGERIES["swapped controller labels"][0])
    assert main(["verify", str(folder)]) == 1
    out = capsys.readouterr().out
    assert "rejected chunk 0: not the plan's rows: run" in out and "controller" in out


def test_crane_verify_usage_errors_exit_2(tmp_path, capsys):
    assert main(["verify", str(tmp_path / "missing")]) == 2
    (tmp_path / "manifest.json").write_text("[1, 2]")
    assert main(["verify", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 2 and "not a campaign's manifest" in err
    with pytest.raises(SystemExit) as exc:
        main(["verify", str(tmp_path), "--rerun", "-1"])
    assert exc.value.code == 2
    fifo = tmp_path / "f"
    fifo.mkdir()
    os.mkfifo(fifo / "manifest.json")  # refused at once, not waited on
    assert main(["verify", str(fifo)]) == 2
    assert "not a regular file" in capsys.readouterr().err


def test_a_colleagues_honest_folder_is_unverified_and_confirmed_by_rerun(honest, tmp_path, capsys, monkeypatch):
    import studies.run.store

    c, folder, reference = _copy(honest, tmp_path)
    monkeypatch.setattr(studies.run.store, "results_key", lambda: b"another user's key".ljust(32, b"\0"))
    assert main(["verify", str(folder), "--rerun", "3"]) == 0
    out = capsys.readouterr().out
    assert "0 signed by your key, 3 unverified" in out and out.count("identical bit for bit") == 3
    assert "confirmed" in out and "3 chunk(s) are not signed by your key" in out
    # a writing store runs them again (foreign), to the same bits
    with ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert len(store.quarantined) == 3
        execute_campaign(c, store=store, executor=SerialExecutor())
        assert rows_equal(store.rows(), reference)


def test_a_chunk_that_is_a_fifo_or_links_to_dev_zero_is_refused_at_once(honest, tmp_path):
    c, folder, reference = _copy(honest, tmp_path)
    (folder / "chunks" / "chunk-000000.parquet").unlink()
    os.symlink("/dev/zero", folder / "chunks" / "chunk-000000.parquet")
    (folder / "chunks" / "chunk-000001.parquet").unlink()
    os.mkfifo(folder / "chunks" / "chunk-000001.parquet")
    ro = ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name, readonly=True)
    assert [(i, "not a regular file" in why) for i, why in ro.rejected] == [(0, True), (1, True)]
    with ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert sorted(q[0] for q in store.quarantined) == [0, 1]
        execute_campaign(c, store=store, executor=SerialExecutor())
        assert rows_equal(store.rows(), reference)
