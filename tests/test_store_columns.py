"""Runs read by column: the store decodes only the fields asked for; a result folder's ``runs.parquet``."""

import struct

import numpy as np
import pandas as pd
import pytest

import studies.run.chunkfiles
from studies.run import CampaignResult, load_result
from studies.run.provenance import provenance
from studies.run.store import MemoryStore, ResultStore

CONFIG = {"name": "cols", "draws": 6}


def _rows(chunk):
    return [{"run": 3 * chunk + j, "scenario": "step", "controller": "pid", "draw": 3 * chunk + j, "status": "ok", "outcome": "ok",
             "mse": (chunk + 1) / (j + 3), "iae": float("nan") if j == 1 else -0.0, "ok": j != 2}
            for j in range(3)]


def test_the_store_decodes_only_the_columns_asked_for(tmp_path, monkeypatch):
    with ResultStore(tmp_path, config=CONFIG, n_chunks=4, name="cols") as store:
        for c in (3, 0, 2, 1):  # stored out of order: the table is sorted by run
            store.write_chunk(c, _rows(c))
        full = store.table()
        asked = []
        decode = studies.run.chunkfiles.decode_chunk

        def spy(data, columns=None):
            asked.append(columns)
            return decode(data, columns)

        monkeypatch.setattr(studies.run.store, "decode_chunk", spy)
        one = store.table(columns=["mse"])
    assert asked == [["run", "mse"]] * 4
    assert list(one.columns) == ["run", "mse", "campaign", "config_hash"]
    assert list(full["run"]) == list(range(12))
    pd.testing.assert_frame_equal(one, full[["run", "mse", "campaign", "config_hash"]])
    memory = MemoryStore(config=CONFIG, name="cols")
    for c in range(4):
        memory.write_chunk(c, _rows(c))
    pd.testing.assert_frame_equal(memory.table(columns=["mse"]), one)  # the same face in memory
    pd.testing.assert_frame_equal(memory.table(), full)


def test_a_result_folder_has_runs_parquet_read_back_bit_for_bit_and_by_column(tmp_path):
    memory = MemoryStore(config=CONFIG, name="cols")
    for c in range(4):
        memory.write_chunk(c, _rows(c))
    runs = memory.table()
    runs.loc[0, "mse"] = 0.1 + 0.2  # not the shortest repr's double after a CSV round trip at every precision
    result = CampaignResult(name="cols", config=CONFIG, runs=runs, provenance=provenance(CONFIG))
    folder = result.write(tmp_path / "out")
    assert result.table_files() == ["runs.csv", "runs.parquet"]  # what crane study's "wrote" line lists
    assert all((folder / name).is_file() for name in result.table_files())
    back = load_result(folder)
    pd.testing.assert_frame_equal(back.runs, runs)
    bits = [struct.pack("<d", v) for v in runs["iae"]]
    assert [struct.pack("<d", v) for v in back.runs["iae"]] == bits  # -0.0 and NaN kept
    only = load_result(folder, columns=["mse"])
    assert list(only.runs.columns) == ["mse"]
    np.testing.assert_array_equal(only.runs["mse"].to_numpy(), runs["mse"].to_numpy())
    (folder / "runs.parquet").write_bytes(b"PAR1 not parquet")
    with pytest.raises(ValueError, match="runs.parquet: cannot be read"):
        load_result(folder)
