"""The headline table: both plant variants side by side, the consistent one first
(docs/decisions.md#sampled-data-realism).

Each scenario that discriminates runs on the consistent plant and has a ``-faithful`` twin on
the paper's (:data:`studies.experiment.scenarios.HEADLINE_PAIRS`). :func:`headline_table` puts
a metric's mean on the two beside each other, with the share of runs the limit-cycle detector
flags on each: a controller that is good on the paper's plant and oscillates on the consistent
one (or the reverse) shows it in one row. Where the runs carry their distance to the hindsight
frontier (:func:`~studies.analysis.frontier_distances.attach_frontier`), its mean is beside
them (NaN where no frontier is cached: :func:`headline_notes` says which).
"""

from __future__ import annotations

from typing import Sequence

from .tables import summarize

__all__ = ["headline_table", "headline_notes", "headline_pairs", "HEADLINE_VARIANTS", "DISTANCE_LABEL"]

#: The two plant variants in the order the headline tables show them.
HEADLINE_VARIANTS = ("consistent", "faithful")
#: The distance column's name in the headline table (``<label> (<variant>)``).
DISTANCE_LABEL = "excess MSE vs frontier"


def headline_pairs(names) -> list[tuple[str, str]]:
    """The :data:`~studies.experiment.scenarios.HEADLINE_PAIRS` with a side among ``names``, in their order."""
    from ..experiment.scenarios import HEADLINE_PAIRS

    names = set(names)
    return [pair for pair in HEADLINE_PAIRS if names & set(pair)]


def headline_table(runs, metric: str = "mse", pairs: Sequence[tuple[str, str]] | None = None):
    """``metric`` on the consistent and the faithful plant side by side, per scenario and controller.

    Parameters
    ----------
    runs : pandas.DataFrame
        A run table (``controller``, ``scenario``, ``status``, the metric columns; a
        ``limit_cycle`` column is used when present).
    metric : str
        The metric averaged (valid runs only, as :func:`~studies.analysis.tables.summarize`).
    pairs : sequence of (str, str), optional
        ``(consistent, faithful)`` scenario names (default
        :data:`~studies.experiment.scenarios.HEADLINE_PAIRS`); a pair with neither in ``runs``
        is left out, one with only one side has NaN on the other.

    Returns
    -------
    pandas.DataFrame
        One row per (pair, controller) that ran on either side, pairs in the given order,
        controllers in first-seen order: ``scenario`` (the consistent one's name),
        ``controller``, then for each variant of :data:`HEADLINE_VARIANTS` ``<metric> (<variant>)``
        and ``limit cycles (<variant>)`` (the fraction of valid runs flagged, NaN without the
        column), then, when ``runs`` has ``frontier_excess_mse``, ``excess MSE vs frontier
        (<variant>)`` (:data:`DISTANCE_LABEL`: the mean excess MSE at equal activity [-]).
    """
    import math

    import pandas as pd

    if pairs is None:
        from ..experiment.scenarios import HEADLINE_PAIRS as pairs
    lc = ["limit_cycle"] if "limit_cycle" in runs.columns else []
    dist = ["frontier_excess_mse"] if "frontier_excess_mse" in runs.columns else []
    summary = summarize(runs, [metric, *lc, *dist]).set_index(["scenario", "controller"])
    controllers = list(dict.fromkeys(runs["controller"]))
    rows = []
    for pair in pairs:
        if not any(name in summary.index.get_level_values(0) for name in pair):
            continue
        for controller in controllers:
            if not any((name, controller) in summary.index for name in pair):
                continue  # a controller that ran on neither side
            row = {"scenario": pair[0], "controller": controller}
            for variant, name in zip(HEADLINE_VARIANTS, pair):
                have = (name, controller) in summary.index
                row[f"{metric} ({variant})"] = summary.loc[(name, controller), metric] if have else math.nan
                row[f"limit cycles ({variant})"] = (summary.loc[(name, controller), "limit_cycle"]
                                                    if have and lc else math.nan)
            for variant, name in zip(HEADLINE_VARIANTS, pair) if dist else ():
                have = (name, controller) in summary.index
                row[f"{DISTANCE_LABEL} ({variant})"] = (summary.loc[(name, controller), "frontier_excess_mse"]
                                                        if have else math.nan)
            rows.append(row)
    return pd.DataFrame(rows)


def headline_notes(runs, pairs: Sequence[tuple[str, str]] | None = None) -> list[str]:
    """One line per scenario of ``runs``' headline pairs that shows no distance, saying why.

    ``"<name>: no cached frontier"`` for one whose runs have no ``frontier_excess_mse`` (the
    frontier was not cached; ``benchmarks/bench_frontier.py`` solves it).
    """
    if pairs is None:
        pairs = headline_pairs(runs["scenario"])
    out = []
    for name in (n for pair in pairs for n in pair if n in set(runs["scenario"])):
        if "frontier_excess_mse" not in runs.columns or runs.loc[runs.scenario == name,
                                                                 "frontier_excess_mse"].isna().all():
            out.append(f"{name}: no cached frontier")
    return out
