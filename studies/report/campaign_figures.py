"""Figures of a campaign: metric distributions per controller, paired ratios with CIs.

:func:`distribution_figure` and :func:`comparison_figure` take the tables written by
``crane study`` (the per-run table and the comparison table of
:func:`studies.analysis.statistics.compare_controllers`) and return a ``matplotlib`` figure
whose title names the campaign and its configuration hash; :func:`save_figures` writes every
one of a :class:`~studies.run.campaign_result.CampaignResult`.
"""

from __future__ import annotations

import numpy as np

from ..metrics import METRICS

__all__ = ["distribution_figure", "comparison_figure", "save_figures"]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _tag(table) -> str:
    if "campaign" in table and len(table):
        return f"{table['campaign'].iloc[0]} [{str(table['config_hash'].iloc[0])[:12]}]"
    return ""


def distribution_figure(runs, metric: str, *, scenario: str | None = None, log: bool | None = None):
    """Box plot of ``metric`` per controller (one box per controller, points jittered).

    Parameters
    ----------
    runs : pandas.DataFrame
        One row per run: ``controller``, ``scenario``, ``status`` and the metric column.
    metric : str
    scenario : str, optional
        Only this scenario (default: all rows).
    log : bool, optional
        Logarithmic axis (default: when the positive values span more than two decades).

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    from ..analysis.tables import metric_header, what_finite_means

    sub = runs if scenario is None else runs[runs["scenario"] == scenario]
    sub = sub[sub["outcome"] == "ok"]
    labels = list(dict.fromkeys(sub["controller"]))
    data = [sub.loc[sub["controller"] == c, metric].to_numpy(dtype=float) for c in labels]
    totals = [d.size for d in data]
    data = [d[np.isfinite(d)] for d in data]
    fig, ax = plt.subplots(figsize=(1.6 + 1.2 * max(1, len(labels)), 3.6), layout="constrained")
    # an arm with runs but no finite value (never settled) gets a text in its empty column, a partial
    # one its count under its name: an empty column never reads as "no runs"
    ticks = [c if d.size == n else f"{c}\n{d.size} of {n}" for c, d, n in zip(labels, data, totals)]
    if any(len(d) for d in data):
        try:
            ax.boxplot(data, tick_labels=ticks, showfliers=False)
        except TypeError:  # matplotlib < 3.9 calls it ``labels``
            ax.boxplot(data, labels=ticks, showfliers=False)
        rng = np.random.default_rng(0)
        for i, d in enumerate(data, start=1):
            ax.plot(i + 0.08 * rng.standard_normal(d.size), d, ".", ms=2, alpha=0.4, color="k")
        pos = np.concatenate([d[d > 0] for d in data]) if data else np.array([])
        if log is None:
            log = pos.size > 0 and pos.max() / max(pos.min(), 1e-300) > 100
        if log:
            ax.set_yscale("log")
    else:
        ax.set_xticks(range(1, len(labels) + 1), ticks)
        ax.set_xlim(0.5, len(labels) + 0.5)
    for i, (d, n) in enumerate(zip(data, totals), start=1):
        if n and not d.size:
            ax.text(i, 0.5, f"never {what_finite_means(metric)}\n(0 of {n} runs)", transform=ax.get_xaxis_transform(),
                    ha="center", va="center", rotation=90, fontsize=8, color="0.3")
    ax.set_xlabel("controller")
    ax.set_ylabel(metric_header(metric) if metric in METRICS else metric)
    ax.set_title(f"{metric}{' — ' + scenario if scenario else ''}\n{_tag(runs)}", fontsize=9)
    return fig


def comparison_figure(comparisons, *, scenario: str | None = None, tag: str = ""):
    """Ratio of means ``controller / baseline`` with its CI, per metric and controller (log axis).

    A ratio below 1 means the controller has the lower metric; the interval is the paired
    bootstrap interval of :func:`studies.analysis.statistics.paired_comparison`.

    Parameters
    ----------
    comparisons : pandas.DataFrame
        Rows of :func:`studies.analysis.statistics.compare_controllers`.
    scenario : str, optional
        Only this scenario.
    tag : str
        Campaign name and hash for the title.

    Returns
    -------
    matplotlib.figure.Figure
    """
    plt = _pyplot()
    sub = comparisons if scenario is None else comparisons[comparisons["scenario"] == scenario]
    sub = sub[np.isfinite(sub["ratio"]) & (sub["ratio_low"] > 0)] if len(sub) else sub
    fig, ax = plt.subplots(figsize=(6.0, 0.9 + 0.35 * max(1, len(sub))), layout="constrained")
    y = np.arange(len(sub))
    if len(sub):
        lo = sub["ratio"] - sub["ratio_low"]
        hi = sub["ratio_high"] - sub["ratio"]
        ax.errorbar(sub["ratio"], y, xerr=[lo, hi], fmt="o", capsize=3)
        ax.set_yticks(y, [f"{r.metric}: {r.controller} / {r.baseline}" for r in sub.itertuples()])
        ax.set_xscale("log")
    ax.axvline(1.0, color="0.5", lw=0.8)
    ax.set_xlabel("ratio of means (paired bootstrap CI)")
    ax.set_title(f"paired comparison{' — ' + scenario if scenario else ''}\n{tag}", fontsize=9)
    return fig


def save_figures(result, folder, *, metrics=None, labels=None) -> list:
    """Write every distribution and comparison figure of a result as PNG into ``folder``.

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
        Its runs (a distribution per scenario and metric) and, when judged, its comparisons.
    folder : path
    metrics : sequence of str, optional
        Default: the result's metrics.
    labels : dict of str to str, optional
        The name drawn for each controller label (``{"nmpc": "nmpc (preview)"}``, from
        :func:`studies.cli.common.preview_labels`); default: the labels themselves.

    Returns
    -------
    list of pathlib.Path
        The files written.
    """
    from pathlib import Path

    plt = _pyplot()
    runs, comparisons = result.runs, result.comparisons
    if labels:  # shown names only: the file names keep the scenario, never a label
        runs = runs.replace({"controller": labels})
        if comparisons is not None:
            comparisons = comparisons.replace({"controller": labels, "baseline": labels})
    metrics = result.metrics if metrics is None else list(metrics)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    out = []
    tag = _tag(runs)
    for scenario in sorted(set(runs["scenario"])):
        for metric in metrics:
            fig = distribution_figure(runs, metric, scenario=scenario)
            path = folder / f"dist_{scenario}_{metric}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            out.append(path)
        if comparisons is not None and len(comparisons):
            fig = comparison_figure(comparisons, scenario=scenario, tag=tag)
            path = folder / f"paired_{scenario}.png"
            fig.savefig(path, dpi=110)
            plt.close(fig)
            out.append(path)
    return out
