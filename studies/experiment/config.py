"""The canonical form of a study configuration and its hash (provenance and resume key)."""

from __future__ import annotations

import hashlib
import json

__all__ = ["config_hash", "canonical_json"]


def canonical_json(obj) -> str:
    """Deterministic JSON of ``obj``: sorted keys, no whitespace, exact float repr.

    Raises
    ------
    ValueError
        For a non-finite float (a configuration never holds one).
    """
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


def config_hash(config) -> str:
    """SHA-256 (hex) of the canonical JSON of a study configuration (a plain dict)."""
    return hashlib.sha256(canonical_json(config).encode()).hexdigest()
