"""Must show 3 of issue 28 (the store's part): a 10^5-run store of real width opens without reading a
chunk file, resumes writing only its missing chunks, and loads one column decoding nothing else.

The folder is built quickly: 392 chunk files of synthetic rows (``store_files.synthetic_table``,
the width of ``examples/paper_claims.toml``, 250 runs a chunk) written as the store writes them, with index records
signed by this user's key, as the store records what it verified; the digests inside are
placeholders, so a chunk file that the store read and verified here would be quarantined (the
test would fail). The 8 missing chunks are written by the store itself. The measured times are
printed (``pytest -s``); ``benchmarks/bench_store.py`` measures 10^4..10^6 runs against JSON.
"""

import json
import time

import numpy as np

import studies.run.store
from studies.run.chunkfiles import INDEX_NAME, VerifiedIndex, encode_chunk, file_identity, sha256_hex
from studies.run.store import ResultStore, results_key

from store_files import RUNS_PER_CHUNK, synthetic_rows, synthetic_table

N_CHUNKS = 400  # 10^5 runs, 250 a chunk
MISSING = range(N_CHUNKS - 8, N_CHUNKS)
CONFIG = {"name": "scale", "runs": N_CHUNKS * RUNS_PER_CHUNK}
PLACEHOLDER = "0" * 64


def _build(folder):
    with ResultStore(folder, config=CONFIG, n_chunks=N_CHUNKS, name="scale") as store:
        config_hash = store.config_hash
    index = VerifiedIndex(folder / INDEX_NAME, results_key(), config_hash)
    lines = []
    for chunk in range(N_CHUNKS - len(MISSING)):
        facts = {"schema": 4, "chunk": chunk, "config_hash": config_hash, "code_version": "synthetic", "info": {},
                 "digest": PLACEHOLDER}
        data = encode_chunk(synthetic_table(chunk), facts)
        path = folder / "chunks" / f"chunk-{chunk:06d}.parquet"
        path.write_bytes(data)
        lines.append(json.dumps(index.record(path, chunk, sha256_hex(data), PLACEHOLDER, file_identity(path))))
    (folder / INDEX_NAME).write_text("\n".join(lines) + "\n")


def test_a_1e5_run_store_opens_resumes_and_loads_one_column_reading_only_what_it_needs(tmp_path, monkeypatch):
    _build(tmp_path)
    reads, decoded = [], []
    read_bounded, decode = studies.run.store._read_bounded, studies.run.store.decode_chunk
    monkeypatch.setattr(studies.run.store, "_read_bounded", lambda p, n: reads.append(p.name) or read_bounded(p, n))
    monkeypatch.setattr(studies.run.store, "decode_chunk", lambda d, c=None: decoded.append(c) or decode(d, c))

    t0 = time.perf_counter()
    store = ResultStore(tmp_path, config=CONFIG, n_chunks=N_CHUNKS, name="scale")
    t_open = time.perf_counter() - t0
    assert not any(name.startswith("chunk-") for name in reads)  # the index vouched for every file
    assert store.verified_in_full == 0 and not store.quarantined
    assert store.completed() == set(range(N_CHUNKS)) - set(MISSING)

    t0 = time.perf_counter()
    for chunk in MISSING:  # the resume: only the missing chunks, by the store's own writer
        store.write_chunk(chunk, synthetic_rows(chunk))
    t_resume = time.perf_counter() - t0

    reads.clear()
    t0 = time.perf_counter()
    mse = store.table(columns=["mse"])
    t_column = time.perf_counter() - t0
    store.close()
    assert sorted(reads) == sorted(f"chunk-{c:06d}.parquet" for c in range(N_CHUNKS))  # each file once
    assert decoded == [["run", "mse"]] * N_CHUNKS  # one column (and the run index), nothing else
    assert list(mse.columns) == ["run", "mse", "campaign", "config_hash"]
    np.testing.assert_array_equal(mse["run"].to_numpy(), np.arange(N_CHUNKS * RUNS_PER_CHUNK))
    expected = np.concatenate([synthetic_table(c).column("mse").to_numpy() for c in (0, N_CHUNKS - 1)])
    np.testing.assert_array_equal(mse["mse"].to_numpy()[np.r_[0:RUNS_PER_CHUNK, -RUNS_PER_CHUNK:0]], expected)

    again = ResultStore(tmp_path, config=CONFIG, n_chunks=N_CHUNKS, name="scale", readonly=True)
    assert again.verified_in_full == 0  # the resumed chunks were recorded when written

    size = sum(p.stat().st_size for p in (tmp_path / "chunks").iterdir()) / (N_CHUNKS * RUNS_PER_CHUNK)
    json_size = len(json.dumps(synthetic_rows(0), allow_nan=True)) / RUNS_PER_CHUNK
    assert size < json_size / 2.5  # a third of the JSON (586 B/run for these rows), or less
    print(f"\n10^5 runs, {N_CHUNKS} chunks: open {t_open:.3f} s, resume (8 chunks) {t_resume:.3f} s, "
          f"one column {t_column:.3f} s; {size:.0f} B/run (JSON {json_size:.0f} B/run)")
