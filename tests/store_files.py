"""Reading and rewriting a stored chunk file as a forger would (no key): for the store's tests."""

from studies.run.chunkfiles import ChunkFormatError, columns_of, decode_chunk, encode_chunk


def read_chunk_file(path):
    """``(facts, rows)`` of a Parquet chunk file."""
    facts, table = decode_chunk(path.read_bytes())
    return facts, table.to_pylist()


def write_chunk_file(path, facts, rows):
    """Write ``rows`` with ``facts`` over ``path`` (a valid Parquet chunk file; its digest is whatever ``facts`` says)."""
    try:
        table, _ = columns_of(rows)
    except ChunkFormatError:  # a column one row turned into text: a forger stores the whole column as text
        text = {k for r in rows for k, v in r.items() if isinstance(v, str)}
        table, _ = columns_of([{k: str(v) if k in text else v for k, v in r.items()} for r in rows])
    path.write_bytes(encode_chunk(table, facts))


#: The row layout of ``examples/paper_claims.toml`` (5 controllers, 4 scenarios, 3 drawn parameters,
#: 8 metrics: 21 fields) in chunks of the default ``chunk_size`` (50 draws: 250 runs a chunk):
#: synthetic rows of a real campaign's width.
CONTROLLERS = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
SCENARIOS = ("none", "low", "high", "random")
METRICS = ("mse", "iae", "max_error_settled", "settling_time", "residual_sway", "time_at_bound",
           "chattering_energy", "control_energy")
DRAWS_PER_CHUNK = 50
RUNS_PER_CHUNK = DRAWS_PER_CHUNK * len(CONTROLLERS)


def synthetic_table(chunk: int):
    """The 250 runs of chunk ``chunk`` of a synthetic campaign of real width, as an Arrow table (deterministic)."""
    import numpy as np
    import pyarrow as pa

    rng = np.random.default_rng([28, chunk])
    n, d = RUNS_PER_CHUNK, DRAWS_PER_CHUNK
    draws = np.tile(np.arange(chunk * d, (chunk + 1) * d), len(CONTROLLERS))
    params = np.tile(rng.uniform(0.6, 1.0, (d, 3)) * (1.0, 1.0, 1.5e6), (len(CONTROLLERS), 1))
    metrics = rng.lognormal(-2.0, 1.0, (n, len(METRICS)))
    metrics[rng.random(n) < 0.05, METRICS.index("settling_time")] = np.nan  # never settles
    status = np.where(rng.random(n) < 0.01, "diverged", "ok")
    digests = [f"{x:016x}" for x in rng.integers(0, 2**63, 2 * n)]
    columns = {"run": np.arange(chunk * n, (chunk + 1) * n), "chunk": np.full(n, chunk),
               "scenario": [SCENARIOS[chunk % len(SCENARIOS)]] * n, "controller": np.repeat(CONTROLLERS, d),
               "draw": draws, "seed": np.tile(rng.integers(0, 2**32, d), len(CONTROLLERS)),
               "status": status, "outcome": status, "p_C_a": params[:, 0], "p_C_d": params[:, 1],
               "p_EI": params[:, 2], "params_digest": digests[:n], "forcing_digest": digests[n:],
               **{m: metrics[:, k] for k, m in enumerate(METRICS)}}
    return pa.table({k: pa.array(v) for k, v in columns.items()})


def synthetic_rows(chunk: int) -> list[dict]:
    """:func:`synthetic_table` as the rows a chunk's runs return."""
    return synthetic_table(chunk).to_pylist()
