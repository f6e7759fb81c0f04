"""Which code a process runs, so that a Dask client refuses workers that run other code.

A campaign's bits are a function of its configuration *and of the code*: a worker with
another version of this project, or of the numeric libraries under it, computes other
numbers, and its chunks would be stored under the client's code version. So the client
asks every worker for :func:`code_versions` before it sends a chunk and refuses a worker
that differs (:func:`version_differences`, :class:`studies.run.executors.DaskExecutor`).

The project's version is a SHA-256 of its source files (every ``.py`` file of ``ocp_crane``,
``controllers`` and ``studies`` as the process imports them, by relative path and bytes),
with the package version beside it. Not the git commit: a worker installed from a wheel or
copied with ``rsync`` has no ``.git``, and ``-dirty`` says *that* a tree was edited, not
*how*, so two differently edited checkouts of one commit would pass; the digest is the same
for a checkout, an sdist and a wheel of the same files, and differs for any edit. It is read
from the files found by :func:`importlib.util.find_spec`, which is where the worker imports
the code from. The libraries (numpy, scipy, casadi, torch) are compared by their installed
distribution versions, read without importing them (``import ocp_crane`` never imports torch).

Examples
--------
>>> mine = code_versions()
>>> version_differences(mine, dict(mine, numpy="0.0")) == [f"numpy 0.0 (client {mine['numpy']})"]
True
>>> version_differences(mine, dict(mine))
[]
"""

from __future__ import annotations

import hashlib
import importlib.util
from importlib import metadata
from pathlib import Path

__all__ = ["code_versions", "version_differences", "source_digest"]

#: The project's top-level packages, whose source files make the digest.
PROJECT_PACKAGES = ("ocp_crane", "controllers", "studies")
#: Distributions whose versions must match between client and workers (absent: ``"absent"``).
NUMERIC_LIBRARIES = ("numpy", "scipy", "casadi", "torch")
#: Characters of the digest shown and compared (64 bits: no accidental collision).
DIGEST_CHARS = 16

_SOURCE_DIGEST: str | None = None


def source_digest() -> str:
    """SHA-256 (first :data:`DIGEST_CHARS` hex digits) of the project's source files as this process finds them.

    Every ``.py`` file under the folders of :data:`PROJECT_PACKAGES`, in sorted order of its
    path relative to the package's parent, hashed with that path (so a moved file changes it).
    Computed once per process (about 1 MB of source: a few ms).
    """
    global _SOURCE_DIGEST
    if _SOURCE_DIGEST is None:
        h = hashlib.sha256()
        for package in PROJECT_PACKAGES:
            spec = importlib.util.find_spec(package)
            roots = list(spec.submodule_search_locations or []) if spec is not None else []
            if not roots:
                h.update(f"{package}: absent\0".encode())
                continue
            root = Path(roots[0])
            for path in sorted(root.rglob("*.py"), key=lambda p: p.relative_to(root.parent).as_posix()):
                if "__pycache__" in path.parts:
                    continue
                h.update(path.relative_to(root.parent).as_posix().encode() + b"\0")
                h.update(path.read_bytes() + b"\0")
        _SOURCE_DIGEST = h.hexdigest()[:DIGEST_CHARS]
    return _SOURCE_DIGEST


def _distribution_version(name: str) -> str:
    try:
        return metadata.version(name)
    except metadata.PackageNotFoundError:
        return "absent"


def code_versions() -> dict:
    """What must be equal in a client and its workers: ``{"ocp-crane", "source", numpy, scipy, casadi, torch}``.

    Returns
    -------
    dict of str to str
        ``"ocp-crane"``: the installed package version (``"absent"`` when run from a source
        tree with ``PYTHONPATH``); ``"source"``: :func:`source_digest`; one entry per
        :data:`NUMERIC_LIBRARIES` with its distribution version. A module-level function of
        no argument, so a Dask client can run it on every worker (``Client.run``).
    """
    out = {"ocp-crane": _distribution_version("ocp-crane"), "source": source_digest()}
    out.update({name: _distribution_version(name) for name in NUMERIC_LIBRARIES})
    return out


def version_differences(client: dict, worker) -> list[str]:
    """What differs between the client's :func:`code_versions` and a worker's, one phrase each.

    Parameters
    ----------
    client, worker : dict
        :func:`code_versions` of each side (``worker`` may be anything a worker sent back:
        a reply that is not a dict of the same keys is a difference too).

    Returns
    -------
    list of str
        ``"<name> <worker's> (client <client's>)"`` per differing entry; empty when they match.
    """
    if not isinstance(worker, dict):
        return [f"no version answer ({type(worker).__name__}): not this project's worker"]
    out = []
    for name, mine in client.items():
        theirs = worker.get(name, "missing")
        if theirs != mine:
            what = "source digest" if name == "source" else name
            out.append(f"{what} {str(theirs)[:40]} (client {mine})")
    return out
