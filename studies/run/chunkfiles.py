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
untrusted input that can only save work, never make an unverified chunk count. Why, and what
it costs at 10^6 runs: docs/decisions.md#campaign-stores.
"""

from __future__ import annotations

import hashlib
import hmac
import io
import json
import os
import stat
from pathlib import Path

__all__ = ["columns_of", "encode_chunk", "decode_chunk", "decode_json_chunk", "ChunkFormatError", "VerifiedIndex",
           "CHUNK_SUFFIX", "JSON_SUFFIX"]

CHUNK_SUFFIX = ".parquet"
JSON_SUFFIX = ".json"  # the previous format: read for migration only
#: The schema-metadata key of a chunk file's facts.
META_KEY = b"ocp_crane.chunk"
#: zstd level: 127 B/run at level 3 on a chunk of 250 synthetic rows of a real campaign's width (tests/store_files.py),
#: 125 B/run at level 19: higher levels gain little on a few hundred rows.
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


def _open(data: bytes):
    """The Parquet file of ``data`` and the facts in its metadata (only the footer is parsed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        pf = pq.ParquetFile(pa.BufferReader(data))
        facts = json.loads((pf.schema_arrow.metadata or {})[META_KEY].decode("utf-8"))
    except KeyError:
        raise ChunkFormatError("is not a chunk file (no ocp_crane.chunk metadata)") from None
    except (pa.ArrowException, OSError, ValueError, RecursionError) as exc:
        raise ChunkFormatError(f"cannot be read ({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(facts, dict):
        raise ChunkFormatError("is not a chunk file (its metadata is not a JSON object)")
    return pf, facts


def decode_chunk(data: bytes, columns=None):
    """The facts and the Arrow table of a chunk file's bytes (only ``columns``, if given, are decoded).

    A field the chunk lacks is left out (the caller names what is missing). One thread: a
    chunk is small, and the store reads many.

    Raises
    ------
    ChunkFormatError
        Truncated, not Parquet, or no facts.
    """
    import pyarrow as pa

    pf, facts = _open(data)
    if columns is not None:
        names = set(pf.schema_arrow.names)
        columns = [c for c in columns if c in names]
    try:
        table = pf.read(columns=columns, use_threads=False)
    except (pa.ArrowException, OSError, ValueError) as exc:
        raise ChunkFormatError(f"cannot be read ({str(exc).splitlines()[0][:200]})") from None
    return facts, table.replace_schema_metadata(None)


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


# -- the index of verified chunk files ---------------------------------------------------

INDEX_NAME = "verified-chunks.jsonl"
#: Largest index read [bytes] (about 250 B per chunk: 10^6 chunks fit).
MAX_INDEX_BYTES = 512 * 2**20
_INDEX_PURPOSE = "ocp-crane verified chunk index v1"  # domain separation from the chunk digests


def file_identity(path: Path) -> dict | None:
    """``size``, ``mtime_ns``, ``ctime_ns``, ``ino`` of the regular file ``path`` (not following a link), or None."""
    try:
        st = os.lstat(path)
    except OSError:
        return None
    if not stat.S_ISREG(st.st_mode):
        return None
    return {"size": st.st_size, "mtime_ns": st.st_mtime_ns, "ctime_ns": st.st_ctime_ns, "ino": st.st_ino}


class VerifiedIndex:
    """Which chunk files of a folder were verified, and what they were then (an append-only JSON-lines file).

    A record names the file, its chunk, its identity (:func:`file_identity`), the SHA-256 of its
    bytes and its digest, and carries an HMAC of all that and the campaign's hash under the
    user's key. A record is used only if its HMAC verifies and the file's identity is the
    recorded one now: an edited or forged record, a record of another campaign or user, an
    index copied with its folder (new inodes and ctimes), a file replaced or touched since
    (another ctime: only root sets it) all fall back to full verification. Whatever is read
    later is also checked against the recorded SHA-256 of its bytes (:meth:`sha256_of`).

    Parameters
    ----------
    path : Path
        The index file.
    key : bytes
        The user's results key.
    config_hash : str
        The campaign's hash (bound into every record).
    """

    def __init__(self, path: Path, key: bytes, config_hash: str):
        self.path = Path(path)
        self._key = key
        self._config_hash = config_hash
        self._records: dict[str, dict] = {}
        self.ignored = 0  # lines that failed to parse or verify (a kill mid-append, an edit)

    def _mac(self, record: dict) -> str:
        body = json.dumps({k: v for k, v in record.items() if k != "mac"}, sort_keys=True, separators=(",", ":"))
        return hmac.new(self._key, f"{_INDEX_PURPOSE}\n{self._config_hash}\n{body}".encode(),
                        hashlib.sha256).hexdigest()

    def load(self) -> None:
        """Read the index file (absent, unreadable or oversized: empty; bad lines are ignored)."""
        from ..experiment.tomlfile import read_regular

        self._records.clear()
        if not self.path.exists():
            return
        try:
            data = read_regular(self.path, MAX_INDEX_BYTES, error=OSError)
        except OSError:
            return
        if len(data) > MAX_INDEX_BYTES:
            return
        for line in data.split(b"\n"):
            if not line:
                continue
            try:
                record = json.loads(line.decode("utf-8"))
                ok = (isinstance(record, dict) and isinstance(record.get("mac"), str)
                      and isinstance(record.get("file"), str)
                      and hmac.compare_digest(record["mac"], self._mac(record)))
            except (ValueError, RecursionError, TypeError):
                ok = False
            if ok:
                self._records[record["file"]] = record
            else:
                self.ignored += 1

    def lookup(self, path: Path, chunk: int) -> dict | None:
        """The record of ``path`` as chunk ``chunk`` if it verifies and the file is unchanged since, else None."""
        record = self._records.get(path.name)
        if record is None or record.get("chunk") != chunk:
            return None
        now = file_identity(path)
        if now is None or any(record.get(k) != v for k, v in now.items()):
            return None
        return record

    def record(self, path: Path, chunk: int, sha256: str, digest: str, identity: dict | None) -> dict | None:
        """A signed record of ``path`` with ``identity`` (:func:`file_identity` taken before its bytes were read)."""
        ident = identity
        if ident is None:
            return None
        rec = {"file": path.name, "chunk": int(chunk), **ident, "sha256": sha256, "digest": str(digest)}
        rec["mac"] = self._mac(rec)
        self._records[path.name] = rec
        return rec

    def append(self, record: dict | None) -> None:
        """Add one record to the file (not fsync-ed: a lost record costs one re-verification)."""
        if record is None:
            return
        with open(self.path, "a", encoding="utf-8") as fh:
            fh.write(json.dumps(record, sort_keys=True) + "\n")

    def names(self) -> set:
        """The files that have a record."""
        return set(self._records)

    def rewrite(self, names) -> None:
        """Replace the file by the records of ``names`` only (atomically)."""
        from .provenance import atomic_write_text

        keep = [self._records[n] for n in sorted(names) if n in self._records]
        self._records = {r["file"]: r for r in keep}
        atomic_write_text(self.path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in keep))


def sha256_hex(data: bytes) -> str:
    """SHA-256 (hex) of a file's bytes."""
    return hashlib.sha256(data).hexdigest()
