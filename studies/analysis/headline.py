"""The headline table: both plant variants side by side, the consistent one first
(docs/decisions.md#sampled-data-realism).

Each scenario that discriminates runs on the consistent plant and has a ``-faithful`` twin on
the paper's (:data:`studies.experiment.scenarios.HEADLINE_PAIRS`). :func:`headline_table` puts
a metric's mean on the two beside each other, with the share of runs the limit-cycle detector
flags on each: a controller that is good on the paper's plant and oscillates on the consistent
one (or the reverse) shows it in one row.
"""

from __future__ import annotations

from typing import Sequence

from .tables import summarize

__all__ = ["headline_table", "HEADLINE_VARIANTS"]

#: The two plant variants in the order the headline tables show them.
HEADLINE_VARIANTS = ("consistent", "faithful")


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
        column).
    """
    import math

    import pandas as pd

    if pairs is None:
        from ..experiment.scenarios import HEADLINE_PAIRS as pairs
    lc = ["limit_cycle"] if "limit_cycle" in runs.columns else []
    summary = summarize(runs, [metric, *lc]).set_index(["scenario", "controller"])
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
            rows.append(row)
    return pd.DataFrame(rows)
