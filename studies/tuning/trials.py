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
  same budget; :func:`pareto_front` and :func:`hypervolume_2d` read the fronts;
- the shipped defaults are every study's first trial (:func:`enqueue_default`), a trial whose
  parameters a complete trial already has reuses its value (no closed loop twice), and every
  result is written by :func:`store_trial`; :func:`best_trials` picks the tuned gains;
- with a :class:`~studies.tuning.spec.Convergence` a single-objective study stops when it holds.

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
from .spec import MO_SAMPLERS, SAMPLERS, Objective, Tuning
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
        study = optuna.create_study(study_name=study_name(tuning, c, s, m), storage=st, load_if_exists=True,
                                    directions=["minimize", "minimize"] if m == "pareto" else ["minimize"])
        enqueue_default(study, tuning.space(c))


def enqueue_default(study, space) -> bool:
    """Make the shipped defaults the first trial of a study that holds no trial yet.

    With any budget >= 1 the best training objective is then <= the default's: a tuning can
    only improve on the defaults (on its training draws). Returns whether it enqueued.
    """
    if study.get_trials(deepcopy=False):
        return False
    study.enqueue_trial(space.default_point(), user_attrs={"default": True})
    return True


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
        if hasattr(t, "choices"):
            values[t.name] = trial.suggest_categorical(t.name, list(t.choices))
        elif t.integer:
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


def trial_line(info: dict) -> str:
    """One line for a finished trial (what ``crane tune`` prints)::

        pid seed 0 trial 7/60: objective 0.06213, best 0.05987 (trial 4)

    Trials count from 1 (the slot + 1).
    """
    mode = "" if info["mode"] == "single" else f" {info['mode']}"
    value = info["value"] if info["mode"] == "single" else info["value"][0]
    best = "" if info["best"] is None else f", best {info['best']:.4g} (trial {info['best_trial'] + 1})"
    extra = "".join(f", {k}" for k in info.get("notes", ()))
    return (f"{info['controller']}{mode} seed {info['seed']} trial {info['trial'] + 1}/{info['planned']}: "
            f"objective {value:.4g}{best}{extra}")


def run_trials(tuning: Tuning, controller: str, seed: int, mode: str, storage, *, evaluate=None,
               n_trials: int | None = None, executor=None, stop_after: int | None = None, on_trial=None):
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
    on_trial : callable, optional
        ``on_trial(info)`` after every trial this call finishes; ``info`` holds ``controller``,
        ``seed``, ``mode``, ``trial`` (its slot), ``planned``, ``value``, ``best`` (best
        single-objective value so far, None in the Pareto mode), ``best_trial`` and ``notes``
        (:func:`trial_line` formats it).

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
    enqueue_default(study, space)
    State = optuna.trial.TrialState

    best = [math.inf, None]  # single objective: best value so far and its slot

    def report(slot, value, notes=()):
        if mode == "single" and value < best[0]:
            best[:] = [value, slot]
        if on_trial is not None:
            on_trial({"controller": controller, "seed": seed, "mode": mode, "trial": slot, "planned": n_trials,
                      "value": value, "best": best[0] if mode == "single" else None, "best_trial": best[1],
                      "notes": tuple(notes)})

    if mode == "single":
        for t in study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
            if t.value < best[0]:
                best[:] = [t.value, t.user_attrs.get("slot", t.number)]

    def finish(trial_id, number, values):
        try:
            summary = evaluate(controller, space.gains_dict(values))
        except (ValueError, ArithmeticError) as exc:  # gains the controller refuses (e.g. a singular design)
            n = tuning.training.n_runs
            summary = {"evaluations": n, "failed": n, "error": str(exc).splitlines()[0][:300]}
        return store_trial(study, storage, trial_id, number, summary, tuning.objective, mode)

    # a trial whose worker died: re-evaluate it with its stored parameters (no trial lost)
    for t in study.get_trials(deepcopy=False, states=(State.RUNNING,)):
        if _is_stale(t):
            if set(t.params) == set(space.names):
                storage.set_trial_user_attr(t._trial_id, "worker", _worker_id())
                report(t.user_attrs.get("slot", t.number), finish(t._trial_id, t.number, space.check(dict(t.params))),
                       ("re-run after its worker died",))
            else:  # died while suggesting: nothing evaluated, its slot is asked again
                storage.set_trial_user_attr(t._trial_id, "abandoned", True)  # not a result: no row in trials.csv
                study.tell(t.number, state=State.FAIL)
    new = 0
    criterion = tuning.convergence if mode == "single" else None
    while True:
        trials = study.get_trials(deepcopy=False, states=(State.COMPLETE, State.RUNNING))
        if criterion is not None and criterion.holds(study_values(study), len(space.tunables)):
            break
        if len(trials) >= n_trials or (stop_after is not None and new >= stop_after):
            break
        slot = sum(t.state == State.COMPLETE for t in trials)
        study.sampler = make_sampler(kind, run_seed(seed, slot), population=tuning.population)
        trial = study.ask()
        trial.set_user_attr("worker", _worker_id())
        trial.set_user_attr("slot", slot)
        values = _suggest(trial, space)
        notes = ("the defaults",) if trial.user_attrs.get("default") else ()
        twin = _evaluated_twin(trials, values)
        try:
            space.check(values)
        except ValueError:  # a declared constraint fails: the worst value, same budget
            trial.set_user_attr("metrics", {"evaluations": tuning.training.n_runs, "failed": -1})
            w = tuning.objective.worst
            value = (w, w) if mode == "pareto" else w
            seal_trial(storage, trial._trial_id, study.study_name, value)
            study.tell(trial, value)
            notes += ("outside a declared constraint",)
        else:
            if twin is not None:  # parameters evaluated before (NSGA-II re-proposes): its value, no closed loop
                summary = {**twin.user_attrs.get("metrics", {}), "evaluations": 0, "reused_from": twin.number}
                value = store_trial(study, storage, trial._trial_id, trial.number, summary, tuning.objective, mode)
                notes += (f"the parameters of trial {twin.user_attrs.get('slot', twin.number) + 1}: reused",)
            else:
                value = finish(trial._trial_id, trial.number, values)
        report(slot, value, notes)
        new += 1
    return study


def store_trial(study, storage, trial_id, number, summary: dict, objective: Objective, mode: str):
    """Store a finished trial: every metric of ``summary`` as one attribute (one commit, not one
    per metric), its seal (:func:`~studies.tuning.verify.seal_trial`), then its value(s), which it
    returns. The one place a trial's result is written."""
    storage.set_trial_user_attr(trial_id, "metrics", summary)
    value = objective.values(summary) if mode == "pareto" else objective.value(summary)
    seal_trial(storage, trial_id, study.study_name, value)  # keyed: a later edit of the database is refused
    study.tell(number, value)
    return value


def _evaluated_twin(trials, values: dict):
    """A complete trial among ``trials`` with exactly the parameters ``values`` (not re-reused), or None."""
    import optuna

    for t in trials:
        if (t.state == optuna.trial.TrialState.COMPLETE and t.params == values
                and "reused_from" not in t.user_attrs.get("metrics", {})):
            return t
    return None


def study_values(study) -> list:
    """The values of a single-objective study's complete trials, in slot order."""
    import optuna

    done = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,))
    return [t.value for t in sorted(done, key=lambda t: (t.user_attrs.get("slot", t.number), t.number))]


# -- reading a tuning ---------------------------------------------------------------------
def trials_table(tuning: Tuning, storage):
    """Every trial of every study: controller, seed, mode, number, slot, state, ``default``
    (the enqueued shipped defaults), value(s), evaluations, parameters (``param_<name>``) and logged metrics. pandas DataFrame.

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
                   "slot": t.user_attrs.get("slot"), "state": t.state.name,
                   "default": bool(t.user_attrs.get("default", False))}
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
        point = {t.name: _point_value(t, row[f"param_{t.name}"]) for t in space.tunables}
        out[(c, int(s))] = (point, space.gains_dict(point), row)
    return out


def _point_value(tunable, value):
    """A parameter as a table row holds it, back in the tunable's type (a choice's own value)."""
    if hasattr(tunable, "choices"):
        for c in tunable.choices:
            if value == c and (isinstance(value, bool) or not isinstance(c, bool)):
                return c
        return value
    return int(value) if tunable.integer else float(value)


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
        default of the same controller), with ``controller`` the tuned label, and
        ``worse_than_default`` (the tuned mean is worse than the default's in the metric's
        direction: the flag the tables show).
    """
    import pandas as pd

    from ..analysis import compare_controllers

    known = _metric_names()
    metrics = [m for m in runs.columns if m in known]
    parts = []
    for label, name in tuned_labels.items():
        sub = runs[runs["controller"].isin([name, label])]
        parts.append(compare_controllers(sub, metrics=metrics, baseline=name, confidence=confidence,
                                         n_resamples=n_resamples, method=method, seed=seed))
    if not parts:
        return pd.DataFrame()
    table = pd.concat(parts, ignore_index=True)
    # tuned worse than its own defaults on draws it never saw: flagged, never hidden
    lower = table["metric"].map(lambda m: known[m].lower_is_better)
    worse = np.where(lower, table["mean_controller"] > table["mean_baseline"],
                     table["mean_controller"] < table["mean_baseline"])
    table["worse_than_default"] = worse.astype(bool)
    return table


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
