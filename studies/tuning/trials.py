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

Storage (:mod:`~studies.tuning.storage`) is a journal file per study under ``tuning/`` in the
output folder by default, or a database the user names (``postgresql://user@host/db`` to share
one tuning between machines). Any number of workers may run one study
(:mod:`~studies.tuning.schedule`), taking turns: a trial is asked only once every earlier trial
of the plan is complete, trials are placed by *slot* and each trial's sampler is seeded from
``(seed, slot)``, so a tuning killed at any point and restarted, or shared by several workers,
ends with the planned number of trials, none lost or evaluated twice (a trial whose worker died
is failed and its parameters run again), and with the same trials as an uninterrupted serial
run. A process pool gets its parallelism from the studies: each worker takes the next trial of
whichever study is free (:func:`~studies.tuning.results.tune_studies`).

The held-out judgement (:meth:`Tuning.heldout_campaign`, :func:`heldout_table`) runs the tuned and
the default gains on draws the tuner never saw (:func:`check_disjoint` checks it).
"""

from __future__ import annotations

import math

import numpy as np

from ..experiment import run_seed
from .spec import MO_SAMPLERS, SAMPLERS, Objective, Tuning
from .verify import check_study, seal_trial

__all__ = ["evaluate_gains", "run_trials", "StudyRunner", "trials_table", "pareto_front", "hypervolume_2d"]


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


def study_name(tuning: Tuning, controller: str, seed: int, mode: str) -> str:
    """Name of the Optuna study of one (controller, seed, mode)."""
    return f"{tuning.name}-{tuning.study_key}-{controller}-{mode}-s{seed}"


def create_studies(tuning: Tuning, storage) -> None:
    """Create the storages' tables and every study of ``tuning``, each with its enqueued defaults,
    under the storage's creation lock (:func:`~studies.tuning.storage.creation_lock`): several
    workers started at once on a fresh storage make each table, study and default trial once.

    ``storage``: one URL or storage for every study, or ``{(controller, seed, mode): URL}``.
    """
    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    for c, s, m in tuning.jobs():
        url = storage[(c, s, m)] if isinstance(storage, dict) else storage
        open_study(tuning, c, s, m, url)


def open_study(tuning: Tuning, controller: str, seed: int, mode: str, storage):
    """The study of (controller, seed, mode) in ``storage`` (a URL, opened and created under its
    creation lock, or an opened storage), with the defaults enqueued if it holds no trial.

    Returns
    -------
    (optuna.Study, optuna storage)
    """
    import optuna

    from .storage import creation_lock, open_storage

    url = storage if isinstance(storage, str) else None
    with creation_lock(url):
        st = open_storage(url) if url is not None else storage
        study = optuna.create_study(study_name=study_name(tuning, controller, seed, mode), storage=st,
                                    load_if_exists=True,
                                    directions=["minimize", "minimize"] if mode == "pareto" else ["minimize"])
        enqueue_default(study, tuning.space(controller))
    return study, st


def enqueue_default(study, space) -> bool:
    """Make the shipped defaults the first trial of a study that holds no trial yet.

    With any budget >= 1 the best training objective is then <= the default's: a tuning can
    only improve on the defaults (on its training draws). Returns whether it enqueued.
    """
    if study.get_trials(deepcopy=False):
        return False
    study.enqueue_trial(space.default_point(), user_attrs={"default": True, "slot": 0})
    return True


def _storage_of(storage, job, opened: dict):
    """The opened storage of ``job`` (``storage`` a URL, a storage, or a dict of URLs per job)."""
    url = storage[job] if isinstance(storage, dict) else storage
    if not isinstance(url, str):
        return url
    if url not in opened:
        from .storage import open_storage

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
               n_trials: int | None = None, executor=None, stop_after: int | None = None, on_trial=None,
               on_orphan=None, poll: float = 0.5, wait: bool = True):
    """Run trials of one (controller, seed, mode) study until it holds ``n_trials`` complete ones.

    Any number of processes may run this on one study at once (:mod:`~studies.tuning.schedule`),
    taking turns: a trial is asked only when every earlier trial of the plan is complete (the
    sampler then sees exactly the trials a serial run saw, so the trials are the serial run's
    whatever the workers); a trial whose parameters another trial holds reuses that one's
    value; a trial whose worker is gone is failed and its parameters run again; while another
    worker's trial runs, this call waits for it (polling every ``poll`` s) so that it ends only
    when the study holds its planned trials (unless ``wait`` is False).

    Parameters
    ----------
    tuning : Tuning
    controller : str
    seed : int
        Sampler seed.
    mode : {"single", "pareto"}
    storage : str or optuna storage
        Where the study lives (a URL: opened and the study created under its creation lock;
        resumed if present).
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
        single-objective value so far, None in the Pareto mode), ``best_trial``, ``notes``
        (:func:`trial_line` formats it), ``ran`` (closed loops this trial ran here) and
        ``seconds`` (wall time of its evaluation [s]: the closed loops, their set-up and summary).
    on_orphan : callable, optional
        ``on_orphan(message)`` for every orphaned trial this call failed (default: a warning
        line on stderr).
    poll : float
        Seconds between looks at the storage while waiting for other workers.
    wait : bool
        Wait for other workers' running trials; False: return as soon as the next trial must
        wait for one (a pool worker moves on to another study: :func:`~studies.tuning.results.tune_studies`).

    Returns
    -------
    optuna.Study
    """
    import time

    runner = StudyRunner(tuning, controller, seed, mode, storage, evaluate=evaluate, n_trials=n_trials,
                         executor=executor, on_trial=on_trial, on_orphan=on_orphan, poll=poll)
    new = 0
    while stop_after is None or new < stop_after:
        state = runner.step()
        if state == DONE or (state == BLOCKED and not wait):
            break
        if state == BLOCKED:
            time.sleep(poll)  # the next trial waits for another worker's (or for its orphan)
        new += state == RAN
    return runner.study


#: What :meth:`StudyRunner.step` did: ran a trial, found the next one waiting for another
#: worker's, found the study complete, or did something else (failed an orphan, dropped a
#: surplus ask: look again at once).
RAN, BLOCKED, DONE, AGAIN = "ran", "blocked", "done", "again"


class StudyRunner:
    """One study opened for trials, run one trial at a time (:meth:`step`).

    The parameters are :func:`run_trials`'s. Opening checks a resumed study's seals
    (:func:`~studies.tuning.verify.check_study`), signs it and seeds its sampler per slot.
    ``study`` is the Optuna study, ``complete`` its complete trials at the last look
    (``complete_at_open`` when opened), and ``evaluated`` / ``loops`` / ``seconds`` / ``cpu``
    count the trials, closed loops, evaluation seconds and this process's CPU seconds in them.
    """

    def __init__(self, tuning: Tuning, controller: str, seed: int, mode: str, storage, *, evaluate=None,
                 n_trials: int | None = None, executor=None, on_trial=None, on_orphan=None, poll: float = 0.5):
        import optuna

        from .schedule import TrialSeededSampler, worker_id
        from .verify import trials_key

        optuna.logging.set_verbosity(optuna.logging.WARNING)
        self.tuning, self.controller, self.seed, self.mode = tuning, controller, seed, mode
        self.space = tuning.space(controller)
        self.n_trials = tuning.trials if n_trials is None else n_trials
        self._evaluate = evaluate or (lambda c, g: tuning.objective.summarize(
            evaluate_gains(tuning, c, g, executor=executor).runs))
        self.study, self.storage = open_study(tuning, controller, seed, mode, storage)
        check_study(self.study)  # a resumed study's finished trials are this user's, unedited (TrialCheckError)
        self.study.set_user_attr("evaluations_per_trial", tuning.training.n_runs)
        self.study.set_user_attr("controller", controller)
        kind = "nsga2" if mode == "pareto" else tuning.sampler
        self.study.sampler = TrialSeededSampler(lambda s: make_sampler(kind, s, population=tuning.population), seed)
        self._key = trials_key()  # read once: every trial is sealed with it
        self._me = worker_id()
        self._on_trial, self._on_orphan, self._poll = on_trial, on_orphan, poll
        self._criterion = tuning.convergence if mode == "single" else None
        self.best = [math.inf, None]  # single objective: best value so far and its slot
        if mode == "single":
            for t in self.study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.COMPLETE,)):
                if t.value < self.best[0]:
                    self.best[:] = [t.value, t.user_attrs.get("slot", t.number)]
        self.evaluated, self.loops, self.seconds, self.cpu = 0, 0, 0.0, 0.0
        self.orphaned()  # trials left running by a killed run of this study
        self._look()
        self.complete_at_open = self.complete

    def orphaned(self) -> int:
        """Fail the running trials whose worker is gone (their slots queued again); how many."""
        from .schedule import reclaim_stale

        found = reclaim_stale(self.study, self.storage, self.space.names)
        for number, slot, worker, rerun in found:
            msg = (f"warning: {self.study.study_name} trial {slot + 1} (number {number}) was orphaned by worker "
                   f"{worker}, " + ("which died: failed, its parameters run again" if rerun else
                                    "which died while drawing it: failed, its slot drawn again"))
            (self._on_orphan or _warn)(msg)
        return len(found)

    def _look(self):
        """The trials of the plan (complete, running, waiting); sets ``complete``."""
        import optuna

        State = optuna.trial.TrialState
        trials = self.study.get_trials(deepcopy=False, states=(State.COMPLETE, State.RUNNING, State.WAITING))
        self.complete = sum(t.state == State.COMPLETE for t in trials)
        return trials

    def _done(self) -> bool:
        """The study held its planned trials at the last look, or its convergence criterion holds."""
        return self.complete >= self.n_trials or (
            self._criterion is not None and self._criterion.holds(study_values(self.study), len(self.space.tunables)))

    def step(self, *, orphans: bool = True) -> str:
        """Run the study's next trial if no other is running: :data:`RAN`, :data:`BLOCKED`
        (another worker's trial runs; with ``orphans`` a dead worker's is failed first, giving
        :data:`AGAIN`), :data:`DONE` or :data:`AGAIN`."""
        import warnings

        import optuna

        from .schedule import Heartbeat
        from .storage import ask_lock, batched

        State = optuna.trial.TrialState
        running = any(t.state == State.RUNNING for t in self._look())
        if self._done():
            return DONE
        if running:
            return AGAIN if orphans and self.orphaned() else BLOCKED
        # one worker asks at a time, only once the last trial ended; a journal gets the trial, its
        # worker, slot and parameters in one append (nobody else writes it meanwhile)
        with ask_lock(self.storage) as locked, batched(self.storage) as one_append:
            if locked and any(t.state == State.RUNNING for t in self._look()):
                return BLOCKED
            with warnings.catch_warnings():  # Optuna: heartbeats are meant for Study.optimize (we beat ourselves)
                warnings.filterwarnings("ignore", "Heartbeat of storage", UserWarning)
                trial = self.study.ask()
            trial.set_user_attr("worker", self._me)
            if _surplus(self.study, trial.number, self.n_trials) or (not locked and _collided(self.study, trial)):
                # past the plan, or asked at the same moment as another worker's (a storage without an ask lock)
                self.storage.set_trial_user_attr(trial._trial_id, "surplus", True)
                self.storage.set_trial_state_values(trial._trial_id, State.FAIL)  # abandoned: holds no slot
                return AGAIN
            drawn = self._draw(trial) if one_append else None
        try:
            with Heartbeat(self.storage, trial._trial_id):
                slot, values, notes = drawn or self._draw(trial)
                value, ran, seconds, more = _evaluate_trial(self, trial, values)
        except optuna.exceptions.UpdateFinishedTrialError:  # failed by another worker as stale: its re-run counts
            (self._on_orphan or _warn)(f"warning: {self.study.study_name} number {trial.number} was failed by "
                                       "another worker as orphaned (no heartbeat within the grace period): its "
                                       "re-run counts, not this")
            return AGAIN
        self.evaluated += 1
        self.loops += ran
        self.seconds += seconds
        self.complete += 1  # no other trial of the plan completed meanwhile: it was the only one running
        self._report(slot, value, ran, seconds, notes + more)
        return RAN

    def _draw(self, trial):
        """Sign an asked trial's slot and draw its parameters: ``(slot, values, notes)``."""
        from .schedule import trial_slot

        slot = trial_slot(self.study, trial)
        if "slot" not in trial.user_attrs:
            trial.set_user_attr("slot", slot)
        values = _suggest(trial, self.space)
        notes = ("the defaults",) if trial.user_attrs.get("default") else ()
        if "rerun_of" in trial.user_attrs:
            notes += (f"a re-run of number {trial.user_attrs['rerun_of']}, orphaned",)
        return slot, values, notes

    def _report(self, slot, value, ran, seconds, notes=()):
        if self.mode == "single" and value < self.best[0]:
            self.best[:] = [value, slot]
        if self._on_trial is not None:
            self._on_trial({"controller": self.controller, "seed": self.seed, "mode": self.mode, "trial": slot,
                            "planned": self.n_trials, "value": value,
                            "best": self.best[0] if self.mode == "single" else None, "best_trial": self.best[1],
                            "notes": tuple(notes), "ran": ran, "seconds": seconds})


def _collided(study, trial) -> bool:
    """Whether a fresh trial was asked while another trial of the plan, numbered before it, was
    running (two workers asked at once on a storage without :func:`~studies.tuning.storage.ask_lock`):
    the earlier one goes on, this one is dropped (an enqueued trial, holding its slot, never is)."""
    import optuna

    if "slot" in trial.user_attrs:
        return False
    running = study.get_trials(deepcopy=False, states=(optuna.trial.TrialState.RUNNING,))
    return any(t.number < trial.number for t in running)


def _surplus(study, number: int, n_trials: int) -> bool:
    """Whether trial ``number`` is past the plan: ``n_trials`` trials numbered before it are
    complete, running or waiting (two workers that saw one slot left both asked a trial)."""
    import optuna

    State = optuna.trial.TrialState
    live = study.get_trials(deepcopy=False, states=(State.COMPLETE, State.RUNNING, State.WAITING))
    return sum(t.number < number for t in live) >= n_trials


def _warn(msg: str) -> None:
    import sys

    print(f"  {msg}", file=sys.stderr, flush=True)


def _evaluate_trial(runner: StudyRunner, trial, values):
    """Evaluate (or reuse) one asked trial of ``runner``'s study and tell it:
    ``(value, closed loops run, seconds evaluating, notes)``."""
    tuning, study, storage, mode = runner.tuning, runner.study, runner.storage, runner.mode
    try:
        runner.space.check(values)
    except ValueError:  # a declared constraint fails: the worst value, same budget
        from .storage import batched

        w = tuning.objective.worst
        value = (w, w) if mode == "pareto" else w
        with batched(storage):
            trial.set_user_attr("metrics", {"evaluations": tuning.training.n_runs, "failed": -1})
            seal_trial(storage, trial._trial_id, study.study_name, value, key=runner._key)
            _tell(study, trial, value)
        return value, 0, 0.0, ("outside a declared constraint",)
    twin = _evaluated_twin(study, trial.number, values, runner._poll, runner.orphaned)
    if twin is not None:  # parameters evaluated before (NSGA-II re-proposes, or another worker drew them)
        summary = {**twin.user_attrs.get("metrics", {}), "evaluations": 0, "reused_from": twin.number}
        value = store_trial(study, storage, trial._trial_id, trial.number, summary, tuning.objective, mode,
                            key=runner._key)
        return value, 0, 0.0, (f"the parameters of trial {twin.user_attrs.get('slot', twin.number) + 1}: reused",)
    import time

    start, cpu = time.perf_counter(), time.process_time()
    try:
        summary = runner._evaluate(runner.controller, runner.space.gains_dict(values))
    except (ValueError, ArithmeticError) as exc:  # gains the controller refuses (e.g. a singular design)
        n = tuning.training.n_runs
        summary = {"evaluations": n, "failed": n, "error": str(exc).splitlines()[0][:300]}
    seconds = time.perf_counter() - start
    runner.cpu += time.process_time() - cpu
    value = store_trial(study, storage, trial._trial_id, trial.number, summary, tuning.objective, mode, key=runner._key)
    return value, tuning.training.n_runs, seconds, ()


def _evaluated_twin(study, number: int, values: dict, poll: float, orphaned):
    """A complete trial of ``study`` with exactly the parameters ``values`` (not itself a reuse),
    waiting while a running trial numbered before ``number`` holds them; None if there is none.

    Only earlier trials are waited for, so two workers that drew the same point never wait for
    each other; a twin whose worker dies is failed by ``orphaned()`` and stops the wait.
    """
    import time

    import optuna

    State = optuna.trial.TrialState
    while True:
        running = False
        for t in study.get_trials(deepcopy=False, states=(State.COMPLETE, State.RUNNING)):
            if t.number == number or t.params != values:
                continue
            if t.state == State.COMPLETE and "reused_from" not in t.user_attrs.get("metrics", {}):
                return t
            running |= t.state == State.RUNNING and t.number < number
        if not running:
            return None
        time.sleep(poll)
        orphaned()


def store_trial(study, storage, trial_id, number, summary: dict, objective: Objective, mode: str, *, key=None):
    """Store a finished trial: every metric of ``summary`` as one attribute (one commit, not one
    per metric), its seal (:func:`~studies.tuning.verify.seal_trial`, under ``key``: default
    this user's), then its value(s), which it returns. The one place a trial's result is written:
    in a journal, as one append (:func:`~studies.tuning.storage.batched`), so a kill leaves the
    trial running (its parameters run again on resume) or complete and sealed, nothing between."""
    from .storage import batched

    value = objective.values(summary) if mode == "pareto" else objective.value(summary)
    with batched(storage):
        storage.set_trial_user_attr(trial_id, "metrics", summary)
        seal_trial(storage, trial_id, study.study_name, value, key=key)  # keyed: a later edit is refused
        _tell(study, number, value)
    return value


def _tell(study, trial, value) -> None:
    """``study.tell(trial, value)`` without the deep copy of the told trial it returns (unused here)."""
    from optuna.study._tell import _tell_with_warning

    _tell_with_warning(study, trial, value)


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
            if t.state == optuna.trial.TrialState.FAIL:  # abandoned by a dead worker (its slot was run again)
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
    if hasattr(tunable, "choices"):  # a table column of booleans alone holds numpy's bools
        flag = isinstance(value, (bool, np.bool_))
        for c in tunable.choices:
            if value == c and flag == isinstance(c, bool):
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
