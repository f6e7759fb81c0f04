"""Result store: atomic chunks, provenance, and resume after a SIGKILL mid-campaign."""

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from studies.experiment import Campaign, ControllerSpec, ParameterRange
from studies.run import execute_campaign
from studies.run import SerialExecutor
from studies.run.store import ResultStore, StoreError, config_hash, provenance, rows_equal

from store_files import read_chunk_file, write_chunk_file

CONFIG = {"name": "s", "draws": 3, "nested": {"b": 1, "a": [1.5, 2]}}


def test_config_hash_is_canonical():
    reordered = {"nested": {"a": [1.5, 2], "b": 1}, "draws": 3, "name": "s"}
    assert config_hash(CONFIG) == config_hash(reordered)
    assert config_hash(CONFIG) != config_hash({**CONFIG, "draws": 4})


def test_provenance_names_config_seeds_packages_and_code(tmp_path):
    p = provenance(CONFIG, seeds={"campaign": 7})
    assert p["config_hash"] == config_hash(CONFIG)
    assert p["seeds"] == {"campaign": 7}
    assert {"numpy", "scipy", "casadi", "python"} <= set(p["packages"])
    assert p["code_version"]
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s")
    prov = json.loads(store.write_provenance().read_text())
    assert prov["config_hash"] == p["config_hash"]
    import pandas as pd

    # a plain CSV (pandas reads it without comment="#"); provenance and units beside it
    path = store.write_table(pd.DataFrame({"metric": ["mse"], "mean_difference": [1.0]}), "t.csv")
    assert list(pd.read_csv(path).columns) == ["metric", "unit", "mean_difference"]
    side = json.loads((tmp_path / "t.units.json").read_text())
    assert side["provenance"]["campaign"] == "s" and side["provenance"]["config_hash"] == p["config_hash"]
    assert side["units"]["unit"] == "" and pd.read_csv(path)["unit"][0] == "m²"


def test_chunks_round_trip_and_refuse_another_campaign(tmp_path):
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=3, name="s")
    rows = [{"run": 3, "v": 0.1 + 0.2, "m": float("nan")}, {"run": 2, "v": 1e-300, "m": float("inf")}]
    store.write_chunk(1, rows)
    (store.chunk_dir / ".chunk-000002.parquet.tmp-999").write_text("{partial")  # a write killed midway
    again = ResultStore(tmp_path, config=CONFIG, n_chunks=3, name="s")
    assert again.completed() == {1}
    assert not list(again.chunk_dir.glob(".*tmp*"))
    assert rows_equal(again.rows(), sorted(rows, key=lambda r: r["run"]))  # exact floats, NaN, inf
    assert len(json.loads(again.manifest_path.read_text())["sessions"]) == 2
    with pytest.raises(StoreError, match="holds campaign 's' with config hash"):
        ResultStore(tmp_path, config={**CONFIG, "draws": 4}, n_chunks=3)
    with pytest.raises(StoreError, match="outside the plan"):
        again.write_chunk(3, rows)


def test_a_chunk_is_a_parquet_file_with_its_digest_in_the_metadata_and_every_value_bit_exact(tmp_path):
    import struct

    import pyarrow.parquet as pq

    store = ResultStore(tmp_path, config=CONFIG, n_chunks=1, name="s")
    values = [0.1 + 0.2, -0.0, 5e-324, 1.7976931348623157e308, float("nan"), float("-inf"), float("inf")]
    rows = [{"run": i, "v": v, "label": "Lagrange ü ∑", "flag": i % 2 == 0, "seed": 2**32 - 1 - i}
            for i, v in enumerate(values)]
    store.write_chunk(0, rows, info={"executor": "serial"})
    path = tmp_path / "chunks" / "chunk-000000.parquet"
    assert sorted(p.name for p in (tmp_path / "chunks").iterdir()) == [path.name]  # no JSON, no temporary file
    schema = pq.read_schema(path)
    assert [str(schema.field(n).type) for n in ("run", "v", "label", "flag", "seed")] == \
        ["int64", "double", "string", "bool", "int64"]
    facts = json.loads(schema.metadata[b"ocp_crane.chunk"])
    assert facts["chunk"] == 0 and facts["config_hash"] == config_hash(CONFIG) and len(facts["digest"]) == 64
    back = ResultStore(tmp_path, config=CONFIG, n_chunks=1, name="s").read_chunk(0)

    def bits(v):
        return struct.pack("<d", v) if isinstance(v, float) else v

    assert [{k: bits(v) for k, v in r.items()} for r in back] == [{k: bits(v) for k, v in r.items()} for r in rows]
    assert [type(v) for v in back[1].values()] == [int, float, str, bool, int]


def test_rows_that_cannot_be_stored_exactly_are_refused(tmp_path):
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=1, name="s")
    with pytest.raises(StoreError, match="chunk 0: rows cannot be stored as columns"):
        store.write_chunk(0, [{"run": 0, "v": 2**64}])  # beyond int64
    with pytest.raises(StoreError, match="chunk 0: rows cannot be stored with the same values"):
        store.write_chunk(0, [{"run": 0, "v": 1.0}, {"run": 1}])  # a row without a column
    assert not list((tmp_path / "chunks").iterdir())


def test_duplicate_runs_are_detected(tmp_path):
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=2)
    store.write_chunk(0, [{"run": 0}, {"run": 1}])
    store.write_chunk(1, [{"run": 1}])
    with pytest.raises(StoreError, match=r"runs stored twice: \[1\]"):
        store.rows()


# -- resume after SIGKILL ---------------------------------------------------------------

def _campaign():
    return Campaign(name="resume", controllers=(ControllerSpec(name="pid"), ControllerSpec(name="lqr")),
                    scenarios=("random",), parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),),
                    draws=12, seed=5, plant={"n_modes": 2}, duration=4.0, chunk_size=2,
                    metrics=("mse", "chattering_energy"))


_CHILD = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from test_store import _campaign
    from studies.run import execute_campaign
    from studies.run import SerialExecutor
    from studies.run import ResultStore

    class SlowSerial(SerialExecutor):
        # a slow worker: the parent kills this process while chunks remain
        def map_unordered(self, fn, items):
            for i, item in enumerate(items):
                out = fn(item)
                time.sleep(0.15)
                yield i, out

    c = _campaign()
    store = ResultStore({folder!r}, config=c.resolved_config(), plan=c.chunks(), name=c.name)
    print("started", flush=True)
    execute_campaign(c, store=store, executor=SlowSerial())
    print("finished", flush=True)
""")


def test_sigkill_mid_campaign_then_resume_equals_uninterrupted_run(tmp_path):
    c = _campaign()
    n_chunks = len(c.chunks())
    killed = tmp_path / "killed"
    script = tmp_path / "child.py"
    script.write_text(_CHILD.format(tests=str(Path(__file__).parent), folder=str(killed)))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    chunk_dir = killed / "chunks"
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline:
            n = len(list(chunk_dir.glob("chunk-*.parquet"))) if chunk_dir.exists() else 0
            if n >= 3 or proc.poll() is not None:
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    store = ResultStore(killed, config=c.resolved_config(), plan=c.chunks(), name=c.name)
    before = store.completed()
    assert 3 <= len(before) < n_chunks, "the kill must land mid-campaign"
    stored_before = {i: store.read_chunk(i) for i in before}

    summary = execute_campaign(c, store=store, executor=SerialExecutor()).summary  # restart
    assert summary["chunks_skipped"] == len(before)
    assert summary["chunks_run"] == n_chunks - len(before)
    assert {i: store.read_chunk(i) for i in before} == stored_before  # completed chunks untouched

    fresh = ResultStore(tmp_path / "fresh", config=c.resolved_config(), plan=c.chunks(), name=c.name)
    execute_campaign(c, store=fresh, executor=SerialExecutor())
    resumed_rows, fresh_rows = store.rows(), fresh.rows()  # rows() raises on a duplicate run
    assert [r["run"] for r in resumed_rows] == list(range(c.n_runs))
    assert rows_equal(resumed_rows, fresh_rows)
    # a third start does nothing
    assert execute_campaign(c, store=store, executor=SerialExecutor()).summary["chunks_run"] == 0


# -- verification: damaged chunks are quarantined and run again -----------------------

def _edit_value(path):
    facts, rows = read_chunk_file(path)
    rows[0]["mse"] = rows[0]["mse"] * 0.5  # still a valid chunk file, plausible number
    write_chunk_file(path, facts, rows)


def _delete_row(path):
    facts, rows = read_chunk_file(path)
    del rows[1]
    write_chunk_file(path, facts, rows)


def _truncate(path):
    path.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])


def _foreign(path):
    facts, rows = read_chunk_file(path)
    facts["chunk"] = 0  # chunk 0's rows are not this chunk's
    write_chunk_file(path, facts, rows)


def test_damaged_chunks_are_quarantined_at_start_up_and_rerun_bit_equal(tmp_path):
    c = _campaign()
    n_chunks = len(c.chunks())
    with ResultStore(tmp_path / "a", config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        execute_campaign(c, store=store, executor=SerialExecutor())
        reference = store.rows()
    damage = {1: _edit_value, 2: _delete_row, 3: _truncate, 4: _foreign}
    for i, fn in damage.items():
        fn(tmp_path / "a" / "chunks" / f"chunk-{i:06d}.parquet")
    with ResultStore(tmp_path / "a", config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert sorted(q[0] for q in store.quarantined) == sorted(damage)
        reasons = {q[0]: q[1] for q in store.quarantined}
        assert "not signed by this user's key" in reasons[1] and "the plan gives chunk 2 4 runs" in reasons[2]
        assert "cannot be read" in reasons[3] and "chunk 0" in reasons[4]
        assert all(q[2].exists() and q[2].parent.name == "quarantine" for q in store.quarantined)
        assert store.completed() == set(range(n_chunks)) - set(damage)
        summary = execute_campaign(c, store=store, executor=SerialExecutor()).summary
        assert summary["chunks_run"] == len(damage)
        assert rows_equal(store.rows(), reference)


def test_missing_manifest_with_chunks_is_refused(tmp_path):
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s")
    store.write_chunk(0, [{"run": 0}])
    store.close()
    (tmp_path / "manifest.json").unlink()
    with pytest.raises(StoreError, match=r"1 chunk file\(s\) but no manifest.json"):
        ResultStore(tmp_path, config={**CONFIG, "draws": 9}, n_chunks=2, name="other")


def test_readonly_open_writes_nothing_and_refuses_writes(tmp_path):
    with ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s") as store:
        store.write_chunk(0, [{"run": 0, "x": 1.5}])
    before = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in tmp_path.rglob("*") if p.is_file()}
    ro = ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s", readonly=True)
    assert ro.rows() == [{"run": 0, "x": 1.5}]
    with pytest.raises(StoreError, match="read-only"):
        ro.write_chunk(1, [{"run": 1}])
    after = {p: (p.stat().st_mtime_ns, p.read_bytes()) for p in tmp_path.rglob("*") if p.is_file()}
    assert after == before


def test_second_writer_is_refused_with_a_clear_message(tmp_path):
    from filelock import FileLock

    ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s").close()
    other = FileLock(str(tmp_path / ".lock"), timeout=0)  # another open file: as another process
    other.acquire()
    try:
        with pytest.raises(StoreError, match=r"in use by another process .*another output folder"):
            ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s")
    finally:
        other.release()
    ResultStore(tmp_path, config=CONFIG, n_chunks=2, name="s").close()  # free again


def test_failed_write_leaves_no_temporary_file(tmp_path, monkeypatch):
    from studies.run import store as store_mod

    def boom(*a):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(store_mod.os, "fsync", boom)
    with pytest.raises(OSError, match="No space"):
        store_mod.atomic_write_text(tmp_path / "runs.csv", "x" * 1000)
    assert list(tmp_path.iterdir()) == []
