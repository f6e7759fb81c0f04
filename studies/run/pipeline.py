"""Executing a campaign: its chunks on an executor, each stored as it completes.

:func:`execute_campaign` is the one way an experiment runs: every chunk of the plan
(:meth:`studies.experiment.campaign.Campaign.chunks`) that the store does not hold yet is
simulated by :func:`run_chunk` (one batched closed loop per controller,
:func:`studies.run.batch.simulate_runs`) and stored; the result is a :class:`CampaignRuns`.
:func:`studies.run_campaign` adds the paired statistics and claims on top.

The plan and the rows are pure functions of the campaign, so every executor computes the
same bits, and a resumed campaign equals an uninterrupted one.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np

from ..experiment.campaign import UNREPRODUCIBLE_METRICS, Campaign, check_metrics
from ..experiment.config import canonical_json
from ..experiment.specs import UNCERTAIN_PARAMETERS
from ..result import Result
from .batch import PLANTS, SENSITIVITY_THRESHOLD, digest, metric_row, metric_spread, simulate_runs
from .executors import SerialExecutor
from .store import MemoryStore

__all__ = ["execute_campaign", "CampaignRuns", "run_chunk", "chunk_runs", "plan_jobs"]


@dataclass
class CampaignRuns:
    """What :func:`execute_campaign` returns.

    Attributes
    ----------
    campaign : Campaign
    runs : pandas.DataFrame
        One row per run (:func:`run_chunk`'s fields, tagged with ``campaign`` and
        ``config_hash``), sorted by ``run``.
    provenance : dict
        Configuration hash, seeds, package and code versions (:func:`studies.run.store.provenance`).
    summary : dict
        ``chunks_total``, ``chunks_skipped``, ``chunks_run``, ``runs_run``, ``failed_runs``,
        ``wall_time`` [s].
    results : dict
        ``{(scenario, controller, draw): Result}`` for the runs simulated with
        ``keep_series=True`` (a failed run has none).
    """

    campaign: Campaign
    runs: object
    provenance: dict
    summary: dict
    results: dict = field(default_factory=dict)


def _scenario_setup(campaign: Campaign, name: str):
    """Scenario, drawn parameters, plant, parameter vectors and seeds of one scenario."""
    sc = campaign.scenario(name)
    drawn = campaign.draw_params(sc, range(campaign.draws))
    plant = PLANTS.get(sc.plant, sc.dt, method=campaign.integrator, drawn=drawn)
    P = plant.prepare(drawn)  # every draw's set-up at once (stacked matrix exponentials)
    return sc, drawn, plant, P, campaign.run_seeds(sc.name)


@lru_cache(maxsize=8)
def _campaign(config_json: str) -> Campaign:
    import json

    return Campaign.from_config(json.loads(config_json))


#: What a scenario's set-up (plants, drawn parameters, seeds) does not depend on.
_NOT_IN_SETUP = ("name", "controllers", "metrics", "chunk_size", "design")


@lru_cache(maxsize=64)
def _setup_key(config_json: str) -> str:
    import json

    return canonical_json({k: v for k, v in json.loads(config_json).items() if k not in _NOT_IN_SETUP})


_SETUPS: dict = {}


def _setup_cached(config_json: str, name: str, thread: int):
    """The set-up of scenario ``name``, shared by every campaign with the same draws: campaigns
    that differ only in their controllers (a tuning's trials) reuse the drawn plants."""
    key = (_setup_key(config_json), name, thread)
    if key not in _SETUPS:
        if len(_SETUPS) >= 64:
            _SETUPS.pop(next(iter(_SETUPS)))
        _SETUPS[key] = _scenario_setup(_campaign(config_json), name)
    return _SETUPS[key]


def chunk_runs(campaign: Campaign, index: int, *, keep_series: bool = False, throw: bool = False,
               timings: bool = False, _setup=None):
    """Simulate chunk ``index`` of ``campaign``: its rows and (optionally) its results.

    Parameters
    ----------
    campaign : Campaign
    index : int
        Position in :meth:`Campaign.chunks`.
    keep_series : bool
        Also return the time series.
    throw : bool
        Raise on a failing run instead of recording it.
    timings : bool
        Allow the timing metrics (not reproducible; an in-memory study only).

    Returns
    -------
    rows : list of dict
        ``run, chunk, scenario, controller, draw, seed, status``, the drawn parameters as
        ``p_<name>``, digests of the run's parameter vector and forcing (pairing checks), and
        the metrics (NaN for a run that failed or stopped early); with ``campaign.sensitivity``
        also ``sensitivity`` (:func:`~studies.run.batch.metric_spread`) and ``sensitive``.
    results : dict
        ``{(scenario, controller, draw): Result}`` (empty unless ``keep_series``).
    """
    chunk = campaign.chunks()[index]
    sc, drawn, plant, P_all, seeds_all = _setup or _scenario_setup(campaign, chunk.scenario)
    metrics = check_metrics(campaign.metrics, timings=timings)
    draws = list(range(chunk.start, chunk.stop))
    seeds = [seeds_all[i] for i in draws]
    R = sc.reference_array()
    F = sc.forcing(seeds, plant.n_sines)
    x0 = plant.model.rest_state(sc.x0)
    params = [drawn[d] for d in draws]
    design = sc.design_params if campaign.design == "nominal" else params
    names = [p.name for p in campaign.parameters]
    rows, kept = [], {}
    reproducible = [m for m in metrics if m not in UNREPRODUCIBLE_METRICS]
    for spec in campaign.controllers:
        results = simulate_runs(spec, sc, plant, design=design, reference=R, forcing=F, x0=x0,
                                seeds=seeds, params=params, throw=throw, information=campaign.information)
        nudged = simulate_runs(spec, sc, plant, design=design, reference=R, forcing=F, x0=x0, seeds=seeds,
                               params=params, throw=throw, nudge=True,
                               information=campaign.information) if campaign.sensitivity else None
        for j, (d, res) in enumerate(zip(draws, results)):
            row = {"run": campaign.run_index(chunk.scenario, spec.label, d), "chunk": index,
                   "scenario": chunk.scenario, "controller": spec.label, "draw": d, "seed": seeds[j],
                   "status": res.status if isinstance(res, Result) else res}
            for name in names:
                row[f"p_{name}"] = float(P_all[d][UNCERTAIN_PARAMETERS.index(name)])
            row["params_digest"] = digest(P_all[d])
            row["forcing_digest"] = digest(F[:, j])
            row.update(metric_row(res, metrics))
            if nudged is not None:
                spread = metric_spread({m: row[m] for m in reproducible}, metric_row(nudged[j], reproducible))
                row["sensitivity"] = spread
                row["sensitive"] = bool(spread > SENSITIVITY_THRESHOLD)
            rows.append(row)
            if keep_series and isinstance(res, Result):
                kept[(chunk.scenario, spec.label, d)] = res
    return rows, kept


def run_chunk(job) -> list[dict]:
    """Run one chunk of a campaign and return one row per run (the function executors map).

    Pure: the rows depend only on ``job``; the plant and scenario set-up are cached per
    process and thread.

    Parameters
    ----------
    job : tuple (str, int)
        The canonical JSON of :meth:`Campaign.to_config` and the chunk index.

    Returns
    -------
    list of dict
        See :func:`chunk_runs`.
    """
    import threading

    config_json, index = job
    campaign = _campaign(config_json)
    setup = _setup_cached(config_json, campaign.chunks()[index].scenario, threading.get_ident())
    return chunk_runs(campaign, index, _setup=setup)[0]


def plan_jobs(campaign: Campaign, chunks=None) -> list[tuple[str, int]]:
    """``run_chunk`` jobs for ``chunks`` (indices; default all), in plan order."""
    cj = canonical_json(campaign.to_config())
    idx = range(len(campaign.chunks())) if chunks is None else chunks
    return [(cj, int(i)) for i in idx]


def execute_campaign(campaign: Campaign, *, executor=None, store=None, progress=None,
                     keep_series: bool = False, throw: bool = False) -> CampaignRuns:
    """Run the chunks of ``campaign`` that ``store`` does not hold yet, storing each as it completes.

    Parameters
    ----------
    campaign : Campaign
    executor : studies.run.executors.Executor, optional
        Default: serial, in this process.
    store : ResultStore or MemoryStore, optional
        Completed chunks are skipped (resume). Default: a :class:`~studies.run.store.MemoryStore`.
    progress : callable, optional
        ``progress(n_done, n_total)`` after every stored chunk (and once before the first).
    keep_series : bool
        Keep every run's time series (serial execution in this process only).
    throw : bool
        Raise on a failing run (serial execution only) instead of recording it as a row.

    Returns
    -------
    CampaignRuns

    Raises
    ------
    ValueError
        A campaign that cannot be rebuilt from its configuration (a factory spec, an
        unregistered scenario), time series or ``throw`` asked of a parallel executor, or
        such a campaign given a folder store.
    """
    executor = SerialExecutor() if executor is None else executor
    in_process = campaign.in_memory_only or keep_series or throw
    if in_process and executor.kind != "serial":
        raise ValueError(f"campaign {campaign.name!r}: time series, throw=True, factory controllers and "
                         "unregistered scenarios need the serial executor")
    if store is None:
        store = MemoryStore(config=campaign.resolved_config(), seeds=campaign.seeds, name=campaign.name)
    elif campaign.in_memory_only and not isinstance(store, MemoryStore):
        raise ValueError(f"campaign {campaign.name!r} cannot be stored: a factory controller or an "
                         "unregistered scenario has no configuration to resume from")
    timings = in_process and isinstance(store, MemoryStore)
    check_metrics(campaign.metrics, timings=timings)  # before any run
    plan = campaign.chunks()
    done = store.completed()
    todo = [c.index for c in plan if c.index not in done]
    if in_process:  # the campaign object itself, in this process: series kept, factories allowed
        fn = functools.partial(_in_process_chunk, campaign, {}, keep_series, throw, timings)
        items = todo
    else:  # a picklable job per chunk: any executor
        fn, items = run_chunk, plan_jobs(campaign, todo)
    start = time.perf_counter()
    n_runs = n_failed = 0
    kept: dict = {}
    if progress is not None:
        progress(len(done), len(plan))
    for k, (pos, out) in enumerate(executor.map_unordered(fn, items), start=1):
        rows, results = out if in_process else (out, {})
        store.write_chunk(todo[pos], rows, info={"executor": executor.kind})
        kept.update(results)
        n_runs += len(rows)
        n_failed += sum(r["status"] != "ok" for r in rows)
        if progress is not None:
            progress(len(done) + k, len(plan))
    summary = {"chunks_total": len(plan), "chunks_skipped": len(done), "chunks_run": len(todo),
               "runs_run": n_runs, "failed_runs": n_failed, "wall_time": time.perf_counter() - start}
    return CampaignRuns(campaign=campaign, runs=store.table(), provenance=store.provenance, summary=summary,
                        results=kept)


def _in_process_chunk(campaign, setups: dict, keep_series, throw, timings, index):
    """:func:`chunk_runs` with the scenario set-up cached in ``setups`` (one execution's)."""
    name = campaign.chunks()[index].scenario
    if name not in setups:
        setups[name] = _scenario_setup(campaign, name)
    return chunk_runs(campaign, index, keep_series=keep_series, throw=throw, timings=timings,
                      _setup=setups[name])
