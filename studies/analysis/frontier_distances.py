"""Every run as a distance to its hindsight frontier (:mod:`studies.analysis.frontier`), and which scenarios rank.

Distances (columns of the runs table, :func:`attach_frontier`):

- ``frontier_excess_mse`` [-]: ``mse / F(activity) - 1``, ``mse`` the run's value of its
  scenario's yardstick (:attr:`Scenario.yardstick <studies.experiment.scenarios.Scenario>`: the
  ``mse`` column, or ``regulation_mse`` for a regulation scenario, the metric the frontier
  minimises), ``F`` the frontier's MSE at the run's activity: the lower envelope of the points in (activity, MSE), non-increasing,
  interpolated linearly in ``log10(activity)``, equal to the floor beyond the largest
  activity, ``nan`` below the smallest (not covered by the grid);
- ``frontier_excess_mse_max`` [-]: ``mse / B(activity) - 1``, ``B`` the supporting-line bound
  (:meth:`~studies.analysis.frontier.Frontier.lower_bound`): where the points are global optima the frontier lies between
  ``B`` and ``F``, so the true excess lies between the two columns (their gap is the grid's
  resolution; on the drag-free case the upper one is proven);
- ``frontier_epsilon`` [decades]: the additive epsilon-indicator of the run against the
  points in ``log10`` of (MSE, activity, sway): ``min_f max_i (log10 r_i - log10 f_i)``, how
  many decades the run must improve in every coordinate at once to reach a frontier point
  (> 0 above the frontier; sways below :data:`~studies.analysis.frontier.SWAY_RESOLUTION` count as that).

Against which reference (the ``reference`` column): ``"hindsight"``, the frontier, or
``"causal"``, where knowing the disturbance matters (:attr:`CausalReference.matters`: the calm
run's floor plan replayed on the disturbed run is more than :data:`HINDSIGHT_MATTERS` above the
floor) and the calm plan is cached (never solved here; stored for :data:`CAUSAL_PLANS`). Then
``frontier_mse``, ``frontier_excess_mse`` and ``frontier_epsilon`` are taken against the causal
plan's points replayed with the disturbance, the same way: the lower envelope of the points in
(activity, MSE) interpolated in ``log10(activity)`` (:meth:`CausalReference.mse_at`; NaN below
its smallest activity), and the epsilon-indicator against its points. A negative excess against
the causal plan is allowed and meaningful (the controller beats the plan: feedback knows the
disturbance as it comes). ``frontier_excess_mse_max`` stays on the hindsight frontier's
supporting-line bound (a causal plan proves no bound): the test that no controller lies below
the frontier is on it.

A scenario is *non-discriminating* (:func:`discrimination`) when the robust spread of the
shipped controllers' median ``frontier_excess_mse`` is below :data:`DISCRIMINATION_THRESHOLD`:
the controllers are then all the same distance from what is achievable (to the grid's
resolution), and a ranking on it says little. The spread is from the best controller to the
*second-worst* (the largest minus the smallest median with the worst left out), judged on the
default-gain runs (the rows labelled with a registered controller's name; tuned gains, labelled
``<name>-tuned``, are left out), so one badly tuned or broken controller cannot make a scenario
discriminate: at least two controllers must lie the threshold above the best. It needs three
controllers. With several seeds a bootstrap over the seeds (runs resampled together across the
controllers) gives its 95 % interval.
"""

from __future__ import annotations

import dataclasses
import math
import warnings
from dataclasses import dataclass

import numpy as np

from ocp_crane import CraneParams

from ..experiment.scenarios import MOVE_SIZES, Scenario
from .frontier import (FAST_GRID, Frontier, FrontierGrid, cached_frontier, envelope_at, epsilon_indicator, frontier_key,
                       hindsight_frontier, lower_envelope, replay_metrics, seed_cache)

__all__ = ["attach_frontier", "discrimination", "frontier_comparison", "causal_reference", "CausalReference",
           "frontier_cases", "causal_cases", "calm_scenario", "seed_stored", "CAUSAL_GRID", "CAUSAL_PLANS", "SHIPPED_FAST", "DISCRIMINATION_THRESHOLD", "MIN_CONTROLLERS", "FRONTIER_TOLERANCE", "HINDSIGHT_MATTERS",
           "FRONTIER_COLUMNS"]

#: Spread [-] (best to second-worst, module docstring) of the controllers' median excess MSE at
#: equal activity below which a scenario does not discriminate: 10 percentage points of MSE. A
#: choice, above the fast grid's resolution on the paper's step (the gap between its
#: interpolated frontier and its supporting-line bound is 9.9 % at default PID's activity); the
#: docs' frontier page shows the current spreads (``benchmarks/bench_frontier.py --stored``).
DISCRIMINATION_THRESHOLD = 0.10
#: How far [-] a run may lie below its frontier's supporting-line bound
#: (``mse >= (1 - tolerance) B(activity)``): IPOPT's local optimum where the problem is not convex.
#: The closest shipped run, default NMPC on ``move-0.3-v1`` (0.87 % above the bound, which is the
#: floor there), is a real gap, not a local optimum: the floor is the same to 10 digits from six
#: starts (the stored input, NMPC's own, zero, three random walks), and the optimum solved at
#: ``lambda = 9.3e-11`` (activity 6.2e5 N²/s, 6 % below NMPC's) has an MSE 0.31 % below NMPC's.
FRONTIER_TOLERANCE = 0.01
#: The shipped controllers the default suite and the fast docs run against the frontier (NMPC,
#: which compiles its solver, in the full profile and the benchmark).
SHIPPED_FAST = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
#: The distance columns :func:`attach_frontier` fills in (and ``reference``, which one they are taken against).
FRONTIER_COLUMNS = ("frontier_mse", "frontier_excess_mse", "frontier_excess_mse_max", "frontier_epsilon")


def frontier_cases() -> dict:
    """``{name: Scenario}``: the runs the yardstick is shown and tested on (each scenario's first seed).

    The paper's step (``none-v1``); the moves of :data:`STORED_MOVES` (one sample of delay, 60 s;
    at 0.3 m the actuator never saturates; ``sensor-v1`` shares ``move-1.2-v1``'s problem key);
    the faithful twins of :data:`STORED_TWINS` (the headline tables' second plant variant);
    ``sea-v1``, regulation under a current and waves, on its ``regulation_mse`` yardstick;
    ``sea-stand-in-v1``, a disturbed move (a 0.3 m move and a 100 N force near the 0.6 Hz
    pendulum mode distributed along the load: rejecting it decides the whole-run MSE, not the
    saturated transient); ``qp-v1``, drag-free with one mode over 6 s, where every frontier point
    is a convex QP (a proven floor);
    ``qp-actuator-v1``, the same plant moving 0.3 m through one sample of delay, a 0.2 s lag and a
    250 N/s rate limit (the rate limit binds at the floor, the bounds do not: still a convex QP);
    ``actuator-v1``, the 1.2 m move through one sample of delay, a 0.2 s lag and a 1000 N/s rate
    limit (60 s).
    """
    from ocp_crane import Sinusoid

    from ..experiment import Actuation, Disturbance, Step, get_scenario

    step = get_scenario("none-v1")
    sea = step.with_(name="sea-stand-in-v1", reference=Step(target=0.3),
                     disturbance=Disturbance(name="resonant", sines=(Sinusoid(100.0, 0.6),), entry="distributed"),
                     description="stand-in: 0.3 m move, 100 N at 0.6 Hz distributed on the load")
    qp = step.with_(name="qp-v1", duration=6.0, plant=CraneParams(n_modes=1, C_d=0.0),
                    description="drag-free, one mode, 6 s: the frontier problem is a convex QP")
    qp_actuator = qp.with_(name="qp-actuator-v1", reference=Step(target=0.3),
                           actuation=Actuation(input_delay=1, lag=0.2, rate_limit=250.0),
                           description="drag-free, one mode, 6 s, 0.3 m through a 0.2 s lag and a 250 N/s rate limit "
                                       "(one sample of delay): a convex QP")
    moves = {n: get_scenario(n) for n in STORED_MOVES}
    twins = {n: get_scenario(n) for n in STORED_TWINS}
    return {"none-v1": step, **moves, **twins, "sea-v1": get_scenario("sea-v1"), "sea-stand-in-v1": sea, "qp-v1": qp,
            "qp-actuator-v1": qp_actuator, "actuator-v1": get_scenario("actuator-v1")}


#: The moves of the family (``move-<s>-v1``, every size of :data:`~studies.experiment.scenarios.MOVE_SIZES`),
#: each with a stored fast-grid frontier (``docs/frontiers_fast.json``).
STORED_MOVES = tuple(f"move-{s:g}-v1" for s in MOVE_SIZES)
#: The faithful twins (:data:`~studies.experiment.scenarios.HEADLINE_PAIRS`) with a stored fast-grid frontier.
STORED_TWINS = ("move-0.3-faithful-v1", "move-0.6-faithful-v1", "move-1.2-faithful-v1", "move-2-faithful-v1",
                "move-3-faithful-v1", "actuator-faithful-v1", "sea-faithful-v1")
#: The grid of the causal plans: the fast grid's weights, no sway bound (the calm run's frontier
#: without the bounded points).
CAUSAL_GRID = FrontierGrid(activity_weights=FAST_GRID.activity_weights, sway_fractions=(), starts=1)
#: The frontier cases whose calm plan (on :data:`CAUSAL_GRID`) is stored in ``docs/frontiers_fast.json``
#: (:func:`causal_cases`): their causal reference needs replays only.
CAUSAL_PLANS = ("sea-v1", "sea-stand-in-v1", "sea-faithful-v1")


def calm_scenario(scenario: Scenario) -> Scenario:
    """``scenario`` without its disturbance, named ``<base>-calm-v<version>``: the causal plan's run."""
    from ..experiment.disturbances import DISTURBANCES

    return scenario.with_(name=f"{scenario.base_name}-calm-v{scenario.version}", disturbance=DISTURBANCES["none"])


def causal_cases() -> dict:
    """``{name: Scenario}``: the calm runs of :data:`CAUSAL_PLANS`, whose frontiers (:data:`CAUSAL_GRID`) are stored."""
    cases = frontier_cases()
    return {c.name: c for c in (calm_scenario(cases[n]) for n in CAUSAL_PLANS)}


def seed_stored(path) -> list[str]:
    """Seed the frontier cache with the stored frontiers of ``path`` (``docs/frontiers_fast.json``).

    The frontier cases on :data:`~studies.analysis.frontier.FAST_GRID` and the calm plans of
    :func:`causal_cases` on :data:`CAUSAL_GRID` (:func:`~studies.analysis.frontier.seed_cache`:
    each validated by replay when read). Returns the cases written.
    """
    calm = causal_cases()
    return seed_cache(path, {**frontier_cases(), **calm}, grid=FAST_GRID, grids=dict.fromkeys(calm, CAUSAL_GRID))




def attach_frontier(result, *, grid: FrontierGrid = FAST_GRID, cache: bool = True, solve: bool = True):
    """``result`` with every run's distance to its hindsight frontier (:data:`FRONTIER_COLUMNS`).

    One frontier per run (its scenario, seed and drawn plant: the chunk plan of the result's
    campaign), read from the runs table's ``mse``, ``chattering_energy`` and ``sway_after_move``
    columns (``regulation_mse`` instead of ``mse`` for a scenario whose
    :attr:`~studies.experiment.scenarios.Scenario.yardstick` it is). Runs that did not finish get
    NaN, and so do, with ``solve=False``, the runs whose frontier is not cached.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        With its campaign (an execution of this process).
    grid : FrontierGrid
    cache : bool
        Use the frontier cache.
    solve : bool
        Solve a frontier that is not cached (tens of minutes for a 60 s scenario); False: NaN.

    Returns
    -------
    CampaignResult
        Its runs with the columns ``reference`` (``"hindsight"``, ``"causal"`` where the causal
        reference matters and its calm plan is cached on :data:`CAUSAL_GRID`: module docstring;
        ``""`` without a frontier), ``frontier_mse`` [m²] (the reference at the run's activity),
        ``frontier_excess_mse`` [-], ``frontier_excess_mse_max`` [-] (always the hindsight bound)
        and ``frontier_epsilon`` [decades].

    Raises
    ------
    ValueError
        A result without its campaign, or a runs table without the three metric columns.
    """
    if result.campaign is None:
        raise ValueError(f"result {result.name!r} has no campaign (read from a folder?): frontiers need the "
                         "runs' plan")
    plan = {(ch.name, d): (ch.scenario, prm) for ch in result.campaign.chunks() for d, prm in zip(ch.draws, ch.params)}
    need = {"chattering_energy", "sway_after_move", *(sc.yardstick for sc, _ in plan.values())}
    if not need <= set(result.runs.columns):
        raise ValueError(f"the runs table lacks {sorted(need - set(result.runs.columns))}: the frontier's "
                         "distances need them")
    memo, cols = {}, {c: [] for c in ("reference", *FRONTIER_COLUMNS)}
    metric = result.runs["scenario"].map({name: sc.yardstick for (name, _), (sc, _) in plan.items()})
    track = np.full(len(result.runs), np.nan)  # each run's yardstick value
    for m in set(metric):
        track[(metric == m).to_numpy()] = result.runs.loc[metric == m, m].to_numpy(dtype=float)
    for row in result.runs[["scenario", "draw", "seed", "chattering_energy", "sway_after_move"]].assign(
            mse=track).itertuples(index=False):
        sc, prm = plan[(row.scenario, int(row.draw))]
        k = frontier_key(sc, int(row.seed), prm, grid)
        if k not in memo:
            f = (hindsight_frontier(sc, int(row.seed), params=prm, grid=grid, cache=cache) if solve
                 else cached_frontier(sc, int(row.seed), params=prm, grid=grid) if cache else None)
            c = None  # the causal reference where its calm plan is cached (never solved here) and it matters
            if f is not None and cache and sc.disturbance.name != "none":
                c = causal_reference(sc, int(row.seed), params=prm, hindsight=f, solve=False)
            memo[k] = (f, c if c is not None and c.matters else None)
        f, c = memo[k]
        if f is None:  # not cached, not solved
            cols["reference"].append("")
            for name in FRONTIER_COLUMNS:
                cols[name].append(math.nan)
            continue
        ref = c if c is not None else f
        fm = float(ref.mse_at(row.chattering_energy)[0]) if math.isfinite(row.mse) else math.nan
        cols["reference"].append("hindsight" if c is None else "causal")
        cols["frontier_mse"].append(fm)
        cols["frontier_excess_mse"].append(row.mse / fm - 1.0 if math.isfinite(fm) else math.nan)
        lb = float(f.lower_bound(row.chattering_energy)[0]) if math.isfinite(row.chattering_energy) else math.nan
        cols["frontier_excess_mse_max"].append(row.mse / lb - 1.0 if math.isfinite(row.mse) and lb > 0 else math.nan)
        cols["frontier_epsilon"].append(ref.epsilon(row.mse, row.chattering_energy, row.sway_after_move))
    return dataclasses.replace(result, runs=result.runs.assign(**cols))


#: Above this relative worsening of the floor when the input is planned without the disturbance,
#: knowing the disturbance matters and the causal reference is given beside the hindsight one.
HINDSIGHT_MATTERS = 0.05


@dataclass(frozen=True, eq=False)
class CausalReference:
    """The undisturbed run's frontier replayed on the disturbed run: a reference that does not know the disturbance.

    Attributes
    ----------
    scenario : str
    value_of_hindsight : float
        ``mse(undisturbed floor's input on the disturbed run) / disturbed floor - 1`` [-].
    matters : bool
        ``value_of_hindsight > HINDSIGHT_MATTERS``.
    metrics : ndarray, shape (n_points, 3)
        ``(mse, activity, sway)`` of each undisturbed frontier point's input on the disturbed run.
    """

    scenario: str
    value_of_hindsight: float
    matters: bool
    metrics: np.ndarray

    def mse_at(self, activity) -> np.ndarray:
        """The plan's MSE [m²] at ``activity`` [N²/s]: the lower envelope of :attr:`metrics` interpolated as the frontier's.

        Linear in ``log10(activity)``, the smallest MSE beyond the largest activity, ``nan`` below
        the smallest (:func:`~studies.analysis.frontier.envelope_at`).
        """
        return envelope_at(*lower_envelope(self.metrics[:, 1], self.metrics[:, 0]), activity)

    def epsilon(self, mse: float, activity: float, sway: float) -> float:
        """The additive epsilon-indicator [decades] of a run against the plan's points."""
        return epsilon_indicator(self.metrics, mse, activity, sway)


def causal_reference(scenario: Scenario, seed: int, *, params: CraneParams | None = None,
                     grid: FrontierGrid = CAUSAL_GRID, hindsight: Frontier | None = None, cache: bool = True,
                     solve: bool = True) -> CausalReference | None:
    """The open-loop plan made without the disturbance, replayed with it (:class:`CausalReference`).

    The plan is causal (it uses no disturbance sample), so no feedback controller needs to
    beat it; where it is far above the hindsight frontier (more than :data:`HINDSIGHT_MATTERS`
    at the floor), the hindsight frontier credits knowledge no controller has, and a table
    should say which reference it uses (:func:`attach_frontier`).

    Parameters
    ----------
    scenario : Scenario
        The disturbed run's scenario.
    seed : int
    params : CraneParams, optional
        The run's plant; default ``scenario.plant``.
    grid : FrontierGrid
        The plan's grid (the calm run's frontier, :func:`calm_scenario`; with a ``floor`` point).
    hindsight : Frontier, optional
        The disturbed run's frontier, whose floor the value of hindsight is taken against;
        default its frontier on ``grid`` (read or solved).
    cache : bool
    solve : bool
        Solve the frontiers that are not cached; False: None when the plan (or, without
        ``hindsight``, the disturbed run's frontier) is not cached. With a cached plan and
        ``hindsight`` given: replays only.

    Returns
    -------
    CausalReference or None
    """
    calm = calm_scenario(scenario)

    def frontier(sc):
        if solve:
            return hindsight_frontier(sc, seed, params=params, grid=grid, cache=cache)
        return cached_frontier(sc, seed, params=params, grid=grid) if cache else None

    plan = frontier(calm)
    real = hindsight if hindsight is not None or plan is None else frontier(scenario)
    if plan is None or real is None:
        return None
    metrics = replay_metrics(scenario, seed, np.array([p.inputs for p in plan.points]), params,
                             sway_delay=grid.sway_delay)
    k = next(i for i, p in enumerate(plan.points) if p.label == "floor")
    value = float(metrics[k, 0] / real.floor - 1.0)
    return CausalReference(scenario=scenario.name, value_of_hindsight=value, matters=value > HINDSIGHT_MATTERS,
                           metrics=metrics)


def frontier_comparison(scenarios, controllers=SHIPPED_FAST, *, grid: FrontierGrid = FAST_GRID, cache: bool = True,
                        companions=()):
    """Run ``controllers`` on ``scenarios`` (one seed each) and measure them against their frontiers.

    Parameters
    ----------
    scenarios : sequence of Scenario
        Each one's frontier is read from the cache or solved.
    controllers : sequence of str
        Registered controller names (default gains).
    grid : FrontierGrid
    cache : bool
    companions : sequence of Scenario
        Run too (e.g. the faithful twins of the headline tables), with a distance only where
        their frontier is cached (never solved; needs ``cache``).

    Returns
    -------
    result : CampaignResult
        With the distance columns (:func:`attach_frontier`).
    frontiers : dict of str to Frontier
        Per scenario name of ``scenarios``.
    verdicts : pandas.DataFrame
        :func:`discrimination` of the runs.
    """
    from ..run import run_study

    scenarios, companions = list(scenarios), list(companions)
    if companions and not cache:
        raise ValueError("companions need the frontier cache (cache=True): their frontiers are never solved")
    frontiers = {sc.name: hindsight_frontier(sc, sc.run_seeds(1)[0], grid=grid, cache=cache) for sc in scenarios}
    result = attach_frontier(run_study(list(controllers), scenarios + companions, progress=False), grid=grid,
                             cache=cache, solve=not companions)  # with companions: the scenarios' are cached now
    return result, frontiers, discrimination(result.runs)


#: Fewest controllers with a median for a verdict: the spread leaves the worst out.
MIN_CONTROLLERS = 3
#: Bootstrap resamples of the seeds behind the spread's interval (a fixed generator: reproducible).
_BOOTSTRAP = 2000


def discrimination(runs, *, threshold: float = DISCRIMINATION_THRESHOLD, controllers=None):
    """Per scenario: does it discriminate between the controllers (module docstring)?

    A pure function of the runs table.

    Parameters
    ----------
    runs : pandas.DataFrame
        With ``scenario``, ``controller``, ``seed`` and ``frontier_excess_mse`` (:func:`attach_frontier`).
    threshold : float
        :data:`DISCRIMINATION_THRESHOLD` [-], > 0.
    controllers : sequence of str, optional
        The controller labels judged; default the registered controllers' names
        (:func:`controllers.controller_names`: the default gains).

    Returns
    -------
    pandas.DataFrame
        One row per scenario with a distance (a scenario whose judged runs have none is left
        out): ``spread`` (the second-largest minus the smallest controller median of
        ``frontier_excess_mse`` [-]), ``spread_low``, ``spread_high`` (its 95 % bootstrap
        interval over the seeds [-]; NaN with one seed), ``best``, ``second_worst``, ``worst``
        (the controllers), ``controllers`` (how many had a finite median) and
        ``discriminating`` (``spread >= threshold``; False with fewer than
        :data:`MIN_CONTROLLERS` controllers).
    """
    import pandas as pd

    if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold = {threshold!r} is not allowed: must be finite and > 0")
    if "frontier_excess_mse" not in runs.columns:
        raise ValueError("runs has no frontier_excess_mse column: attach_frontier first")
    if controllers is None:
        from controllers import controller_names

        controllers = controller_names()
    judged = runs[runs["controller"].isin(list(controllers))]
    rows = []
    for sc, sub in judged.groupby("scenario", sort=False):
        if sub["frontier_excess_mse"].isna().all():
            continue  # no frontier cached: no verdict
        runs_by_seed = sub.pivot_table(index="seed", columns="controller", values="frontier_excess_mse",
                                       aggfunc="median", sort=False, dropna=False)
        med = sub.groupby("controller", sort=False)["frontier_excess_mse"].median().dropna().sort_values(kind="stable")
        enough = len(med) >= MIN_CONTROLLERS
        spread = float(med.iloc[-2] - med.iloc[0]) if enough else math.nan
        low = high = math.nan
        if enough and len(runs_by_seed) >= 2:
            low, high = _spread_interval(runs_by_seed[med.index].to_numpy())
        rows.append({"scenario": sc, "spread": spread, "spread_low": low, "spread_high": high,
                     "best": med.index[0] if len(med) else "", "second_worst": med.index[-2] if len(med) >= 2 else "",
                     "worst": med.index[-1] if len(med) else "", "controllers": int(len(med)),
                     "discriminating": bool(enough and spread >= threshold)})
    return pd.DataFrame(rows)


def _spread_interval(per_seed: np.ndarray) -> tuple[float, float]:
    """The 2.5 and 97.5 % points of the robust spread over seeds resampled with replacement.

    ``per_seed`` has shape (seeds, controllers); a seed is drawn for every controller at once.
    """
    n = per_seed.shape[0]
    idx = np.random.default_rng(0).integers(0, n, size=(_BOOTSTRAP, n))
    with warnings.catch_warnings():  # a resample where a controller has no finite run: NaN, dropped
        warnings.simplefilter("ignore", RuntimeWarning)
        med = np.sort(np.nanmedian(per_seed[idx], axis=1), axis=1)  # (B, controllers), NaN last
    finite = np.isfinite(med).sum(axis=1)
    ok = finite >= MIN_CONTROLLERS
    if not ok.any():
        return math.nan, math.nan
    rows = np.flatnonzero(ok)
    spread = med[rows, finite[rows] - 2] - med[rows, 0]
    return float(np.percentile(spread, 2.5)), float(np.percentile(spread, 97.5))
