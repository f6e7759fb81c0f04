"""What a tuning is: its objective, its training and held-out draws, its controllers and budget.

A :class:`Tuning` says what :mod:`studies.tuning.trials` runs (and nothing runs here): every
listed controller tuned over its declared search space (:func:`tuning_space`) by one sampler
with ``trials`` trials per sampler seed, each trial one campaign on the *training* draws
(:class:`DrawSpec`), judged by one :class:`Objective`; then judged on the *held-out* draws,
which :func:`check_disjoint` proves share no run seed and no parameter draw with the training
ones, and hold a scenario type the training lacks.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from ocp_crane.checks import integer

from ..experiment import (DEFAULT_METRICS, INFORMATION_SETTINGS, MAX_DRAWS, Campaign, Claim, ControllerSpec,
                          ParameterRange, check_metrics, config_hash, run_seed)

__all__ = ["Tuning", "DrawSpec", "Objective", "Convergence"]

#: Single-objective samplers (Optuna's TPE and CMA-ES).
SAMPLERS = ("tpe", "cmaes")
#: Multi-objective samplers (Optuna's NSGA-II).
MO_SAMPLERS = ("nsga2",)
#: Label suffix of a tuned controller in a held-out campaign: ``pid-tuned-s0``.
TUNED_SUFFIX = "-tuned"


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
        ``failed`` (runs whose outcome is not ``ok`` or with a non-finite objective metric) and
        ``evaluations``."""
        out = {"evaluations": int(len(runs))}
        bad = runs["outcome"] != "ok"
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
        """The objective as a plain dict (hashed with the tuning)."""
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
    outside : float
        Fraction of the draws (per scenario, rounded) drawn from the box widened by ``widen``
        instead of the parameters' own box, in [0, 1) (held-out draws that extrapolate; 0:
        none, the behaviour of a file that does not ask).
    widen : float
        Factor (> 1) on the width of every parameter range about its centre (of its log for a
        log range) for the ``outside`` draws; a bound the plant refuses is pulled back to the
        farthest one it accepts (:func:`widened_range`).
    """

    scenarios: tuple
    draws: int
    seed: int
    parameters: tuple = ()
    duration: float | None = None
    plant: dict = field(default_factory=dict)
    outside: float = 0.0
    widen: float = 2.0

    def __post_init__(self):
        object.__setattr__(self, "scenarios", tuple(self.scenarios))
        object.__setattr__(self, "parameters", tuple(self.parameters))
        integer("DrawSpec", "draws", self.draws, 1, MAX_DRAWS)
        integer("DrawSpec", "seed", self.seed, 0, 2**63 - 1)
        if isinstance(self.outside, bool) or not (isinstance(self.outside, (int, float)) and 0 <= self.outside < 1):
            raise ValueError(f"DrawSpec.outside = {self.outside!r} is not allowed: must be in [0, 1)")
        if isinstance(self.widen, bool) or not (isinstance(self.widen, (int, float)) and math.isfinite(self.widen)
                                                and self.widen > 1):
            raise ValueError(f"DrawSpec.widen = {self.widen!r} is not allowed: must be a finite factor > 1")
        if self.outside > 0 and (not self.parameters or self.n_outside in (0, self.draws)):
            raise ValueError(f"DrawSpec.outside = {self.outside!r} is not allowed with {self.draws} draws"
                             f"{'' if self.parameters else ' and no uncertain parameters'}: it must leave at least "
                             "one draw inside the box and take at least one outside")

    @property
    def n_outside(self) -> int:
        """Draws per scenario from the widened box."""
        return int(round(self.outside * self.draws))

    @property
    def n_runs(self) -> int:
        """Closed loops per controller: scenarios x draws."""
        return len(self.scenarios) * self.draws

    def widened(self) -> "DrawSpec | None":
        """The draws from the widened box (``n_outside`` per scenario, their own seed), or None."""
        if self.n_outside == 0:
            return None
        return replace(self, draws=self.n_outside, seed=run_seed(self.seed, 2**20), outside=0.0,
                       parameters=tuple(widened_range(p, self.widen) for p in self.parameters))

    def inside(self) -> "DrawSpec":
        """The draws from the parameters' own box (all of them without ``outside``)."""
        return self if self.n_outside == 0 else replace(self, draws=self.draws - self.n_outside, outside=0.0)

    def campaign(self, name: str, controllers, metrics, *, chunk_size: int | None = None,
                 information: str = "preview") -> Campaign:
        """The campaign of ``controllers`` (ControllerSpecs) on these draws, in the information
        setting ``information`` (:attr:`Campaign.information <studies.experiment.campaign.Campaign>`)."""
        return Campaign(name=name, controllers=tuple(controllers), scenarios=self.scenarios,
                        parameters=self.parameters, draws=self.draws, seed=self.seed, plant=self.plant,
                        duration=self.duration, metrics=tuple(metrics),
                        chunk_size=chunk_size or self.draws, information=information)

    def to_config(self) -> dict:
        """The draws as a plain dict (hashed with the tuning; ``outside`` and ``widen`` only when
        some draws are outside: the hashes of tunings without them stand)."""
        c = {"scenarios": list(self.scenarios), "draws": self.draws, "seed": self.seed,
             "parameters": [{"name": p.name, "low": p.low, "high": p.high, "scale": p.scale}
                            for p in self.parameters],
             "duration": self.duration, "plant": dict(self.plant)}
        if self.outside > 0:
            c.update(outside=self.outside, widen=self.widen)
        return c

    @classmethod
    def from_config(cls, c: dict) -> "DrawSpec":
        """Inverse of :meth:`to_config`."""
        c = dict(c)
        c["parameters"] = tuple(ParameterRange(**p) for p in c.get("parameters", ()))
        return cls(**c)


def widened_range(p: ParameterRange, factor: float) -> ParameterRange:
    """``p`` with its width times ``factor`` about its centre (of ``log`` for a log range); a
    bound the plant refuses (e.g. a negative coefficient) is pulled back towards ``p``'s own
    bound, by bisection, to the farthest value the plant accepts (within 1e-9 of the interval)."""
    log = p.scale == "log"
    f = (lambda v: math.log(v)) if log else (lambda v: v)
    g = (lambda u: math.exp(u)) if log else (lambda u: u)
    lo, hi = f(p.low), f(p.high)
    mid, half = (lo + hi) / 2, (hi - lo) / 2 * factor
    bounds = []
    for inner, outer in ((lo, mid - half), (hi, mid + half)):
        if _valid(p, g(outer)):
            bounds.append(g(outer))
            continue
        ok, bad = inner, outer
        for _ in range(60):
            m = (ok + bad) / 2
            ok, bad = (m, bad) if _valid(p, g(m)) else (ok, m)
            if abs(bad - ok) <= 1e-9 * max(1.0, abs(ok)):
                break
        bounds.append(g(ok))
    return ParameterRange(name=p.name, low=bounds[0], high=bounds[1], scale=p.scale)


def _valid(p: ParameterRange, value: float) -> bool:
    """Whether the plant accepts ``value`` for ``p.name`` (and it is > 0 for a log range): the
    check :class:`ParameterRange` makes of its bounds, on a range one ulp wide."""
    if not math.isfinite(value) or (p.scale == "log" and value <= 0):
        return False
    try:
        ParameterRange(name=p.name, low=value, high=math.nextafter(value, math.inf))
    except ValueError:
        return False
    return True


@dataclass(frozen=True, kw_only=True)
class Convergence:
    """When a study has converged: no relative improvement of the best value beyond
    ``tolerance`` over the last ``window`` of its trials, after at least ``min_trials``.

    A tuning with a :class:`Convergence` runs each study until the criterion holds or the
    tuning's ``trials`` (then a ceiling) are reached; a controller has converged when every
    sampler seed's study has (the criterion asks for ``min_seeds`` seeds: fewer are reported).

    Parameters
    ----------
    tolerance : float
        Largest relative improvement ``(b[n - m] - b[n]) / |b[n - m]|`` of the best-so-far
        value ``b`` over the last ``m = ceil(window n)`` trials that still counts as converged
        (0.005: half a percent).
    window : float
        The fraction of the trials so far that the improvement is measured over, in (0, 1].
    min_trials : int
        Trials before the criterion is tested (>= 2): the sampler's random start-up alone
        does not converge.
    min_seeds : int
        Sampler seeds the criterion asks for (>= 1): a tuning with fewer is reported as such.
    per_dimension : int
        Trials per tunable before the criterion is tested (>= 0): a study of ``d`` tunables is
        tested from ``max(min_trials, per_dimension * d)`` trials on, a budget that grows with
        the dimension (a 16-knob space stalls on its first plateaus; 0: off).
    """

    tolerance: float = 0.005
    window: float = 0.25
    min_trials: int = 20
    min_seeds: int = 5
    per_dimension: int = 0

    def __post_init__(self):
        if not (math.isfinite(self.tolerance) and 0 <= self.tolerance < 1):
            raise ValueError(f"Convergence.tolerance = {self.tolerance!r} is not allowed: must be in [0, 1)")
        if not (math.isfinite(self.window) and 0 < self.window <= 1):
            raise ValueError(f"Convergence.window = {self.window!r} is not allowed: must be in (0, 1]")
        integer("Convergence", "min_trials", self.min_trials, 2, 10**6)
        integer("Convergence", "min_seeds", self.min_seeds, 1, 10**4)
        integer("Convergence", "per_dimension", self.per_dimension, 0, 10**4)

    def first_test(self, dimension: int = 1) -> int:
        """The trial count from which a study of ``dimension`` tunables is tested."""
        return max(self.min_trials, self.per_dimension * dimension)

    def improvement(self, values, dimension: int = 1) -> float:
        """The relative improvement of the best-so-far over the last window of ``values`` (trial
        values in trial order); ``inf`` before :meth:`first_test`."""
        v = np.asarray(values, dtype=float)
        n = len(v)
        if n < self.first_test(dimension):
            return math.inf
        best = np.minimum.accumulate(v)
        m = max(1, math.ceil(self.window * n))
        before, now = best[n - 1 - m], best[n - 1]
        if before == now:
            return 0.0
        return float((before - now) / max(abs(before), 1e-300))

    def holds(self, values, dimension: int = 1) -> bool:
        """Whether a study of ``dimension`` tunables with trial values ``values`` (in trial
        order) has converged."""
        return self.improvement(values, dimension) <= self.tolerance

    def to_config(self) -> dict:
        """The criterion as a plain dict (hashed with the tuning)."""
        c = {"tolerance": self.tolerance, "window": self.window, "min_trials": self.min_trials,
             "min_seeds": self.min_seeds}
        if self.per_dimension:
            c["per_dimension"] = self.per_dimension
        return c


def tuning_space(controller: str, overrides: dict | None = None):
    """The search space of registry controller ``controller``, with bound overrides.

    Parameters
    ----------
    controller : str
    overrides : dict, optional
        Tunable name -> ``{"low", "high", "log", "integer"}`` (any subset), replacing the
        declared values; a choice takes ``{"choices": [...]}`` (a subset of its declared ones).

    Raises
    ------
    ValueError
        A controller without a search space, an unknown tunable, or bad bounds.
    """
    from controllers import Choice, SearchSpaceError, Tunable, controller_record

    space = controller_record(controller).search_space
    if space is None:
        raise ValueError(f"controller {controller!r} declares no search space: it cannot be tuned")
    if not overrides:
        return space
    tun = []
    for name in overrides:
        space.tunable(name)  # unknown name -> SearchSpaceError
    for t in space.tunables:
        o = overrides.get(t.name)
        if o is None:
            tun.append(t)
        elif isinstance(t, Choice):
            if set(o) - {"choices"}:
                raise SearchSpaceError(f"{t.name} is a choice among {t.describe()}: only 'choices' can be set, "
                                       f"not {', '.join(sorted(set(o) - {'choices'}))}")
            chosen = Choice(t.name, tuple(o.get("choices", t.choices)), unit=t.unit)
            if not all(t.contains(c) for c in chosen.choices):
                raise SearchSpaceError(f"{t.name}.choices = {list(chosen.choices)!r} is not allowed: must be "
                                       f"among {t.describe()}")
            tun.append(chosen)
        else:
            if "choices" in o:
                raise SearchSpaceError(f"{t.name} is a range, not a choice: set low, high, log or integer")
            tun.append(Tunable(t.name, o.get("low", t.low), o.get("high", t.high), log=o.get("log", t.log),
                               integer=o.get("integer", t.integer), unit=t.unit))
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
        Trials per (controller, seed), >= 1 (each ``training.n_runs`` closed loops); with a
        ``convergence`` criterion, the ceiling.
    seeds : tuple of int
        Sampler seeds (several: rank stability).
    multi_objective : bool
        Also run the NSGA-II tuning on :attr:`Objective.pareto` with the same budget.
    population : int
        NSGA-II population size (>= 2).
    spaces : dict
        Controller -> tunable bound overrides (:func:`tuning_space`).
    reference : tuple of 2 float, optional
        Common hypervolume reference point; default: 1.1 x the nadir of the front of every
        controller's points together.
    claims : tuple of Claim
        Claims to re-judge with tuned controllers on the held-out draws.
    convergence : Convergence, optional
        Run each single-objective study until this criterion holds (within ``trials``);
        ``None``: exactly ``trials`` trials. The Pareto mode always runs ``trials``.
    information : {"preview", "sample"}
        The information setting of every training and held-out run (docs/decisions.md#information-settings):
        ``"preview"`` (default) hands the reference over their horizon to the controllers that
        can use it (NMPC, ``lq-preview``); ``"sample"``: no controller sees the future reference.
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
    convergence: Convergence | None = None
    information: str = "preview"

    def __post_init__(self):
        if self.information not in INFORMATION_SETTINGS:
            raise ValueError(f"Tuning.information = {self.information!r} is not allowed: must be one of "
                             f"{INFORMATION_SETTINGS}")
        object.__setattr__(self, "controllers", tuple(self.controllers))
        object.__setattr__(self, "seeds", tuple(int(s) for s in self.seeds))
        if not self.controllers or len(set(self.controllers)) != len(self.controllers):
            raise ValueError(f"Tuning.controllers = {self.controllers!r} is not allowed: must be unique, at least one")
        for c in self.controllers:
            tuning_space(c, self.spaces.get(c))
        if self.sampler not in SAMPLERS:
            raise ValueError(f"Tuning.sampler = {self.sampler!r} is not allowed: must be one of {SAMPLERS}")
        integer("Tuning", "trials", self.trials, 1, 10**6)
        integer("Tuning", "population", self.population, 2, 10**4)
        if not self.seeds or len(set(self.seeds)) != len(self.seeds) or min(self.seeds) < 0:
            raise ValueError(f"Tuning.seeds = {self.seeds!r} is not allowed: must be unique integers >= 0")
        check_disjoint(self.training_campaign(), self.heldout_campaign({}))
        wide = self.heldout_widened_campaign({})
        if wide is not None:
            check_disjoint(self.training_campaign(), wide)

    def space(self, controller: str):
        """The search space ``controller`` is tuned over."""
        return tuning_space(controller, self.spaces.get(controller))

    def training_campaign(self, controller: str = "pid", gains: dict | None = None) -> Campaign:
        """The campaign of one trial: ``controller`` with ``gains`` on the training draws."""
        return self.training.campaign(f"{self.name}-train", (ControllerSpec(controller, gains=gains or {}),),
                                      self.objective.metrics, information=self.information)

    def heldout_campaign(self, tuned: dict) -> Campaign:
        """Every controller with its defaults and its tuned gains on the held-out draws of the
        parameters' own box (all of them unless ``[heldout] outside``).

        ``tuned`` maps a label (``pid-tuned-s0``) to ``(controller, gains)``.
        """
        return self.heldout.inside().campaign(f"{self.name}-heldout", self._heldout_specs(tuned), self._heldout_metrics,
                                              information=self.information)

    def heldout_widened_campaign(self, tuned: dict) -> Campaign | None:
        """The same controllers on the held-out draws from the widened box (``[heldout] outside``), or None."""
        wide = self.heldout.widened()
        if wide is None:
            return None
        return wide.campaign(f"{self.name}-heldout-widened", self._heldout_specs(tuned), self._heldout_metrics,
                             information=self.information)

    def _heldout_specs(self, tuned: dict) -> list:
        specs = [ControllerSpec(c) for c in self.controllers]
        return specs + [ControllerSpec(c, label=label, gains=g) for label, (c, g) in tuned.items()]

    @property
    def _heldout_metrics(self) -> tuple:
        return tuple(dict.fromkeys(DEFAULT_METRICS + self.objective.metrics))

    def heldout_kind(self, scenario: str, widened: bool = False) -> str:
        """How a held-out scenario differs from the training: ``"interpolation"`` (a training
        scenario, parameters in the training box), ``"outside the box"`` (a training scenario,
        parameters from the widened box) or ``"new scenario type"``."""
        if scenario not in self.training.scenarios:
            return "new scenario type" + (", outside the box" if widened else "")
        return "outside the box" if widened else "interpolation"

    def to_config(self, *, with_trials: bool = True) -> dict:
        """The tuning as a plain, JSON-able dict (what a worker rebuilds it from; hashed);
        ``with_trials=False`` leaves out the trial count and the convergence criterion."""
        c = {"name": self.name, "controllers": list(self.controllers), "training": self.training.to_config(),
             "heldout": self.heldout.to_config(), "objective": self.objective.to_config(),
             "sampler": self.sampler, "seeds": list(self.seeds), "multi_objective": self.multi_objective,
             "population": self.population, "spaces": {k: dict(v) for k, v in self.spaces.items()},
             "reference": None if self.reference is None else list(self.reference),
             "claims": [vars(cl) for cl in self.claims]}
        if with_trials:
            c["trials"] = self.trials
        if with_trials and self.convergence is not None:  # absent when off: fixed-count hashes stand
            c["convergence"] = self.convergence.to_config()
        if self.information != "preview":  # absent at the default: the hashes of tunings without it stand
            c["information"] = self.information
        return c

    @classmethod
    def from_config(cls, c: dict) -> "Tuning":
        """Inverse of :meth:`to_config`."""
        c = dict(c)
        c["training"] = DrawSpec.from_config(c["training"])
        c["heldout"] = DrawSpec.from_config(c["heldout"])
        c["objective"] = Objective(**{**c["objective"], "pareto": tuple(c["objective"]["pareto"])})
        c["claims"] = tuple(Claim(**cl) for cl in c.get("claims", ()))
        if c.get("reference") is not None:
            c["reference"] = tuple(c["reference"])
        if c.get("convergence") is not None:
            c["convergence"] = Convergence(**c["convergence"])
        return cls(**c)

    @property
    def config_hash(self) -> str:
        """SHA-256 of the whole configuration (the tuned-gains files are named with it)."""
        return config_hash(self.to_config())

    @property
    def study_key(self) -> str:
        """Hash of the configuration without the trial count, the stopping criterion and the
        hypervolume reference (the trials depend on none of them): more trials, another
        criterion or another reference resume the same studies."""
        return config_hash({**self.to_config(with_trials=False), "reference": None})[:12]

    def jobs(self) -> list[tuple[str, int, str]]:
        """``(controller, seed, mode)`` of every Optuna study, mode ``"single"`` or ``"pareto"``."""
        modes = ("single", "pareto") if self.multi_objective else ("single",)
        return [(c, s, m) for m in modes for s in self.seeds for c in self.controllers]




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

