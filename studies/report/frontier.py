"""The frontier figure: each controller's runs against the hindsight trade-off frontier, per scenario.

:func:`frontier_figure` draws, in the (activity, MSE) plane (log activity), the frontier's
points (their lower envelope joined, the sway-bounded ones as open markers, the
supporting-line bound dashed) and every run of a runs table (:func:`studies.analysis.frontier_distances.attach_frontier`) as a
marker per controller; the title says whether the scenario discriminates
(:func:`studies.analysis.frontier_distances.discrimination`).
"""

from __future__ import annotations

import numpy as np

from .campaign_figures import _pyplot

__all__ = ["frontier_figure", "frontier_page", "headline_section"]

#: A frontier floor [m²] below this is zero to the solver's precision (a 0.03 mm RMS error): the page says so.
ZERO_FLOOR = 1e-9
#: The axis label of each yardstick (:attr:`studies.experiment.scenarios.Scenario.yardstick`).
_MSE_LABEL = {"mse": "MSE [m²]", "regulation_mse": "regulation MSE, from 10 s after the move [m²]"}


def frontier_figure(frontier, runs=None, *, discriminating: bool | None = None, title: str | None = None):
    """One scenario's frontier and runs.

    Parameters
    ----------
    frontier : studies.analysis.frontier.Frontier
    runs : pandas.DataFrame, optional
        Rows of this scenario: ``controller``, the frontier's yardstick column (``mse`` or
        ``regulation_mse``, :attr:`Frontier.yardstick <studies.analysis.frontier.Frontier>`) [m²],
        ``chattering_energy`` [N²/s].
    discriminating : bool, optional
        Said in the title when given.
    title : str, optional
        Default: the scenario's name.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5.6, 3.8), layout="constrained")
    act, mse = frontier.curve()
    ax.plot(act, mse, "-", color="0.3", lw=1.2, label="hindsight frontier (best found)")
    free = [p for p in frontier.points if p.sway_bound is None]
    bounded = [p for p in frontier.points if p.sway_bound is not None]
    ax.plot([p.activity for p in free], [p.mse for p in free], "o", color="0.3", ms=4)
    if bounded:
        ax.plot([p.activity for p in bounded], [p.mse for p in bounded], "o", mfc="none", color="0.3", ms=5,
                label="with a residual-sway bound")
    grid = np.logspace(np.log10(act[0]), np.log10(max(act[-1], act[0] * 10)), 200)
    ax.plot(grid, frontier.lower_bound(grid), "--", color="0.5", lw=0.8,
            label="supporting-line bound (the frontier lies between)")
    ax.axhline(frontier.floor, color="0.6", lw=0.8, ls=":", label=f"MSE floor {frontier.floor:.4g} m²")
    if runs is not None and len(runs):
        for c, sub in runs.groupby("controller", sort=False):
            a, m = sub["chattering_energy"].to_numpy(float), sub[frontier.yardstick].to_numpy(float)
            ok = np.isfinite(a) & np.isfinite(m) & (a > 0)
            ax.plot(a[ok], m[ok], "x" if len(sub) < 5 else ".", ms=7, label=str(c))
    ax.set_xscale("log")
    ax.set_xlabel("activity: chattering Σ(Δu)²/dt [N²/s]")
    ax.set_ylabel(_MSE_LABEL[frontier.yardstick])
    head = title or frontier.scenario
    if discriminating is not None:
        head += " — " + ("discriminates" if discriminating else "does not discriminate")
    ax.set_title(head, fontsize=9)
    ax.legend(fontsize=7, loc="best")
    return fig


def frontier_page(result, frontiers: dict, verdicts, *, figures: dict | None = None, profile: str = "fast",
                  descriptions: dict | None = None, causal: dict | None = None) -> str:
    """The frontier page: per scenario, the frontier's points, each controller's distance, the verdict.

    Parameters
    ----------
    result : CampaignResult
        With the distance columns (:func:`studies.analysis.frontier_distances.attach_frontier`).
    frontiers : dict of str to Frontier
    verdicts : pandas.DataFrame
        :func:`studies.analysis.frontier_distances.discrimination` of ``result.runs``.
    figures : dict, optional
        ``{scenario: path}`` of :func:`frontier_figure` relative to the page.
    profile : str
        Named in the title (fast: CI; full: a release).
    descriptions : dict, optional
        ``{scenario: one line}``.
    causal : dict, optional
        ``{scenario: CausalReference}`` (:func:`studies.analysis.frontier_distances.causal_reference`)
        of the scenarios with a disturbance; None: not computed (the fast profile), and the page says
        where it is.

    Returns
    -------
    str
        MyST Markdown of a whole page: an introduction, one section per frontier, and, when
        ``result`` ran a headline pair (:data:`studies.experiment.scenarios.HEADLINE_PAIRS`), the
        headline table of both plant variants (:func:`headline_section`).
    """
    import pandas as pd

    from ..analysis.frontier_distances import DISCRIMINATION_THRESHOLD, FRONTIER_TOLERANCE
    from ..analysis.tables import to_markdown

    verdict = verdicts.set_index("scenario")
    out = [f"# The hindsight frontier ({profile} profile)", "",
           "Per scenario, the best (MSE, activity, residual sway) an input reaches with the disturbance known "
           "in hindsight, on the plant's own period map and input bounds ({mod}`studies.analysis.frontier`): "
           "*hindsight optimum, best found* (a local optimum of IPOPT, the best of its starts); only the "
           "drag-free case is a convex problem, where a point is a proven floor. Activity is the chattering "
           "energy Σ(Δu)²/dt [N²/s]; sway the RMS tip deflection from 5 s after the move [m]. Every point "
           "is replayed through the compiled plant. Each controller (default gains, one seed) is a distance "
           "to it: its MSE over the frontier's MSE at equal activity (interpolated in log activity), minus 1; "
           "the same over the frontier's supporting-line bound (the largest the excess can be if the points "
           "are global optima: the true excess lies between the two); and the additive ε-indicator "
           "in decades of (MSE, activity, sway). Each table names its reference (the `reference` column): the "
           "hindsight one (the disturbance known), or, where knowing the disturbance matters (more than 5 % at "
           "the floor) and the calm run's plan is stored, the causal one: the calm run's frontier replayed with "
           "the disturbance, its lower envelope interpolated the same way "
           "({func}`studies.analysis.frontier_distances.attach_frontier`). Against a causal plan an excess may be "
           "negative (the controller beats the plan); the bound column stays the hindsight frontier's.", "",
           f"A scenario *does not discriminate* when the spread of the controllers' median excess MSE at "
           f"equal activity, from the best to the second-worst (the worst left out, so one badly tuned "
           f"controller cannot decide it; default gains), is below {DISCRIMINATION_THRESHOLD:.0%}: they are "
           f"all the same distance from what is achievable, to the grid's resolution. No run may lie below the supporting-line bound by "
           f"more than {FRONTIER_TOLERANCE:.0%} (the optimizer's local optimum); below the interpolated "
           f"frontier it may, where the grid is coarse.", ""]
    if causal is None:
        out += ["The value of knowing the disturbance (the causal reference) is computed in the full "
                "(release) profile.", ""]
    elif profile != "full":
        out += ["The value of knowing the disturbance (the causal reference) is given where the calm run's plan "
                "is stored; of the other disturbed scenarios, in the full (release) profile.", ""]
    for name, f in frontiers.items():
        runs = result.runs[result.runs.scenario == name]
        v = verdict.loc[name] if name in verdict.index else None
        out += [f"## {name}", ""]
        if descriptions and name in descriptions:
            out += [descriptions[name], ""]
        if causal and name in causal:
            c = causal[name]
            out += [f"Knowing the disturbance: the floor's plan made without it, replayed on this run, is "
                    f"{c.value_of_hindsight:.1%} above the floor; "
                    + ("it matters (above 5 %): the causal reference (the calm frontier replayed here) is "
                       "the fairer yardstick, and the tables below use it where its plan is stored (their "
                       "`reference` column)." if c.matters else
                       "it does not matter (at most 5 %): the tables use the hindsight reference."), ""]
        if f.yardstick != "mse":
            out += [f"A regulation scenario: its yardstick is `{f.yardstick}`, the MSE from 10 s after the move on "
                    "({func}`studies.metrics.regulation_mse`); the frontier minimises it (the inputs before the "
                    "window free but for their bounds, the activity and the sway bound) and every MSE below is "
                    "that one.", ""]
        if f.floor < ZERO_FLOOR:
            out += [f"Its hindsight floor is zero to the solver's precision ({f.floor:.2g} m²): with the disturbance "
                    "known the tracked coordinate can be held exactly, so the excess ratios below are not a scale "
                    "(every controller is many orders of magnitude above it) and the hindsight reference credits "
                    "knowledge no controller has: the causal reference is the fairer one here.", ""]
        if v is not None:
            word = "**discriminates**" if v["discriminating"] else "**does not discriminate**"
            out += [f"This scenario {word}: spread {v['spread']:.1%} of excess MSE at equal activity "
                    f"(best {v['best']}, second-worst {v['second_worst']}; worst {v['worst']}).", ""]
        tab = f.table().rename(columns={"lambda": "λ [m² s/N²]", "sway_bound": "sway bound [m]", "mse": "MSE [m²]",
                                        "activity": "activity [N²/s]", "sway": "sway [m]", "spread": "start spread [-]"})
        out += [f"Frontier ({len(f.points)} points):", "", to_markdown(tab), ""]
        dist = pd.DataFrame({"controller": runs.controller, "reference": runs.reference, "MSE [m²]": runs[f.yardstick],
                             "activity [N²/s]": runs.chattering_energy, "sway [m]": runs.sway_after_move,
                             "frontier MSE at equal activity [m²]": runs.frontier_mse,
                             "excess MSE at equal activity [-]": runs.frontier_excess_mse,
                             "at most (vs the bound) [-]": runs.frontier_excess_mse_max,
                             "ε-indicator [decades]": runs.frontier_epsilon})
        out += ["Controllers against it:", "", to_markdown(dist), ""]
        if figures and name in figures:
            out += [f"![{name}: runs against the frontier]({figures[name]})", ""]
    out += headline_section(result.runs)
    return "\n".join(out)


def headline_section(runs) -> list[str]:
    """The headline table's section (lines of Markdown): both plant variants side by side, consistent first.

    Empty when ``runs`` has no scenario of a headline pair. The MSE, the share of runs with a
    limit cycle and, where ``runs`` carries it, the excess MSE over the frontier at equal activity;
    a note per scenario without a distance says why (:func:`studies.analysis.headline.headline_notes`).
    """
    from ..analysis.headline import headline_notes, headline_pairs, headline_table
    from ..analysis.tables import to_markdown

    pairs = headline_pairs(runs["scenario"])
    if not pairs:
        return []
    out = ["## Both plant variants", "",
           "The headline table: each scenario on the consistent plant (Newton's law for the whole system) and "
           "on the paper's faithful one (the water forces never reach the trolley), side by side, the "
           "consistent one first (docs/decisions.md#sampled-data-realism): the MSE [m²], the share of runs the "
           "limit-cycle detector flags, and the excess MSE over the hindsight frontier at equal activity [-] "
           "where a frontier is cached.", "", to_markdown(headline_table(runs, pairs=pairs)), ""]
    out += [f"- {line}" for line in headline_notes(runs, pairs)]
    return out + [""]
