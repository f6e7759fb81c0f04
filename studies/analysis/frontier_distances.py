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

A scenario is *non-discriminating* (:func:`discrimination`) when the spread (largest minus
smallest) of the shipped controllers' median ``frontier_excess_mse`` is below
:data:`DISCRIMINATION_THRESHOLD`: the controllers are then all the same distance from what is
achievable (to the grid's resolution), and a ranking on it says little.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from ocp_crane import CraneParams

from ..experiment.scenarios import MOVE_SIZES, Scenario
from .frontier import (FAST_GRID, FrontierGrid, cached_frontier, frontier_key, hindsight_frontier, no_frontier_reason,
                       replay_metrics)

__all__ = ["attach_frontier", "discrimination", "frontier_comparison", "causal_reference", "CausalReference",
           "frontier_cases", "SHIPPED_FAST", "DISCRIMINATION_THRESHOLD", "FRONTIER_TOLERANCE", "HINDSIGHT_MATTERS",
           "FRONTIER_COLUMNS"]

#: Spread [-] of the controllers' median excess MSE at equal activity below which a scenario
#: does not discriminate: 10 percentage points of MSE. A choice, above the fast grid's
#: resolution on the paper's step (the gap between its interpolated frontier and its
#: supporting-line bound is 9.9 % at default PID's activity); measured with default gains on the
#: fast grid, the step spreads by 7.0 points, the sea-state stand-in by 90
#: (``benchmarks/bench_frontier.py --stored``; the docs' frontier page shows the current numbers).
DISCRIMINATION_THRESHOLD = 0.10
#: How far [-] a run may lie below its frontier's supporting-line bound
#: (``mse >= (1 - tolerance) B(activity)``): IPOPT's local optimum where the problem is not convex.
FRONTIER_TOLERANCE = 0.01
#: The shipped controllers the default suite and the fast docs run against the frontier (NMPC,
#: which compiles its solver, in the full profile and the benchmark).
SHIPPED_FAST = ("pid", "lqr", "hsmc", "nnsmc", "proposed")
#: The distance columns :func:`attach_frontier` fills in.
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
    is a convex QP (a proven floor).
    """
    from ocp_crane import Sinusoid

    from ..experiment import Disturbance, Step, get_scenario

    step = get_scenario("none-v1")
    sea = step.with_(name="sea-stand-in-v1", reference=Step(target=0.3),
                     disturbance=Disturbance(name="resonant", sines=(Sinusoid(100.0, 0.6),), entry="distributed"),
                     description="stand-in: 0.3 m move, 100 N at 0.6 Hz distributed on the load")
    qp = step.with_(name="qp-v1", duration=6.0, plant=CraneParams(n_modes=1, C_d=0.0),
                    description="drag-free, one mode, 6 s: the frontier problem is a convex QP")
    moves = {n: get_scenario(n) for n in STORED_MOVES}
    twins = {n: get_scenario(n) for n in STORED_TWINS}
    return {"none-v1": step, **moves, **twins, "sea-v1": get_scenario("sea-v1"), "sea-stand-in-v1": sea, "qp-v1": qp}


#: The moves of the family (``move-<s>-v1``, every size of :data:`~studies.experiment.scenarios.MOVE_SIZES`),
#: each with a stored fast-grid frontier (``docs/frontiers_fast.json``).
STORED_MOVES = tuple(f"move-{s:g}-v1" for s in MOVE_SIZES)
#: The faithful twins (:data:`~studies.experiment.scenarios.HEADLINE_PAIRS`) with a stored fast-grid frontier.
STORED_TWINS = ("move-0.3-faithful-v1",)




def attach_frontier(result, *, grid: FrontierGrid = FAST_GRID, cache: bool = True, solve: bool = True):
    """``result`` with every run's distance to its hindsight frontier (:data:`FRONTIER_COLUMNS`).

    One frontier per run (its scenario, seed and drawn plant: the chunk plan of the result's
    campaign), read from the runs table's ``mse``, ``chattering_energy`` and ``sway_after_move``
    columns (``regulation_mse`` instead of ``mse`` for a scenario whose
    :attr:`~studies.experiment.scenarios.Scenario.yardstick` it is). Runs that did not finish get NaN, and so do the runs of a scenario without a
    frontier (:func:`~studies.analysis.frontier.no_frontier_reason`: an actuator lag or rate limit)
    and, with ``solve=False``, the runs whose frontier is not cached.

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
        Its runs with the columns ``frontier_mse`` [m²] (the frontier at the run's activity),
        ``frontier_excess_mse`` [-], ``frontier_excess_mse_max`` [-] and ``frontier_epsilon`` [decades].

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
    memo, cols = {}, {c: [] for c in FRONTIER_COLUMNS}
    metric = result.runs["scenario"].map({name: sc.yardstick for (name, _), (sc, _) in plan.items()})
    track = np.full(len(result.runs), np.nan)  # each run's yardstick value
    for m in set(metric):
        track[(metric == m).to_numpy()] = result.runs.loc[metric == m, m].to_numpy(dtype=float)
    for row in result.runs[["scenario", "draw", "seed", "chattering_energy", "sway_after_move"]].assign(
            mse=track).itertuples(index=False):
        sc, prm = plan[(row.scenario, int(row.draw))]
        if no_frontier_reason(sc) is not None:
            for c in FRONTIER_COLUMNS:
                cols[c].append(math.nan)
            continue
        k = frontier_key(sc, int(row.seed), prm, grid)
        if k not in memo:
            memo[k] = (hindsight_frontier(sc, int(row.seed), params=prm, grid=grid, cache=cache) if solve
                       else cached_frontier(sc, int(row.seed), params=prm, grid=grid) if cache else None)
        f = memo[k]
        if f is None:  # not cached, not solved
            for c in FRONTIER_COLUMNS:
                cols[c].append(math.nan)
            continue
        fm = float(f.mse_at(row.chattering_energy)[0]) if math.isfinite(row.mse) else math.nan
        cols["frontier_mse"].append(fm)
        cols["frontier_excess_mse"].append(row.mse / fm - 1.0 if math.isfinite(fm) else math.nan)
        lb = float(f.lower_bound(row.chattering_energy)[0]) if math.isfinite(row.chattering_energy) else math.nan
        cols["frontier_excess_mse_max"].append(row.mse / lb - 1.0 if math.isfinite(row.mse) and lb > 0 else math.nan)
        cols["frontier_epsilon"].append(f.epsilon(row.mse, row.chattering_energy, row.sway_after_move))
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


def causal_reference(scenario: Scenario, seed: int, *, params: CraneParams | None = None,
                     grid: FrontierGrid = FAST_GRID, cache: bool = True) -> CausalReference:
    """The open-loop plan made without the disturbance, replayed with it (:class:`CausalReference`).

    The plan is causal (it uses no disturbance sample), so no feedback controller needs to
    beat it; where it is far above the hindsight frontier (more than :data:`HINDSIGHT_MATTERS`
    at the floor), the hindsight frontier credits knowledge no controller has, and a table
    should say which reference it uses.
    """
    from ..experiment.disturbances import DISTURBANCES

    calm = scenario.with_(name=f"{scenario.base_name}-calm-v{scenario.version}", disturbance=DISTURBANCES["none"])
    plan = hindsight_frontier(calm, seed, params=params, grid=grid, cache=cache)
    real = hindsight_frontier(scenario, seed, params=params, grid=grid, cache=cache)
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


def discrimination(runs, *, threshold: float = DISCRIMINATION_THRESHOLD):
    """Per scenario: does it discriminate between the controllers (module docstring)?

    Parameters
    ----------
    runs : pandas.DataFrame
        With ``scenario``, ``controller`` and ``frontier_excess_mse`` (:func:`attach_frontier`).
    threshold : float
        :data:`DISCRIMINATION_THRESHOLD` [-], > 0.

    Returns
    -------
    pandas.DataFrame
        One row per scenario with a distance (a scenario whose runs have none is left out):
        ``spread`` (largest minus smallest controller median of
        ``frontier_excess_mse``), ``best``, ``worst`` (the controllers), ``controllers`` (how
        many had a finite median) and ``discriminating`` (``spread >= threshold``; False with
        fewer than two controllers).
    """
    import pandas as pd

    if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold > 0):
        raise ValueError(f"threshold = {threshold!r} is not allowed: must be finite and > 0")
    if "frontier_excess_mse" not in runs.columns:
        raise ValueError("runs has no frontier_excess_mse column: attach_frontier first")
    rows = []
    for sc, sub in runs.groupby("scenario", sort=False):
        if sub["frontier_excess_mse"].isna().all():
            continue  # no frontier (none cached, or none defined): no verdict
        med = sub.groupby("controller", sort=False)["frontier_excess_mse"].median().dropna()
        spread = float(med.max() - med.min()) if len(med) >= 2 else math.nan
        rows.append({"scenario": sc, "spread": spread, "best": med.idxmin() if len(med) else "",
                     "worst": med.idxmax() if len(med) else "", "controllers": int(len(med)),
                     "discriminating": bool(len(med) >= 2 and spread >= threshold)})
    return pd.DataFrame(rows)
