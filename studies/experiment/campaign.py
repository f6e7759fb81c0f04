"""Paired uncertainty campaigns: Latin-hypercube parameter draws, seeded disturbances, chunks.

A :class:`Campaign` runs every listed controller on every listed scenario for ``draws``
uncertain plants. Draw ``i`` fixes

- the plant parameters: a Latin hypercube over the :class:`ParameterRange` s
  (:func:`latin_hypercube`, scipy's LatinHypercube, seeded by the campaign seed), applied to the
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
same bits. This module only says what to run; :func:`studies.run.pipeline.run_campaign` runs it.

Examples
--------
>>> c = Campaign(name="demo", controllers=(ControllerSpec("pid"),), scenarios=("low",),
...              parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),), draws=4, seed=1)
>>> c.n_runs, len(c.chunks())
(4, 1)
>>> bool(((c.parameter_table() >= 0.6) & (c.parameter_table() <= 1.0)).all())
True
"""

from __future__ import annotations

import dataclasses
import functools
from dataclasses import dataclass, replace

import numpy as np

from ocp_crane import CraneParams

from .config import config_hash
from .plan import Chunk, _resolved_draws
from .scenarios import Scenario, get_scenario
from .specs import ControllerSpec, ParameterRange, check_integer, check_number, run_seed

__all__ = ["Campaign", "DEFAULT_METRICS", "MAX_DRAWS", "check_metrics", "latin_hypercube"]

#: What the controllers design with: the scenario's nominal plant, or each run's drawn plant.
DESIGN_MODES = ("nominal", "drawn")
#: What the controllers know of the reference (docs/decisions.md#information-settings): the
#: next samples over a horizon for those that use them (``"preview"``, the default), or only
#: the current sample for every controller (``"sample"``).
INFORMATION_SETTINGS = ("preview", "sample")
#: Metrics computed by default (names of :data:`studies.metrics.METRICS`).
DEFAULT_METRICS = ("mse", "iae", "settling_time", "chattering_energy", "control_energy",
                   "tip_rms")
#: Metrics a stored campaign refuses: timings are not reproducible, so results would differ run to run.
UNREPRODUCIBLE_METRICS = ("compute_time_mean", "compute_time_max", "deadline_miss_fraction")
#: Plant integrators (:class:`ocp_crane.Plant` ``method``).
PLANT_INTEGRATORS = ("etdrk4", "rk4")
#: Most draws per (scenario, controller). At the cap, examples/paper_claims.toml is 2e6 runs: its plan
#: takes 182 MiB (measured), its runs table about 1.5 GiB (766 MiB measured at 1e6 runs) and its statistics
#: about 80 s CPU per metric; ten times more would need about 17 GB of a 24 GB machine and 2.6 h of
#: statistics for intervals already within 0.3 % (docs/decisions.md#campaign-stores).
MAX_DRAWS = 100_000


def check_metrics(names, *, timings: bool = False) -> tuple:
    """Validate metric names against :data:`studies.metrics.METRICS`.

    Parameters
    ----------
    names : iterable of str
    timings : bool
        Allow the timing metrics (an in-memory study; a stored campaign must be reproducible).

    Raises
    ------
    ValueError
        For an unknown or unreproducible (timing) metric, listing the allowed ones.
    """
    from ..metrics import METRICS

    allowed = [m for m in METRICS if timings or m not in UNREPRODUCIBLE_METRICS]
    for n in names:
        if n not in allowed:
            why = "is a timing, not reproducible" if n in UNREPRODUCIBLE_METRICS else "is not known"
            raise ValueError(f"metric {n!r} {why}: allowed are {', '.join(allowed)}")
    return tuple(names)


def latin_hypercube(n: int, d: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` Latin-hypercube samples in ``[0, 1)^d``, shape (n, d), drawn from ``rng``.

    The samples of :class:`scipy.stats.qmc.LatinHypercube` (scrambled, strength 1, no
    optimization; scipy >= 1.15) for the generator it draws from (a child it spawns when given a
    ``Generator``): uniform jitters, then one shuffled permutation of the strata per dimension.
    Written here so that the draws do not depend on scipy's version (before 1.15 it drew from the
    generator itself) and so that a worker does not import ``scipy.stats`` (about a second) for them;
    ``tests/test_campaign.py`` checks it against scipy bit for bit.
    """
    jitter = rng.uniform(size=(n, d))
    strata = np.tile(np.arange(1, n + 1), (d, 1))
    for row in strata:
        rng.shuffle(row)
    return (strata.T - jitter) / n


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
        Draws per (scenario, controller), in [1, :data:`MAX_DRAWS`].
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
    scenario_seeds : bool
        ``False`` (default): draw ``i`` of every scenario has seed ``run_seed(seed, i)``.
        ``True``: each scenario's own seed, ``run_seed(scenario.seed, i)`` (what
        :func:`studies.run.study.run_study` does); the drawn parameters still follow ``seed``.
    seed_indices : tuple of int, optional
        The run index each draw's seed derives from (``run_seed(base, seed_indices[d])``), one
        per draw; default: the draw number. Lets a study rerun one chosen run of a scenario.
    reference : studies.experiment.references.Reference, optional
        Replaces every scenario's reference (a study file's ``[reference]``).
    sensitivity : bool
        Also run every run with one ulp added to its first input and record how far its
        metrics move (``sensitivity``, ``sensitive`` columns; :func:`studies.run.batch.metric_spread`).
        Doubles the simulation; off by default.
    information : {"preview", "sample"}
        The information setting (:func:`studies.run.simulation.closed_loop`): ``"preview"``
        (default) hands every controller the whole reference before a run, and NMPC and the LQ
        tracker use its next samples; ``"sample"``: no controller sees a future reference.
    delay_samples : int, optional
        Samples of computation delay for every controller of every scenario, in
        ``[0, MAX_INPUT_DELAY]`` (:class:`~studies.experiment.realism.Actuation`'s
        ``input_delay``; the scenario's actuator and quantizer are kept); None (default): each
        scenario's own (one sample on the headline scenarios, none on the paper's). In the
        configuration (and its hash) only when given (a study file's ``[realism]``).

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
    scenario_seeds: bool = False
    seed_indices: tuple | None = None
    reference: object = None
    sensitivity: bool = False
    information: str = "preview"
    delay_samples: int | None = None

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
        if not scen or not all(isinstance(s, (str, Scenario)) for s in scen):
            raise ValueError(f"Campaign.scenarios = {scen!r} is not allowed: must be names or Scenarios, at least one")
        object.__setattr__(self, "scenarios", scen)
        names = self.scenario_names
        if len(set(names)) != len(names):
            raise ValueError(f"Campaign.scenarios = {names!r} is not allowed: must be unique")
        params = tuple(self.parameters)
        names = [p.name for p in params]
        if not all(isinstance(p, ParameterRange) for p in params) or len(set(names)) != len(names):
            raise ValueError(f"Campaign.parameters {names} is not allowed: must be ParameterRange, one per name")
        object.__setattr__(self, "parameters", params)
        check_integer("Campaign", "draws", self.draws, 1, MAX_DRAWS)
        check_integer("Campaign", "seed", self.seed, 0, 2**63 - 1)
        check_integer("Campaign", "chunk_size", self.chunk_size, 1, MAX_DRAWS)
        object.__setattr__(self, "plant", dict(self.plant))
        try:
            CraneParams(**self.plant)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"Campaign.plant = {self.plant!r} is not allowed: {exc}") from None
        if self.duration is not None:
            object.__setattr__(self, "duration", check_number("Campaign", "duration", self.duration, positive=True))
        if self.reference is not None:
            from .references import Reference

            if not isinstance(self.reference, Reference):
                raise ValueError(f"Campaign.reference = {self.reference!r} is not allowed: must be a Step, "
                                 "Quintic or TargetSwitching, or None")
        if self.design not in DESIGN_MODES:
            raise ValueError(f"Campaign.design = {self.design!r} is not allowed: must be one of {DESIGN_MODES}")
        if self.information not in INFORMATION_SETTINGS:
            raise ValueError(f"Campaign.information = {self.information!r} is not allowed: must be one of "
                             f"{INFORMATION_SETTINGS}")
        if self.integrator not in PLANT_INTEGRATORS:
            raise ValueError(f"Campaign.integrator = {self.integrator!r} is not allowed: must be one of "
                             f"{PLANT_INTEGRATORS}")
        if self.seed_indices is not None:
            idx = tuple(self.seed_indices)
            if len(idx) != self.draws or len(set(idx)) != len(idx) or not all(
                    not isinstance(i, bool) and isinstance(i, (int, np.integer)) and 0 <= i <= 2**32 - 1 for i in idx):
                raise ValueError(f"Campaign.seed_indices = {idx[:5]!r} is not allowed: must be {self.draws} distinct "
                                 "integers in [0, 2**32 - 1], one per draw")
            object.__setattr__(self, "seed_indices", tuple(int(i) for i in idx))
        if self.delay_samples is not None:
            from .realism import MAX_INPUT_DELAY

            check_integer("Campaign", "delay_samples", self.delay_samples, 0, MAX_INPUT_DELAY)
        if not isinstance(self.sensitivity, bool):
            raise ValueError(f"Campaign.sensitivity = {self.sensitivity!r} is not allowed: must be True or False")
        if not isinstance(self.scenario_seeds, bool):
            raise ValueError(f"Campaign.scenario_seeds = {self.scenario_seeds!r} is not allowed: must be True or False")
        object.__setattr__(self, "metrics", tuple(self.metrics))
        if not self.metrics:
            raise ValueError("Campaign.metrics = () is not allowed: name at least one metric")

    # -- the plan -----------------------------------------------------------------
    @property
    def n_runs(self) -> int:
        """Total runs: scenarios x controllers x draws."""
        return len(self.scenarios) * len(self.controllers) * self.draws

    @property
    def scenario_names(self) -> tuple:
        """Scenario names, in order (a name as given, or a scenario object's name)."""
        return tuple(s if isinstance(s, str) else s.name for s in self.scenarios)

    @property
    def in_memory_only(self) -> bool:
        """True when the campaign cannot be rebuilt from its configuration (a factory spec or
        an unregistered scenario object): it runs in this process, serially, and is not stored."""
        from .scenarios import SCENARIOS

        return any(c.factory is not None for c in self.controllers) or any(
            not isinstance(s, str) and SCENARIOS.get(s.name) != s for s in self.scenarios)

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
        s = self.scenario_names.index(scenario)
        c = self.labels.index(controller)
        return (s * len(self.controllers) + c) * self.draws + int(draw)

    @property
    def n_chunks(self) -> int:
        """Number of chunks of the plan (without building it)."""
        return len(self.scenarios) * -(-self.draws // self.chunk_size)

    def chunks(self) -> list[Chunk]:
        """The chunk plan: per scenario, blocks of ``chunk_size`` draws, each a whole :class:`Chunk`.

        A chunk runs every controller on its draws, so whatever is stored is paired (an
        interrupted campaign can already be compared) and a draw's plant set-up (the
        integrator's matrix exponentials) is computed once, not once per controller. Built
        once per campaign; a scenario's draws are shared by campaigns with the same draws
        (the trials of a tuning differ only in their gains).
        """
        return list(self._plan)

    @functools.cached_property
    def _plan(self) -> tuple:
        out = []
        labels = self.labels
        names = tuple(p.name for p in self.parameters)
        for name in self.scenario_names:
            sc, params, seeds, substeps = self._draws_of(name)
            for start in range(0, self.draws, self.chunk_size):
                stop = min(start + self.chunk_size, self.draws)
                out.append(Chunk(index=len(out), name=name, scenario=sc, draws=tuple(range(start, stop)),
                                 seeds=seeds[start:stop], params=params[start:stop],
                                 first_runs=tuple(self.run_index(name, c, start) for c in labels),
                                 controllers=self.controllers, parameters=names, metrics=self.metrics,
                                 design=self.design, integrator=self.integrator, substeps=substeps,
                                 sensitivity=self.sensitivity, information=self.information))
        return tuple(out)

    def _draws_of(self, name: str):
        """The resolved scenario ``name``, its drawn plants, seeds and plant substeps."""
        sc = self.scenario(name)
        key = config_hash({"scenario": sc.to_dict(), "parameters": [dataclasses.asdict(p) for p in self.parameters],
                           "draws": self.draws, "seed": self.seed, "integrator": self.integrator,
                           "seeds": "scenario" if self.scenario_seeds else "campaign",
                           "seed_indices": self.seed_indices})
        return _resolved_draws(key, self, sc)

    # -- draws --------------------------------------------------------------------
    def unit_draws(self) -> np.ndarray:
        """Latin-hypercube samples in ``[0, 1)``, shape (draws, n_parameters)."""
        d = len(self.parameters)
        if d == 0:
            return np.zeros((self.draws, 0))
        # scipy's LatinHypercube given default_rng([seed, 0x1A7]) draws from its first spawned child
        child = np.random.SeedSequence([self.seed, 0x1A7]).spawn(1)[0]
        return latin_hypercube(self.draws, d, np.random.Generator(np.random.PCG64(child)))

    def parameter_table(self) -> np.ndarray:
        """Drawn parameter values (SI), shape (draws, n_parameters), columns as ``parameters``."""
        u = self.unit_draws()
        cols = [p.scale_unit(u[:, j]) for j, p in enumerate(self.parameters)]
        return np.stack(cols, axis=1) if cols else u

    def run_seeds(self, scenario: str | None = None) -> list[int]:
        """Seed of each draw (:func:`~studies.experiment.specs.run_seed`), shape (draws,).

        With ``scenario_seeds`` the seeds of ``scenario`` (a name) follow its own seed.
        """
        base = self.scenario(scenario).seed if (self.scenario_seeds and scenario is not None) else self.seed
        indices = self.seed_indices if self.seed_indices is not None else range(self.draws)
        return [run_seed(base, i) for i in indices]

    def scenario(self, name: str) -> Scenario:
        """The scenario ``name`` with the campaign's plant overrides, duration, reference and delay."""
        given = dict(zip(self.scenario_names, self.scenarios))
        sc = given.get(name, name)
        sc = get_scenario(sc) if isinstance(sc, str) else sc
        changes = {}
        if self.plant:
            changes["plant"] = replace(sc.plant, **self.plant)
            if sc.design is not None:
                changes["design"] = replace(sc.design, **self.plant)
        if self.duration is not None:
            changes["duration"] = self.duration
        if self.reference is not None:  # a study file's [reference]
            changes["reference"] = self.reference
        if self.delay_samples is not None:  # a study file's [realism]: the delay, the rest of the actuation kept
            from .realism import Actuation

            changes["actuation"] = replace(sc.actuation or Actuation(), input_delay=int(self.delay_samples))
        return sc.with_(**changes) if changes else sc

    def draw_params(self, scenario, draws) -> list[CraneParams]:
        """Plant parameters of ``draws`` (indices) on ``scenario`` (a Scenario)."""
        table = self.parameter_table()
        names = [p.name for p in self.parameters]
        return [replace(scenario.plant, **dict(zip(names, map(float, table[i])))) for i in draws]

    # -- serialisation ------------------------------------------------------------
    def to_config(self) -> dict:
        """The campaign as a plain, JSON-able dict (what a worker needs; :meth:`resolved_config` is hashed)."""
        config = {"name": self.name, "controllers": [c.to_config() for c in self.controllers],
                "scenarios": list(self.scenario_names),
                "parameters": [dataclasses.asdict(p) for p in self.parameters],
                "draws": self.draws, "seed": self.seed, "plant": dict(self.plant),
                "duration": self.duration, "design": self.design, "metrics": list(self.metrics),
                "chunk_size": self.chunk_size, "integrator": self.integrator}
        if self.reference is not None:  # only when set, like scenario_seeds
            config["reference"] = {"kind": self.reference.kind, **dataclasses.asdict(self.reference)}
        if self.scenario_seeds:  # only when set: the hash of every campaign before it is unchanged
            config["scenario_seeds"] = True
        if self.seed_indices is not None:
            config["seed_indices"] = list(self.seed_indices)
        if self.sensitivity:  # only when set: the hash of every campaign without it is unchanged
            config["sensitivity"] = True
        if self.information != "preview":  # only when not the default, like sensitivity
            config["information"] = self.information
        if self.delay_samples is not None:  # only when given: the hash of every campaign without it is unchanged
            config["delay_samples"] = int(self.delay_samples)
        return config

    @classmethod
    def from_config(cls, config: dict) -> "Campaign":
        """Inverse of :meth:`to_config`."""
        c = dict(config)
        c["controllers"] = tuple(ControllerSpec(**s) for s in c["controllers"])
        c["parameters"] = tuple(ParameterRange(**p) for p in c.get("parameters", ()))
        c["scenarios"] = tuple(c["scenarios"])
        c["metrics"] = tuple(c["metrics"])
        if c.get("seed_indices") is not None:
            c["seed_indices"] = tuple(c["seed_indices"])
        if c.get("reference") is not None:
            from .references import reference_from_table

            c["reference"] = reference_from_table(c["reference"])
        return cls(**c)

    def resolved_config(self) -> dict:
        """What the campaign simulates, resolved: :meth:`to_config` plus every scenario's full
        definition (versioned name, plant, reference, disturbance) and every controller's
        effective gains, defaults included.

        This is what the store and the provenance hash: a scenario or a default gain that
        changes in the code changes the hash, so an output folder never mixes the two.
        """
        scen = {}
        for name in self.scenario_names:
            d = self.scenario(name).to_dict()
            d.pop("description", None)
            scen[name] = d
        gains = {}
        for spec in self.controllers:
            g = spec.effective_gains()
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
