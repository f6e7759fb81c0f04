"""The robustness matrix: every controller under every kind of model error, sensor and actuator.

A robustness study runs the controllers on a few base scenarios under a grid of *conditions*,
one axis at a time away from the nominal case, and records per controller x condition the
metrics, the chosen metric relative to the same controller's nominal run, and three flags:

=================  ===================================================================
flag               meaning
=================  ===================================================================
``diverged``       the run stopped (plant check or controller error), or ran away: its
                   largest tracking error exceeds ``runaway`` times the size of the move
``limit_cycle``    :func:`studies.metrics.limit_cycle`: the input oscillates without
                   decaying from the middle to the last third of the run (a tonal
                   oscillation the disturbance does not force, above 0.5 % of the
                   half-range; or a saturating one); its frequency and growth rate are
                   the columns ``limit_cycle_frequency``, ``limit_cycle_growth``
``valid``          not diverged, not outside the scenario's validity envelope (status
                   ``invalid: ...``, where the pipeline marks it) and the metric finite
=================  ===================================================================

Conditions (:func:`conditions`):

- **model**: the design model on one variant, the plant on the other (faithful <->
  consistent), and the consistent plant with an exact design (to tell the variant's own
  effect from the mismatch);
- **modes**: design models with 1, 2, 4 modes against a plant with 8;
- **parameter**: the plant's added mass ``C_a``, drag ``C_d``, ``EI`` and masses
  ``m_t, m_r`` off by +-10/30/50 % while the design keeps the nominal values;
- **noise**: sensor-noise levels (standard deviations of the 5 measurements);
- **delay**: an input delay of 1, 2 samples (:class:`controllers.realtime.InputDelay`);
- **damping**: the plant's extra modal damping ratio ``zeta`` (0.1, 0.5, 2 %) on every
  flexible mode (:attr:`ocp_crane.CraneParams.modal_damping_ratio`; the design keeps its own),
  alone and (**damping-delay**) with each input delay: a delay verdict can hang on damping the
  model does not know;
- **rate**: an actuator rate limit [N/s] (:class:`controllers.realtime.RateLimit`);
- **latency** (optional): the measured compute time applied (:class:`controllers.realtime.Latency`).

The controllers always design with explicit parameters (never the perturbed plant's).
The worst case over the parameter box (``C_a, C_d, EI, m_t, m_r`` within +-``box``) is searched
per controller and base scenario (:func:`worst_case`, :func:`search_box`): the box's vertices
first (all ``2^k`` for ``k <= 8`` parameters, a regular fraction in 256 runs above), then a
Latin hypercube of draws, then a coordinate search around the worst points found; the worst
point is reported with its coordinates.

Everything is a function of the configuration and the scenarios' seeds; each condition is one
:class:`~studies.experiment.campaign.Campaign` executed by
:func:`studies.run.pipeline.execute_campaign` (one batched closed loop per controller and
group of scenarios; no paired statistics).
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

__all__ = ["RobustnessConfig", "Condition", "conditions", "run_robustness", "worst_case", "search_box",
           "box_vertices", "RobustnessResult", "BOX_PARAMETERS", "BOX_CANDIDATES", "summarize_matrix", "worst_points"]

#: Parameters of the worst-case box (relative errors of the plant against the design).
BOX_PARAMETERS = ("C_a", "C_d", "EI", "m_t", "m_r")
#: The CraneParams fields a box may scale (non-zero at the defaults).
BOX_CANDIDATES = ("m_t", "m_r", "L", "d", "EI", "c", "rho", "C_a", "C_d")
#: Up to this many box parameters every vertex is run (2^8 = 256); above, a fraction of 256.
FULL_VERTICES = 8
#: Names accepted in ``parameters``: a CraneParams field, or "masses" for m_t and m_r together.
_PARAMETER_GROUPS = {"C_a": ("C_a",), "C_d": ("C_d",), "EI": ("EI",), "masses": ("m_t", "m_r"),
                     "m_t": ("m_t",), "m_r": ("m_r",), "c": ("c",), "d": ("d",)}


@dataclass(frozen=True, kw_only=True)
class RobustnessConfig:
    """What a robustness study runs (the ``[robustness]`` table of its TOML file).

    Parameters
    ----------
    controllers : tuple of str
        Registered controller names (ablations included).
    scenarios : tuple of str
        Base scenarios (:func:`studies.experiment.scenarios.get_scenario`).
    seeds : int
        Runs per controller, scenario and condition (>= 1).
    duration : float, optional
        Run length [s] replacing the scenarios' own.
    metric : str
        The metric of the relative colour and the worst case (:data:`studies.metrics.METRICS`).
    model_swap : bool
        Include the faithful <-> consistent conditions.
    design_modes : tuple of int
        Design-model mode counts against a plant with ``plant_modes``.
    plant_modes : int
        Modes of the plant in the mode conditions.
    parameters : tuple of str
        Plant parameters to perturb: ``C_a``, ``C_d``, ``EI``, ``masses`` (m_t and m_r), ...
    parameter_errors : tuple of float
        Relative errors, each applied with both signs (``0.3``: -30 % and +30 %), in (0, 1).
    noise_levels : tuple of 5-tuples
        Sensor-noise standard deviations of ``x, x', w(L), w_t(L), w_y(L)``.
    input_delays : tuple of int
        Input delays [samples], >= 1.
    rate_limits : tuple of float
        Actuator rate limits [N/s], > 0.
    modal_damping : tuple of float
        Extra modal damping ratios ``zeta`` [-] of the plant, in (0, 1) (the damping axis).
    damping_delay : bool
        Also every damping ratio with every input delay.
    latency : tuple
        ``"measured"`` or seconds: computation-latency conditions (default none: measured
        latencies make the results depend on the machine).
    worst_case_box : float
        Half-width of the worst-case box as a relative error (0: no worst case).
    worst_case_parameters : tuple of str
        The box's parameters (:data:`BOX_CANDIDATES`), default :data:`BOX_PARAMETERS`.
    worst_case_vertices : bool
        Start from the box's vertices (all ``2^k`` up to ``k = 8``, a fraction of 256 above).
    worst_case_draws : int
        Latin-hypercube draws.
    worst_case_refine : int
        How many of the worst draws the coordinate search refines.
    worst_case_rounds : int
        Rounds of the coordinate search (step ``box / 2``, halved each round).
    worst_case_seed : int
        Seed of the Latin hypercube.
    runaway : float
        A run whose largest tracking error exceeds ``runaway`` times its move has diverged.
    """

    controllers: tuple = ("pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc")
    scenarios: tuple = ("none", "random")
    seeds: int = 1
    duration: float | None = None
    metric: str = "mse"
    model_swap: bool = True
    design_modes: tuple = (1, 2, 4)
    plant_modes: int = 8
    parameters: tuple = ("C_a", "C_d", "EI", "masses")
    parameter_errors: tuple = (0.1, 0.3, 0.5)
    noise_levels: tuple = ((1e-3, 1e-3, 1e-3, 1e-3, 1e-4), (5e-3, 5e-3, 5e-3, 5e-3, 5e-4))
    input_delays: tuple = (1, 2)
    rate_limits: tuple = (1000.0, 250.0)
    modal_damping: tuple = (0.001, 0.005, 0.02)
    damping_delay: bool = True
    latency: tuple = ()
    worst_case_box: float = 0.3
    worst_case_parameters: tuple = BOX_PARAMETERS
    worst_case_vertices: bool = True
    worst_case_draws: int = 16
    worst_case_refine: int = 3
    worst_case_rounds: int = 2
    worst_case_seed: int = 0
    runaway: float = 10.0

    def __post_init__(self):
        from controllers.realtime import check_latency

        from ..metrics import METRICS
        from ..experiment.specs import available_controllers

        def fail(name, value, allowed):
            raise ValueError(f"[robustness] {name} = {value!r} is not allowed: {allowed}")

        def ints(name, lo):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                fail(name, v, f"must be an integer >= {lo}")

        for name in ("controllers", "scenarios", "design_modes", "parameters", "parameter_errors",
                     "noise_levels", "input_delays", "rate_limits", "modal_damping", "latency",
                     "worst_case_parameters"):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                fail(name, v, "must be a list")
            object.__setattr__(self, name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        allowed = available_controllers(ablations=True)
        for c in self.controllers:
            if c not in allowed:
                fail("controllers", c, f"must be among {', '.join(allowed)}")
        if not self.controllers or not self.scenarios:
            fail("controllers" if not self.controllers else "scenarios", [], "must not be empty")
        from ..experiment.scenarios import get_scenario

        for s in self.scenarios:
            try:
                get_scenario(s)
            except ValueError as exc:
                fail("scenarios", s, str(exc))
        ints("seeds", 1)
        ints("plant_modes", 1)
        for name in ("worst_case_draws", "worst_case_refine", "worst_case_rounds", "worst_case_seed"):
            ints(name, 0)
        if self.metric not in METRICS:
            fail("metric", self.metric, f"must be one of {', '.join(METRICS)}")
        if self.duration is not None and not (isinstance(self.duration, (int, float)) and
                                              not isinstance(self.duration, bool) and
                                              math.isfinite(self.duration) and self.duration > 0):
            fail("duration", self.duration, "must be a finite number of seconds > 0")
        for m in self.design_modes:
            if isinstance(m, bool) or not isinstance(m, int) or not 1 <= m <= 30:
                fail("design_modes", m, "each must be an integer in [1, 30]")
        for p in self.parameters:
            if p not in _PARAMETER_GROUPS:
                fail("parameters", p, f"each must be one of {', '.join(_PARAMETER_GROUPS)}")
        for e in self.parameter_errors:
            if isinstance(e, bool) or not isinstance(e, (int, float)) or not 0 < e < 1:
                fail("parameter_errors", e, "each must be a relative error in (0, 1)")
        for n in self.noise_levels:
            if not (isinstance(n, tuple) and len(n) == 5 and all(
                    isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
                    for v in n)):
                fail("noise_levels", n, "each must be 5 finite standard deviations >= 0")
        for d in self.input_delays:
            if isinstance(d, bool) or not isinstance(d, int) or not 1 <= d <= 1000:
                fail("input_delays", d, "each must be an integer number of samples in [1, 1000]")
        for r in self.rate_limits:
            if isinstance(r, bool) or not isinstance(r, (int, float)) or not (math.isfinite(r) and r > 0):
                fail("rate_limits", r, "each must be a finite rate > 0 [N/s]")
        for z in self.modal_damping:
            if isinstance(z, bool) or not isinstance(z, (int, float)) or not 0 < z < 1:
                fail("modal_damping", z, "each must be a damping ratio in (0, 1)")
        for p in self.worst_case_parameters:
            if p not in BOX_CANDIDATES:
                fail("worst_case_parameters", p, f"each must be one of {', '.join(BOX_CANDIDATES)}")
        if not self.worst_case_parameters or len(set(self.worst_case_parameters)) != len(self.worst_case_parameters):
            fail("worst_case_parameters", list(self.worst_case_parameters), "must be distinct names, at least one")
        for lat in self.latency:
            try:
                check_latency(lat)
            except ValueError as exc:
                fail("latency", lat, str(exc))
        b = self.worst_case_box
        if isinstance(b, bool) or not isinstance(b, (int, float)) or not 0 <= b < 1:
            fail("worst_case_box", b, "must be a relative error in [0, 1) (0: no worst case)")
        if not (isinstance(self.runaway, (int, float)) and self.runaway > 1):
            fail("runaway", self.runaway, "must be a number > 1")
        for name in ("model_swap", "damping_delay", "worst_case_vertices"):
            if getattr(self, name) not in (True, False) or not isinstance(getattr(self, name), bool):
                fail(name, getattr(self, name), "must be true or false")

    @classmethod
    def from_toml(cls, path) -> "RobustnessConfig":
        """Read the ``[robustness]`` table of a TOML file (an untrusted file: every key checked).

        Raises
        ------
        ValueError
            For a file that is not TOML, a missing table, an unknown key or a bad value.
        """
        path = Path(path)
        try:
            doc = tomllib.loads(path.read_text(encoding="utf-8"))
        except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
            raise ValueError(f"{path}: cannot read a TOML file: {exc}") from None
        return cls.from_dict(doc, where=str(path))

    @classmethod
    def from_dict(cls, doc: dict, where: str = "config") -> "RobustnessConfig":
        """The configuration from a parsed document holding a ``[robustness]`` table."""
        extra = sorted(set(doc) - {"robustness"})
        if "robustness" not in doc or not isinstance(doc["robustness"], dict):
            raise ValueError(f"{where}: needs a [robustness] table")
        if extra:
            raise ValueError(f"{where}: unknown table(s) {extra}: only [robustness] is allowed")
        table = doc["robustness"]
        allowed = [f.name for f in fields(cls)]
        unknown = sorted(set(table) - set(allowed))
        if unknown:
            raise ValueError(f"{where}: [robustness] has no key {unknown[0]!r}: allowed are {', '.join(allowed)}")
        return cls(**table)


@dataclass(frozen=True)
class Condition:
    """One cell column of the matrix: how the plant, design, sensor and actuator differ.

    Attributes
    ----------
    label : str
        Column label, e.g. ``"C_d +30 %"``.
    axis : str
        ``nominal``, ``model``, ``modes``, ``parameter``, ``noise``, ``delay``, ``damping``,
        ``damping-delay``, ``rate``, ``latency``.
    slug : str
        Part of the scenario names (lower case).
    plant : dict
        CraneParams changes of the plant (absolute values).
    design : dict
        CraneParams changes of the design model, on the base scenario's plant.
    noise : tuple of 5 float, optional
        Sensor noise (replaces the scenario's).
    input_delay : int
        Samples.
    rate_limit : float, optional
        [N/s].
    latency : str or float
        ``"none"``, ``"measured"`` or seconds.
    """

    label: str
    axis: str
    slug: str
    plant: dict = field(default_factory=dict)
    design: dict = field(default_factory=dict)
    noise: tuple | None = None
    input_delay: int = 0
    rate_limit: float | None = None
    latency: object = "none"


def conditions(config: RobustnessConfig, nominal=None) -> list[Condition]:
    """The conditions of ``config``, nominal first, one axis at a time.

    Parameters
    ----------
    config : RobustnessConfig
    nominal : ocp_crane.CraneParams, optional
        The nominal parameters the relative errors scale (default ``CraneParams()``).
    """
    from ocp_crane import CraneParams

    p0 = nominal or CraneParams()
    out = [Condition("nominal", "nominal", "nom")]
    if config.model_swap:
        other = "consistent" if p0.model == "faithful" else "faithful"
        out += [Condition(f"{other} plant, exact design", "model", f"{other[:4]}",
                          plant={"model": other}, design={"model": other}),
                Condition(f"{p0.model} design, {other} plant", "model", f"{p0.model[:4]}-on-{other[:4]}",
                          plant={"model": other}),
                Condition(f"{other} design, {p0.model} plant", "model", f"{other[:4]}-on-{p0.model[:4]}",
                          design={"model": other})]
    n_quad = max(p0.n_quad, 2 * config.plant_modes)
    for m in config.design_modes:
        out.append(Condition(f"{m}-mode design, {config.plant_modes}-mode plant", "modes",
                             f"modes{m}-on-{config.plant_modes}",
                             plant={"n_modes": config.plant_modes, "n_quad": n_quad},
                             design={"n_modes": m, "n_quad": max(p0.n_quad, 2 * m)}))
    for group in config.parameters:
        for e in config.parameter_errors:
            for sign in (-1, 1):
                f = 1 + sign * e
                pct = f"{sign * e * 100:+.0f} %"
                out.append(Condition(f"{group} {pct}", "parameter",
                                     f"{group.lower()}{'+' if sign > 0 else 'm'}{round(e * 100)}",
                                     plant={n: getattr(p0, n) * f for n in _PARAMETER_GROUPS[group]}))
    for i, n in enumerate(config.noise_levels):
        out.append(Condition(f"noise {n[0] * 1e3:g} mm, {n[1] * 1e3:g} mm/s", "noise", f"noise{i + 1}",
                             noise=tuple(float(v) for v in n)))
    for d in config.input_delays:
        out.append(Condition(f"input delay {d}", "delay", f"delay{d}", input_delay=int(d)))
    for z in config.modal_damping:
        out.append(Condition(f"plant ζ = {100 * z:g} %", "damping", f"zeta{100 * z:g}pct",
                             plant={"modal_damping_ratio": float(z)}))
    if config.damping_delay:
        for d in config.input_delays:
            for z in config.modal_damping:
                out.append(Condition(f"input delay {d}, plant ζ = {100 * z:g} %", "damping-delay",
                                     f"delay{d}-zeta{100 * z:g}pct", plant={"modal_damping_ratio": float(z)},
                                     input_delay=int(d)))
    for r in config.rate_limits:
        out.append(Condition(f"rate limit {r:g} N/s", "rate", f"rate{r:g}", rate_limit=float(r)))
    for lat in config.latency:
        out.append(Condition(f"latency {lat}", "latency", f"latency-{lat}", latency=lat))
    return out


def _scenario(base, cond: Condition, duration):
    """The base scenario under ``cond``; the design is always explicit (never the perturbed plant)."""
    plant = replace(base.plant, **cond.plant)
    design = replace(base.design_params, **cond.design)
    changes = {"name": f"{base.base_name}-rob-{cond.slug}-v{base.version}", "plant": plant, "design": design,
               "description": f"{base.description} [{cond.label}]"}
    if cond.noise is not None:
        changes["measurement_noise"] = cond.noise
    if duration is not None:
        changes["duration"] = float(duration)
    return base.with_(**changes)


def _spec(name: str, cond: Condition):
    """The controller ``name`` built for a scenario, wrapped for the condition's actuator."""
    from ..experiment.specs import ControllerSpec, controller_spec

    base = controller_spec(name)
    if cond.input_delay == 0 and cond.rate_limit is None and cond.latency == "none":
        return base

    def factory(sc):
        from controllers.realtime import with_actuation

        return with_actuation(base.build(sc), latency=cond.latency, input_delay=cond.input_delay,
                              rate_limit=cond.rate_limit)

    factory.__qualname__ = f"robustness[{cond.slug}]"
    return ControllerSpec(name, factory)


def _run(names, scenarios, cond, n_seeds):
    """One campaign (no parameter ranges: the scenarios carry the plants): its rows.

    Columns as :class:`studies.run.pipeline.CampaignRuns` ``runs``, with ``draw`` renamed
    ``seed_index``; the seeds are each scenario's own (``scenario_seeds=True``).
    """
    from ..experiment.campaign import Campaign
    from ..metrics import METRICS
    from ..run.pipeline import execute_campaign

    campaign = Campaign(name=f"robustness-{cond.slug}", controllers=tuple(_spec(n, cond) for n in names),
                        scenarios=tuple(scenarios), draws=int(n_seeds), scenario_seeds=True,
                        metrics=tuple(METRICS), chunk_size=int(n_seeds))
    runs = execute_campaign(campaign, throw=False).runs
    return runs.rename(columns={"draw": "seed_index"})


@dataclass
class RobustnessResult:
    """What :func:`run_robustness` returns.

    Attributes
    ----------
    table : pandas.DataFrame
        One row per controller x condition x scenario x seed: ``controller, scenario,
        condition, axis, seed_index, seed, status``, every metric, ``relative`` (the chosen
        metric over the same controller's nominal run), ``diverged, limit_cycle, valid``; the
        worst-case rows have ``axis = "worst-case"``, the parameters ``p_<name>`` of the
        worst point, where it was found (``worst_stage``) and the worst vertex's metric.
    config : RobustnessConfig
    conditions : list of Condition
    """

    table: "object"
    config: RobustnessConfig
    conditions: list

    def write(self, folder) -> Path:
        """Write ``robustness.csv`` into ``folder`` (created); returns its path."""
        folder = Path(folder)
        folder.mkdir(parents=True, exist_ok=True)
        path = folder / "robustness.csv"
        self.table.to_csv(path, index=False)
        return path


def _flags(df, metric: str, runaway: float):
    """Add ``diverged``, ``limit_cycle`` (bool) and ``valid`` to a table of runs (in place)."""
    move = df["move_size"].abs().clip(lower=1e-9)
    runaway_run = df["max_error"] > runaway * move
    status = df["status"].astype(str)
    # "invalid: ..." (outside the scenario's validity envelope) ran to the end: not diverged
    outside = status.str.startswith("invalid")
    df["diverged"] = ((status != "ok") & ~outside) | runaway_run.fillna(False)
    df["limit_cycle"] = (df["limit_cycle"] == 1.0) & ~df["diverged"]
    df["valid"] = ~df["diverged"] & ~outside & np.isfinite(df[metric].astype(float))
    return df


def run_robustness(config: RobustnessConfig, *, progress=None) -> RobustnessResult:
    """Run the matrix of ``config`` (and its worst case).

    Parameters
    ----------
    config : RobustnessConfig
    progress : callable, optional
        Called as ``progress(done, total, label)`` after each condition.

    Returns
    -------
    RobustnessResult
    """
    import pandas as pd

    from ..experiment.scenarios import get_scenario

    bases = [get_scenario(s) for s in config.scenarios]
    conds = conditions(config, bases[0].plant)
    frames = []
    total = len(conds) + (1 if config.worst_case_box > 0 else 0)
    for i, cond in enumerate(conds):
        scs = [_scenario(b, cond, config.duration) for b in bases]
        df = _run(config.controllers, scs, cond, config.seeds).copy()
        base_of = {sc.name: b.name for sc, b in zip(scs, bases)}
        moves = {sc.name: sc.reference.last_move for sc in scs}
        df["move_size"] = [_move_size(moves[s]) for s in df["scenario"]]
        df["scenario"] = [base_of[s] for s in df["scenario"]]
        df.insert(2, "condition", cond.label)
        df.insert(3, "axis", cond.axis)
        frames.append(df)
        if progress is not None:
            progress(i + 1, total, cond.label)
    table = pd.concat(frames, ignore_index=True)
    if config.worst_case_box > 0:
        worst = [worst_case(name, b, config) for name in config.controllers for b in bases]
        table = pd.concat([table, pd.DataFrame(worst)], ignore_index=True)
        if progress is not None:
            progress(total, total, "worst case")
    _flags(table, config.metric, config.runaway)
    nominal = table[table["axis"] == "nominal"].set_index(["controller", "scenario", "seed_index"])[config.metric]
    keys = list(zip(table["controller"], table["scenario"], table["seed_index"]))
    ref = np.array([nominal.get(k, np.nan) for k in keys], dtype=float)
    table["relative"] = table[config.metric].astype(float) / ref
    return RobustnessResult(table=table, config=config, conditions=conds)


def _move_size(move) -> float:
    start = 0.0 if move.start is None else move.start
    return abs(move.target - start) or 1.0


def box_vertices(k: int, box: float) -> list[tuple]:
    """The vertices of the box ``[-box, box]^k``: all ``2^k`` for ``k <= 8``; above, a regular
    ``2^(k-p)`` fraction in 256 runs (the first 8 coordinates a full factorial, each further one
    the product of the signs of as many of them as possible: 255, 254, ... in the Sylvester
    Hadamard order). Coordinate ``j`` of vertex ``i`` is ``-box`` where bit ``j`` of ``i`` is set,
    so vertex 0 is all ``+box``.

    Raises
    ------
    ValueError
        For ``k`` outside ``[1, 16]``.
    """
    if isinstance(k, bool) or not isinstance(k, int) or not 1 <= k <= 16:
        raise ValueError(f"k = {k!r} is not allowed: must be an integer number of box parameters in [1, 16]")
    if k <= FULL_VERTICES:
        columns = [1 << j for j in range(k)]
        runs = 1 << k
    else:
        runs = 1 << FULL_VERTICES
        extra = sorted((c for c in range(runs) if bin(c).count("1") >= 2),
                       key=lambda c: (-bin(c).count("1"), -c))[:k - FULL_VERTICES]
        columns = [1 << j for j in range(FULL_VERTICES)] + extra
    # Sylvester Hadamard entry (i, c) = (-1)^popcount(i & c)
    return [tuple(float(box) * (-1.0 if bin(i & c).count("1") % 2 else 1.0) for c in columns) for i in range(runs)]


def search_box(evaluate, k: int, box: float, *, vertices: bool = True, draws: int = 16, refine: int = 3,
               rounds: int = 2, seed: int = 0):
    """The point of ``[-box, box]^k`` with the largest score, searched in three stages.

    1. the vertices (:func:`box_vertices`), when ``vertices``;
    2. ``draws`` Latin-hypercube points (seeded by ``seed``);
    3. ``rounds`` times, every coordinate of each of the ``refine`` worst points so far moved
       by ``+-step`` (``box / 2``, halved each round, clipped to the box).

    Parameters
    ----------
    evaluate : callable
        ``evaluate(points) -> scores``: a list of ``k``-tuples to a list of floats (larger is
        worse; ``inf`` for a diverged run), called once per stage (a batch).

    Returns
    -------
    point : tuple
        The worst point (the first evaluated among equals).
    evaluated : dict
        Every point evaluated -> ``(score, stage)`` with stage ``"vertex"``, ``"lhs"`` or
        ``"search"``, in evaluation order.
    """
    from scipy.stats import qmc

    evaluated: dict = {}

    def run(points, stage):
        points = [p for p in dict.fromkeys(points) if p not in evaluated]
        if points:
            evaluated.update((p, (float(v), stage)) for p, v in zip(points, evaluate(points)))

    if vertices:
        run(box_vertices(k, box), "vertex")
    if draws > 0:
        lhs = qmc.LatinHypercube(d=k, seed=seed).random(draws)
        run([tuple(float(-box + 2 * box * u) for u in row) for row in lhs], "lhs")
    step = box / 2
    for _ in range(rounds):
        worst = sorted(evaluated, key=lambda p: evaluated[p][0], reverse=True)[:refine]
        candidates = []
        for p in worst:
            for j in range(k):
                for sgn in (-1.0, 1.0):
                    q = list(p)
                    q[j] = float(np.clip(q[j] + sgn * step, -box, box))
                    candidates.append(tuple(q))
        run(candidates, "search")
        step /= 2
    if not evaluated:
        raise ValueError("search_box: nothing to evaluate (no vertices and no draws)")
    return max(evaluated, key=lambda p: evaluated[p][0]), evaluated


def worst_case(name: str, base, config: RobustnessConfig) -> dict:
    """The worst ``config.metric`` of controller ``name`` over the parameter box.

    The plant's ``config.worst_case_parameters`` are scaled by ``1 + e`` with ``e`` in
    ``[-box, box]``; the design keeps the nominal values. The search is :func:`search_box`:
    the vertices, ``worst_case_draws`` Latin-hypercube draws, then ``worst_case_rounds``
    rounds of a coordinate search around the ``worst_case_refine`` worst points. A diverged
    run, or a non-finite metric, counts as the worst possible (``inf``). One seed (the
    scenario's first).

    Returns
    -------
    dict
        A row: ``controller, scenario, condition, axis = "worst-case", seed_index, seed,
        status``, the metrics of the worst run, ``p_<name>`` (relative errors of the worst
        point), ``worst_stage`` (``vertex``, ``lhs`` or ``search``: where it was found),
        ``worst_vertex`` (the worst vertex's metric), ``evaluations``.
    """
    box = config.worst_case_box
    names = tuple(config.worst_case_parameters)
    p0 = base.plant
    cond_label = f"worst case ±{box * 100:g} %"
    rows: dict = {}

    def scenarios(points):
        out = []
        for j, e in enumerate(points):
            plant = replace(p0, **{n: getattr(p0, n) * (1 + v) for n, v in zip(names, e)})
            sc = base.with_(name=f"{base.base_name}-wc{len(rows) + j}-v{base.version}", plant=plant,
                            design=base.design_params)
            out.append(sc if config.duration is None else sc.with_(duration=float(config.duration)))
        return out

    def evaluate(points):
        scs = scenarios(points)
        by_name = {r["scenario"]: r for r in
                   _run([name], scs, Condition("worst", "worst-case", "wc"), 1).to_dict("records")}
        scores = []
        for p, sc in zip(points, scs):
            r = by_name[sc.name]
            runaway = r.get("max_error", np.nan) > config.runaway * _move_size(sc.reference.last_move)
            v = float(r.get(config.metric, np.nan))
            scores.append(math.inf if (r["status"] != "ok" or runaway or not math.isfinite(v)) else v)
            rows[p] = (r, sc)
        return scores

    p_worst, evaluated = search_box(evaluate, len(names), box, vertices=config.worst_case_vertices,
                                    draws=max(config.worst_case_draws, 0 if config.worst_case_vertices else 1),
                                    refine=config.worst_case_refine, rounds=config.worst_case_rounds,
                                    seed=config.worst_case_seed)
    row, sc = rows[p_worst]
    row = dict(row)
    vertex_scores = [v for v, stage in evaluated.values() if stage == "vertex"]
    row.update({"scenario": base.name, "condition": cond_label, "axis": "worst-case",
                "move_size": _move_size(sc.reference.last_move), "evaluations": len(evaluated),
                "worst_stage": evaluated[p_worst][1],
                "worst_vertex": max(vertex_scores) if vertex_scores else math.nan})
    row.update({f"p_{n_}": v for n_, v in zip(names, p_worst)})
    return row


def worst_points(table, metric: str = "mse"):
    """The worst-case rows of a robustness table with the coordinates of their worst points.

    Returns
    -------
    pandas.DataFrame
        One row per controller and base scenario: ``controller, scenario``, the metric,
        ``relative`` (to the nominal run), ``worst_stage``, ``worst_vertex`` (the worst vertex's
        metric), ``evaluations`` and ``p_<name>`` (relative errors of the worst point).
    """
    wc = table[table["axis"] == "worst-case"]
    coords = [c for c in wc.columns if c.startswith("p_") and wc[c].notna().any()]
    keep = ["controller", "scenario", metric, "relative", "worst_stage", "worst_vertex", "evaluations", *coords]
    return wc[[c for c in keep if c in wc.columns]].reset_index(drop=True)


def summarize_matrix(table, metric: str = "mse"):
    """Controllers x conditions: the geometric mean of ``relative`` and the flags' counts.

    Returns
    -------
    pandas.DataFrame
        Index ``(controller, condition)`` in table order, columns ``axis, relative`` (geometric
        mean over scenarios and seeds of the valid runs), ``runs, diverged, limit_cycle,
        invalid``.
    """
    import pandas as pd

    rows = []
    for (ctrl, cond), g in table.groupby(["controller", "condition"], sort=False):
        rel = g.loc[g["valid"], "relative"].astype(float)
        rel = rel[np.isfinite(rel) & (rel > 0)]
        rows.append({"controller": ctrl, "condition": cond, "axis": g["axis"].iloc[0],
                     "relative": float(np.exp(np.mean(np.log(rel)))) if len(rel) else math.nan,
                     "runs": len(g), "diverged": int(g["diverged"].sum()),
                     "limit_cycle": int(g["limit_cycle"].sum()), "invalid": int((~g["valid"]).sum())})
    return pd.DataFrame(rows).set_index(["controller", "condition"])
