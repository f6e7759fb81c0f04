"""How a campaign is run and judged, apart from what it simulates: executor and statistics settings.

Neither enters a campaign's hash (the same study resumes in the same folder whichever executor
runs it, and is judged again with other settings); both are checked when they are made, so a
bad value is one line naming the field before anything runs, wherever the settings come from
(a study or tuning file, the command line, Python).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .claims import BOOTSTRAP_METHODS, MAX_RESAMPLES, Claim

__all__ = ["ExecutorSettings", "StatisticsSettings", "EXECUTOR_KINDS", "MAX_WORKERS", "executor_from_table",
           "bootstrap_from_table", "RESULTS_ROOT", "default_output"]

#: Where every command writes by default, relative to the working directory: ``results/<command>/...``.
RESULTS_ROOT = "results"


def default_output(command: str, name: str | None = None):
    """The default output folder of ``crane <command>`` (a relative :class:`~pathlib.Path`, under :data:`RESULTS_ROOT`).

    Parameters
    ----------
    command : str
        The subcommand (``compare``, ``study``, ``tune``, ...).
    name : str, optional
        The campaign or tuning name, for the commands whose files name one.
    """
    from pathlib import Path

    out = Path(RESULTS_ROOT) / command
    return out / name if name else out

#: How a study's chunks can be run (:func:`studies.run.executors.make_executor`).
EXECUTOR_KINDS = ("serial", "local", "dask")
#: Most worker processes an executor starts (each holds ~130 MB once it has run a chunk).
MAX_WORKERS = 256


def _integer(value) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True, kw_only=True)
class ExecutorSettings:
    """Where a study runs (:func:`studies.run.executors.make_executor` arguments).

    Parameters
    ----------
    kind : {"serial", "local", "dask"}
    workers : int, optional
        Processes or Dask workers, in [1, :data:`MAX_WORKERS`] (default: the cores).
    address : str, optional
        A Dask scheduler's address (``kind = "dask"`` only).

    Raises
    ------
    ValueError
        Naming the field, the value and what is allowed.
    """

    kind: str = "local"
    workers: int | None = None
    address: str | None = None

    def __post_init__(self):
        if self.kind not in EXECUTOR_KINDS:
            raise ValueError(f"ExecutorSettings.kind = {self.kind!r} is not allowed: must be one of "
                             f"{', '.join(EXECUTOR_KINDS)}")
        if self.workers is not None and not (_integer(self.workers) and 1 <= self.workers <= MAX_WORKERS):
            raise ValueError(f"ExecutorSettings.workers = {self.workers!r} is not allowed: must be an integer in "
                             f"[1, {MAX_WORKERS}]")
        if self.address is not None and not (isinstance(self.address, str) and self.address):
            raise ValueError(f"ExecutorSettings.address = {self.address!r} is not allowed: must be a non-empty "
                             "string or None")
        if self.address is not None and self.kind != "dask":
            raise ValueError(f"ExecutorSettings.address = {self.address!r} is not allowed: needs kind = 'dask' "
                             f"(kind is {self.kind!r})")


#: The keys of a file's ``[executor]`` table (:class:`studies.experiment.tomlfile.Checker` schema).
EXECUTOR_TABLE = {"kind": ("str", False), "workers": ("int", False), "address": ("str", False)}


def executor_from_table(table: dict, checker) -> ExecutorSettings:
    """The settings of a study or tuning file's ``[executor]`` table, every key checked by ``checker``
    (a :class:`~studies.experiment.tomlfile.Checker`: a bad value is the file's one-line error).

    ``kind`` defaults to ``"dask"`` when the table names an ``address``, else ``"local"``.
    """
    where = "[executor]"
    checker.keys(where, table, EXECUTOR_TABLE)
    kind = table.get("kind", "dask" if table.get("address") else "local")
    if kind not in EXECUTOR_KINDS:
        checker.value(where, "kind", kind, f"must be one of {', '.join(EXECUTOR_KINDS)}")
    if "workers" in table and not 1 <= table["workers"] <= MAX_WORKERS:
        checker.value(where, "workers", table["workers"], f"must be an integer in [1, {MAX_WORKERS}]")
    if table.get("address") and kind != "dask":
        checker.value(where, "address", table["address"], f"needs kind = \"dask\" (kind is {kind!r})")
    return ExecutorSettings(kind=kind, workers=table.get("workers"), address=table.get("address") or None)


def bootstrap_from_table(table: dict, checker, *, resamples: int = 9999) -> dict:
    """``confidence, resamples, method, seed`` of a file's ``[statistics]`` table (defaults 0.95,
    ``resamples``, BCa, 0), each checked by ``checker`` as :class:`StatisticsSettings` would."""
    where = "[statistics]"
    out = {"confidence": table.get("confidence", 0.95), "resamples": table.get("resamples", resamples),
           "method": table.get("method", "BCa"), "seed": table.get("seed", 0)}
    if not 0 < out["confidence"] < 1:
        checker.value(where, "confidence", out["confidence"], "must be in (0, 1)")
    if not 100 <= out["resamples"] <= MAX_RESAMPLES:
        checker.value(where, "resamples", out["resamples"], f"must be an integer in [100, {MAX_RESAMPLES}]")
    if out["method"] not in BOOTSTRAP_METHODS:
        checker.value(where, "method", out["method"], f"must be one of {', '.join(BOOTSTRAP_METHODS)}")
    if out["seed"] < 0:
        checker.value(where, "seed", out["seed"], "must be an integer >= 0")
    out["confidence"] = float(out["confidence"])
    return out


@dataclass(frozen=True, kw_only=True)
class StatisticsSettings:
    """How a study's results are compared (:func:`studies.analysis.statistics.compare_controllers`,
    :func:`~studies.analysis.statistics.compare_effects`).

    Parameters
    ----------
    baseline : str
        The controller label every other one is compared with.
    confidence : float
        Of the bootstrap intervals, in (0, 1).
    resamples : int
        Bootstrap resamples, in [100, :data:`~studies.experiment.claims.MAX_RESAMPLES`].
    method : {"BCa", "percentile", "basic"}
    seed : int
        Of the bootstrap, >= 0.
    claims : tuple of Claim
    margin : float
        The practical-equivalence margin on ratios, a fraction in [0, 1) (default 0.05).

    Raises
    ------
    ValueError
        Naming the field, the value and what is allowed.
    """

    baseline: str
    confidence: float = 0.95
    resamples: int = 9999
    method: str = "BCa"
    seed: int = 0
    claims: tuple = ()
    margin: float = 0.05

    def __post_init__(self):
        def fail(name, allowed):
            raise ValueError(f"StatisticsSettings.{name} = {getattr(self, name)!r} is not allowed: {allowed}")

        if not (isinstance(self.baseline, str) and self.baseline):
            fail("baseline", "must be a controller label")
        for name, lo_open, hi_open, (lo, hi) in (("confidence", True, True, (0.0, 1.0)),
                                                  ("margin", False, True, (0.0, 1.0))):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) \
                    or (v <= lo if lo_open else v < lo) or (v >= hi if hi_open else v > hi):
                fail(name, f"must be in {'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}")
        if not (_integer(self.resamples) and 100 <= self.resamples <= MAX_RESAMPLES):
            fail("resamples", f"must be an integer in [100, {MAX_RESAMPLES}]")
        if self.method not in BOOTSTRAP_METHODS:
            fail("method", f"must be one of {', '.join(BOOTSTRAP_METHODS)}")
        if not (_integer(self.seed) and self.seed >= 0):
            fail("seed", "must be an integer >= 0")
        object.__setattr__(self, "claims", tuple(self.claims))
        if not all(isinstance(c, Claim) for c in self.claims):
            fail("claims", "must be Claims")
        object.__setattr__(self, "confidence", float(self.confidence))
        object.__setattr__(self, "margin", float(self.margin))
