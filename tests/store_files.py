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
