"""A whole tuning: every study run (in parallel on an executor), then judged on held-out draws.

:func:`run_tuning` runs every (controller, seed, mode) study of a
:class:`~studies.tuning.trials.Tuning` to its planned trials (resuming whatever the storage
holds), then runs one held-out campaign with every controller's defaults and its tuned gains
for every seed, and returns a :class:`TuningResult`: the trial table, the tuned gains, the
held-out comparison (tuned against the defaults, paired CIs), the held-out ranking per seed
with Kendall's tau between seeds, the Pareto fronts with their hypervolumes, and the claims
re-judged with tuned controllers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..experiment import canonical_json
from .verify import check_studies, confirm_best
from .trials import (TUNED_SUFFIX, Tuning, best_trials, create_studies, evaluate_gains, open_storage, study_name, front_dominance, hypervolume_2d, kendall_tau,
                     pareto_front, run_trials, trials_table)

__all__ = ["TuningResult", "run_tuning"]


def storage_urls(tuning: Tuning, folder, storage: str | None = None) -> dict:
    """``{(controller, seed, mode): storage URL}`` of every study of ``tuning``.

    With a ``storage`` URL (a PostgreSQL database shared by several machines) every study
    lives there. By default each study has its own SQLite file,
    ``<folder>/tuning/<study name>.db``: two processes writing one SQLite file wait for each
    other's locks (measured: 250-360 ms per trial instead of 170 ms with one file each).
    """
    if storage:
        return {job: storage for job in tuning.jobs()}
    base = Path(folder).resolve() / "tuning"
    urls = {}
    for c, s, m in tuning.jobs():
        path = base / f"{study_name(tuning, c, s, m)}.db"
        if path.resolve().parent != base:  # a name with path parts (the tuning file refuses them)
            raise ValueError(f"tuning name {tuning.name!r} would put its database outside {base}")
        urls[(c, s, m)] = f"sqlite:///{path}"
    return urls


def tuned_label(controller: str, seed: int) -> str:
    """Label of ``controller`` tuned with sampler seed ``seed`` in the held-out campaign."""
    return f"{controller}{TUNED_SUFFIX}-s{seed}"


def tune_job(job) -> dict:
    """Run one study to its planned trials (the function executors map; picklable job).

    Parameters
    ----------
    job : tuple
        ``(tuning config JSON, storage URL, controller, seed, mode, n_trials, created)``;
        ``created``: the storage's tables exist already (a shared database).

    Returns
    -------
    dict
        ``controller``, ``seed``, ``mode``, ``complete`` (complete trials in the study), ``new``
        (completed by this call), ``wall_time`` [s].
    """
    import time

    import optuna

    start = time.perf_counter()
    config_json, url, controller, seed, mode, n_trials, created = job
    tuning = Tuning.from_config(json.loads(config_json))
    storage = open_storage(url, created=created)
    done = (optuna.trial.TrialState.COMPLETE,)
    name = study_name(tuning, controller, seed, mode)
    before = 0
    if name in {s.study_name for s in optuna.get_all_study_summaries(storage, include_best_trial=False)}:
        before = len(optuna.load_study(study_name=name, storage=storage).get_trials(deepcopy=False, states=done))
    study = run_trials(tuning, controller, seed, mode, storage, n_trials=n_trials)
    n = len(study.get_trials(deepcopy=False, states=done))
    return {"controller": controller, "seed": seed, "mode": mode, "complete": n, "new": n - before,
            "wall_time": time.perf_counter() - start}


@dataclass
class TuningResult:
    """Everything a tuning produced (see the module docstring).

    Attributes
    ----------
    tuning : Tuning
    trials : pandas.DataFrame
        :func:`~studies.tuning.trials.trials_table`.
    tuned : dict
        ``{(controller, seed): (point, gains_dict, best_row)}``.
    heldout_result : studies.run.campaign_result.CampaignResult or None
        The held-out campaign (defaults and every tuned label).
    heldout : pandas.DataFrame or None
        Tuned against defaults, every metric, per held-out scenario.
    ranking : pandas.DataFrame or None
        Held-out objective and rank of each controller, per seed.
    tau : dict
        ``{(seed_a, seed_b): Kendall's tau}`` of the held-out rankings.
    claims : pandas.DataFrame or None
        Claims judged on the held-out draws, with default and with tuned controllers.
    fronts : dict
        ``{(controller, seed): array (n, 2)}``: Pareto fronts of the multi-objective studies.
    hypervolume : pandas.DataFrame or None
        Hypervolume per (controller, seed) at the common reference point.
    reference : tuple or None
        The common hypervolume reference point (given, or 1.1 x the nadir of the front of
        every controller's points together).
    dominance : dict
        ``{(a, b): fraction of b's front dominated by a's}`` (fronts of the first seed).
    summary : dict
        Wall times, evaluations.
    """

    tuning: Tuning
    trials: object
    tuned: dict
    heldout_result: object = None
    heldout: object = None
    ranking: object = None
    tau: dict = field(default_factory=dict)
    claims: object = None
    fronts: dict = field(default_factory=dict)
    hypervolume: object = None
    reference: tuple | None = None
    dominance: dict = field(default_factory=dict)
    summary: dict = field(default_factory=dict)

    def evaluations(self) -> object:
        """Closed-loop evaluations per (controller, seed, mode) of the complete trials."""
        done = self.trials[self.trials["state"] == "COMPLETE"]
        return done.groupby(["mode", "seed", "controller"])["evaluations"].sum()


def run_tuning(tuning: Tuning, output, *, storage: str | None = None, executor=None, heldout: bool = True,
               progress=None, statistics=None) -> TuningResult:
    """Run (or resume) every study of ``tuning`` and judge the tuned gains on the held-out draws.

    Parameters
    ----------
    tuning : Tuning
    output : path-like
        Folder of the default SQLite storage (:func:`storage_urls`).
    storage : str, optional
        One Optuna storage URL for every study (``postgresql://...`` to share the tuning
        with other machines).
    executor : studies.run.executors.Executor, optional
        Runs the studies in parallel (one study per job) and the held-out campaign's chunks.
    heldout : bool
        Also run the held-out campaign.
    progress : callable, optional
        ``progress(message)``.
    statistics : StatisticsSettings, optional
        Confidence, resamples, method and seed of the paired intervals.

    Returns
    -------
    TuningResult
    """
    import time

    from ..run import SerialExecutor

    executor = executor or SerialExecutor()
    urls = storage_urls(tuning, output, storage)
    (Path(output) / "tuning").mkdir(parents=True, exist_ok=True)
    start = time.perf_counter()
    cj = canonical_json(tuning.to_config())
    if storage:  # one shared database: its tables and studies are made once, before the workers
        create_studies(tuning, storage)
    # (one file per study: each worker makes its own)
    jobs = [(cj, urls[(c, s, m)], c, s, m, tuning.trials, bool(storage)) for c, s, m in tuning.jobs()]
    if executor.kind == "serial" or len(jobs) == 1:
        results = [tune_job(j) for j in jobs]
    else:
        results = [out for _, out in executor.map_unordered(tune_job, jobs)]
    for r in results:
        if progress:
            progress(f"{r['controller']} ({r['mode']}, seed {r['seed']}): {r['complete']} trials, "
                     f"{r['new']} run now in {r['wall_time']:.1f} s")
    tune_time = time.perf_counter() - start
    new_trials = sum(r["new"] for r in results)
    study_times = {(r["controller"], r["seed"], r["mode"]): r["wall_time"] for r in results}
    check_studies(tuning, urls)  # every finished trial sealed by this user, before any is read
    table = trials_table(tuning, urls)
    tuned = best_trials(tuning, table)
    # the best trials reproduce their stored objective before their gains are used or written
    confirm_best(tuning, tuned, evaluate=lambda c, g: tuning.objective.summarize(
        evaluate_gains(tuning, c, g, executor=executor).runs))
    result = TuningResult(tuning=tuning, trials=table, tuned=tuned,
                          summary={"tune_time": tune_time, "study_times": study_times, "trials_run": new_trials,
                                   "evaluations_run": new_trials * tuning.training.n_runs})
    if tuning.multi_objective:
        _fronts(result)
    if heldout:
        _judge(result, executor=executor, statistics=statistics)
    result.summary["wall_time"] = time.perf_counter() - start
    return result


def _fronts(result: TuningResult) -> None:
    import pandas as pd

    t = result.trials
    mo = t[(t["mode"] == "pareto") & (t["state"] == "COMPLETE")]
    mo = mo[mo["failed"] == 0]  # a trial with a failed run (or a broken constraint) has no point
    for (c, s), sub in mo.groupby(["controller", "seed"], sort=False):
        P = sub[["value", "value2"]].to_numpy(dtype=float)
        result.fronts[(c, int(s))] = P[pareto_front(P)] if len(P) else P.reshape(0, 2)
    allp = [f for f in result.fronts.values() if len(f)]
    if result.tuning.reference is not None:
        ref = tuple(result.tuning.reference)
    elif allp:  # 1.1 x the nadir of the union's front: the region where some controller is best
        union = np.vstack(allp)
        ref = tuple(float(v) for v in 1.1 * np.max(union[pareto_front(union)], axis=0))
    else:
        ref = None
    result.reference = ref
    if ref is not None:
        box = ref[0] * ref[1]  # the area between the origin and the reference point
        result.hypervolume = pd.DataFrame([{"controller": c, "seed": s, "hypervolume": hypervolume_2d(f, ref),
                                            "fraction_of_box": hypervolume_2d(f, ref) / box, "front_points": len(f)}
                                           for (c, s), f in result.fronts.items()])
    first = result.tuning.seeds[0]
    result.dominance = front_dominance({c: f for (c, s), f in result.fronts.items() if s == first})


def _judge(result: TuningResult, *, executor, statistics) -> None:
    import pandas as pd

    from ..analysis import evaluate_claims
    from ..run import execute_campaign
    from .trials import heldout_table

    tuning = result.tuning
    tuned = {tuned_label(c, s): (c, g) for (c, s), (_, g, _) in result.tuned.items()}
    campaign = tuning.heldout_campaign(tuned)
    ex = executor if not campaign.in_memory_only else None
    result.heldout_result = execute_campaign(campaign, executor=ex)
    runs = result.heldout_result.runs
    kw = {} if statistics is None else dict(confidence=statistics.confidence, n_resamples=statistics.resamples,
                                            method=statistics.method, seed=statistics.seed)
    result.heldout = heldout_table(runs, {lab: c for lab, (c, _) in tuned.items()}, **kw)
    # the held-out ranking per seed: the tuning objective on the held-out runs
    rows, rankings = [], {}
    for s in tuning.seeds:
        scores = {}
        for c in tuning.controllers:
            label = tuned_label(c, s)
            sub = runs[runs["controller"] == label]
            if len(sub):
                scores[c] = tuning.objective.value(tuning.objective.summarize(sub))
        rankings[s] = scores
        order = sorted(scores, key=lambda n: (scores[n], n))
        rows += [{"seed": s, "controller": c, "heldout_objective": scores[c], "rank": order.index(c) + 1}
                 for c in order]
    for c in tuning.controllers:  # the defaults, for reference
        sub = runs[runs["controller"] == c]
        rows.append({"seed": "default", "controller": c,
                     "heldout_objective": tuning.objective.value(tuning.objective.summarize(sub)),
                     "rank": math.nan})
    result.ranking = pd.DataFrame(rows)
    result.tau = kendall_tau(rankings) if len(rankings) > 1 else {}
    if tuning.claims:
        claims = list(tuning.claims)
        s0 = tuning.seeds[0]
        claims += [replace(cl, name=f"{cl.name} (tuned)", controller=tuned_label(cl.controller, s0),
                           baseline=tuned_label(cl.baseline, s0)) for cl in tuning.claims]
        result.claims = evaluate_claims(runs, claims, **kw)
