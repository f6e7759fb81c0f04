"""One tuning protocol for every controller: same optimizer, same budget, same draws, same objective.

A :class:`Tuning` tunes each listed controller over its declared search space
(:attr:`controllers.base.Controller.search_space`) with Optuna, one Optuna study per
(controller, sampler seed, mode):

- every trial is one campaign (:func:`studies.run.pipeline.execute_campaign`) of the trial's
  gains on the *training* draws (:class:`DrawSpec`: scenarios x Latin-hypercube parameter
  draws x disturbance seeds), so every controller gets the same closed-loop evaluations
  (``trials x training runs``) on the same plants and disturbances;
- the trial's value is the :class:`Objective` (a weighted sum of metric means plus
  penalties; a failed run gives the worst value), and every metric mean is logged on the
  trial (``user_attrs``), not only the objective;
- the multi-objective mode (NSGA-II) minimizes a tracking metric and chattering with the
  same budget; :func:`pareto_front` and :func:`hypervolume_2d` read the fronts.

Storage is Optuna's RDB storage (SQLite ``tuning.db`` in the output folder by default, any
SQLAlchemy URL such as ``postgresql://user@host/db`` to share one tuning between machines).
Trials are numbered by *slot* (the count of completed trials when a trial is asked), and
the sampler is re-seeded from ``(seed, slot)`` before each ask, so a tuning killed at any
point and restarted ends with the planned number of trials, none duplicated (a trial whose
worker died is re-evaluated with its stored parameters) and, with one worker, the same
trials as an uninterrupted run.

The held-out judgement (:func:`heldout_campaign`, :func:`heldout_table`) runs the tuned and
the default gains on draws the tuner never saw (:func:`check_disjoint` checks it).
"""

from __future__ import annotations

import math
import os
import socket
from dataclasses import dataclass, field, replace

import numpy as np

from ..experiment.campaign import Campaign, check_metrics
from ..experiment.config import config_hash
from ..experiment.specs import ControllerSpec, ParameterRange, check_integer, run_seed

__all__ = ["Objective", "DrawSpec", "Tuning", "SAMPLERS", "MO_SAMPLERS", "tuning_space", "make_sampler",
           "evaluate_gains", "run_trials", "study_name", "open_storage", "trials_table", "best_trials",
           "pareto_front", "hypervolume_2d", "front_dominance", "check_disjoint",
           "heldout_table", "kendall_tau", "TUNED_SUFFIX"]

#: Single-objective samplers (Optuna's TPE and CMA-ES).
SAMPLERS = ("tpe", "cmaes")
#: Multi-objective samplers (Optuna's NSGA-II).
MO_SAMPLERS = ("nsga2",)
#: Label suffix of a tuned controller in a held-out campaign: ``pid-tuned-s0``.
TUNED_SUFFIX = "-tuned"
_STATES_DONE = ("COMPLETE",)


@dataclass(frozen=True, kw_only=True)
class Objective:
    """What a trial minimizes: ``sum_m w_m mean(m)`` plus penalties.

    Parameters
    ----------
    terms : dict
        Metric name (:data:`studies.metrics.METRICS`) -> weight (> 0), each applied to the
        metric's mean over the training runs. Default: MSE [m^2] plus ``1e-8`` x chattering
        energy [N^2/s] (PID's default chattering 4.6e5 N^2/s then weighs 0.005, a bang-bang
        NN-SMC's 1.8e8 weighs 1.8 against an MSE of 0.06 m^2).
    saturation_limit : float
        Allowed mean saturation fraction in ``[0, 1]``; beyond it the excess is penalized.
    saturation_penalty : float
        Penalty per unit of saturation fraction beyond the limit (>= 0).
    tip_bound : float, optional
        Bound on the peak tip deflection [m] (``tip_peak`` of every run); ``None``: no bound.
    tip_penalty : float
        Penalty per metre of the worst run's excess over ``tip_bound`` (>= 0).
    worst : float
        Value of a trial with a failed (diverged) run or a non-finite metric (> 0).
    pareto : tuple of 2 str
        The multi-objective mode's metrics: a tracking metric and an input-activity one.
    """

    terms: dict = field(default_factory=lambda: {"mse": 1.0, "chattering_energy": 1e-8})
    saturation_limit: float = 0.1
    saturation_penalty: float = 1.0
    tip_bound: float | None = None
    tip_penalty: float = 1.0
    worst: float = 1e3
    pareto: tuple = ("mse", "chattering_energy")

    def __post_init__(self):
        terms = dict(self.terms)
        if not terms:
            raise ValueError("Objective.terms = {} is not allowed: name at least one metric")
        check_metrics(list(terms))
        for m, w in terms.items():
            if isinstance(w, bool) or not isinstance(w, (int, float)) or not (math.isfinite(w) and w > 0):
                raise ValueError(f"Objective.terms[{m!r}] = {w!r} is not allowed: must be a finite weight > 0")
        object.__setattr__(self, "terms", terms)
        if not (0 <= self.saturation_limit <= 1):
            raise ValueError(f"Objective.saturation_limit = {self.saturation_limit!r} is not allowed: must be in [0, 1]")
        for name in ("saturation_penalty", "tip_penalty"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0):
                raise ValueError(f"Objective.{name} = {v!r} is not allowed: must be finite and >= 0")
        if self.tip_bound is not None and not (math.isfinite(self.tip_bound) and self.tip_bound > 0):
            raise ValueError(f"Objective.tip_bound = {self.tip_bound!r} is not allowed: must be > 0 [m] or None")
        if not (math.isfinite(self.worst) and self.worst > 0):
            raise ValueError(f"Objective.worst = {self.worst!r} is not allowed: must be finite and > 0")
        pareto = tuple(self.pareto)
        if len(pareto) != 2 or pareto[0] == pareto[1]:
            raise ValueError(f"Objective.pareto = {pareto!r} is not allowed: must name two different metrics")
        check_metrics(pareto)
        object.__setattr__(self, "pareto", pareto)

    @property
    def metrics(self) -> tuple:
        """Every metric the objective reads (terms, penalties, Pareto metrics), in a stable order."""
        names = list(self.terms) + ["saturation_fraction", "tip_peak"] + list(self.pareto)
        return tuple(dict.fromkeys(names))

    def summarize(self, runs) -> dict:
        """Means of every metric over ``runs`` (a campaign's rows), plus ``tip_peak_max``,
        ``failed`` (runs not ``ok`` or with a non-finite objective metric) and ``evaluations``."""
        out = {"evaluations": int(len(runs))}
        bad = runs["status"] != "ok"
        for m in self.metrics:
            v = runs[m].to_numpy(dtype=float)
            bad = bad | ~np.isfinite(v)
            out[m] = float(np.mean(v)) if np.all(np.isfinite(v)) else math.inf
        out["tip_peak_max"] = float(np.max(runs["tip_peak"].to_numpy(dtype=float)))
        out["failed"] = int(bad.sum())
        return out

    def penalty(self, summary: dict) -> float:
        """Saturation and tip-bound penalties of a summary (:meth:`summarize`)."""
        p = self.saturation_penalty * max(0.0, summary["saturation_fraction"] - self.saturation_limit)
        if self.tip_bound is not None:
            p += self.tip_penalty * max(0.0, summary["tip_peak_max"] - self.tip_bound)
        return p

    def value(self, summary: dict) -> float:
        """The scalar objective of a summary (``worst`` when a run failed)."""
        if summary["failed"]:
            return self.worst
        v = sum(w * summary[m] for m, w in self.terms.items()) + self.penalty(summary)
        return min(float(v), self.worst) if math.isfinite(v) else self.worst

    def values(self, summary: dict) -> tuple:
        """The two objectives of the multi-objective mode: the tracking metric plus the
        penalties, and the activity metric (``(worst, worst)`` when a run failed)."""
        if summary["failed"]:
            return (self.worst, self.worst)
        a, b = self.pareto
        return (float(summary[a] + self.penalty(summary)), float(summary[b]))

    def to_config(self) -> dict:
        return {"terms": dict(self.terms), "saturation_limit": self.saturation_limit,
                "saturation_penalty": self.saturation_penalty, "tip_bound": self.tip_bound,
                "tip_penalty": self.tip_penalty, "worst": self.worst, "pareto": list(self.pareto)}


@dataclass(frozen=True, kw_only=True)
class DrawSpec:
    """A set of draws: scenarios x Latin-hypercube parameter draws x disturbance seeds.

    Parameters
    ----------
    scenarios : tuple of str
        Scenario names.
    draws : int
        Draws per scenario (>= 1).
    seed : int
        Campaign seed: the parameter draws and the run seeds derive from it.
    parameters : tuple of ParameterRange
        Uncertain parameters.
    duration : float, optional
        Run length [s] overriding the scenarios'.
    plant : dict
        :class:`~ocp_crane.CraneParams` overrides.
    """

    scenarios: tuple
    draws: int
    seed: int
    parameters: tuple = ()
    duration: float | None = None
    plant: dict = field(default_factory=dict)

    def __post_init__(self):
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "parameters", tuple(self.parameters))
        check_integer("DrawSpec", "draws", self.draws, 1)
        check_integer("DrawSpec", "seed", self.seed, 0)

    @property
    def n_runs(self) -> int:
        """Closed loops per controller: scenarios x draws."""
        return len(self.scenarios) * self.draws

    def campaign(self, name: str, controllers, metrics, *, chunk_size: int | None = None) -> Campaign:
        """The campaign of ``controllers`` (ControllerSpecs) on these draws."""
        return Campaign(name=name, controllers=tuple(controllers), scenarios=self.scenarios,
                        parameters=self.parameters, draws=self.draws, seed=self.seed, plant=self.plant,
                        duration=self.duration, metrics=tuple(metrics),
                        chunk_size=chunk_size or self.draws)

    def to_config(self) -> dict:
        return {"scenarios": list(self.scenarios), "draws": self.draws, "seed": self.seed,
                "parameters": [{"name": p.name, "low": p.low, "high": p.high, "scale": p.scale}
                               for p in self.parameters],
                "duration": self.duration, "plant": dict(self.plant)}

    @classmethod
    def from_config(cls, c: dict) -> "DrawSpec":
        c = dict(c)
        c["parameters"] = tuple(ParameterRange(**p) for p in c.get("parameters", ()))
        return cls(**c)


def tuning_space(controller: str, overrides: dict | None = None):
    """The search space of registry controller ``controller``, with bound overrides.

    Parameters
    ----------
    controller : str
    overrides : dict, optional
        Tunable name -> ``{"low", "high", "log", "integer"}`` (any subset), replacing the
        declared values.

    Raises
    ------
    ValueError
        A controller without a search space, an unknown tunable, or bad bounds.
    """
    from controllers import controller_class
    from controllers.search import Tunable

    space = controller_class(controller).search_space
    if space is None:
        raise ValueError(f"controller {controller!r} declares no search space: it cannot be tuned")
    if not overrides:
        return space
    tun = []
    for name in overrides:
        space.tunable(name)  # unknown name -> SearchSpaceError
    for t in space.tunables:
        o = overrides.get(t.name)
        tun.append(t if o is None else Tunable(t.name, o.get("low", t.low), o.get("high", t.high),
                                               log=o.get("log", t.log), integer=o.get("integer", t.integer),
                                               unit=t.unit))
    return replace(space, tunables=tuple(tun))


@dataclass(frozen=True, kw_only=True)
class Tuning:
    """A tuning protocol (see the module docstring).

    Parameters
    ----------
    name : str
    controllers : tuple of str
        Registry names with a search space.
    training, heldout : DrawSpec
        The draws the tuner sees, and the draws it is judged on (no common seed or
        parameter draw, at least one scenario the training lacks: :func:`check_disjoint`).
    objective : Objective
    sampler : {"tpe", "cmaes"}
    trials : int
        Trials per (controller, seed), >= 1 (each ``training.n_runs`` closed loops).
    seeds : tuple of int
        Sampler seeds (several: rank stability).
    multi_objective : bool
        Also run the NSGA-II tuning on :attr:`Objective.pareto` with the same budget.
    population : int
        NSGA-II population size (>= 2).
    spaces : dict
        Controller -> tunable bound overrides (:func:`tuning_space`).
    reference : tuple of 2 float, optional
        Common hypervolume reference point; default: 1.1 x the largest front values.
    claims : tuple of Claim
        Claims to re-judge with tuned controllers on the held-out draws.
    """

    name: str
    controllers: tuple
    training: DrawSpec
    heldout: DrawSpec
    objective: Objective = field(default_factory=Objective)
    sampler: str = "tpe"
    trials: int = 60
    seeds: tuple = (0,)
    multi_objective: bool = False
    population: int = 10
    spaces: dict = field(default_factory=dict)
    reference: tuple | None = None
    claims: tuple = ()

    def __post_init__(self):
        object.__setattr__(self, "controllers", tuple(self.controllers))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        if not self.controllers or len(set(self.controllers)) != len(self.controllers):
            raise ValueError(f"Tuning.controllers = {self.controllers!r} is not allowed: must be unique, at least one")
        for c in self.controllers:
            tuning_space(c, self.spaces.get(c))
        if self.sampler not in SAMPLERS:
            raise ValueError(f"Tuning.sampler = {self.sampler!r} is not allowed: must be one of {SAMPLERS}")
        check_integer("Tuning", "trials", self.trials, 1)
        check_integer("Tuning", "population", self.population, 2)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError(f"Tuning.seeds = {self.seeds!r} is not allowed: must be unique integers >= 0")
        check_disjoint(self.training_campaign(), self.heldout_campaign({}))

    def space(self, controller: str):
        """The search space ``controller`` is tuned over."""
        return tuning_space(controller, self.spaces.get(controller))

    def training_campaign(self, controller: str = "pid", gains: dict | None = None) -> Campaign:
        """The campaign of one trial: ``controller`` with ``gains`` on the training draws."""
        return self.training.campaign(f"{self.name}-train", (ControllerSpec(controller, gains=gains or {}),),
                                      self.objective.metrics)

    def heldout_campaign(self, tuned: dict) -> Campaign:
        """Every controller with its defaults and its tuned gains on the held-out draws.

        ``tuned`` maps a label (``pid-tuned-s0``) to ``(controller, gains)``.
        """
        from ..experiment.campaign import DEFAULT_METRICS

        specs = [ControllerSpec(c) for c in self.controllers]
        specs += [ControllerSpec(c, label=label, gains=g) for label, (c, g) in tuned.items()]
        metrics = tuple(dict.fromkeys(DEFAULT_METRICS + self.objective.metrics))
        return self.heldout.campaign(f"{self.name}-heldout", specs, metrics)

    def to_config(self, *, with_trials: bool = True) -> dict:
        c = {"name": self.name, "controllers": list(self.controllers), "training": self.training.to_config(),
             "heldout": self.heldout.to_config(), "objective": self.objective.to_config(),
             "sampler": self.sampler, "seeds": list(self.seeds), "multi_objective": self.multi_objective,
             "population": self.population, "spaces": {k: dict(v) for k, v in self.spaces.items()},
             "reference": None if self.reference is None else list(self.reference),
             "claims": [vars(cl) for cl in self.claims]}
        if with_trials:
            c["trials"] = self.trials
        return c

    @classmethod
    def from_config(cls, c: dict) -> "Tuning":
        from ..experiment.claims import Claim

        c = dict(c)
        c["training"] = DrawSpec.from_config(c["training"])
        c["heldout"] = DrawSpec.from_config(c["heldout"])
        c["objective"] = Objective(**{**c["objective"], "pareto": tuple(c["objective"]["pareto"])})
        c["claims"] = tuple(Claim(**cl) for cl in c.get("claims", ()))
        if c.get("reference") is not None:
            c["reference"] = tuple(c["reference"])
        return cls(**c)

    @property
    def config_hash(self) -> str:
        """SHA-256 of the whole configuration (the tuned-gains files are named with it)."""
        return config_hash(self.to_config())

    @property
    def study_key(self) -> str:
        """Hash of the configuration without the trial count: more trials resume the same studies."""
        return config_hash(self.to_config(with_trials=False))[:12]

    def jobs(self) -> list[tuple[str, int, str]]:
        """``(controller, seed, mode)`` of every Optuna study, mode ``"single"`` or ``"pareto"``."""
        modes = ("single", "pareto") if self.multi_objective else ("single",)
        return [(c, s, m) for m in modes for s in self.seeds for c in self.controllers]


# -- the trial loop -------------------------------------------------------------------
def make_sampler(kind: str, seed: int, *, population: int = 10):
    """An Optuna sampler: ``"tpe"``, ``"cmaes"`` or ``"nsga2"``, seeded."""
    import optuna

    if kind == "tpe":
        return optuna.samplers.TPESampler(seed=seed, n_startup_trials=10)
    if kind == "cmaes":
        import warnings

        with warnings.catch_warnings():
            warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
            return optuna.samplers.CmaEsSampler(seed=seed, n_startup_trials=1, warn_independent_sampling=False)
    if kind == "nsga2":
        return optuna.samplers.NSGAIISampler(seed=seed, population_size=population)
    raise ValueError(f"sampler = {kind!r} is not allowed: must be one of {SAMPLERS + MO_SAMPLERS}")


def open_storage(url: str):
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
    return optuna.storages.RDBStorage(url, engine_kwargs=kw)


def study_name(tuning: Tuning, controller: str, seed: int, mode: str) -> str:
    """Name of the Optuna study of one (controller, seed, mode)."""
    return f"{tuning.name}-{tuning.study_key}-{controller}-{mode}-s{seed}"


def _suggest(trial, space) -> dict:
    values = {}
    for t in space.tunables:
        if t.integer:
            values[t.name] = trial.suggest_int(t.name, int(t.low), int(t.high), log=t.log)
        else:
            values[t.name] = trial.suggest_float(t.name, t.low, t.high, log=t.log)
    return values


def evaluate_gains(tuning: Tuning, controller: str, gains: dict, *, executor=None) -> dict:
    """Summary (:meth:`Objective.summarize`) of ``controller`` with ``gains`` on the training draws."""
    from ..run.pipeline import execute_campaign

    runs = execute_campaign(tuning.training_campaign(controller, gains), executor=executor).runs
    return tuning.objective.summarize(runs)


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
        ``evaluate(controller, gains_dict) -> summary`` (default :func:`evaluate_gains`, the
        closed loops); a test injects a known function here.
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
    evaluate = evaluate or (lambda c, g: evaluate_gains(tuning, c, g, executor=executor))
    storage = open_storage(storage) if isinstance(storage, str) else storage
    directions = ["minimize", "minimize"] if mode == "pareto" else ["minimize"]
    kind = "nsga2" if mode == "pareto" else tuning.sampler
    name = study_name(tuning, controller, seed, mode)
    study = optuna.create_study(study_name=name, storage=storage, directions=directions, load_if_exists=True)
    study.set_user_attr("evaluations_per_trial", tuning.training.n_runs)
    study.set_user_attr("controller", controller)
    State = optuna.trial.TrialState

    def finish(trial_id, number, values):
        summary = evaluate(controller, space.gains_dict(values) if values is not None else {})
        for key, v in summary.items():
            storage.set_trial_user_attr(trial_id, key, v)
        objective = tuning.objective.values(summary) if mode == "pareto" else tuning.objective.value(summary)
        study.tell(number, objective)

    # a trial whose worker died: re-evaluate it with its stored parameters (no trial lost)
    for t in study.get_trials(deepcopy=False, states=(State.RUNNING,)):
        if _is_stale(t):
            if set(t.params) == set(space.names):
                storage.set_trial_user_attr(t._trial_id, "worker", _worker_id())
                finish(t._trial_id, t.number, space.check(dict(t.params)))
            else:  # died while suggesting: nothing evaluated, its slot is asked again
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
            for key, v in {"evaluations": tuning.training.n_runs, "failed": -1}.items():
                trial.set_user_attr(key, v)
            w = tuning.objective.worst
            study.tell(trial, (w, w) if mode == "pareto" else w)
        else:
            finish(trial._trial_id, trial.number, values)
        new += 1
    return study


# -- reading a tuning ---------------------------------------------------------------------
def trials_table(tuning: Tuning, storage):
    """Every trial of every study: controller, seed, mode, number, slot, state, value(s),
    evaluations, parameters (``param_<name>``) and logged metrics. pandas DataFrame."""
    import optuna
    import pandas as pd

    storage = open_storage(storage) if isinstance(storage, str) else storage
    known = {s.study_name for s in optuna.get_all_study_summaries(storage, include_best_trial=False)}
    rows = []
    for controller, seed, mode in tuning.jobs():
        name = study_name(tuning, controller, seed, mode)
        if name not in known:
            continue
        study = optuna.load_study(study_name=name, storage=storage)
        for t in study.get_trials(deepcopy=False):
            row = {"controller": controller, "seed": seed, "mode": mode, "number": t.number,
                   "slot": t.user_attrs.get("slot"), "state": t.state.name}
            vals = t.values or [math.nan] * (2 if mode == "pareto" else 1)
            if mode == "pareto":
                row["value"], row["value2"] = vals
            else:
                row["value"], row["value2"] = vals[0], math.nan
            row.update({f"param_{k}": v for k, v in t.params.items()})
            row.update({k: v for k, v in t.user_attrs.items() if k not in ("worker", "slot")})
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


# -- held-out judgement ---------------------------------------------------------------------
def check_disjoint(training: Campaign, heldout: Campaign) -> None:
    """Raise ``ValueError`` unless the held-out draws share no run seed and no parameter draw
    with the training draws, and hold at least one scenario the training lacks.

    Checked on the drawn values themselves (the run seeds of every scenario and the rows of
    the parameter tables), not on the campaign seeds.
    """
    train_seeds = {s for sc in training.scenario_names for s in training.run_seeds(sc)}
    held_seeds = {s for sc in heldout.scenario_names for s in heldout.run_seeds(sc)}
    common = train_seeds & held_seeds
    if common:
        raise ValueError(f"the held-out draws share {len(common)} run seed(s) with the training draws "
                         f"(e.g. {min(common)}): give [heldout] another seed")
    if not training.parameters or not heldout.parameters:
        raise ValueError("the held-out draws need uncertain parameters in both training and held-out "
                         "(declare [parameters]): else every draw is the same nominal plant")
    rows = {tuple(r) for r in training.parameter_table()}
    shared = [r for r in heldout.parameter_table() if tuple(r) in rows]
    if shared:
        raise ValueError(f"the held-out draws share {len(shared)} parameter draw(s) with the training draws: "
                         "give [heldout] another seed")
    left_out = set(heldout.scenario_names) - set(training.scenario_names)
    if not left_out:
        raise ValueError(f"the held-out scenarios {list(heldout.scenario_names)} are all in the training: "
                         "hold at least one scenario type out")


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

    from .statistics import compare_controllers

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
