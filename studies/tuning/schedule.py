"""Trial scheduling shared by any number of workers on one study.

- **A trial's slot** (:func:`trial_slot`) is its place in the plan: its number less the
  abandoned trials numbered before it (every ``FAIL`` trial of a tuning is abandoned: a failed
  evaluation is told as a ``COMPLETE`` trial with the worst value), or, for an enqueued trial,
  the slot it was enqueued with (the defaults 0, a re-run its original's). The sampler of each
  trial is seeded from ``(seed, slot)`` (:class:`TrialSeededSampler`), and a worker asks a trial
  only when no other trial of the study runs (under :func:`~studies.tuning.storage.ask_lock`),
  so the sampler sees exactly the trials a serial run saw: the trials do not depend on the
  workers nor on where a run was killed.
- **Orphaned trials** (:func:`reclaim_stale`): a running trial whose worker is gone is failed
  (one worker wins: a finished trial cannot be failed twice) and its slot enqueued again, with
  its parameters when it had drawn them, so the plan still ends with its trials, none lost or
  evaluated twice (and a trial asked past the plan by two workers racing for the last slot is
  failed at once, holding none).
  Gone means: on this host, its process no longer exists (pid and start time, so a reused pid
  is not mistaken for it); in a database, no heartbeat for :data:`~studies.tuning.storage.GRACE_PERIOD`
  seconds (:class:`Heartbeat` beats while a trial is evaluated). A journal file is for one
  machine, so only the first rule applies to it. A trial that no worker signed (its worker died
  between asking it and writing its name) is orphaned once it is older than the grace period.

Imports Optuna: import it where trials run, not at package import.
"""

from __future__ import annotations

import copy
import functools
import os
import socket
import threading

import numpy as np
import optuna
from optuna.distributions import CategoricalDistribution
from optuna.samplers._tpe.parzen_estimator import EPS, _ParzenEstimator
from optuna.samplers._tpe.sampler import default_weights
from optuna.samplers._tpe.probability_distributions import (_BatchedDiscreteTruncLogNormDistributions,
                                                            _BatchedDiscreteTruncNormDistributions,
                                                            _BatchedTruncLogNormDistributions,
                                                            _BatchedTruncNormDistributions)
from optuna.search_space import IntersectionSearchSpace
from optuna.search_space.intersection import _calculate as _intersection  # Optuna's (private) update of it
from optuna.trial import TrialState

from ..experiment import run_seed
from .tpe_kernels import compiled_mixture, compiled_parzen_kernels, compiled_truncnorm

__all__ = ["worker_id", "trial_slot", "TrialSeededSampler", "reclaim_stale", "Heartbeat", "StaleTrials",
           "JudgementLease"]


def _stat(pid: int) -> tuple[str, str] | None:
    """State and start time (clock ticks since boot) of process ``pid`` (Linux ``/proc``), or None."""
    try:
        with open(f"/proc/{pid}/stat", "rb") as f:
            fields = f.read().rsplit(b")", 1)[1].split()
        return fields[0].decode(), fields[19].decode()
    except (OSError, IndexError):
        return None


def _start_time(pid: int) -> str | None:
    st = _stat(pid)
    return None if st is None else st[1]


def worker_id() -> str:
    """``host:pid:start``: this process, told apart from a later one that reuses its pid."""
    return f"{socket.gethostname()}:{os.getpid()}:{_start_time(os.getpid()) or ''}"


def worker_is_gone(worker: str) -> bool:
    """Whether the process ``worker`` (:func:`worker_id`) ran on this host and exists no more.

    A worker of another host is never judged here (a database's heartbeats judge it).
    """
    host, _, rest = str(worker).partition(":")
    pid, _, start = rest.partition(":")
    if host != socket.gethostname() or not pid.isdigit():
        return False
    if int(pid) == os.getpid():  # this very process: a trial it left running before a restart of the loop
        return not start or start == _start_time(os.getpid())
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except PermissionError:
        return False
    now = _stat(int(pid))
    if now is not None and now[0] in ("Z", "X"):  # killed, not yet reaped by its parent
        return True
    return bool(start) and now is not None and now[1] != start


def trial_slot(study, trial) -> int:
    """The slot of ``trial`` (a FrozenTrial of ``study``): see the module docstring."""
    if "slot" in trial.user_attrs:
        return int(trial.user_attrs["slot"])
    failed = study.get_trials(deepcopy=False, states=(TrialState.FAIL,))
    return trial.number - sum(t.number < trial.number for t in failed)


class TrialSeededSampler(optuna.samplers.BaseSampler):
    """A sampler seeded afresh for each trial from ``(seed, slot)``.

    A TPE sampler is kept and its two random states seeded again (:func:`_reseed`: the state a
    new ``TPESampler(seed=...)`` starts from, so the draws are a fresh one's, without building
    one and its two entropy-seeded random states per trial); any other kind is made anew.

    Parameters
    ----------
    make : callable
        ``make(seed) -> sampler`` (:func:`~studies.tuning.trials.make_sampler` of the study's kind).
    seed : int
        The study's sampler seed.
    """

    def __init__(self, make, seed: int) -> None:
        self._make, self._seed = make, seed
        self._inner = _kept(make(seed))

    def before_trial(self, study, trial) -> None:
        seed = run_seed(self._seed, trial_slot(study, trial))
        if not _reseed(self._inner, seed):
            self._inner = _kept(self._make(seed))
        self._inner.before_trial(study, trial)

    def infer_relative_search_space(self, study, trial):
        return self._inner.infer_relative_search_space(study, trial)

    def sample_relative(self, study, trial, search_space):
        with compiled_truncnorm():  # Optuna's draw, its scalar loops compiled: the same bits
            return self._inner.sample_relative(study, trial, search_space)

    def sample_independent(self, study, trial, param_name, param_distribution):
        with compiled_truncnorm():
            return self._inner.sample_independent(study, trial, param_name, param_distribution)

    def after_trial(self, study, trial, state, values) -> None:
        self._inner.after_trial(study, trial, state, values)

    def reseed_rng(self) -> None:
        self._inner.reseed_rng()


def _kept(sampler):
    """``sampler``, a TPE sampler made cheaper without changing its draws: its intersection
    search space hands out a shallow copy of itself (the distributions hold only numbers and
    tuples; Optuna deep-copies it per trial), each finished trial's parameters in their internal
    representation are computed once (:func:`_internal_repr`), not once per later trial, and its
    Parzen estimators compute the kernels of all numerical parameters together
    (:class:`_ColumnsParzenEstimator`). Any other kind is returned as it is."""
    from optuna.samplers import TPESampler

    if type(sampler) is TPESampler and type(sampler._search_space) is IntersectionSearchSpace:
        sampler._search_space.__class__ = _ShallowIntersectionSearchSpace
        sampler._get_internal_repr = functools.partial(_internal_repr, sampler, {})
        if sampler._parzen_estimator_cls is _ParzenEstimator:
            sampler._parzen_estimator_cls = _ColumnsParzenEstimator
    return sampler


class _ShallowIntersectionSearchSpace(IntersectionSearchSpace):
    """Optuna's :class:`~optuna.search_space.IntersectionSearchSpace`, its result a shallow copy."""

    def calculate(self, study, use_cache: bool = False) -> dict:
        if self._study_id is None:
            self._study_id = study._study_id
        elif self._study_id != study._study_id:
            raise ValueError("`IntersectionSearchSpace` cannot handle multiple studies.")
        self._search_space, self._cached_trial_number = _intersection(
            study._get_trials(deepcopy=False, use_cache=use_cache), self._include_pruned, self._search_space,
            self._cached_trial_number)
        return {name: copy.copy(d) for name, d in sorted((self._search_space or {}).items(), key=lambda x: x[0])}


def _internal_repr(sampler, cache: dict, trials, search_space: dict, study) -> dict:
    """``TPESampler._get_internal_repr`` (the observations ``{name: array}`` of ``trials`` in
    ``search_space``) with a finished trial's row computed once per search space: a finished
    trial's parameters never change. ``cache`` holds the rows by trial id for one storage, study
    and search space (another empties it). Without categorical parameters every row is floats
    and the columns are made from one matrix (the same float64 arrays as one per column)."""
    space = tuple(search_space.items())
    if (cache.get("storage") is not study._storage or cache.get("study") != study._study_id
            or cache.get("space") != space):
        cache.clear()
        cache.update(storage=study._storage, study=study._study_id, space=space, rows={},
                     floats=not any(isinstance(d, CategoricalDistribution) for _, d in space))
    rows, names, found = cache["rows"], search_space.keys(), []
    for trial in trials:
        finished = trial.state in _FINISHED
        row = rows.get(trial._trial_id) if finished else None
        if row is None:
            params = sampler._get_params(trial, study)
            row = tuple(d.to_internal_repr(params[n]) for n, d in space) if names <= params.keys() else ()
            if finished:
                rows[trial._trial_id] = row
        if row:
            found.append(row)
    if found and cache["floats"]:
        matrix = np.array(found, dtype=float).T.copy()  # a contiguous row per parameter
        return {name: matrix[j] for j, (name, _) in enumerate(space)}
    columns = zip(*found) if found else ([] for _ in space)
    return {name: np.asarray(list(column)) for (name, _), column in zip(space, columns)}


_FINISHED = frozenset(s for s in TrialState if s.is_finished())


@functools.lru_cache(maxsize=8)
def _default_weights(n: int) -> np.ndarray:
    """Optuna's checked ``default_weights(n)``, read-only: a draw asks for the same two or three
    sizes as the last one (a pure function of ``n``: its ramp and flat part)."""
    w = _ParzenEstimator._call_weights_func(default_weights, n)
    w.flags.writeable = False
    return w


class _ColumnsParzenEstimator(_ParzenEstimator):
    """Optuna's Parzen estimator with the kernels of every numerical parameter computed together
    (:func:`_numerical_kernels`) instead of one parameter at a time: the same operations on the
    same numbers, element by element, so the same kernels; Optuna's default weights computed
    once per size; its mixture sampled and evaluated by
    :class:`~studies.tuning.tpe_kernels.CompiledMixture` (the same bits) where that may be used."""

    def __init__(self, observations, search_space, parameters, predetermined_weights=None) -> None:
        self._kernels, packed = _numerical_kernels(observations, search_space, parameters)
        super().__init__(observations, search_space, parameters, predetermined_weights)
        del self._kernels
        self._compiled = compiled_mixture(self._mixture_distribution, packed)

    @staticmethod
    def _call_weights_func(weights_func, n: int) -> np.ndarray:
        if weights_func is default_weights:  # Optuna's copies the array it is handed: read-only is safe
            return _default_weights(n)
        return _ParzenEstimator._call_weights_func(weights_func, n)

    def _calculate_distributions(self, observations, param_name, search_space, parameters):
        kernels = self._kernels.get(param_name)
        if kernels is None:
            return super()._calculate_distributions(observations, param_name, search_space, parameters)
        return kernels

    def sample(self, rng, size: int) -> dict:
        if self._compiled is None:
            return super().sample(rng, size)
        return self._untransform(self._compiled.sample(rng, size))

    def log_pdf(self, samples_dict: dict):
        if self._compiled is None:
            return super().log_pdf(samples_dict)
        return self._compiled.log_pdf(self._transform(samples_dict))


def _numerical_kernels(observations: dict, search_space: dict, parameters) -> tuple:
    """``({name: kernels}, packed)`` of the numerical parameters, the kernels as Optuna's
    ``_ParzenEstimator._calculate_numerical_distributions`` makes them one parameter at a time:
    the bounds widened by half a step, logarithms of the same column views of the same matrix,
    each column sorted by the same ``argsort``, the neighbour distances, the end-point rule, the
    clip to ``[(high - low) / min(100, n + 2), high - low]`` (or ``EPS``), the prior kernel
    appended (without a stepped parameter, compiled: :func:`~studies.tuning.tpe_kernels.compiled_parzen_kernels`).
    ``packed``: the compiled kernels in :class:`~studies.tuning.tpe_kernels.CompiledMixture`'s
    layout (the kernels' arrays are views of it), None from the NumPy path (a stepped parameter,
    or no compiled draw here). ``({}, None)`` (Optuna's path) without observations or numerical
    parameters."""
    names = [p for p, d in search_space.items() if not isinstance(d, CategoricalDistribution)]
    n = len(next(iter(observations.values()))) if observations else 0
    if not names or not n:
        return {}, None
    index = {p: i for i, p in enumerate(search_space)}
    if all(search_space[p].step is None for p in names):
        kernels = compiled_parzen_kernels([observations[p] for p in names], [search_space[p] for p in names],
                                          [index[p] for p in names], parameters.consider_endpoints,
                                          parameters.consider_magic_clip, EPS)
        if kernels is not None:
            mu_all, sigma_all, packed = kernels
            return {p: (_BatchedTruncLogNormDistributions if search_space[p].log else _BatchedTruncNormDistributions)(
                mu_all[j], sigma_all[j], search_space[p].low, search_space[p].high)
                for j, p in enumerate(names)}, packed
    columns = np.array([observations[p] for p in search_space]).T  # Optuna's matrix: its columns, its views
    m = len(names)
    mu, lows, highs = np.empty((n, m)), [], []
    for j, p in enumerate(names):
        d, column = search_space[p], columns[:, index[p]]
        low, high = d.low, d.high
        if d.step is not None:
            low -= d.step / 2
            high += d.step / 2
        if d.log:
            column, low, high = np.log(column), np.log(low), np.log(high)
        mu[:, j] = column
        lows.append(low)
        highs.append(high)
    order, every = np.argsort(mu, axis=0), np.arange(m)
    ends = np.empty((n + 2, m), dtype=float)
    ends[0], ends[-1] = lows, highs
    ends[1:-1] = mu[order, every]  # each column sorted
    sorted_sigmas = np.maximum(ends[1:-1] - ends[0:-2], ends[2:] - ends[1:-1])
    if not parameters.consider_endpoints and ends.shape[0] >= 4:
        sorted_sigmas[0] = ends[2] - ends[1]
        sorted_sigmas[-1] = ends[-2] - ends[-3]
    sigma = np.empty_like(sorted_sigmas)
    sigma[order, every] = sorted_sigmas  # back in observation order
    low, high = np.asarray(lows, dtype=float), np.asarray(highs, dtype=float)
    width = high - low
    floor = width / min(100.0, 1.0 + (n + 1)) if parameters.consider_magic_clip else np.full_like(width, EPS)
    mu_all, sigma_all = np.empty((m, n + 1)), np.empty((m, n + 1))  # a row per parameter
    mu_all[:, :n], mu_all[:, n] = mu.T, 0.5 * (low + high)  # the prior kernel last
    sigma_all[:, :n], sigma_all[:, n] = np.clip(sigma, floor, width).T, width
    out = {}
    for j, p in enumerate(names):
        d, m_, s = search_space[p], mu_all[j], sigma_all[j]
        if d.step is None:
            out[p] = (_BatchedTruncLogNormDistributions if d.log else _BatchedTruncNormDistributions)(
                m_, s, d.low, d.high)
        else:
            out[p] = (_BatchedDiscreteTruncLogNormDistributions if d.log else _BatchedDiscreteTruncNormDistributions)(
                m_, s, d.low, d.high, d.step)
    # no packing for the compiled mixture here: this path runs only where it is off (a stepped
    # parameter, or the check failed and compiled_mixture gives None)
    return out, None


def _reseed(sampler, seed: int) -> bool:
    """Seed a TPE sampler's random states (its own and its start-up random sampler's) as
    ``TPESampler(seed=seed)`` seeds them; False (nothing done) for any other kind.

    A TPE sampler holds nothing else that a trial changes but its intersection search space,
    which a fresh one would recompute to the same over all trials (~0.7 ms per trial at 60
    trials) and the kept one updates from the trials finished since: the draws are a fresh one's.
    """
    from optuna.samplers import TPESampler

    if type(sampler) is not TPESampler:
        return False
    sampler._rng.rng.seed(seed)
    sampler._random_sampler._rng.rng.seed(seed)
    return True


class StaleTrials:
    """The heartbeat-stale trial callback of a database storage: keeps the trials this process failed."""

    def __init__(self) -> None:
        self.found = []

    def __call__(self, study, trial) -> None:
        self.found.append(trial)


def _unclaimed(trial, after: float, now) -> bool:
    """A running trial that no worker ever signed (its worker died between asking it and writing
    its ``worker`` attribute, milliseconds) and that started more than ``after`` seconds ago."""
    start = trial.datetime_start
    return "worker" not in trial.user_attrs and start is not None and (now - start).total_seconds() > after


def reclaim_stale(study, storage, names, *, unclaimed_after: float | None = None) -> list:
    """Fail every running trial of ``study`` whose worker is gone; enqueue its parameters again.

    Parameters
    ----------
    study : optuna.Study
    storage : optuna storage
        The study's storage (a database's heartbeats are read when it has them).
    names : collection of str
        The space's parameter names: a trial that holds them all is re-run with them, one that
        died while suggesting has its slot drawn again.
    unclaimed_after : float, optional
        Seconds after which a running trial without a ``worker`` attribute (its worker died
        right after asking it: no pid to look up, no heartbeat yet) is taken as orphaned;
        default the database's grace period, or :data:`~studies.tuning.storage.GRACE_PERIOD`.

    Returns
    -------
    list of (int, int, str, bool)
        ``(number, slot, worker, re-run)`` of every trial this call failed (another worker
        failing it first is not counted here).
    """
    from optuna.storages import fail_stale_trials
    from optuna.storages._heartbeat import is_heartbeat_enabled

    failed = []
    notes = getattr(storage, "heartbeat_stale_trial_callback", getattr(storage, "failed_trial_callback", None))
    if is_heartbeat_enabled(storage) and isinstance(notes, StaleTrials):  # a database opened by open_storage
        notes.found.clear()
        import warnings

        with warnings.catch_warnings():  # "experimental" since Optuna 2.9
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            fail_stale_trials(study)  # Optuna's: only the trials this process managed to fail are reported
        failed += notes.found
    import datetime

    from .storage import GRACE_PERIOD

    if unclaimed_after is None:
        unclaimed_after = getattr(storage, "grace_period", None) or GRACE_PERIOD
    now = datetime.datetime.now()
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        if worker_is_gone(t.user_attrs.get("worker", "")) or _unclaimed(t, unclaimed_after, now):
            try:
                storage.set_trial_state_values(t._trial_id, TrialState.FAIL)
            except optuna.exceptions.UpdateFinishedTrialError:  # another worker failed (or finished) it first
                continue
            failed.append(t)
    out = []
    for t in failed:
        slot = trial_slot(study, t) if "slot" not in t.user_attrs else int(t.user_attrs["slot"])
        rerun = set(t.params) == set(names)
        # its slot is queued again, so the slots of later trials stay put: with its parameters when
        # it had drawn them all, with those it was enqueued with (the defaults), else drawn anew
        if rerun:
            params, attrs = dict(t.params), {"slot": slot, "rerun_of": t.number}
        else:
            params, attrs = dict(t.system_attrs.get("fixed_params", {})), {"slot": slot, "redraw_of": t.number}
        if t.user_attrs.get("default"):
            attrs["default"] = True
        study.enqueue_trial(params, user_attrs=attrs)
        out.append((t.number, slot, str(t.user_attrs.get("worker", "unknown")), rerun))
    return out


class Heartbeat:
    """A thread recording a database trial's heartbeat every interval while it is evaluated
    (a context manager; nothing for a storage without heartbeats)."""

    def __init__(self, storage, trial_id: int) -> None:
        from optuna.storages._heartbeat import is_heartbeat_enabled

        self._storage, self._trial_id = storage, trial_id
        self._on = is_heartbeat_enabled(storage)
        self._stop = threading.Event()
        self._thread = None

    def __enter__(self):
        if self._on:
            self._storage.record_heartbeat(self._trial_id)
            interval = self._storage.get_heartbeat_interval()

            def beat():
                while not self._stop.wait(interval):
                    self._storage.record_heartbeat(self._trial_id)

            self._thread = threading.Thread(target=beat, name="trial-heartbeat", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join()


class JudgementLease:
    """The right to judge a tuning that several workers completed: one holder at a time, taken
    over by a survivor when its holder dies.

    The lease is a study of generation ``k``, ``<base>-g<k>``, in ``storage``: creating a study
    that exists fails in every storage for all but one process, so one worker holds generation
    ``k``. Its holder signs it (``claimer``: :func:`worker_id`) and beats (``beat``: the time,
    every ``interval`` s, from a thread); when it has written the results it marks it ``judged``.
    A worker that finds generation ``k`` held waits (polling every ``poll`` s) until it is judged
    (then it does not judge) or its holder is gone, and then claims generation ``k + 1``. Gone
    means: on this host, the process no longer exists (pid and start time); on any host, no beat
    for ``grace`` s; a holder that gave up (an error) marks it ``abandoned``; a generation never
    signed (its creator died between creating and signing it) is gone once seen unsigned for
    ``grace`` s.

    Parameters
    ----------
    storage : optuna storage
    base : str
        The lease's study name without its generation.
    poll, interval, grace : float
        Seconds (defaults: 0.5, :data:`~studies.tuning.storage.HEARTBEAT_INTERVAL`,
        :data:`~studies.tuning.storage.GRACE_PERIOD`).
    say : callable, optional
        ``say(message)`` once when this worker starts waiting, and when it takes a lease over.
    """

    def __init__(self, storage, base: str, *, poll: float = 0.5, interval: float | None = None,
                 grace: float | None = None, say=None) -> None:
        from .storage import GRACE_PERIOD, HEARTBEAT_INTERVAL

        self._storage, self._base, self._poll, self._say = storage, base, poll, say
        self._interval = HEARTBEAT_INTERVAL if interval is None else interval
        self._grace = GRACE_PERIOD if grace is None else grace
        self._study_id = None
        self._stop = threading.Event()
        self._thread = None
        self.generation = None

    def acquire(self) -> bool:
        """Wait until this process holds the lease (True) or another worker's judgement is written (False)."""
        import time

        k, said = 0, False
        while True:
            name = f"{self._base}-g{k}"
            try:
                sid = self._storage.create_new_study([optuna.study.StudyDirection.MINIMIZE], name)
            except optuna.exceptions.DuplicatedStudyError:
                sid = self._storage.get_study_id_from_name(name)
            else:
                self._storage.set_study_user_attr(sid, "claimer", worker_id())
                self._storage.set_study_user_attr(sid, "beat", time.time())
                self._study_id, self.generation = sid, k
                self._thread = threading.Thread(target=self._beat, name="judgement-lease", daemon=True)
                self._thread.start()
                if k and self._say:
                    self._say(f"the worker judging this tuning died (lease {k - 1}): judging it here")
                return True
            unsigned_since = None
            while True:
                attrs = self._storage.get_study_user_attrs(sid)
                if attrs.get("judged"):
                    return False
                claimer = attrs.get("claimer")
                now = time.time()
                if claimer is None:
                    unsigned_since = unsigned_since or now
                    gone = now - unsigned_since > self._grace
                else:
                    gone = (attrs.get("abandoned") or worker_is_gone(claimer)
                            or now - float(attrs.get("beat", 0.0)) > self._grace)
                if gone:
                    break
                if not said and self._say:
                    self._say(f"the judgement is claimed by worker {claimer or 'unknown'}: waiting for it to "
                              "write the results (taken over here if it dies)")
                    said = True
                time.sleep(self._poll)
            k += 1

    def _beat(self) -> None:
        import time

        while not self._stop.wait(self._interval):
            self._storage.set_study_user_attr(self._study_id, "beat", time.time())

    def _end(self, attr: str) -> None:
        if self._study_id is None:
            return
        self._stop.set()
        if self._thread is not None:
            self._thread.join()
        self._storage.set_study_user_attr(self._study_id, attr, True)
        self._study_id = None

    def done(self) -> None:
        """The results are written: the waiting workers end without judging."""
        self._end("judged")

    def release(self) -> None:
        """Give the lease up without judging (an error): a waiting worker takes it over at once.
        Nothing after :meth:`done`."""
        self._end("abandoned")
