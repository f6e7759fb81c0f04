"""Paired uncertainty campaigns: Latin-hypercube parameter draws, seeded disturbances, chunks.

A :class:`Campaign` runs every listed controller on every listed scenario for ``draws``
uncertain plants. Draw ``i`` fixes

- the plant parameters: a Latin hypercube over the :class:`ParameterRange` s
  (:class:`scipy.stats.qmc.LatinHypercube` seeded by the campaign seed), applied to the
  scenario's nominal plant;
- the run seed ``SeedSequence([seed, i]).generate_state(1)[0]``, which seeds the disturbance
  noise (and the controllers' initial state and the sensor noise),

and *not* the controller, so run ``i`` of every controller sees the same plant and the same
disturbance realization (the paired design that :mod:`studies.analysis.statistics` relies on). The
controllers design with the scenario's nominal parameters unless ``design = "drawn"``.

The runs are cut into chunks of at most ``chunk_size`` draws of one scenario, run by every
controller (one batched :func:`~studies.run.simulation.closed_loop` call per controller): a
chunk is the unit of scheduling
(:mod:`studies.run.executors`), of storage and of resume (:mod:`studies.run.store`). The plan is a
pure function of the campaign, so every executor computes the same batches and gives the
same bits. :func:`run_chunk` is the pure, picklable function the executors map.

Examples
--------
>>> c = Campaign(name="demo", controllers=(ControllerSpec(name="pid"),), scenarios=("low",),
...              parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),), draws=4, seed=1)
>>> c.n_runs, len(c.chunks())
(4, 1)
>>> bool(((c.parameter_table() >= 0.6) & (c.parameter_table() <= 1.0)).all())
True
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import threading
import time
import typing
from dataclasses import dataclass, fields, replace
from functools import lru_cache

import numpy as np
from scipy.stats import qmc

from ocp_crane import CraneModel, CraneParams, Plant
from ocp_crane.model import RUNTIME_PARAMETERS, STRUCTURAL_PARAMETERS, max_frequency

from ..run.store import canonical_json, config_hash

__all__ = ["ParameterRange", "ControllerSpec", "Campaign", "Chunk", "run_chunk", "DESIGN_MODES",
           "UNCERTAIN_PARAMETERS", "DEFAULT_METRICS", "UNREPRODUCIBLE_METRICS", "check_metrics",
           "plan_jobs", "run_campaign", "INTEGRATORS", "run_seed", "build_gains"]

#: Plant fields a campaign may draw (the run-time parameters of the compiled plant).
UNCERTAIN_PARAMETERS = tuple(p for p in RUNTIME_PARAMETERS)
#: What the controllers design with: the scenario's nominal plant, or each run's drawn plant.
DESIGN_MODES = ("nominal", "drawn")
#: Metrics computed by default (names of :data:`studies.metrics.METRICS`).
DEFAULT_METRICS = ("mse", "max_error", "settling_time", "chattering_energy", "control_energy",
                   "tip_rms")
#: Metrics a campaign refuses: timings are not reproducible, so results would differ run to run.
UNREPRODUCIBLE_METRICS = ("compute_time_mean", "compute_time_max", "deadline_miss_fraction")
_SCALES = ("linear", "log")
#: Plant integrators (:class:`ocp_crane.Plant` ``method``).
INTEGRATORS = ("etdrk4", "rk4")
#: RK4 ``h omega_max`` the plant substep is chosen for, over the worst draw (as ``Plant``).
_OMEGA_H = 1.0


def _num(owner, name, value, *, positive=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or (positive and value <= 0):
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be finite"
                         + (" and > 0" if positive else ""))
    return float(value)


def _int(owner, name, value, lo, hi=None):
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo \
            or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be an integer {rng}")
    return int(value)


@dataclass(frozen=True, kw_only=True)
class ParameterRange:
    """An uncertain plant parameter, drawn uniformly in ``[low, high]`` (or log-uniformly).

    Parameters
    ----------
    name : str
        A field of :class:`~ocp_crane.CraneParams` in :data:`UNCERTAIN_PARAMETERS`
        (e.g. ``"C_a"``, ``"C_d"``, ``"EI"``, ``"m_r"``, ``"c"``).
    low, high : float
        Bounds in the field's SI unit, ``low < high``; both must be valid values of the field.
    scale : {"linear", "log"}
        ``"log"`` draws ``log(value)`` uniformly (needs ``low > 0``).
    """

    name: str
    low: float
    high: float
    scale: str = "linear"

    def __post_init__(self):
        if self.name not in UNCERTAIN_PARAMETERS:
            raise ValueError(f"ParameterRange.name = {self.name!r} is not allowed: must be one of "
                             f"{', '.join(UNCERTAIN_PARAMETERS)}")
        low = _num("ParameterRange", "low", self.low)
        high = _num("ParameterRange", "high", self.high)
        if not low < high:
            raise ValueError(f"ParameterRange({self.name}).high = {high!r} is not allowed: must be > low = {low!r}")
        if self.scale not in _SCALES:
            raise ValueError(f"ParameterRange.scale = {self.scale!r} is not allowed: must be one of {_SCALES}")
        if self.scale == "log" and low <= 0:
            raise ValueError(f"ParameterRange({self.name}).low = {low!r} is not allowed with scale 'log': must be > 0")
        for v in (low, high):  # the bounds must be valid plant parameters
            try:
                CraneParams(**{self.name: v})
            except ValueError as exc:
                raise ValueError(f"ParameterRange({self.name}) bound {v!r} is not allowed: {exc}") from None
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def scale_unit(self, u: np.ndarray) -> np.ndarray:
        """Map unit-interval samples ``u`` to values in ``[low, high]``."""
        if self.scale == "log":
            return np.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


def build_gains(controller: str, gains: dict):
    """The gains object of ``controller`` with ``gains`` replacing its defaults.

    Parameters
    ----------
    controller : str
        A registry name of :func:`controllers.make_controller`.
    gains : dict
        Field name -> value.

    Returns
    -------
    frozen dataclass or None
        ``None`` when ``gains`` is empty (the controller's defaults).

    Raises
    ------
    ValueError
        Unknown controller, unknown gain name (listing the allowed ones) or a bad value.
    """
    if not gains:
        return None
    gcls = _gains_class(controller)
    if gcls is None:
        raise ValueError(f"controller {controller!r} takes no gains")
    allowed = [f.name for f in fields(gcls)]
    unknown = sorted(set(gains) - set(allowed))
    if unknown:
        raise ValueError(f"{gcls.__name__} has no gain {unknown[0]!r}: allowed are {', '.join(allowed)}")
    return gcls(**gains)


def _gains_class(controller: str):
    from controllers import controller_class

    cls = controller_class(controller)
    hint = typing.get_type_hints(cls.__init__).get("gains")
    candidates = [a for a in typing.get_args(hint) or (hint,) if dataclasses.is_dataclass(a)]
    return candidates[0] if candidates else None


def _default_gains(controller: str):
    """The default gains object of ``controller`` (None if it takes no gains)."""
    gcls = _gains_class(controller)
    return None if gcls is None else gcls()


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """A controller of a campaign: registry name, gains, options, table label.

    Parameters
    ----------
    name : str
        Registry name (:data:`controllers.CONTROLLER_NAMES`).
    label : str
        Name in tables (default: ``name``); two specs of one controller need two labels.
    gains : dict
        Gain overrides (fields of the controller's gains dataclass).
    options : dict
        Keyword options of the controller class.
    """

    name: str
    label: str = ""
    gains: dict = dataclasses.field(default_factory=dict)
    options: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"ControllerSpec.name = {self.name!r} is not allowed: must be a controller name")
        if not self.label:
            object.__setattr__(self, "label", self.name)
        object.__setattr__(self, "gains", dict(self.gains))
        object.__setattr__(self, "options", dict(self.options))

    def build(self, *, design_params: CraneParams, dt: float, u_min: float, u_max: float):
        """The controller (fresh state; reset by the closed loop)."""
        from controllers import make_controller

        return make_controller(self.name, design_params=design_params, dt=dt,
                               gains=build_gains(self.name, self.gains), u_min=u_min, u_max=u_max,
                               **self.options)

    def to_config(self) -> dict:
        """Plain dict (for hashing and study files)."""
        return {"name": self.name, "label": self.label, "gains": dict(self.gains),
                "options": dict(self.options)}


@dataclass(frozen=True)
class Chunk:
    """The draws ``[start, stop)`` of one scenario, run by every controller of the campaign.

    Attributes
    ----------
    index : int
        Position in :meth:`Campaign.chunks`.
    scenario : str
        Scenario name as given in the campaign.
    start, stop : int
        Draw range.
    """

    index: int
    scenario: str
    start: int
    stop: int


def run_seed(seed: int, draw: int) -> int:
    """Seed of draw ``draw`` of a campaign with seed ``seed``: ``SeedSequence([seed, draw])`` (32 bits)."""
    return int(np.random.SeedSequence([int(seed), int(draw)]).generate_state(1)[0])


@dataclass(frozen=True, kw_only=True)
class Campaign:
    """A paired uncertainty campaign (see the module docstring).

    Parameters
    ----------
    name : str
        Campaign name (tables, output folder).
    controllers : tuple of ControllerSpec
        At least one; labels unique.
    scenarios : tuple of str
        Names for :func:`studies.experiment.scenarios.get_scenario`; at least one, unique.
    parameters : tuple of ParameterRange
        Uncertain parameters (none: every draw is the nominal plant; only the seeds differ).
    draws : int
        Draws per (scenario, controller), >= 1.
    seed : int
        Campaign seed, >= 0: the Latin hypercube and every run seed derive from it.
    plant : dict
        :class:`~ocp_crane.CraneParams` overrides of every scenario's nominal plant
        (e.g. ``{"n_modes": 4}``).
    duration : float, optional
        Run length [s] overriding the scenarios' (a whole number of periods).
    design : {"nominal", "drawn"}
        Controllers design with the nominal plant (default) or with each run's draw.
    metrics : tuple of str
        Names in :data:`studies.metrics.METRICS`.
    chunk_size : int
        Draws per chunk, >= 1.
    integrator : {"etdrk4", "rk4"}
        The plant's integrator (:class:`ocp_crane.Plant` ``method``). ETDRK4 (default)
        integrates the linear part exactly; RK4 gets a substep stable for the stiffest draw.

    Raises
    ------
    ValueError
        Naming the field, the value and what is allowed.
    """

    name: str
    controllers: tuple
    scenarios: tuple
    parameters: tuple = ()
    draws: int = 100
    seed: int = 0
    plant: dict = dataclasses.field(default_factory=dict)
    duration: float | None = None
    design: str = "nominal"
    metrics: tuple = DEFAULT_METRICS
    chunk_size: int = 50
    integrator: str = "etdrk4"

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name.strip():
            raise ValueError(f"Campaign.name = {self.name!r} is not allowed: must be a non-empty string")
        ctrls = tuple(self.controllers)
        if not ctrls or not all(isinstance(c, ControllerSpec) for c in ctrls):
            raise ValueError("Campaign.controllers is not allowed: must be a non-empty tuple of ControllerSpec")
        labels = [c.label for c in ctrls]
        if len(set(labels)) != len(labels):
            raise ValueError(f"Campaign.controllers labels {labels} are not allowed: must be unique")
        object.__setattr__(self, "controllers", ctrls)
        scen = tuple(self.scenarios)
        if not scen or len(set(scen)) != len(scen) or not all(isinstance(s, str) for s in scen):
            raise ValueError(f"Campaign.scenarios = {scen!r} is not allowed: must be unique names, at least one")
        object.__setattr__(self, "scenarios", scen)
        params = tuple(self.parameters)
        names = [p.name for p in params]
        if not all(isinstance(p, ParameterRange) for p in params) or len(set(names)) != len(names):
            raise ValueError(f"Campaign.parameters {names} is not allowed: must be ParameterRange, one per name")
        object.__setattr__(self, "parameters", params)
        _int("Campaign", "draws", self.draws, 1)
        _int("Campaign", "seed", self.seed, 0)
        _int("Campaign", "chunk_size", self.chunk_size, 1)
        object.__setattr__(self, "plant", dict(self.plant))
        try:
            CraneParams(**self.plant)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Campaign.plant = {self.plant!r} is not allowed: {exc}") from None
        if self.duration is not None:
            object.__setattr__(self, "duration", _num("Campaign", "duration", self.duration, positive=True))
        if self.design not in DESIGN_MODES:
            raise ValueError(f"Campaign.design = {self.design!r} is not allowed: must be one of {DESIGN_MODES}")
        if self.integrator not in INTEGRATORS:
            raise ValueError(f"Campaign.integrator = {self.integrator!r} is not allowed: must be one of {INTEGRATORS}")
        object.__setattr__(self, "metrics", tuple(self.metrics))
        if not self.metrics:
            raise ValueError("Campaign.metrics = () is not allowed: name at least one metric")

    # -- the plan -----------------------------------------------------------------
    @property
    def n_runs(self) -> int:
        """Total runs: scenarios x controllers x draws."""
        return len(self.scenarios) * len(self.controllers) * self.draws

    @property
    def labels(self) -> tuple:
        """Controller labels, in order."""
        return tuple(c.label for c in self.controllers)

    def controller(self, label: str) -> ControllerSpec:
        """The spec with ``label``."""
        for c in self.controllers:
            if c.label == label:
                return c
        raise ValueError(f"controller {label!r} is not in campaign {self.name!r}: {self.labels}")

    def run_index(self, scenario: str, controller: str, draw: int) -> int:
        """Global index of a run (stable: a pure function of the plan)."""
        s = self.scenarios.index(scenario)
        c = self.labels.index(controller)
        return (s * len(self.controllers) + c) * self.draws + int(draw)

    def chunks(self) -> list[Chunk]:
        """The chunk plan: per scenario, blocks of ``chunk_size`` draws.

        A chunk runs every controller on its draws, so whatever is stored is paired (an
        interrupted campaign can already be compared) and a draw's plant set-up (the
        integrator's matrix exponentials) is computed once, not once per controller.
        """
        out = []
        for s in self.scenarios:
            for start in range(0, self.draws, self.chunk_size):
                out.append(Chunk(len(out), s, start, min(start + self.chunk_size, self.draws)))
        return out

    # -- draws --------------------------------------------------------------------
    def unit_draws(self) -> np.ndarray:
        """Latin-hypercube samples in ``[0, 1)``, shape (draws, n_parameters)."""
        d = len(self.parameters)
        if d == 0:
            return np.zeros((self.draws, 0))
        gen = np.random.default_rng([self.seed, 0x1A7])
        try:
            sampler = qmc.LatinHypercube(d=d, rng=gen)
        except TypeError:  # scipy < 1.15 calls it ``seed``
            sampler = qmc.LatinHypercube(d=d, seed=gen)
        return sampler.random(self.draws)

    def parameter_table(self) -> np.ndarray:
        """Drawn parameter values (SI), shape (draws, n_parameters), columns as ``parameters``."""
        u = self.unit_draws()
        cols = [p.scale_unit(u[:, j]) for j, p in enumerate(self.parameters)]
        return np.stack(cols, axis=1) if cols else u

    def run_seeds(self) -> list[int]:
        """Seed of each draw (:func:`run_seed`), shape (draws,)."""
        return [run_seed(self.seed, i) for i in range(self.draws)]

    def scenario(self, name: str):
        """The scenario ``name`` with the campaign's plant overrides and duration."""
        from .scenarios import get_scenario

        sc = get_scenario(name)
        changes = {}
        if self.plant:
            changes["plant"] = replace(sc.plant, **self.plant)
            if sc.design is not None:
                changes["design"] = replace(sc.design, **self.plant)
        if self.duration is not None:
            changes["duration"] = self.duration
        return sc.with_(**changes) if changes else sc

    def draw_params(self, scenario, draws) -> list[CraneParams]:
        """Plant parameters of ``draws`` (indices) on ``scenario`` (a Scenario)."""
        table = self.parameter_table()
        names = [p.name for p in self.parameters]
        return [replace(scenario.plant, **dict(zip(names, map(float, table[i])))) for i in draws]

    # -- serialisation ------------------------------------------------------------
    def to_config(self) -> dict:
        """The campaign as a plain, JSON-able dict (what a worker needs; :meth:`resolved_config` is hashed)."""
        return {"name": self.name, "controllers": [c.to_config() for c in self.controllers],
                "scenarios": list(self.scenarios),
                "parameters": [dataclasses.asdict(p) for p in self.parameters],
                "draws": self.draws, "seed": self.seed, "plant": dict(self.plant),
                "duration": self.duration, "design": self.design, "metrics": list(self.metrics),
                "chunk_size": self.chunk_size, "integrator": self.integrator}

    @classmethod
    def from_config(cls, config: dict) -> "Campaign":
        """Inverse of :meth:`to_config`."""
        c = dict(config)
        c["controllers"] = tuple(ControllerSpec(**s) for s in c["controllers"])
        c["parameters"] = tuple(ParameterRange(**p) for p in c.get("parameters", ()))
        c["scenarios"] = tuple(c["scenarios"])
        c["metrics"] = tuple(c["metrics"])
        return cls(**c)

    def resolved_config(self) -> dict:
        """What the campaign simulates, resolved: :meth:`to_config` plus every scenario's full
        definition (versioned name, plant, reference, disturbance) and every controller's
        effective gains, defaults included.

        This is what the store and the provenance hash: a scenario or a default gain that
        changes in the code changes the hash, so an output folder never mixes the two.
        """
        scen = {}
        for name in self.scenarios:
            d = self.scenario(name).to_dict()
            d.pop("description", None)
            scen[name] = d
        gains = {}
        for spec in self.controllers:
            g = build_gains(spec.name, spec.gains) if spec.gains else _default_gains(spec.name)
            gains[spec.label] = None if g is None else dataclasses.asdict(g)
        return {"campaign": self.to_config(), "scenarios": scen, "gains": gains}

    @property
    def config_hash(self) -> str:
        """SHA-256 of :meth:`resolved_config` (:func:`studies.run.store.config_hash`)."""
        return config_hash(self.resolved_config())

    @property
    def seeds(self) -> dict:
        """The seeds a campaign's provenance records."""
        return {"campaign": self.seed, "lhs": [self.seed, 0x1A7], "run_seed": "SeedSequence([seed, draw])"}


# -- running a chunk (in a worker) ------------------------------------------------------
@lru_cache(maxsize=8)
def _campaign(config_json: str) -> Campaign:
    import json

    return Campaign.from_config(json.loads(config_json))


@lru_cache(maxsize=64)
def _plant(structural: tuple, nominal: CraneParams, dt: float, method: str, substeps: int | None,
           thread: int) -> Plant:
    return Plant(CraneModel(nominal), dt=dt, method=method, substeps=substeps)


def _plant_for_draws(nominal: CraneParams, drawn: list[CraneParams], dt: float, method: str,
                     thread: int = 0) -> Plant:
    """One compiled plant for the nominal and every drawn plant of a scenario (one per ``thread``).

    ``"etdrk4"`` integrates the linear part exactly, so its default substep is stable for
    any draw. ``"rk4"`` gets the substep that keeps ``h omega_max <= 1`` for the stiffest
    draw (as :class:`~ocp_crane.Plant` does for one plant).
    """
    substeps = None
    if method == "rk4":
        w = max([max_frequency(nominal)] + [max_frequency(p) for p in drawn])
        substeps = max(1, math.ceil(dt * w / _OMEGA_H))
    structural = tuple(getattr(nominal, f) for f in STRUCTURAL_PARAMETERS)
    return _plant(structural, nominal, float(dt), method, substeps, thread)


def _scenario_setup(config_json: str, scenario: str):
    """Campaign, scenario, drawn parameters, plant, parameter vectors and seeds of one scenario.

    Cached per process *and thread*: a :class:`~ocp_crane.Plant` keeps per-call buffers and
    caches, so threads (a Dask worker with several threads) each get their own.
    """
    return _scenario_setup_cached(config_json, scenario, threading.get_ident())


@lru_cache(maxsize=64)
def _scenario_setup_cached(config_json: str, scenario: str, thread: int):
    camp = _campaign(config_json)
    sc = camp.scenario(scenario)
    drawn = camp.draw_params(sc, range(camp.draws))
    plant = _plant_for_draws(sc.plant, drawn, sc.dt, camp.integrator, thread)
    P = np.stack([plant.param_vector(p) for p in drawn])
    return camp, sc, drawn, plant, P, camp.run_seeds()


def _digest(a: np.ndarray) -> str:
    return hashlib.sha256(np.ascontiguousarray(a, dtype=float).tobytes()).hexdigest()[:16]


def check_metrics(names) -> tuple:
    """Validate metric names against :data:`studies.metrics.METRICS`.

    Raises
    ------
    ValueError
        For an unknown or unreproducible (timing) metric, listing the allowed ones.
    """
    from ..metrics import METRICS

    allowed = [m for m in METRICS if m not in UNREPRODUCIBLE_METRICS]
    for n in names:
        if n not in allowed:
            why = "is a timing, not reproducible" if n in UNREPRODUCIBLE_METRICS else "is not known"
            raise ValueError(f"metric {n!r} {why}: allowed are {', '.join(allowed)}")
    return tuple(names)


def _metric_functions(names):
    from ..metrics import METRICS

    return {n: METRICS[n] for n in check_metrics(names)}


def _metric_value(fn, result) -> float:
    try:
        v = float(fn(result))
    except (ValueError, ArithmeticError):
        return math.nan
    return v


def run_chunk(job) -> list[dict]:
    """Run one chunk of a campaign and return one row per run.

    Pure: the rows depend only on ``job``; the plant and scenario set-up are cached per
    process. A run that diverges or whose controller fails is a row whose ``status`` is the
    reason and whose metrics are NaN; it never stops the chunk.

    Parameters
    ----------
    job : tuple (str, int)
        The canonical JSON of :meth:`Campaign.to_config` and the chunk index.

    Returns
    -------
    list of dict
        ``run, chunk, scenario, controller, draw, seed, status`` , the drawn parameters as
        ``p_<name>``, digests of the run's parameter vector and forcing (pairing checks),
        and the metrics.
    """
    from ..run.simulation import closed_loop

    config_json, index = job
    camp = _campaign(config_json)
    chunk = camp.chunks()[index]
    _, sc, drawn, plant, P_all, seeds_all = _scenario_setup(config_json, chunk.scenario)
    draws = list(range(chunk.start, chunk.stop))
    seeds = [seeds_all[i] for i in draws]
    P = P_all[draws]
    R = sc.reference_array()
    F = sc.forcing(seeds, plant.n_sines)
    x0 = plant.model.rest_state(sc.x0)
    metric_fns = _metric_functions(camp.metrics)
    move = sc.reference.last_move
    meta = {"move": {"time": move.time, "start": move.start, "target": move.target}}
    names = [p.name for p in camp.parameters]
    groups = [list(range(len(draws)))] if camp.design == "nominal" else [[i] for i in range(len(draws))]

    def simulate(spec, sel):
        """closed_loop of controller ``spec`` over the draws at positions ``sel`` of this chunk."""
        design = sc.design_params if camp.design == "nominal" else drawn[draws[sel[0]]]
        ctrl = spec.build(design_params=design, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max)
        return closed_loop(plant, ctrl, reference=R, forcing=F[:, sel], x0=x0,
                           seeds=[seeds[i] for i in sel], measurement_noise=sc.measurement_noise,
                           throw=False, scenario=sc.name, meta=meta,
                           params=[drawn[draws[i]] for i in sel])

    rows = []
    for spec in camp.controllers:
        results = [None] * len(draws)
        for group in groups:
            try:
                for i, res in zip(group, simulate(spec, group)):
                    results[i] = res
            except Exception:  # noqa: BLE001 - a failing batch is retried run by run below
                for i in group:
                    try:
                        results[i] = simulate(spec, [i])[0]
                    except Exception as exc:  # noqa: BLE001 - recorded as the run's status
                        results[i] = f"error: {type(exc).__name__}: {exc}"
        for j, (d, res) in enumerate(zip(draws, results)):
            ok = not isinstance(res, str) and res.ok
            row = {"run": camp.run_index(chunk.scenario, spec.label, d), "chunk": index,
                   "scenario": chunk.scenario, "controller": spec.label, "draw": d, "seed": seeds[j],
                   "status": res if isinstance(res, str) else res.status}
            for name in names:
                row[f"p_{name}"] = float(P_all[d][UNCERTAIN_PARAMETERS.index(name)])
            row["params_digest"] = _digest(P[j])
            row["forcing_digest"] = _digest(F[:, j])
            for m, fn in metric_fns.items():
                row[m] = _metric_value(fn, res) if ok else math.nan
            rows.append(row)
    return rows


def plan_jobs(campaign: Campaign, chunks=None) -> list[tuple[str, int]]:
    """``run_chunk`` jobs for ``chunks`` (indices; default all), in plan order."""
    cj = canonical_json(campaign.to_config())
    idx = range(len(campaign.chunks())) if chunks is None else chunks
    return [(cj, int(i)) for i in idx]


def run_campaign(campaign: Campaign, store, executor, *, progress=None) -> dict:
    """Run the chunks of ``campaign`` that ``store`` does not hold yet, storing each as it completes.

    Parameters
    ----------
    campaign : Campaign
    store : studies.run.store.ResultStore
        Opened for this campaign; completed chunks are skipped (resume).
    executor : studies.run.executors.Executor
    progress : callable, optional
        ``progress(n_done, n_total)`` after every stored chunk.

    Returns
    -------
    dict
        ``chunks_total``, ``chunks_skipped``, ``chunks_run``, ``runs_run``, ``failed_runs``,
        ``wall_time`` [s].
    """
    plan = campaign.chunks()
    done = store.completed()
    todo = [c.index for c in plan if c.index not in done]
    jobs = plan_jobs(campaign, todo)
    start = time.perf_counter()
    n_runs = n_failed = 0
    for k, (pos, rows) in enumerate(executor.map_unordered(run_chunk, jobs), start=1):
        store.write_chunk(todo[pos], rows, info={"executor": executor.kind})
        n_runs += len(rows)
        n_failed += sum(r["status"] != "ok" for r in rows)
        if progress is not None:
            progress(len(done) + k, len(plan))
    return {"chunks_total": len(plan), "chunks_skipped": len(done), "chunks_run": len(todo),
            "runs_run": n_runs, "failed_runs": n_failed, "wall_time": time.perf_counter() - start}
