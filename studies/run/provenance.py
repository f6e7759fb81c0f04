"""What produced an output (provenance) and how an output file is written: atomically, its
units and provenance beside it.

:func:`provenance` records the configuration hash, the seeds, the package versions and the
code version (``git rev-parse HEAD``); :func:`atomic_write_text` (:func:`atomic_write_bytes`) writes a file so that readers
see the old one or the whole new one; :func:`write_table` and :func:`write_provenance` are how
every table and provenance file of a result is written (:mod:`studies.run.store`,
:meth:`studies.run.campaign_result.CampaignResult.write`).
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from importlib import metadata
from pathlib import Path

from ..experiment.config import config_hash

__all__ = ["provenance", "code_version"]

#: Distributions whose versions are recorded in the provenance (absent ones are skipped).
PROVENANCE_PACKAGES = ("ocp-crane", "numpy", "scipy", "casadi", "control", "pandas", "matplotlib", "torch", "tqdm",
                       "dask", "distributed")

def _git_revision(path: Path) -> str | None:
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=path, capture_output=True, text=True,
                             timeout=5, check=False)
        if out.returncode != 0:
            return None
        rev = out.stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=path,
                               capture_output=True, text=True, timeout=5, check=False)
        return rev + ("-dirty" if dirty.returncode == 0 and dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        return None


_CODE_VERSION = None


def code_version() -> str:
    """``git rev-parse HEAD`` of the source tree (``-dirty`` if modified), else the package version."""
    global _CODE_VERSION
    if _CODE_VERSION is None:
        root = Path(__file__).resolve().parents[2]
        rev = _git_revision(root) if (root / ".git").exists() else None
        if rev is None:
            try:
                rev = "ocp-crane " + metadata.version("ocp-crane")
            except metadata.PackageNotFoundError:
                rev = "unknown"
        _CODE_VERSION = rev
    return _CODE_VERSION


_PACKAGE_VERSIONS = None


def package_versions() -> dict:
    """Versions of :data:`PROVENANCE_PACKAGES` and of Python, without importing them.

    Read once per process (a metadata scan costs ~50 ms: a tuning builds a campaign per trial)."""
    global _PACKAGE_VERSIONS
    if _PACKAGE_VERSIONS is None:
        out = {"python": platform.python_version()}
        for name in PROVENANCE_PACKAGES:
            try:
                out[name] = metadata.version(name)
            except metadata.PackageNotFoundError:
                pass
        _PACKAGE_VERSIONS = out
    return dict(_PACKAGE_VERSIONS)


def provenance(config: dict, *, seeds: dict | None = None) -> dict:
    """What produced an output: configuration hash, seeds, package and code versions.

    Parameters
    ----------
    config : dict
        The study configuration (plain JSON-able dict).
    seeds : dict, optional
        The seeds of the campaign (recorded as given).

    Returns
    -------
    dict
        ``config_hash``, ``seeds``, ``packages``, ``code_version``, ``platform``.
    """
    return {"config_hash": config_hash(config), "seeds": dict(seeds or {}),
            "packages": package_versions(), "code_version": code_version(),
            "platform": f"{platform.system()} {platform.machine()}"}


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:  # some platforms cannot open a directory
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def atomic_write_text(path, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` so that readers see the old file or the whole new one
    (:func:`atomic_write_bytes`)."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_bytes(path, data: bytes) -> None:
    """Write ``data`` to ``path`` so that readers see the old file or the whole new one.

    Temporary file in the same folder, ``flush`` + ``fsync``, :func:`os.replace`, ``fsync``
    of the folder.

    Raises
    ------
    OSError
        The write failed (the temporary file is removed first).
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:  # full disk, read-only folder, a signal: leave nothing behind
        tmp.unlink(missing_ok=True)
        raise
    _fsync_dir(path.parent)


def write_table(path, df, *, name: str, provenance: dict, notes: dict | None = None) -> Path:
    """Write a DataFrame as a plain CSV at ``path``, atomically, its units and provenance beside it.

    ``statistics.csv`` gets ``statistics.units.json``: ``{"file", "units": {column: unit},
    "provenance": {campaign, config_hash, code_version, packages, **notes}}``
    (:func:`studies.units.write_units`); the CSV itself has no comment lines, so any CSV reader
    takes it as it is. A long table (a ``metric`` column) gets a ``unit`` column after it.

    Parameters
    ----------
    path : path-like
    df : pandas.DataFrame
    name : str
        Campaign name.
    provenance : dict
        :func:`provenance` of the campaign.
    notes : dict, optional
        Extra provenance entries (e.g. the statistics settings).
    """
    from ..units import with_unit_column, write_units

    df = with_unit_column(df)
    prov = {"campaign": name, "config_hash": provenance["config_hash"],
            "code_version": provenance["code_version"], "packages": provenance["packages"], **(notes or {})}
    path = Path(path)
    atomic_write_text(path, df.to_csv(index=False))
    write_units(path, df.columns, extra={"provenance": prov})
    return path


def write_provenance(folder, *, name: str, provenance: dict) -> Path:
    """``folder/provenance.json``: the campaign name and its :func:`provenance`."""
    path = Path(folder) / "provenance.json"
    atomic_write_text(path, json.dumps({"name": name, **provenance}, indent=1, sort_keys=True))
    return path


