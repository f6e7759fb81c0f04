"""How a chunk of a campaign is stored on disk: one Parquet file, its facts in the file's metadata.

A chunk file ``chunks/chunk-000017.parquet`` holds the chunk's rows as columns (one row per
run; integers as int64, numbers as float64 with NaN and infinities kept bit for bit, labels as
UTF-8 strings, flags as booleans), zstd-compressed, and in its schema metadata (key
``ocp_crane.chunk``) a JSON object: the store schema, the chunk index, the configuration hash,
the code version, the non-result facts (``info``) and the chunk's keyed digest
(:func:`studies.run.store.chunk_digest`, computed over the rows exactly as read back).

:func:`columns_of` refuses rows that would not come back with the same values (a column
mixing strings and numbers, an integer beyond int64, rows with different columns);
:func:`decode_chunk` reads the bytes the store has already read bounded. Folders written
before Parquet (one JSON document per chunk, :func:`decode_json_chunk`) are read only to be
migrated (:class:`studies.run.store.ResultStore`) or verified read-only.

:class:`VerifiedIndex` is the store's record of chunk files it has verified: a resuming store
trusts a chunk file unread only while its ``(size, mtime, ctime, inode)`` are those recorded
when it was verified, and each record carries an HMAC under the user's key, so the index is
untrusted input that can only save work, never make an unverified chunk count.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import json

__all__ = ["columns_of", "encode_chunk", "decode_chunk", "decode_json_chunk", "ChunkFormatError", "CHUNK_SUFFIX", "JSON_SUFFIX"]

CHUNK_SUFFIX = ".parquet"
JSON_SUFFIX = ".json"  # the previous format: read for migration only
#: The schema-metadata key of a chunk file's facts.
META_KEY = b"ocp_crane.chunk"
#: zstd level: 61 B/run at level 3 on real rows (issue 28); higher levels gain little on ~100 rows.
_ZSTD_LEVEL = 3


class ChunkFormatError(ValueError):
    """The bytes are not a chunk file (truncated, not Parquet, no facts), or rows cannot be stored exactly."""


def _same_rows(a: list, b: list) -> bool:
    # late import: the store imports this module
    from .store import rows_equal

    return rows_equal(a, b)


def columns_of(rows: list[dict]):
    """The rows as one Arrow table, and the rows as they will be read back.

    Parameters
    ----------
    rows : list of dict
        One dict of scalars (int, float, str, bool) per run, every dict with the same keys.

    Returns
    -------
    table : pyarrow.Table
        Columns in the first row's order.
    stored : list of dict
        ``rows`` as :func:`decode_chunk` returns them (a column mixing int and float comes back
        float): what the digest is computed over.

    Raises
    ------
    ChunkFormatError
        The rows cannot be stored with the same values (one line naming why).
    """
    import pyarrow as pa

    try:
        table = pa.Table.from_pylist(rows)
    except (pa.ArrowException, OverflowError, TypeError, ValueError) as exc:
        raise ChunkFormatError(f"rows cannot be stored as columns ({str(exc).splitlines()[0][:200]})") from None
    stored = table.to_pylist()
    if not _same_rows(stored, rows):
        raise ChunkFormatError("rows cannot be stored with the same values (rows with different columns)")
    return table, stored


def encode_chunk(table, facts: dict) -> bytes:
    """The bytes of a chunk file: ``table`` (:func:`columns_of`), ``facts`` (JSON-able) in its metadata."""
    import pyarrow.parquet as pq

    table = table.replace_schema_metadata({META_KEY: json.dumps(facts, sort_keys=True).encode()})
    sink = io.BytesIO()
    pq.write_table(table, sink, compression="zstd", compression_level=_ZSTD_LEVEL)
    return sink.getvalue()


def chunk_facts(data: bytes) -> dict:
    """The facts in the metadata of a chunk file's bytes (only the footer is parsed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        meta = pq.read_schema(pa.BufferReader(data)).metadata or {}
        facts = json.loads(meta[META_KEY].decode("utf-8"))
    except KeyError:
        raise ChunkFormatError("is not a chunk file (no ocp_crane.chunk metadata)") from None
    except (pa.ArrowException, OSError, ValueError, RecursionError) as exc:
        raise ChunkFormatError(f"cannot be read ({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(facts, dict):
        raise ChunkFormatError("is not a chunk file (its metadata is not a JSON object)")
    return facts


def decode_chunk(data: bytes, columns=None):
    """The facts and the Arrow table of a chunk file's bytes (only ``columns``, if given, are decoded).

    Raises
    ------
    ChunkFormatError
        Truncated, not Parquet, no facts, or a requested column missing.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    facts = chunk_facts(data)
    try:
        table = pq.read_table(pa.BufferReader(data), columns=None if columns is None else list(columns))
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise ChunkFormatError(f"cannot be read ({str(exc).splitlines()[0][:200]})") from None
    return facts, table


def decode_json_chunk(data: bytes) -> tuple[dict, list]:
    """The facts and rows of a chunk file of the previous format (one JSON document), for migration.

    Raises
    ------
    ChunkFormatError
        Not UTF-8 JSON (a truncated file), or not a chunk document.
    """
    try:
        doc = json.loads(data.decode("utf-8"))
    except (ValueError, RecursionError) as exc:  # ValueError: bad JSON or UTF-8 (a truncated file)
        raise ChunkFormatError(f"cannot be read ({exc})") from None
    if not isinstance(doc, dict) or not isinstance(doc.get("rows"), list):
        raise ChunkFormatError("is not a chunk file")
    rows = doc.pop("rows")
    return doc, rows


def sha256_hex(data: bytes) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(data).hexdigest()
