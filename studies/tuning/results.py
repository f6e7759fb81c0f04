"""A whole tuning: every study run (in parallel on an executor), then judged on held-out draws.

:func:`run_tuning` runs every (controller, seed, mode) study of a
:class:`~studies.tuning.trials.Tuning` to its planned trials (resuming whatever the storage
holds), then runs one held-out campaign with every controller's defaults and its tuned gains
for every seed, and returns a :class:`TuningResult`: the trial table, the tuned gains, the
held-out comparison (tuned against the defaults, paired CIs), the held-out ranking per seed
with Kendall's tau between seeds and rank intervals, the convergence of every study, the Pareto
fronts drawn on held-out evaluations with their hypervolumes, and the claims re-judged with
tuned controllers.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..experiment import canonical_json
from .attainment import attainment_table
from .spec import TUNED_SUFFIX, Tuning
from .trials import (BLOCKED, DONE, StudyRunner, best_trials, create_studies, evaluate_gains, front_dominance,
                     hypervolume_2d, kendall_tau, pareto_front, study_name, trial_line, trials_table)
from .verify import check_studies, confirm_best

__all__ = ["TuningResult", "run_tuning"]


#: Suffix of a held-out scenario's name for its draws from the widened box.
WIDENED = "[widened box]"


def storage_urls(tuning: Tuning, folder, storage: str | None = None) -> dict:
    """``{(controller, seed, mode): storage URL}`` of every study of ``tuning``.

    With a ``storage`` URL (a database the user named: PostgreSQL shared by several machines, an
    SQLite file) every study lives there. By default each study has its own journal file,
    ``<folder>/tuning/<study name>.journal`` (:mod:`~studies.tuning.storage`): the studies of a
    pool never wait for each other's locks, and any number of processes of this machine can
    share each one.
    """
    from .storage import journal_url

    if storage:
        return {job: storage for job in tuning.jobs()}
    base = Path(folder).resolve() / "tuning"
    urls = {}
    for c, s, m in tuning.jobs():
        path = base / f"{study_name(tuning, c, s, m)}.journal"
        if path.resolve().parent != base:  # a name with path parts (the tuning file refuses them)
            raise ValueError(f"tuning name {tuning.name!r} would put its storage outside {base}")
        urls[(c, s, m)] = journal_url(path)
    return urls


def migrate_sqlite_studies(tuning: Tuning, folder) -> list[Path]:
    """Copy every study of an older tuning folder (one SQLite file per study, ``tuning/<name>.db``)
    into its journal file, once; returns the SQLite files copied (left in place, no longer read).

    Optuna's ``copy_study`` keeps the trials' numbers, parameters, values and attributes, so their
    seals verify; the journal is written beside and renamed into place, so a kill mid-copy leaves
    no half journal.
    """
    import optuna

    from .storage import JOURNAL, creation_lock, open_storage

    done = []
    for job, url in storage_urls(tuning, folder).items():
        journal = Path(url[len(JOURNAL):])
        db = journal.with_suffix(".db")
        if journal.exists() or not db.is_file():
            continue
        with creation_lock(url):
            if journal.exists():  # another worker migrated it meanwhile
                continue
            part = journal.with_name(journal.name + ".migrating")
            part.unlink(missing_ok=True)
            optuna.copy_study(from_study_name=study_name(tuning, *job), from_storage=open_storage(f"sqlite:///{db}"),
                              to_storage=open_storage(JOURNAL + str(part)))
            part.replace(journal)
            Path(str(part) + ".lock").unlink(missing_ok=True)
        done.append(db)
    return done


def judgement_lease(tuning: Tuning, urls: dict, *, say=None):
    """The lease on judging a plan that several workers completed
    (:class:`~studies.tuning.schedule.JudgementLease`, in the first study's storage, named
    ``<name>-<key>-judgement-t<trials>``): one worker judges, and a survivor takes over if it dies."""
    from .schedule import JudgementLease
    from .storage import open_storage

    url = urls[tuning.jobs()[0]]
    return JudgementLease(open_storage(url) if isinstance(url, str) else url,
                          f"{tuning.name}-{tuning.study_key}-judgement-t{tuning.trials}", say=say)


def tuned_label(controller: str, seed: int) -> str:
    """Label of ``controller`` tuned with sampler seed ``seed`` in the held-out campaign."""
    return f"{controller}{TUNED_SUFFIX}-s{seed}"


def tune_job(job, on_trial=None, executor=None) -> dict:
    """Run one study to its planned trials (the function the serial and Dask paths call; picklable job).

    Parameters
    ----------
    job : tuple
        ``(tuning config JSON, storage URL, controller, seed, mode, n_trials, lines)``; the
        study exists (:func:`~studies.tuning.trials.create_studies`); ``lines``: print one line
        per finished trial on this process's stderr (:func:`~studies.tuning.trials.trial_line`).
    on_trial : callable, optional
        Called instead with every finished trial's ``info`` (:func:`~studies.tuning.trials.run_trials`).
    executor : studies.run.executors.Executor, optional
        Runs each trial's closed loops (a Dask cluster: the storage stays in this process).

    Returns
    -------
    dict
        ``controller``, ``seed``, ``mode``, ``complete`` (complete trials in the study), ``new``
        (trials this call completed), ``ran`` (closed loops this call ran), ``was_complete``
        (no trial was added while it ran: the study was complete before), ``wall_time`` [s],
        ``eval_time`` [s] (of it, evaluating trials: closed loops, their set-up and summaries;
        the rest is Optuna, the storage and the scheduling); ``cpu_time`` and ``eval_cpu``: the
        same in this process's CPU seconds (a compiler it runs is not counted).
    """
    import time

    from .storage import open_storage

    start, cpu = time.perf_counter(), time.process_time()
    config_json, url, controller, seed, mode, n_trials, lines = job
    tuning = Tuning.from_config(json.loads(config_json))
    runner = StudyRunner(tuning, controller, seed, mode, open_storage(url, created=True), n_trials=n_trials,
                         executor=executor, on_trial=on_trial or (_print_trial if lines else None))
    while (state := runner.step()) != DONE:
        if state == BLOCKED:
            time.sleep(0.5)  # another process's worker runs the next trial (or died: its orphan is failed)
    return _tally(runner, time.perf_counter() - start, time.process_time() - cpu)


def _tally(runner: StudyRunner, seconds: float, cpu: float) -> dict:
    """What a :class:`~studies.tuning.trials.StudyRunner` did, in ``seconds`` and ``cpu`` CPU
    seconds of this process (:func:`tune_job`'s dict)."""
    return {"controller": runner.controller, "seed": runner.seed, "mode": runner.mode, "complete": runner.complete,
            "new": runner.evaluated, "ran": runner.loops, "eval_time": runner.seconds, "eval_cpu": runner.cpu,
            "was_complete": runner.complete == runner.complete_at_open, "wall_time": seconds, "cpu_time": cpu}


def tune_studies(bundle) -> dict:
    """A pool worker's part of a tuning: trials of every study of ``bundle``, one at a time, until
    none is left to it (the function a process pool maps; picklable bundle).

    Each step runs the next trial of the study with the fewest complete trials among those whose
    last trial has ended (:meth:`~studies.tuning.trials.StudyRunner.step`), so the workers move
    between studies and the studies end together; every study's trials are still asked in
    turn, so they are the serial run's. The worker returns when every study left has a trial
    running on another worker (a dead worker's trial is failed first and its slot run here).

    Parameters
    ----------
    bundle : tuple
        ``(tuning config JSON, [(storage URL, controller, seed, mode), ...], n_trials, lines)``.

    Returns
    -------
    dict
        ``studies``: one :func:`tune_job` dict per study (``wall_time`` / ``cpu_time``: this
        worker's seconds / CPU seconds in it, opening it included); ``setup`` [s]: reading the tuning, importing Optuna
        and checking the compiled TPE draw before the first study; ``wall_time`` [s]: the whole call.
    """
    import time

    start = time.perf_counter()
    config_json, studies, n_trials, lines = bundle
    tuning = Tuning.from_config(json.loads(config_json))
    from .storage import open_storage

    from . import schedule, verify  # noqa: F401  (what the studies import: with the set-up, not in the first one)

    if tuning.sampler == "tpe":  # the compiled draw's once-per-process check: with the set-up, not in a trial
        from .tpe_kernels import check_mixture_against_optuna

        check_mixture_against_optuna()
    setup = time.perf_counter() - start
    opened, runners, spent, cpu = {}, [], [], []
    for url, controller, seed, mode in studies:
        t, c = time.perf_counter(), time.process_time()
        if url not in opened:
            opened[url] = open_storage(url, created=True)
        runners.append(StudyRunner(tuning, controller, seed, mode, opened[url], n_trials=n_trials,
                                   on_trial=_print_trial if lines else None))
        spent.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    active = list(range(len(runners)))
    while active:
        ran = False
        for i in sorted(active, key=lambda i: (runners[i].complete, i)):
            t, c = time.perf_counter(), time.process_time()
            state = runners[i].step(orphans=False)
            spent[i] += time.perf_counter() - t
            cpu[i] += time.process_time() - c
            if state == DONE:
                active.remove(i)
            elif state != BLOCKED:
                ran = True
                break
        if not ran and not any(runners[i].orphaned() for i in active):
            break  # every study left runs on another worker: leave it to that one
    return {"studies": [_tally(r, t, c) for r, t, c in zip(runners, spent, cpu)], "setup": setup,
            "wall_time": time.perf_counter() - start}


def _pooled(jobs, executor, say, pbar) -> tuple:
    """Run ``jobs`` (one per study) on a process pool: every worker on every study
    (:func:`tune_studies`), then each study not yet complete finished here, waiting for the
    trials other processes run (and re-running orphans). Returns one result per study, the
    workers' counts added, and the workers' start-up seconds."""
    workers = max(1, int(getattr(executor, "workers", 1) or 1))
    cj, n_trials, lines = jobs[0][0], jobs[0][5], jobs[0][6]
    bundle = (cj, [job[1:5] for job in jobs], n_trials, lines)
    merged, setup = {}, 0.0
    for _, out in executor.map_unordered(tune_studies, [bundle] * workers):
        setup += out["setup"]
        for r in out["studies"]:
            key = (r["controller"], r["seed"], r["mode"])
            merged[key] = _merge(merged.get(key), r)
    results = []
    for job in jobs:
        key = job[2:5]
        r = merged[key]
        if r["complete"] < job[5]:  # trials left to other processes (or stopped early by convergence)
            r = _merge(r, tune_job(job))
        say(f"{key[0]} ({key[2]}, seed {key[1]}): {r['complete']} trials, {r['new']} run by this pool "
            f"in {r['wall_time']:.1f} worker-s")
        pbar.update(1)
        results.append(r)
    return results, setup


def _merge(a: dict | None, b: dict) -> dict:
    """Two :func:`tune_job` results of one study, as one."""
    if a is None:
        return dict(b)
    return {**a, "complete": max(a["complete"], b["complete"]), "new": a["new"] + b["new"], "ran": a["ran"] + b["ran"],
            "was_complete": a["was_complete"] and b["was_complete"],
            **{k: a[k] + b[k] for k in ("wall_time", "eval_time", "cpu_time", "eval_cpu")}}


def _print_trial(info: dict) -> None:
    """A worker's per-trial line, on its stderr (the terminal of a local process pool)."""
    import sys

    print(f"  {trial_line(info)}", file=sys.stderr, flush=True)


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
        The held-out campaign (defaults and every tuned label) on the training box's draws.
    heldout_widened_result : studies.run.campaign_result.CampaignResult or None
        The same on the draws from the widened box (``[heldout] outside``), or None.
    heldout_runs : pandas.DataFrame or None
        Both campaigns' rows, with ``kind`` (:meth:`~studies.tuning.spec.Tuning.heldout_kind`);
        the widened draws' scenarios carry the suffix :data:`WIDENED` and draws numbered on.
    heldout : pandas.DataFrame or None
        Tuned against defaults, every metric, per held-out scenario.
    ranking : pandas.DataFrame or None
        Held-out objective and rank of each controller, per seed, beside its defaults'
        (``default_objective``; ``worse_than_default`` flags a tuned result worse than it), and
        whether the controller's tuning converged (every seed).
    tau : dict
        ``{(seed_a, seed_b): Kendall's tau}`` of the held-out rankings.
    claims : pandas.DataFrame or None
        Claims judged on the held-out draws, with default and with tuned controllers.
    fronts : dict
        ``{(controller, seed): array (n, 2)}``: Pareto fronts on the *held-out* draws (penalised
        tracking objective, activity metric): the non-dominated points among the controller's
        held-out evaluations (its defaults, its tuned gains, its Pareto study's training front).
    front_table : pandas.DataFrame or None
        The front points with raw metric means, the penalty and the penalised objectives
        apart (``fronts.csv``).
    front_evaluations : pandas.DataFrame or None
        Every held-out evaluation the fronts are drawn from (:func:`heldout_points`).
    attainment : pandas.DataFrame or None
        Per controller the best-seed, 50 % and worst-seed attainment curves of its fronts over
        the sampler seeds (:func:`~studies.tuning.attainment.attainment_table`).
    hypervolume : pandas.DataFrame or None
        Hypervolume per (controller, seed) at the common reference point, and as a fraction
        of the hindsight frontier's where every held-out run's frontier is cached, else of the
        best front found (every controller's together); the ``yardstick`` column says which
        (:func:`hypervolume_fractions`).
    reference : tuple or None
        The common hypervolume reference point (given, or the median of the controllers'
        default held-out points: where the defaults live).
    dominance : dict
        ``{(a, b): fraction of b's front dominated by a's}`` (fronts of the first seed).
    convergence : pandas.DataFrame or None
        Per (controller, seed) single-objective study: ``trials``, ``converged`` (the tuning's
        criterion, or the default :class:`~studies.tuning.spec.Convergence` judged afterwards on
        a fixed-count tuning), ``trials_to_convergence`` (the first trial count at which it
        held; NaN if never) and ``improvement`` (over the last window at the end).
    rank_intervals : pandas.DataFrame or None
        Per controller: the held-out rank's min / median / max over the seeds, the held-out
        and the training rank's over seeds and budgets (a quarter, half and all of each study's
        trials), and whether each flips.
    training_ranks : pandas.DataFrame or None
        The best training value's rank per (seed, budget fraction).
    heldout_ranks : pandas.DataFrame or None
        The held-out rank per (seed, budget fraction) of the gains each study had at that budget
        (:func:`heldout_budget_ranks`), with the flips.
    summary : dict
        Wall times (``tune_time``; ``study_times``: worker-seconds per study); ``trials_run`` and
        ``evaluations_run``: the trials and closed loops this process ran; ``eval_time``: the
        worker-seconds of it spent evaluating trials (the rest went to Optuna, the storage and
        the scheduling); ``worker_setup``: the pool workers' seconds reading the tuning and
        importing before their first study (0 without a pool); ``study_cpu`` and ``eval_cpu``:
        the CPU seconds of the processes running the studies, in them and evaluating (a
        compiler they run, and a Dask cluster's closed loops, not counted).
    judged : bool
        This process judged the tuning (False: several workers completed the plan and another
        one judged it; then only ``trials`` and ``convergence`` are filled).
    written : list of Path
        What ``run_tuning(write=...)`` wrote.
    """

    tuning: Tuning
    trials: object
    tuned: dict
    heldout_result: object = None
    heldout_widened_result: object = None
    heldout_runs: object = None
    heldout: object = None
    ranking: object = None
    tau: dict = field(default_factory=dict)
    claims: object = None
    fronts: dict = field(default_factory=dict)
    front_table: object = None
    front_evaluations: object = None
    attainment: object = None
    hypervolume: object = None
    reference: tuple | None = None
    dominance: dict = field(default_factory=dict)
    convergence: object = None
    training_ranks: object = None
    heldout_ranks: object = None
    rank_intervals: object = None
    summary: dict = field(default_factory=dict)
    judged: bool = True
    written: list = field(default_factory=list)

    @property
    def criterion(self):
        """The convergence criterion the tables judge by (the tuning's, or the default one)."""
        from .spec import Convergence

        return self.tuning.convergence or Convergence()

    def converged(self) -> dict:
        """``{controller: bool}``: every sampler seed's study converged."""
        if self.convergence is None or not len(self.convergence):
            return {}
        return {c: bool(sub["converged"].all()) for c, sub in self.convergence.groupby("controller", sort=False)}

    def evaluations(self) -> object:
        """Closed-loop evaluations per (controller, seed, mode) of the complete trials."""
        done = self.trials[self.trials["state"] == "COMPLETE"]
        return done.groupby(["mode", "seed", "controller"])["evaluations"].sum()


def run_tuning(tuning: Tuning, output, *, storage: str | None = None, executor=None, heldout: bool = True,
               progress=None, bar: bool = False, statistics=None, write=None) -> TuningResult:
    """Run (or resume) every study of ``tuning`` and judge the tuned gains on the held-out draws.

    Parameters
    ----------
    tuning : Tuning
    output : path-like
        Folder of the default journal storage (:func:`storage_urls`; an older folder's SQLite
        files are copied into journals first, :func:`migrate_sqlite_studies`).
    storage : str, optional
        One Optuna storage URL for every study (``postgresql://...`` to share the tuning
        with other machines).
    executor : studies.run.executors.Executor, optional
        Runs the studies in parallel and the held-out campaign's chunks: on a process pool every
        worker takes trials of every study in turn (:func:`tune_studies`), the trials those of
        a serial run; a Dask executor runs only closed loops (the studies and their storage stay here).
    heldout : bool
        Also run the held-out campaign.
    progress : callable, optional
        ``progress(message)``: one line per finished trial (:func:`~studies.tuning.trials.trial_line`)
        when the studies run in this process; with a parallel executor the workers print those
        lines on their stderr and ``progress`` gets one line per finished study.
    bar : bool
        A progress bar on stderr (tqdm): trials when the studies run here, studies otherwise.
    statistics : StatisticsSettings, optional
        Confidence, resamples, method and seed of the paired intervals.
    write : callable, optional
        ``write(result) -> paths``: writes the results while this process holds the judgement
        (if it dies first, a survivor judges and writes them); the paths go to ``result.written``.

    Returns
    -------
    TuningResult
        Not judged (``judged`` False) when other workers ran the same plan and another one
        judged it and wrote the results (:func:`judgement_lease`: this call waits for that).
    """
    import time

    from ..run import SerialExecutor

    executor = executor or SerialExecutor()
    (Path(output) / "tuning").mkdir(parents=True, exist_ok=True)
    migrated = [] if storage else migrate_sqlite_studies(tuning, output)
    if migrated and progress:
        progress(f"copied {len(migrated)} SQLite studies of {Path(output) / 'tuning'} into journal files "
                 "(the .db files are no longer read: delete them)")
    urls = storage_urls(tuning, output, storage)
    start = time.perf_counter()
    cj = canonical_json(tuning.to_config())
    create_studies(tuning, urls)  # tables, studies and defaults once, under each storage's creation lock
    # on a Dask cluster the storage stays here: the studies run in this process, their closed loops there
    here = executor.kind in ("serial", "dask") or len(tuning.jobs()) == 1
    jobs = [(cj, urls[(c, s, m)], c, s, m, tuning.trials, bool(progress) and not here) for c, s, m in tuning.jobs()]
    import sys

    from tqdm import tqdm

    total = len(jobs) * tuning.trials if here else len(jobs)
    with tqdm(total=total, unit="trial" if here else "study", file=sys.stderr, disable=not bar,
              dynamic_ncols=True, leave=False) as pbar:
        def say(msg):
            if progress:
                pbar.clear()
                progress(msg)
                pbar.refresh()

        if here:
            def on_trial(info):
                say(trial_line(info))
                pbar.update(1)

            ex = executor if executor.kind == "dask" else None
            results, setup = [tune_job(j, on_trial, ex) for j in jobs], 0.0
        else:
            results, setup = _pooled(jobs, executor, say, pbar)
    tune_time = time.perf_counter() - start
    new_trials = sum(r["new"] for r in results)
    study_times = {(r["controller"], r["seed"], r["mode"]): r["wall_time"] for r in results}
    summary = {"tune_time": tune_time, "study_times": study_times, "trials_run": new_trials,
               "evaluations_run": sum(r["ran"] for r in results),
               "eval_time": sum(r["eval_time"] for r in results), "worker_setup": setup,
               "study_cpu": sum(r["cpu_time"] for r in results), "eval_cpu": sum(r["eval_cpu"] for r in results)}
    check_studies(tuning, urls)  # every finished trial sealed by this user, before any is read
    table = trials_table(tuning, urls)
    # several workers completed the plan: one judges it, under a lease a survivor takes over if
    # its holder dies (a re-run of a complete tuning judges again)
    lease = None
    if not all(r["was_complete"] for r in results):
        lease = judgement_lease(tuning, urls, say=progress)
        if not lease.acquire():
            result = TuningResult(tuning=tuning, trials=table, tuned={}, judged=False, summary=summary)
            _convergence(result)
            result.summary["wall_time"] = time.perf_counter() - start
            return result
    try:
        tuned = best_trials(tuning, table)
        # the best trials reproduce their stored objective before their gains are used or written
        confirm_best(tuning, tuned, evaluate=lambda c, g: tuning.objective.summarize(
            evaluate_gains(tuning, c, g, executor=executor).runs))
        result = TuningResult(tuning=tuning, trials=table, tuned=tuned, summary=summary)
        _convergence(result)
        if heldout:
            _judge(result, executor=executor, statistics=statistics)
        if write is not None:
            result.written = list(write(result))
        if lease is not None:
            lease.done()
    finally:
        if lease is not None:
            lease.release()  # an error: the lease is given up (nothing after done)
    result.summary["wall_time"] = time.perf_counter() - start
    return result


#: Fractions of each study's trials at which the ranks are taken (training and held out).
BUDGETS = (0.25, 0.5, 1.0)


def budget_trials(tuning: Tuning, table) -> dict:
    """``{(controller, seed, fraction): (point, gains_dict, row)}``: per single-objective study
    and budget fraction of :data:`BUDGETS`, the best trial among its first ``ceil(fraction n)``
    (in trial order; ties to the earliest), the gains a tuning stopped there would have given."""
    from .trials import _point_value

    out = {}
    done = table[(table["mode"] == "single") & (table["state"] == "COMPLETE")] if len(table) else table
    for (c, s), sub in done.groupby(["controller", "seed"], sort=False):
        sub = sub.sort_values(["slot", "number"]).reset_index(drop=True)
        space = tuning.space(c)
        for frac in BUDGETS:
            first = sub.iloc[:max(1, math.ceil(frac * len(sub)))]
            row = first.sort_values(["value", "number"]).iloc[0]
            point = {t.name: _point_value(t, row[f"param_{t.name}"]) for t in space.tunables}
            out[(c, int(s), frac)] = (point, space.gains_dict(point), row)
    return out


def budget_label(controller: str, seed: int, fraction: float) -> str:
    """Label of the gains tuned with a ``fraction`` of the trials in the held-out campaign."""
    return f"{tuned_label(controller, seed)}-at{round(100 * fraction)}"


def _convergence(result: TuningResult) -> None:
    """Convergence per study, and the training ranks at a quarter, half and all of the budget."""
    import pandas as pd

    criterion = result.criterion
    t = result.trials
    single = t[(t["mode"] == "single") & (t["state"] == "COMPLETE")] if len(t) else t
    rows, curves = [], {}
    for (c, s), sub in single.groupby(["controller", "seed"], sort=False):
        values = sub.sort_values(["slot", "number"])["value"].to_numpy(dtype=float)
        curves[(c, int(s))] = np.minimum.accumulate(values)
        d = len(result.tuning.space(c).tunables)
        first = next((n for n in range(criterion.first_test(d), len(values) + 1) if criterion.holds(values[:n], d)),
                     math.nan)
        rows.append({"controller": c, "seed": int(s), "dimension": d, "trials": len(values),
                     "converged": criterion.holds(values, d), "trials_to_convergence": first,
                     "improvement": criterion.improvement(values, d)})
    result.convergence = pd.DataFrame(rows)
    ranks = []
    for s in result.tuning.seeds:
        for frac in BUDGETS:
            scores = {c: b[max(0, math.ceil(frac * len(b)) - 1)] for (c, ss), b in curves.items() if ss == s}
            order = sorted(scores, key=lambda n: (scores[n], n))
            ranks += [{"controller": c, "seed": s, "budget": frac, "rank": order.index(c) + 1} for c in order]
    result.training_ranks = pd.DataFrame(ranks)
    result.rank_intervals = rank_intervals(None, result.training_ranks)


def rank_intervals(ranking, training_ranks, heldout_ranks=None) -> object:
    """Per controller: the held-out rank's min / median / max over seeds, the held-out rank's
    over seeds and budgets (``heldout_ranks``, :func:`heldout_budget_ranks`), the training
    rank's over seeds and budgets, and whether each flips (min != max). pandas DataFrame."""
    import pandas as pd

    rows = []
    hb = heldout_ranks if heldout_ranks is not None and len(heldout_ranks) else None
    held = ranking[ranking["seed"] != "default"] if ranking is not None else None
    for c in dict.fromkeys(training_ranks["controller"]) if len(training_ranks) else ():
        row = {"controller": c}
        if held is not None and len(held):
            r = held[held["controller"] == c]["rank"].astype(float)
            row.update(heldout_rank_min=int(r.min()), heldout_rank_median=float(r.median()),
                       heldout_rank_max=int(r.max()), heldout_flips=bool(r.min() != r.max()))
        if hb is not None:
            r = hb[hb["controller"] == c]["rank"]
            row.update(heldout_budget_rank_min=int(r.min()), heldout_budget_rank_max=int(r.max()),
                       heldout_budget_flips=bool(r.min() != r.max()))
        tr = training_ranks[training_ranks["controller"] == c]["rank"]
        row.update(training_rank_min=int(tr.min()), training_rank_max=int(tr.max()),
                   training_flips=bool(tr.min() != tr.max()))
        rows.append(row)
    return pd.DataFrame(rows)


def heldout_budget_ranks(tuning: Tuning, runs, labels: dict) -> object:
    """The held-out rank per (seed, budget): every controller's gains at a quarter, half and all
    of its trials judged by the tuning objective on the held-out runs.

    Parameters
    ----------
    tuning : Tuning
    runs : pandas.DataFrame
        The held-out rows (both boxes' draws).
    labels : dict
        ``{(controller, seed, fraction): (label, trial number)}``: the held-out label that ran
        those gains (the tuned label at the whole budget, the defaults' where the best trial was
        the defaults, else :func:`budget_label`).

    Returns
    -------
    pandas.DataFrame
        ``seed``, ``budget``, ``controller``, ``trial``, ``label``, ``heldout_objective``,
        ``rank`` (1 = best, ties by name), ``flips`` (the controller's held-out rank differs
        between this seed's budgets).
    """
    import pandas as pd

    cache, rows = {}, []
    for s in tuning.seeds:
        for frac in BUDGETS:
            scores = {}
            for c in tuning.controllers:
                if (c, s, frac) not in labels:
                    continue
                label, number = labels[(c, s, frac)]
                if label not in cache:
                    cache[label] = tuning.objective.value(tuning.objective.summarize(runs[runs["controller"] == label]))
                scores[c] = (cache[label], number, label)
            order = sorted(scores, key=lambda n: (scores[n][0], n))
            rows += [{"seed": s, "budget": frac, "controller": c, "trial": scores[c][1], "label": scores[c][2],
                      "heldout_objective": scores[c][0], "rank": order.index(c) + 1} for c in order]
    t = pd.DataFrame(rows, columns=["seed", "budget", "controller", "trial", "label", "heldout_objective", "rank"])
    spread = t.groupby(["seed", "controller"])["rank"].transform(lambda r: r.min() != r.max())
    return t.assign(flips=spread.astype(bool))


def front_candidates(result: TuningResult) -> dict:
    """``{label: (controller, seed, trial number, gains)}``: the Pareto studies' non-dominated
    training trials, each to be evaluated on the held-out draws (label ``<c>-front-s<seed>-n<number>``).

    A trial with a failed run, or one that reused an earlier trial's parameters, is no candidate.
    """
    t = result.trials
    if not len(t):
        return {}
    mo = t[(t["mode"] == "pareto") & (t["state"] == "COMPLETE") & (t["failed"] == 0)]
    if "reused_from" in mo:
        mo = mo[mo["reused_from"].isna()]
    out = {}
    from .trials import _point_value

    for (c, s), sub in mo.groupby(["controller", "seed"], sort=False):
        P = sub[["value", "value2"]].to_numpy(dtype=float)
        space = result.tuning.space(c)
        for i in pareto_front(P):
            row = sub.iloc[i]
            point = {tn.name: _point_value(tn, row[f"param_{tn.name}"]) for tn in space.tunables}
            out[f"{c}-front-s{int(s)}-n{int(row['number'])}"] = (c, int(s), int(row["number"]), space.gains_dict(point))
    return out


def heldout_points(result: TuningResult, candidates: dict) -> object:
    """Every held-out evaluation a front is drawn from, one row per (controller, seed, source):
    the controller's defaults, its single-objective tuned gains and its Pareto candidates, with
    the raw metric means, the penalty and the two penalised objectives. pandas DataFrame."""
    import pandas as pd

    tuning = result.tuning
    a, b = tuning.objective.pareto
    runs = result.heldout_runs
    rows = []

    def add(c, s, source, trial, label):
        sub = runs[runs["controller"] == label]
        if not len(sub):
            return
        summ = tuning.objective.summarize(sub)
        v1, v2 = tuning.objective.values(summ)
        rows.append({"controller": c, "seed": s, "source": source, "trial": trial, a: summ[a], b: summ[b],
                     "saturation_fraction": summ["saturation_fraction"], "penalty": tuning.objective.penalty(summ),
                     "failed": summ["failed"], f"{a}_penalised": v1, f"{b}_objective": v2})

    for s in tuning.seeds:
        for c in tuning.controllers:
            add(c, s, "default", math.nan, c)
            add(c, s, "tuned", math.nan, tuned_label(c, s))
    for label, (c, s, number, _) in candidates.items():
        add(c, s, "pareto", number, label)
    return pd.DataFrame(rows)


def best_front(fronts: dict) -> np.ndarray:
    """The non-dominated points of every front together: the best front found, the yardstick of
    :func:`hypervolume_fractions` when no hindsight frontier is given."""
    allp = [f for f in fronts.values() if len(f)]
    if not allp:
        return np.zeros((0, 2))
    union = np.vstack(allp)
    return union[pareto_front(union)]


#: The metrics of a hindsight frontier's points (:mod:`studies.analysis.frontier`): fronts in
#: other metrics have no frontier yardstick.
FRONTIER_METRICS = ("mse", "chattering_energy")


def heldout_frontier(campaigns, pareto, lookup=None) -> tuple:
    """The hindsight frontier of the held-out draws as a whole, in the fronts' coordinates, when
    every held-out run's frontier is cached.

    A front point is a mean over the held-out runs (every run weighs the same), so the yardstick
    is the mean over the runs of each run's unbounded frontier point at the same activity weight
    ``lambda``: the mean of per-run minimisers of ``MSE + lambda activity`` minimises the mean of
    that sum, so it lies on the trade-off of the means (where the points are global optima).
    Its MSE is the raw MSE: a lower bound on a front's penalised one.

    Parameters
    ----------
    campaigns : sequence of Campaign
        The held-out campaigns (the training box's and the widened box's draws).
    pareto : tuple of 2 str
        The fronts' metrics (:attr:`~studies.tuning.spec.Objective.pareto`).
    lookup : callable, optional
        ``lookup(scenario, seed, params, grid) -> Frontier or None``; default the cache only
        (:func:`~studies.analysis.frontier.cached_frontier`: nothing is solved).

    Returns
    -------
    points : ndarray, shape (n, 2), or None
        (mean MSE [m^2], mean activity [N^2/s]) per ``lambda``, non-dominated; None when some
        run has no cached frontier (on one grid: the full grid's, else the fast grid's) or the
        fronts are in other metrics.
    yardstick : str
        What the fractions are against (a column of ``hypervolume.csv``).
    """
    from ..analysis import FAST_GRID, FULL_GRID, cached_frontier

    if tuple(pareto) != FRONTIER_METRICS:
        return None, (f"best front found (the fronts are in {tuple(pareto)}, a frontier in {FRONTIER_METRICS})")
    if lookup is None:
        def lookup(sc, seed, prm, grid):
            return cached_frontier(sc, seed, params=prm, grid=grid)
    plan = [(ch.scenario, int(seed), prm) for cp in campaigns for ch in cp.chunks()
            for seed, prm in zip(ch.seeds, ch.params)]
    if not plan:
        return None, "best front found (no held-out runs)"
    other = sorted({sc.name for sc, _, _ in plan if sc.yardstick != FRONTIER_METRICS[0]})
    if other:  # their frontier's MSE is another metric (Scenario.yardstick) than the fronts'
        return None, f"best front found (the frontier of {', '.join(other)} is in another metric than {pareto[0]})"
    for grid_name, grid in (("full", FULL_GRID), ("fast", FAST_GRID)):
        per_run = []
        for sc, seed, prm in plan:
            f = lookup(sc, seed, prm, grid)
            if f is None:
                break
            free = sorted((p.activity_weight, p.mse, p.activity) for p in f.points if p.sway_bound is None)
            per_run.append([(m, a) for _, m, a in free])
        if len(per_run) == len(plan) and len({len(r) for r in per_run}) == 1:
            mean = np.mean(np.array(per_run, dtype=float), axis=0)  # (lambdas, 2), every run weighs the same
            return (mean[pareto_front(mean)],
                    f"hindsight frontier ({grid_name} grid, mean of {len(plan)} held-out runs per lambda)")
    return None, f"best front found (no cached hindsight frontier for every one of the {len(plan)} held-out runs)"


def hypervolume_fractions(fronts: dict, reference, yardstick=None, yardstick_name: str | None = None) -> object:
    """Hypervolume of every front at ``reference`` and as a fraction of a yardstick's.

    Parameters
    ----------
    fronts : dict
        ``{(controller, seed): array (n, 2)}``.
    reference : tuple of 2 float
        The common reference point.
    yardstick : array_like, shape (m, 2), optional
        The hindsight frontier's points (:func:`heldout_frontier`). Default: the best front
        found (:func:`best_front`). A frontier is known only at its grid's points, so a front
        can pass between them: the denominator is the hypervolume of the yardstick's points
        together with every front's (their non-dominated set), which is the frontier's own
        wherever it dominates every front, and each fraction lies in [0, 1].
    yardstick_name : str, optional
        What the yardstick is (the ``yardstick`` column).

    Returns
    -------
    pandas.DataFrame
        Per front: ``hypervolume``, ``hypervolume_fraction`` (NaN when the yardstick dominates
        nothing inside the reference box), ``yardstick``, ``yardstick_hypervolume``,
        ``beyond_yardstick`` (front points no yardstick point weakly dominates; 0 without a
        frontier), ``front_points``, ``reference_1``, ``reference_2``.
    """
    import pandas as pd

    found = best_front(fronts)
    if yardstick is None:
        yard, name, given = found, yardstick_name or "best front found", np.zeros((0, 2))
    else:
        given = np.asarray(yardstick, dtype=float).reshape(-1, 2)
        union = np.vstack([given, found])
        yard, name = union[pareto_front(union)], yardstick_name or "hindsight frontier"
    total = hypervolume_2d(yard, reference) if len(yard) else 0.0
    rows = []
    for (c, s), f in fronts.items():
        hv = hypervolume_2d(f, reference) if len(f) else 0.0
        beyond = sum(1 for p in np.asarray(f).reshape(-1, 2) if not np.any(np.all(given <= p, axis=1))) \
            if len(given) else 0
        rows.append({"controller": c, "seed": s, "hypervolume": hv,
                     "hypervolume_fraction": hv / total if total > 0 else math.nan, "yardstick": name,
                     "yardstick_hypervolume": total, "beyond_yardstick": beyond, "front_points": len(f),
                     "reference_1": reference[0], "reference_2": reference[1]})
    return pd.DataFrame(rows)


def _fronts(result: TuningResult, points) -> None:
    """Held-out fronts, the reference point where the defaults live, hypervolume fractions."""
    tuning = result.tuning
    a, b = tuning.objective.pareto
    cols = [f"{a}_penalised", f"{b}_objective"]
    ok = points[points["failed"] == 0]
    fronts, members = {}, []
    for (c, s), sub in ok.groupby(["controller", "seed"], sort=False):
        P = sub[cols].to_numpy(dtype=float)
        idx = pareto_front(P)
        fronts[(c, int(s))] = P[idx]
        members.append(sub.iloc[idx])
    result.fronts = fronts
    result.front_evaluations = points
    import pandas as pd

    result.front_table = pd.concat(members, ignore_index=True) if members else None
    result.attainment = attainment_table(fronts, tuple(cols))
    if tuning.reference is not None:
        ref, how = tuple(tuning.reference), "given in the tuning file"
    else:  # where the defaults live: the median of the controllers' defaults, per objective
        d = ok[(ok["source"] == "default") & (ok["seed"] == tuning.seeds[0])]
        ref = (float(np.median(d[cols[0]])), float(np.median(d[cols[1]]))) if len(d) else None
        how = "the median of the controllers' default held-out points"
    result.reference = ref
    result.summary["reference_rule"] = how
    if ref is not None:  # against the hindsight frontier where every held-out run's is cached
        campaigns = [r.campaign for r in (result.heldout_result, result.heldout_widened_result)
                     if r is not None and r.campaign is not None]
        yard, name = heldout_frontier(campaigns, tuning.objective.pareto)
        result.summary["yardstick"] = name
        result.hypervolume = hypervolume_fractions(fronts, ref, yardstick=yard, yardstick_name=name)
    first = tuning.seeds[0]
    result.dominance = front_dominance({c: f for (c, s), f in fronts.items() if s == first})


def _judge(result: TuningResult, *, executor, statistics) -> None:
    import pandas as pd

    from ..analysis import evaluate_claims
    from ..run import execute_campaign
    from .trials import heldout_table

    tuning = result.tuning
    tuned = {tuned_label(c, s): (c, g) for (c, s), (_, g, _) in result.tuned.items()}
    # the Pareto studies' training fronts are candidates: their fronts are drawn on held-out runs
    candidates = front_candidates(result) if tuning.multi_objective else {}
    # the gains at a quarter and half of each study's trials, judged held out too (one label per
    # distinct trial: the tuned gains' own label, or the defaults' where trial 0 was still the best)
    budget_labels, at_budget, judged_at = {}, {}, {}
    for (c, s, frac), (_, g, row) in budget_trials(tuning, result.trials).items():
        number = int(row["number"])
        if number == int(result.tuned[(c, s)][2]["number"]):
            label = tuned_label(c, s)
        elif bool(row.get("default", False)):
            label = c
        else:
            label = at_budget.setdefault((c, s, number), budget_label(c, s, frac))
            budget_labels[label] = (c, g)
        judged_at[(c, s, frac)] = (label, number)
    labels = {**tuned, **budget_labels, **{lab: (c, g) for lab, (c, _, _, g) in candidates.items()}}
    campaign = tuning.heldout_campaign(labels)
    ex = executor if not campaign.in_memory_only else None
    result.heldout_result = execute_campaign(campaign, executor=ex)
    runs = result.heldout_result.runs.assign(
        kind=[tuning.heldout_kind(sc) for sc in result.heldout_result.runs["scenario"]])
    wide = tuning.heldout_widened_campaign(labels)
    if wide is not None:  # the draws outside the training box: their own rows, never pooled with the rest
        result.heldout_widened_result = execute_campaign(wide, executor=ex)
        w = result.heldout_widened_result.runs
        w = w.assign(kind=[tuning.heldout_kind(sc, widened=True) for sc in w["scenario"]],
                     scenario=[f"{sc} {WIDENED}" for sc in w["scenario"]],
                     draw=w["draw"] + campaign.draws)
        import pandas as pd

        runs = pd.concat([runs, w], ignore_index=True)
    result.heldout_runs = runs
    if tuning.multi_objective:
        _fronts(result, heldout_points(result, candidates))
    kw = {} if statistics is None else dict(confidence=statistics.confidence, n_resamples=statistics.resamples,
                                            method=statistics.method, seed=statistics.seed)
    result.heldout = heldout_table(runs, {lab: c for lab, (c, _) in tuned.items()}, **kw)
    if len(result.heldout):  # how each held-out scenario differs from the training, in which setting
        kinds = dict(zip(runs["scenario"], runs["kind"]))
        result.heldout.insert(1, "kind", result.heldout["scenario"].map(kinds))
        result.heldout.insert(2, "information", tuning.information)
    # the held-out ranking per seed: the tuning objective on the held-out runs
    rows, rankings = [], {}
    defaults = {c: tuning.objective.value(tuning.objective.summarize(runs[runs["controller"] == c]))
                for c in tuning.controllers}
    for s in tuning.seeds:
        scores = {}
        for c in tuning.controllers:
            label = tuned_label(c, s)
            sub = runs[runs["controller"] == label]
            if len(sub):
                scores[c] = tuning.objective.value(tuning.objective.summarize(sub))
        rankings[s] = scores
        order = sorted(scores, key=lambda n: (scores[n], n))
        converged = result.converged()
        rows += [{"seed": s, "controller": c, "heldout_objective": scores[c], "rank": order.index(c) + 1,
                  "default_objective": defaults[c], "worse_than_default": bool(scores[c] > defaults[c]),
                  "converged": converged.get(c)}
                 for c in order]
    for c in tuning.controllers:  # the defaults, for reference
        rows.append({"seed": "default", "controller": c, "heldout_objective": defaults[c], "rank": math.nan,
                     "default_objective": defaults[c], "worse_than_default": False, "converged": None})
    result.ranking = pd.DataFrame(rows).assign(information=tuning.information)  # the setting, in the table
    result.heldout_ranks = heldout_budget_ranks(tuning, runs, judged_at).assign(information=tuning.information)
    result.rank_intervals = rank_intervals(result.ranking, result.training_ranks, result.heldout_ranks)
    result.tau = kendall_tau(rankings) if len(rankings) > 1 else {}
    if tuning.claims:
        claims = list(tuning.claims)
        s0 = tuning.seeds[0]
        claims += [replace(cl, name=f"{cl.name} (tuned)", controller=tuned_label(cl.controller, s0),
                           baseline=tuned_label(cl.baseline, s0)) for cl in tuning.claims]
        result.claims = evaluate_claims(runs, claims, **kw)
