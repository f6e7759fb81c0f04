"""Must show 4 of issue 28: a folder of JSON chunks, as the store wrote them before Parquet, resumes
(migrated to Parquet on the first writing open) to the same ``runs.csv``, ``runs.parquet`` and statistics bytes."""

import json

from studies.analysis import judge
from studies.cli import main
from studies.experiment.settings import StatisticsSettings
from studies.run import ResultStore, SerialExecutor, execute_campaign
from studies.run.pipeline import run_chunk
from studies.run.store import chunk_digest, results_key

from test_store_verify import _campaign

STATISTICS = StatisticsSettings(baseline="pid", resamples=200)


def _write_json_chunk(folder, config_hash, code_version, chunk, rows, *, key):
    """The JSON chunk writer of schema 3 (the store before Parquet), as it was: for this test only."""
    doc = {"schema": 3, "chunk": int(chunk), "config_hash": config_hash, "code_version": code_version,
           "info": {"executor": "serial"}, "digest": chunk_digest(key, config_hash, chunk, rows), "rows": rows}
    (folder / "chunks" / f"chunk-{chunk:06d}.json").write_text(json.dumps(doc, allow_nan=True), encoding="utf-8")


def _old_folder(folder, c):
    """A schema-3 folder: manifest, chunks 0 and 1 signed JSON, chunk 2 JSON under another key (foreign)."""
    with ResultStore(folder, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        config_hash, code_version = store.config_hash, store.provenance["code_version"]
    manifest = json.loads((folder / "manifest.json").read_text())
    manifest["schema"] = 3
    (folder / "manifest.json").write_text(json.dumps(manifest, indent=1, sort_keys=True))
    assert not (folder / "verified-chunks.jsonl").exists()  # an empty store records nothing (nor did the old one)
    for chunk in (0, 1, 2):
        key = results_key() if chunk < 2 else b"someone else".ljust(32, b"\0")
        _write_json_chunk(folder, config_hash, code_version, chunk, run_chunk(c.chunks()[chunk]), key=key)


def _written(result, folder):
    result.write(folder)
    names = ("runs.csv", "runs.parquet", "statistics.csv", "effects.csv")
    return {name: (folder / name).read_bytes() for name in names}


def test_a_json_folder_resumes_migrated_to_the_same_runs_csv_bytes_and_statistics(tmp_path, capsys):
    c = _campaign()
    with ResultStore(tmp_path / "fresh", config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        reference = _written(judge(execute_campaign(c, store=store), STATISTICS), tmp_path / "fresh-out")

    old = tmp_path / "old"
    _old_folder(old, c)
    assert main(["verify", str(old)]) == 0  # read-only, as it is: the reader of JSON chunks stays
    out = capsys.readouterr().out
    assert "3 of 3 chunks stored; 2 signed by your key, 1 unverified" in out
    assert sorted(p.name for p in (old / "chunks").iterdir())[-1].endswith(".json")  # verify changed nothing

    with ResultStore(old, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert store.migrated == [0, 1] and [q[0] for q in store.quarantined] == [2]
        assert sorted(p.name for p in (old / "chunks").iterdir()) == [f"chunk-00000{i}.parquet" for i in (0, 1)]
        assert json.loads((old / "manifest.json").read_text())["schema"] == 4
        done = execute_campaign(c, store=store, executor=SerialExecutor())
        assert (done.summary["chunks_skipped"], done.summary["chunks_run"]) == (2, 1)
        assert _written(judge(done, STATISTICS), tmp_path / "old-out") == reference

    # a session killed after writing a chunk's Parquet file, before removing its JSON: the JSON goes
    with ResultStore(old, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        key_hash, version = store.config_hash, store.provenance["code_version"]
    _write_json_chunk(old, key_hash, version, 0, run_chunk(c.chunks()[0]), key=results_key())
    with ResultStore(old, config=c.resolved_config(), plan=c.chunks(), name=c.name) as store:
        assert store.migrated == [] and not store.quarantined and store.verified_in_full == 0
        assert not list((old / "chunks").glob("*.json"))
        assert _written(judge(execute_campaign(c, store=store), STATISTICS), tmp_path / "again") == reference
