"""Executing a campaign: its chunks on an executor, each stored as it completes.

:func:`execute_campaign` is the one way an experiment runs: every chunk of the plan
(:meth:`studies.experiment.campaign.Campaign.chunks`) that the store does not hold yet is
simulated by :func:`run_chunk` (one batched closed loop per controller,
:func:`studies.run.batch.simulate_runs`) and stored; the result is a
:class:`~studies.run.campaign_result.CampaignResult`. :func:`studies.run_campaign` adds the
paired statistics and claims on top.

The plan and the rows are pure functions of the campaign, so every executor computes the
same bits, and a resumed campaign equals an uninterrupted one.
"""

from __future__ import annotations

import functools
import time

from ..experiment.campaign import UNREPRODUCIBLE_METRICS, Campaign, check_metrics
from ..experiment.plan import Chunk
from ..result import Outcome, Result
from .campaign_result import CampaignResult
from .batch import (PLANTS, SENSITIVITY_THRESHOLD, digest, metric_row, metric_spread, run_outcome, run_status,
                    simulate_runs)
from .executors import SerialExecutor
from .store import MemoryStore, StoreError, check_rows

__all__ = ["execute_campaign"]


def chunk_runs(chunk: Chunk, *, keep_series: bool = False, throw: bool = False):
    """Simulate ``chunk``: its rows and (optionally) its results.

    Everything comes from the chunk (:class:`~studies.experiment.campaign.Chunk`: the resolved
    scenario, the draws' seeds and plants, the controllers): nothing is read back from the
    campaign that planned it.

    Parameters
    ----------
    chunk : Chunk
    keep_series : bool
        Also return the time series.
    throw : bool
        Raise on a failing run instead of recording it.

    Returns
    -------
    rows : list of dict
        ``run, chunk, scenario, controller, draw, seed, status, outcome``, the drawn parameters
        as ``p_<name>``, digests of the run's parameter vector and forcing (pairing checks), and
        the metrics (NaN for a run that failed or stopped early); with ``chunk.sensitivity``
        also ``sensitivity`` (:func:`~studies.run.batch.metric_spread`) and ``sensitive``.
    results : dict
        ``{(scenario, controller, draw): Result}`` (empty unless ``keep_series``).
    """
    sc, draws, seeds, params = chunk.scenario, chunk.draws, list(chunk.seeds), list(chunk.params)
    metrics = chunk.metrics  # checked by the execution, before any run
    plant = PLANTS.get(sc.plant, sc.dt, method=chunk.integrator, substeps=chunk.substeps)
    P = plant.prepare(params)  # every draw's set-up at once (stacked matrix exponentials)
    R = sc.reference_array()
    F = sc.forcing(seeds, plant.n_sines)
    x0 = plant.model.rest_state(sc.x0)
    design = sc.design_params if chunk.design == "nominal" else params
    rows, kept = [], {}
    reproducible = [m for m in metrics if m not in UNREPRODUCIBLE_METRICS]
    for spec, first in zip(chunk.controllers, chunk.first_runs):
        results = simulate_runs(spec, sc, plant, design=design, reference=R, forcing=F, x0=x0,
                                seeds=seeds, params=params, throw=throw, information=chunk.information)
        nudged = simulate_runs(spec, sc, plant, design=design, reference=R, forcing=F, x0=x0, seeds=seeds,
                               params=params, throw=throw, nudge=True,
                               information=chunk.information) if chunk.sensitivity else None
        for j, (d, res) in enumerate(zip(draws, results)):
            row = {"run": first + j, "chunk": chunk.index, "scenario": chunk.name, "controller": spec.label,
                   "draw": d, "seed": seeds[j], "status": run_status(res), "outcome": run_outcome(res).value}
            for name in chunk.parameters:
                row[f"p_{name}"] = float(getattr(params[j], name))
            row["params_digest"] = digest(P[j])
            row["forcing_digest"] = digest(F[:, j])
            row.update(metric_row(res, metrics))
            if nudged is not None:
                spread = metric_spread({m: row[m] for m in reproducible}, metric_row(nudged[j], reproducible))
                row["sensitivity"] = spread
                row["sensitive"] = bool(spread > SENSITIVITY_THRESHOLD)
            rows.append(row)
            if keep_series and isinstance(res, Result):
                kept[(chunk.name, spec.label, d)] = res
    return rows, kept


def run_chunk(chunk: Chunk) -> list[dict]:
    """Run one chunk and return one row per run (the function executors map).

    Pure: the rows depend only on ``chunk``; the compiled plant is cached per process and
    thread (:data:`~studies.run.batch.PLANTS`).

    Parameters
    ----------
    chunk : Chunk
        One chunk of a plan (:meth:`~studies.experiment.campaign.Campaign.chunks`), picklable.

    Returns
    -------
    list of dict
        See :func:`chunk_runs`.
    """
    return chunk_runs(chunk)[0]


def plan_jobs(campaign: Campaign, chunks=None) -> list[Chunk]:
    """The :func:`run_chunk` jobs of ``chunks`` (indices; default all): the campaign's chunks, in plan order."""
    plan = campaign.chunks()
    return plan if chunks is None else [plan[int(i)] for i in chunks]


def execute_campaign(campaign: Campaign, *, executor=None, store=None, progress=None,
                     keep_series: bool = False, throw: bool = False) -> CampaignResult:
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
    CampaignResult
        Without a judgement (:func:`studies.run_campaign` adds it).

    Raises
    ------
    ValueError
        A campaign that cannot be rebuilt from its configuration (a factory spec, an
        unregistered scenario), time series or ``throw`` asked of a parallel executor, or
        such a campaign given a folder store.
    StoreError
        A chunk's rows, as the executor returned them, are not the plan's (:func:`~studies.run.store.check_rows`).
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
    # before any run: names known, and timings (not reproducible) only in memory, in this process
    check_metrics(campaign.metrics, timings=in_process and isinstance(store, MemoryStore))
    plan = campaign.chunks()
    done = store.completed()
    todo = [c.index for c in plan if c.index not in done]
    items = plan_jobs(campaign, todo)
    if in_process:  # in this process: series kept, factories allowed
        fn = functools.partial(_in_process_chunk, keep_series, throw)
    else:  # a picklable job per chunk: any executor
        fn = run_chunk
    start = time.perf_counter()
    n_runs = n_failed = 0
    kept: dict = {}
    if progress is not None:
        progress(len(done), len(plan))
    for k, (pos, out) in enumerate(executor.map_unordered(fn, items), start=1):
        rows, results = out if in_process else (out, {})
        try:  # a worker (a remote one too) returns the plan's runs, or nothing is stored
            check_rows(items[pos], rows)
        except StoreError as exc:
            raise StoreError(f"chunk {todo[pos]} from the {executor.kind} executor: {exc}") from None
        store.write_chunk(todo[pos], rows, info={"executor": executor.kind})
        kept.update(results)
        n_runs += len(rows)
        n_failed += sum(r["outcome"] != Outcome.OK.value for r in rows)
        if progress is not None:
            progress(len(done) + k, len(plan))
    summary = {"chunks_total": len(plan), "chunks_skipped": len(done), "chunks_run": len(todo),
               "runs_run": n_runs, "failed_runs": n_failed, "wall_time": time.perf_counter() - start}
    return CampaignResult(name=campaign.name, config=store.config, runs=store.table(), provenance=store.provenance,
                          summary=summary, series=kept, campaign=campaign)


def _in_process_chunk(keep_series, throw, chunk):
    """:func:`chunk_runs` with the options of an execution in this process."""
    return chunk_runs(chunk, keep_series=keep_series, throw=throw)
