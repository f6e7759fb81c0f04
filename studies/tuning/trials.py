"""One tuning protocol for every controller: same optimizer, same budget, same draws, same objective.

A :class:`Tuning` tunes each listed controller over its declared search space
(:attr:`controllers.base.Controller.search_space`) with Optuna, one Optuna study per
(controller, sampler seed, mode):

- every trial is one campaign (:func:`studies.run.pipeline.execute_campaign`) of the trial's
  gains on the *training* draws (:class:`~studies.tuning.spec.DrawSpec`: scenarios x Latin-hypercube parameter
  draws x disturbance seeds), so every controller gets the same closed-loop evaluations
  (``trials x training runs``) on the same plants and disturbances;
- the trial's value is the :class:`Objective` (a weighted sum of metric means plus
  penalties; a failed run gives the worst value), and every metric mean is logged on the
  trial (``user_attrs["metrics"]``), not only the objective;
- the multi-objective mode (NSGA-II) minimizes a tracking metric and chattering with the
  same budget; :func:`pareto_front` and :func:`hypervolume_2d` read the fronts.

Storage is Optuna's RDB storage (by default one SQLite file per study under ``tuning/`` in the
output folder; any SQLAlchemy URL such as ``postgresql://user@host/db`` to share one tuning
between machines).
Trials are numbered by *slot* (the count of completed trials when a trial is asked), and
the sampler is re-seeded from ``(seed, slot)`` before each ask, so a tuning killed at any
point and restarted ends with the planned number of trials, none duplicated (a trial whose
worker died is re-evaluated with its stored parameters) and, with one worker, the same
trials as an uninterrupted run.

The held-out judgement (:meth:`Tuning.heldout_campaign`, :func:`heldout_table`) runs the tuned and
the default gains on draws the tuner never saw (:func:`check_disjoint` checks it).
"""

from __future__ import annotations

import math
import os
import socket

import numpy as np

from ..experiment import run_seed
from .spec import (MO_SAMPLERS, SAMPLERS, TUNED_SUFFIX, DrawSpec, Objective, Tuning,
                                     check_disjoint, tuning_space)
from .verify import check_study, seal_trial

__all__ = ["evaluate_gains", "run_trials", "trials_table", "pareto_front", "hypervolume_2d"]


# -- the trial loop -------------------------------------------------------------------
def make_sampler(kind: str, seed: int, *, population: int = 10):
    """An Optuna sampler: ``"tpe"``, ``"cmaes"`` or ``"nsga2"``, seeded."""
    import optuna

    if kind == "tpe":
        import warnings

        with warnings.catch_warnings():  # multivariate: all parameters in one draw (one read of the trials)
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.TPESampler(seed=seed, n_startup_trials=10, multivariate=True)
    if kind == "cmaes":
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=1, warn_independent_sampling=False)
    if kind == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=population)
    raise ValueError(f"sampler = {kind!r} is not allowed: must be one of {SAMPLERS + MO_SAMPLERS}")


def open_storage(url: str, *, created: bool = False):
    """Optuna RDB storage at ``url``.

    SQLite runs in write-ahead-log mode with ``synchronous = NORMAL``: a commit is then not
    an ``fsync`` (a trial makes ~20 of them), and a killed process loses nothing committed
    (only a power cut can lose the last commits). A lock held by another worker is waited
    for up to 60 s.
    """
    import optuna

    kw = {}
    if url.startswith("sqlite:///"):
        import sqlite3

        path = url[len("sqlite:///"):]

        def connect():
            conn = sqlite3.connect(path, timeout=60, check_same_thread=False)
            conn.execute("PRAGMA journal_mode=WAL")
            conn.execute("PRAGMA synchronous=NORMAL")
            return conn

        kw = {"creator": connect}
    # a worker opens a storage whose tables the parent created: skip the schema checks (~2 s)
    return optuna.storages.RDBStorage(url, engine_kwargs=kw, skip_compatibility_check=created,
                                      skip_table_creation=created)


def study_name(tuning: Tuning, controller: str, seed: int, mode: str) -> str:
    """Name of the Optuna study of one (controller, seed, mode)."""
    return f"{tuning.name}-{tuning.study_key}-{controller}-{mode}-s{seed}"


def create_studies(tuning: Tuning, storage) -> None:
    """Create the storages' tables and every study of ``tuning`` (before workers start: two
    workers creating the same tables race).

    ``storage``: one URL or storage for every study, or ``{(controller, seed, mode): URL}``.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    opened = {}
    for c, s, m in tuning.jobs():
        st = _storage_of(storage, (c, s, m), opened)
        optuna.create_study(study_name=study_name(tuning, c, s, m), storage=st, load_if_exists=True,
                            directions=["minimize", "minimize"] if m == "pareto" else ["minimize"])


def _storage_of(storage, job, opened: dict):
    """The opened storage of ``job`` (``storage`` a URL, a storage, or a dict of URLs per job)."""
    url = storage[job] if isinstance(storage, dict) else storage
    if not isinstance(url, str):
        return url
    if url not in opened:
        opened[url] = open_storage(url)
    return opened[url]


def _suggest(trial, space) -> dict:
    values = {}
    for t in space.tunables:
        if t.integer:
            values[t.name] = trial.suggest_int(t.name, int(t.low), int(t.high), log=t.log)
        else:
            values[t.name] = trial.suggest_float(t.name, t.low, t.high, log=t.log)
    return values


def evaluate_gains(tuning: Tuning, controller: str, gains: dict, *, executor=None):
    """``controller`` with ``gains`` on the training draws: one trial's evaluation.

    Returns
    -------
    studies.run.campaign_result.CampaignResult
        Its runs are what :meth:`Objective.summarize` reads.
    """
    from ..run import execute_campaign

    return execute_campaign(tuning.training_campaign(controller, gains), executor=executor)


def _worker_id() -> str:
    return f"{socket.gethostname()}:{os.getpid()}"


def _is_stale(trial) -> bool:
    """A running trial whose worker process on this host is gone (killed, crashed)."""
    host, _, pid = str(trial.user_attrs.get("worker", "")).rpartition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    if int(pid) == os.getpid():
        return True
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    return False


def run_trials(tuning: Tuning, controller: str, seed: int, mode: str, storage, *, evaluate=None,
               n_trials: int | None = None, executor=None, stop_after: int | None = None):
    """Run the trials of one (controller, seed, mode) study until it holds ``n_trials`` complete ones.

    Parameters
    ----------
    tuning : Tuning
    controller : str
    seed : int
        Sampler seed.
    mode : {"single", "pareto"}
    storage : str or optuna storage
        Where the study lives (created if absent, resumed if present).
    evaluate : callable, optional
        ``evaluate(controller, gains_dict) -> summary`` (default: :meth:`Objective.summarize` of
        :func:`evaluate_gains`, the closed loops); a test injects a known function here.
    n_trials : int, optional
        Default ``tuning.trials``.
    executor : studies.run.executors.Executor, optional
        Runs each trial's campaign (its chunks).
    stop_after : int, optional
        Stop after this many new trials (tests simulate an interruption with it).

    Returns
    -------
    optuna.Study
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    space = tuning.space(controller)
    n_trials = tuning.trials if n_trials is None else n_trials
    evaluate = evaluate or (lambda c, g: tuning.objective.summarize(evaluate_gains(tuning, c, g, executor=executor).runs))
    storage = open_storage(storage) if isinstance(storage, str) else storage
    directions = ["minimize", "minimize"] if mode == "pareto" else ["minimize"]
    kind = "nsga2" if mode == "pareto" else tuning.sampler
    name = study_name(tuning, controller, seed, mode)
    study = optuna.create_study(study_name=name, storage=storage, directions=directions, load_if_exists=True)
    check_study(study)  # a resumed study's finished trials are this user's, unedited (TrialCheckError)
    study.set_user_attr("evaluations_per_trial", tuning.training.n_runs)
    study.set_user_attr("controller", controller)
    State = optuna.trial.TrialState

    def finish(trial_id, number, values):
        try:
            summary = evaluate(controller, space.gains_dict(values))
        except (ValueError, ArithmeticError) as exc:  # gains the controller refuses (e.g. a singular design)
            n = tuning.training.n_runs
            summary = {"evaluations": n, "failed": n, "error": str(exc).splitlines()[0][:300]}
        # every metric, as one attribute: one commit instead of one per metric
        storage.set_trial_user_attr(trial_id, "metrics", summary)
        objective = tuning.objective.values(summary) if mode == "pareto" else tuning.objective.value(summary)
        seal_trial(storage, trial_id, name, objective)
        study.tell(number, objective)

    # a trial whose worker died: re-evaluate it with its stored parameters (no trial lost)
    for t in study.get_trials(deepcopy=False, states=(State.RUNNING,)):
        if _is_stale(t):
            if set(t.params) == set(space.names):
                storage.set_trial_user_attr(t._trial_id, "worker", _worker_id())
                finish(t._trial_id, t.number, space.check(dict(t.params)))
            else:  # died while suggesting: nothing evaluated, its slot is asked again
                storage.set_trial_user_attr(t._trial_id, "abandoned", True)  # not a result: no row in trials.csv
                study.tell(t.number, state=State.FAIL)
    new = 0
    while True:
        trials = study.get_trials(deepcopy=False, states=(State.COMPLETE, State.RUNNING))
        if len(trials) >= n_trials or (stop_after is not None and new >= stop_after):
            break
        slot = sum(t.state == State.COMPLETE for t in trials)
        study.sampler = make_sampler(kind, run_seed(seed, slot), population=tuning.population)
        trial = study.ask()
        trial.set_user_attr("worker", _worker_id())
        trial.set_user_attr("slot", slot)
        values = _suggest(trial, space)
        try:
            space.check(values)
        except ValueError:  # a declared constraint fails: the worst value, same budget
            trial.set_user_attr("metrics", {"evaluations": tuning.training.n_runs, "failed": -1})
            w = tuning.objective.worst
            seal_trial(storage, trial._trial_id, name, (w, w) if mode == "pareto" else w)
            study.tell(trial, (w, w) if mode == "pareto" else w)
        else:
            finish(trial._trial_id, trial.number, values)
        new += 1
    return study


# -- reading a tuning ---------------------------------------------------------------------
def trials_table(tuning: Tuning, storage):
    """Every trial of every study: controller, seed, mode, number, slot, state, value(s),
    evaluations, parameters (``param_<name>``) and logged metrics. pandas DataFrame.

    ``storage``: one URL or storage for every study, or ``{(controller, seed, mode): URL}``.
    """
    import optuna
    import pandas as pd

    rows, opened = [], {}
    for controller, seed, mode in tuning.jobs():
        name = study_name(tuning, controller, seed, mode)
        st = _storage_of(storage, (controller, seed, mode), opened)
        if name not in {s.study_name for s in optuna.get_all_study_summaries(st, include_best_trial=False)}:
            continue
        study = optuna.load_study(study_name=name, storage=st)
        for t in study.get_trials(deepcopy=False):
            if t.user_attrs.get("abandoned"):  # a kill's leftover (run_trials asked its slot again)
                continue
            row = {"controller": controller, "seed": seed, "mode": mode, "number": t.number,
                   "slot": t.user_attrs.get("slot"), "state": t.state.name}
            vals = t.values or [math.nan] * (2 if mode == "pareto" else 1)
            if mode == "pareto":
                row["value"], row["value2"] = vals
            else:
                row["value"], row["value2"] = vals[0], math.nan
            row.update({f"param_{k}": v for k, v in t.params.items()})
            row.update(t.user_attrs.get("metrics", {}))
            rows.append(row)
    return pd.DataFrame(rows)


def best_trials(tuning: Tuning, table) -> dict:
    """``{(controller, seed): (point, gains_dict, row)}``: the best complete single-objective trial."""
    out = {}
    done = table[(table["mode"] == "single") & (table["state"] == "COMPLETE")]
    for (c, s), sub in done.groupby(["controller", "seed"], sort=False):
        row = sub.sort_values(["value", "number"]).iloc[0]
        space = tuning.space(c)
        point = {n: float(row[f"param_{n}"]) for n in space.names}
        out[(c, int(s))] = (point, space.gains_dict(point), row)
    return out


def pareto_front(points) -> np.ndarray:
    """Indices of the non-dominated rows of ``points`` (n, 2), both minimized, sorted by the first.

    A point is dominated when another is no worse in both and better in one; duplicates of a
    non-dominated point are kept once.
    """
    P = np.asarray(points, dtype=float)
    order = np.lexsort((P[:, 1], P[:, 0]))
    keep, best = [], math.inf
    for i in order:
        if P[i, 1] < best:
            keep.append(i)
            best = P[i, 1]
    return np.array(keep, dtype=int)


def hypervolume_2d(front, reference) -> float:
    """Area dominated by ``front`` (n, 2) and bounded by ``reference`` (both minimized).

    Points outside the reference box contribute nothing.
    """
    P = np.asarray(front, dtype=float).reshape(-1, 2)
    r = np.asarray(reference, dtype=float)
    P = P[(P[:, 0] < r[0]) & (P[:, 1] < r[1])]
    if not len(P):
        return 0.0
    P = P[pareto_front(P)]
    xs = np.r_[P[1:, 0], r[0]]
    return float(np.sum((xs - P[:, 0]) * (r[1] - P[:, 1])))


def front_dominance(fronts: dict) -> dict:
    """``{(a, b): fraction of b's front points dominated by a point of a's front}``."""
    out = {}
    for a, A in fronts.items():
        for b, B in fronts.items():
            if a == b or not len(B):
                continue
            A_ = np.asarray(A, dtype=float)
            dom = [bool(np.any(np.all(A_ <= p, axis=1) & np.any(A_ < p, axis=1))) for p in np.asarray(B)]
            out[(a, b)] = float(np.mean(dom))
    return out


def heldout_table(runs, tuned_labels: dict, *, confidence=0.95, n_resamples=2000,
                  method="BCa", seed=0):
    """Default vs tuned on the held-out runs: every metric, paired CIs, per scenario.

    Parameters
    ----------
    runs : pandas.DataFrame
        The held-out campaign's rows.
    tuned_labels : dict
        Label of a tuned controller -> its registry name.

    Returns
    -------
    pandas.DataFrame
        :func:`~studies.analysis.statistics.compare_controllers` rows (tuned against the
        default of the same controller), with ``controller`` the tuned label.
    """
    import pandas as pd

    from ..analysis import compare_controllers

    metrics = [m for m in runs.columns if m in _metric_names()]
    parts = []
    for label, name in tuned_labels.items():
        sub = runs[runs["controller"].isin([name, label])]
        parts.append(compare_controllers(sub, metrics=metrics, baseline=name, confidence=confidence,
                                         n_resamples=n_resamples, method=method, seed=seed))
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame()


def _metric_names():
    from ..metrics import METRICS

    return METRICS


def kendall_tau(rankings: dict) -> dict:
    """``{(seed_a, seed_b): Kendall's tau}`` between the orderings of the same controllers.

    ``rankings`` maps a seed to ``{controller: score}`` (lower is better).
    """
    from scipy.stats import kendalltau

    out = {}
    seeds = list(rankings)
    for i, a in enumerate(seeds):
        for b in seeds[i + 1:]:
            names = sorted(set(rankings[a]) & set(rankings[b]))
            tau = kendalltau([rankings[a][n] for n in names], [rankings[b][n] for n in names]).statistic
            out[(a, b)] = float(tau)
    return out
