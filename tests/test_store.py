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

from studies.experiment.campaign import Campaign, ControllerSpec, ParameterRange
from studies.run.pipeline import execute_campaign
from studies.run.executors import SerialExecutor
from studies.run.store import ResultStore, StoreError, config_hash, provenance, rows_equal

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

    text = store.write_table(pd.DataFrame({"x": [1]}), "t.csv").read_text()
    assert text.splitlines()[:2] == ["# campaign: s", f"# config_hash: {p['config_hash']}"]


def test_chunks_round_trip_and_refuse_another_campaign(tmp_path):
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=3, name="s")
    rows = [{"run": 3, "v": 0.1 + 0.2, "m": float("nan")}, {"run": 2, "v": 1e-300, "m": float("inf")}]
    store.write_chunk(1, rows)
    (store.chunk_dir / ".chunk-000002.json.tmp-999").write_text("{partial")  # a write killed midway
    again = ResultStore(tmp_path, config=CONFIG, n_chunks=3, name="s")
    assert again.completed() == {1}
    assert not list(again.chunk_dir.glob(".*tmp*"))
    assert rows_equal(again.rows(), sorted(rows, key=lambda r: r["run"]))  # exact floats, NaN, inf
    assert len(json.loads(again.manifest_path.read_text())["sessions"]) == 2
    with pytest.raises(StoreError, match="holds campaign 's' with config hash"):
        ResultStore(tmp_path, config={**CONFIG, "draws": 4}, n_chunks=3)
    with pytest.raises(StoreError, match="outside the plan"):
        again.write_chunk(3, rows)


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
    from studies.run.pipeline import execute_campaign
    from studies.run.executors import SerialExecutor
    from studies.run.store import ResultStore

    class SlowSerial(SerialExecutor):
        # a slow worker: the parent kills this process while chunks remain
        def map_unordered(self, fn, items):
            for i, item in enumerate(items):
                out = fn(item)
                time.sleep(0.15)
                yield i, out

    c = _campaign()
    store = ResultStore({folder!r}, config=c.resolved_config(), n_chunks=len(c.chunks()), name=c.name)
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
            n = len(list(chunk_dir.glob("chunk-*.json"))) if chunk_dir.exists() else 0
            if n >= 3 or proc.poll() is not None:
                break
            time.sleep(0.01)
        os.kill(proc.pid, signal.SIGKILL)
    finally:
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL, proc.stderr.read().decode()[-2000:]
    store = ResultStore(killed, config=c.resolved_config(), n_chunks=n_chunks, name=c.name)
    before = store.completed()
    assert 3 <= len(before) < n_chunks, "the kill must land mid-campaign"
    stored_before = {i: store.read_chunk(i) for i in before}

    summary = execute_campaign(c, store=store, executor=SerialExecutor()).summary  # restart
    assert summary["chunks_skipped"] == len(before)
    assert summary["chunks_run"] == n_chunks - len(before)
    assert {i: store.read_chunk(i) for i in before} == stored_before  # completed chunks untouched

    fresh = ResultStore(tmp_path / "fresh", config=c.resolved_config(), n_chunks=n_chunks, name=c.name)
    execute_campaign(c, store=fresh, executor=SerialExecutor())
    resumed_rows, fresh_rows = store.rows(), fresh.rows()  # rows() raises on a duplicate run
    assert [r["run"] for r in resumed_rows] == list(range(c.n_runs))
    assert rows_equal(resumed_rows, fresh_rows)
    # a third start does nothing
    assert execute_campaign(c, store=store, executor=SerialExecutor()).summary["chunks_run"] == 0
