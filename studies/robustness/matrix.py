"""The robustness matrix: every controller under every kind of model error, sensor and actuator.

A robustness study runs the controllers on a few base scenarios under a grid of *conditions*,
one axis at a time away from the nominal case, and records per controller x condition the
metrics, the chosen metric relative to the same controller's nominal run, and three flags:

=================  ===================================================================
flag               meaning
=================  ===================================================================
``diverged``       the run stopped (plant check or controller error), or ran away: its
                   largest tracking error exceeds ``runaway`` times the size of the move
``limit_cycle``    :func:`studies.metrics.limit_cycle`: a sustained oscillation of the
                   input with the input at a bound at least 20 % of the final third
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
- **rate**: an actuator rate limit [N/s] (:class:`controllers.realtime.RateLimit`);
- **latency** (optional): the measured compute time applied (:class:`controllers.realtime.Latency`).

The controllers always design with explicit parameters (never the perturbed plant's).
The worst case over the parameter box (``C_a, C_d, EI, m_t, m_r`` within +-``box``) is searched
per controller and base scenario: a Latin hypercube of draws, then a coordinate search
around the worst draws (:func:`worst_case`).

Everything is a function of the configuration and the scenarios' seeds; each condition is one
:class:`~studies.experiment.campaign.Campaign` executed by
:func:`studies.run.pipeline.execute_campaign` (one batched closed loop per controller and
group of scenarios; no paired statistics).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace
from pathlib import Path

import numpy as np

__all__ = ["RobustnessConfig", "Condition", "conditions", "run_robustness", "worst_case",
           "BOX_PARAMETERS", "summarize_matrix"]

#: Parameters of the worst-case box (relative errors of the plant against the design).
BOX_PARAMETERS = ("C_a", "C_d", "EI", "m_t", "m_r")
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
    latency : tuple
        ``"measured"`` or seconds: computation-latency conditions (default none: measured
        latencies make the results depend on the machine).
    worst_case_box : float
        Half-width of the worst-case box as a relative error (0: no worst case).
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
    latency: tuple = ()
    worst_case_box: float = 0.3
    worst_case_draws: int = 16
    worst_case_refine: int = 3
    worst_case_rounds: int = 2
    worst_case_seed: int = 0
    runaway: float = 10.0

    def __post_init__(self):
        from controllers import controller_names
        from controllers.realtime import check_latency

        from ..metrics import METRICS

        def fail(name, value, allowed):
            raise ValueError(f"[robustness] {name} = {value!r} is not allowed: {allowed}")

        def ints(name, lo, hi):  # bounded above too: a huge count passes the file and exhausts the run
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                fail(name, v, f"must be an integer in [{lo}, {hi}]")

        for name in ("controllers", "scenarios", "design_modes", "parameters", "parameter_errors",
                     "noise_levels", "input_delays", "rate_limits", "latency"):
            v = getattr(self, name)
            if isinstance(v, (str, bytes)) or not hasattr(v, "__iter__"):
                fail(name, v, "must be a list")
            object.__setattr__(self, name, tuple(tuple(x) if isinstance(x, list) else x for x in v))
        allowed = controller_names()
        for c in self.controllers:
            if c not in allowed:
                fail("controllers", c, f"must be among {', '.join(allowed)}")
        if not self.controllers or not self.scenarios:
            fail("controllers" if not self.controllers else "scenarios", [], "must not be empty")
        from ..experiment import get_scenario

        for s in self.scenarios:
            try:
                get_scenario(s)
            except ValueError as exc:
                fail("scenarios", s, str(exc))
        from ..experiment import LIMITS, MAX_DRAWS, MAX_PERIODS

        ints("seeds", 1, MAX_DRAWS)
        ints("plant_modes", 1, 30)
        ints("worst_case_draws", 0, 10_000)
        ints("worst_case_refine", 0, 1_000)
        ints("worst_case_rounds", 0, 30)
        ints("worst_case_seed", 0, LIMITS["integer"])
        if self.metric not in METRICS:
            fail("metric", self.metric, f"must be one of {', '.join(METRICS)}")
        if self.duration is not None and not (isinstance(self.duration, (int, float)) and
                                              not isinstance(self.duration, bool) and
                                              math.isfinite(self.duration) and self.duration > 0):
            fail("duration", self.duration, "must be a finite number of seconds > 0")
        if self.duration is not None:
            for s in self.scenarios:
                longest = MAX_PERIODS * get_scenario(s).dt
                if self.duration > longest:
                    fail("duration", self.duration, f"must be at most {longest:g} s ({MAX_PERIODS} periods of {s})")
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
        if self.model_swap not in (True, False):
            fail("model_swap", self.model_swap, "must be true or false")

    @classmethod
    def from_toml(cls, path) -> "RobustnessConfig":
        """Read the ``[robustness]`` table of a TOML file (an untrusted file: every key checked,
        :mod:`studies.experiment.tomlfile`).

        Raises
        ------
        studies.experiment.tomlfile.TomlFileError
            One line: a file that is not TOML, a missing table, an unknown key or a bad value.
        """
        from ..experiment import read_toml

        path = Path(path)
        return cls.from_dict(read_toml(path, what="a robustness file is a page of TOML"), where=path.name)

    @classmethod
    def from_dict(cls, doc: dict, where: str = "config") -> "RobustnessConfig":
        """The configuration from a parsed document holding a ``[robustness]`` table."""
        from ..experiment import Checker, first_line

        ck = Checker(where)
        ck.keys("top level:", doc, {"robustness": ("table", True)})
        table = doc["robustness"]
        ck.keys("[robustness]", table, {f.name: ("any", False) for f in fields(cls)})
        for key, value in table.items():
            ck.plain("[robustness]", key, value)
        try:
            return cls(**table)
        except (TypeError, ValueError) as exc:
            ck.fail("", first_line(exc))


@dataclass(frozen=True)
class Condition:
    """One cell column of the matrix: how the plant, design, sensor and actuator differ.

    Attributes
    ----------
    label : str
        Column label, e.g. ``"C_d +30 %"``.
    axis : str
        ``nominal``, ``model``, ``modes``, ``parameter``, ``noise``, ``delay``, ``rate``, ``latency``.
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
    from ..experiment import ControllerSpec, controller_spec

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
    """One campaign (no parameter ranges: the scenarios carry the plants), executed.

    The seeds are each scenario's own (``scenario_seeds=True``).

    Returns
    -------
    studies.run.campaign_result.CampaignResult
    """
    from ..experiment import Campaign
    from ..metrics import METRICS
    from ..run import execute_campaign

    campaign = Campaign(name=f"robustness-{cond.slug}", controllers=tuple(_spec(n, cond) for n in names),
                        scenarios=tuple(scenarios), draws=int(n_seeds), scenario_seeds=True,
                        metrics=tuple(METRICS), chunk_size=int(n_seeds))
    return execute_campaign(campaign, throw=False)


def _flags(df, metric: str, runaway: float):
    """Add ``diverged``, ``limit_cycle`` (bool) and ``valid`` to a table of runs (in place)."""
    move = df["move_size"].abs().clip(lower=1e-9)
    runaway_run = df["max_error"] > runaway * move
    # outside the scenario's validity envelope, the run went to its end: not diverged
    outside = df["outcome"] == "invalid"
    df["diverged"] = ((df["outcome"] != "ok") & ~outside) | runaway_run.fillna(False)
    df["limit_cycle"] = (df["limit_cycle"] == 1.0) & ~df["diverged"]
    df["valid"] = ~df["diverged"] & ~outside & np.isfinite(df[metric].astype(float))
    return df


def run_robustness(config: RobustnessConfig, *, progress=None):
    """Run the matrix of ``config`` (and its worst case).

    Parameters
    ----------
    config : RobustnessConfig
    progress : callable, optional
        Called as ``progress(done, total, label)`` after each condition.

    Returns
    -------
    studies.run.campaign_result.CampaignResult
        Its runs: one row per controller x condition x scenario x draw (the ``run`` index
        counts them all), every metric, ``condition, axis``, ``relative`` (the chosen metric
        over the same controller's nominal run), ``diverged, limit_cycle, valid``; the
        worst-case rows have ``axis = "worst-case"``, the parameters ``p_<name>`` of the worst
        point and ``evaluations``. Its configuration: the ``[robustness]`` table and every
        condition's scenarios and gains; its summary: the condition labels and the wall time.
    """
    import time
    from dataclasses import asdict

    import pandas as pd

    from ..experiment import get_scenario
    from ..run import CampaignResult, provenance

    start = time.perf_counter()
    bases = [get_scenario(s) for s in config.scenarios]
    conds = conditions(config, bases[0].plant)
    frames, scenarios, gains, metrics = [], {}, {}, []
    total = len(conds) + (1 if config.worst_case_box > 0 else 0)
    for i, cond in enumerate(conds):
        scs = [_scenario(b, cond, config.duration) for b in bases]
        done = _run(config.controllers, scs, cond, config.seeds)
        scenarios.update(done.config["scenarios"])
        gains.update(done.config["gains"])
        metrics = done.config["campaign"]["metrics"]
        df = done.runs.copy()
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
    table["run"] = range(len(table))  # one run index over every condition's campaign
    _flags(table, config.metric, config.runaway)
    nominal = table[table["axis"] == "nominal"].set_index(["controller", "scenario", "draw"])[config.metric]
    keys = list(zip(table["controller"], table["scenario"], table["draw"]))
    ref = np.array([nominal.get(k, np.nan) for k in keys], dtype=float)
    table["relative"] = table[config.metric].astype(float) / ref
    resolved = {"robustness": {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(config).items()},
                "campaign": {"name": "robustness", "metrics": metrics, "draws": config.seeds, "parameters": []},
                "scenarios": scenarios, "gains": gains}
    table["campaign"], table["config_hash"] = "robustness", provenance(resolved)["config_hash"]
    return CampaignResult(name="robustness", config=resolved, runs=table, provenance=provenance(resolved),
                          summary={"conditions": [c.label for c in conds], "wall_time": time.perf_counter() - start})


def _move_size(move) -> float:
    start = 0.0 if move.start is None else move.start
    return abs(move.target - start) or 1.0


def worst_case(name: str, base, config: RobustnessConfig) -> dict:
    """The worst ``config.metric`` of controller ``name`` over the parameter box.

    The plant's ``C_a, C_d, EI, m_t, m_r`` are scaled by ``1 + e`` with ``e`` in
    ``[-box, box]``; the design keeps the nominal values. Search: ``worst_case_draws``
    Latin-hypercube draws (seeded); then, ``worst_case_rounds`` times, every coordinate of
    each of the ``worst_case_refine`` worst points is moved by ``+-step`` (``box / 2``,
    halved each round, clipped to the box) and a move is kept if it makes the metric worse.
    A diverged run, or a non-finite metric, counts as the worst possible (``inf``). One seed
    (the scenario's first).

    Returns
    -------
    dict
        A row: ``controller, scenario, condition, axis = "worst-case", draw, seed,
        status, outcome``, the metrics of the worst run, ``p_<name>`` (relative errors of the worst
        point) and ``evaluations``.
    """
    from scipy.stats import qmc

    box = config.worst_case_box
    p0 = base.plant
    cond_label = f"worst case ±{box * 100:g} %"

    def scenarios(points):
        out = []
        for j, e in enumerate(points):
            plant = replace(p0, **{n: getattr(p0, n) * (1 + v) for n, v in zip(BOX_PARAMETERS, e)})
            sc = base.with_(name=f"{base.base_name}-wc{j}-v{base.version}", plant=plant, design=base.design_params)
            out.append(sc if config.duration is None else sc.with_(duration=float(config.duration)))
        return out

    def evaluate(points):
        rows = _run([name], scenarios(points), Condition("worst", "worst-case", "wc"), 1).runs.to_dict("records")
        by_name = {r["scenario"]: r for r in rows}
        scs = scenarios(points)
        out = []
        for sc in scs:
            r = by_name[sc.name]
            runaway = r.get("max_error", np.nan) > config.runaway * _move_size(sc.reference.last_move)
            v = float(r.get(config.metric, np.nan))
            score = math.inf if (r["outcome"] != "ok" or runaway or not math.isfinite(v)) else v
            out.append((score, r, sc))
        return out

    n = max(config.worst_case_draws, 1)
    lhs = qmc.LatinHypercube(d=len(BOX_PARAMETERS), seed=config.worst_case_seed).random(n)
    points = [tuple(-box + 2 * box * u) for u in lhs]
    evaluated = dict(zip(points, evaluate(points)))
    step = box / 2
    for _ in range(config.worst_case_rounds):
        worst = sorted(evaluated, key=lambda p: evaluated[p][0], reverse=True)[:config.worst_case_refine]
        candidates = []
        for p in worst:
            for j in range(len(p)):
                for s in (-step, step):
                    q = list(p)
                    q[j] = float(np.clip(q[j] + s, -box, box))
                    q = tuple(q)
                    if q not in evaluated and q not in candidates:
                        candidates.append(q)
        if candidates:
            evaluated.update(zip(candidates, evaluate(candidates)))
        step /= 2
    p_worst = max(evaluated, key=lambda p: evaluated[p][0])
    score, row, sc = evaluated[p_worst]
    row = dict(row)
    row.update({"scenario": base.name, "condition": cond_label, "axis": "worst-case",
                "move_size": _move_size(sc.reference.last_move), "evaluations": len(evaluated)})
    row.update({f"p_{n_}": v for n_, v in zip(BOX_PARAMETERS, p_worst)})
    return row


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
