"""Comparison tables: Markdown, CSV and LaTeX, written without extra dependencies.

The study's tidy run table (one row per run) is averaged over seeds into a summary (one
row per scenario and controller, one column per metric). Averages propagate ``inf`` (a
run that never settles makes its mean ``inf``, printed ``∞``) and ``nan`` (undefined,
printed ``—``): nothing is silently dropped.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Sequence

import numpy as np

from ..metrics import METRICS
from ..result import Outcome

__all__ = ["summarize", "comparison_table", "to_markdown", "to_latex", "write_tables", "format_value",
           "finite_text", "undefined_reason", "comparison_lines", "metric_header", "what_finite_means",
           "never_finite_notes"]

#: The metrics in the printed comparison table (the CSV has them all).
TABLE_METRICS = ("mse", "max_error_settled", "settling_time", "overshoot", "chattering_energy",
                 "control_energy", "tip_peak", "saturation_fraction")


#: Columns that are not metrics of one result but distances to the run's hindsight frontier
#: (:func:`studies.analysis.frontier_distances.attach_frontier`): ``name: (label, unit)``.
DISTANCE_COLUMNS = {"frontier_excess_mse": ("MSE / frontier at equal activity - 1", "-"),
                    "frontier_excess_mse_max": ("MSE / frontier's bound - 1", "-"),
                    "frontier_epsilon": ("ε-indicator to the frontier", "decades")}


def _mean(values) -> float:
    a = np.asarray(values, dtype=float)
    return float(np.mean(a)) if a.size else math.nan  # inf and nan propagate on purpose


def summarize(runs, metrics: Sequence[str] | None = None):
    """Average the runs over seeds.

    Parameters
    ----------
    runs : pandas.DataFrame
        A runs table (:attr:`studies.run.campaign_result.CampaignResult.runs`: ``controller``,
        ``scenario``, ``outcome``, metric columns).
    metrics : sequence of str, optional
        Metric columns (default: every metric present).

    Returns
    -------
    pandas.DataFrame
        One row per (scenario, controller), scenarios then controllers in first-seen order: ``n_runs``, ``n_ok`` (runs that
        reached their end inside the validity envelope), ``n_invalid`` (runs that left it: not in
        the means), ``n_sensitive`` (when the table has a ``sensitive`` column: runs whose
        metrics a one-ulp nudge moves, reproducible on another CPU only to their spread) and
        the mean of each metric over the valid runs.
    """
    import pandas as pd

    cols = [m for m in (metrics or (*METRICS, *DISTANCE_COLUMNS)) if m in runs.columns]
    unknown = [m for m in (metrics or ()) if m not in METRICS and m not in DISTANCE_COLUMNS]
    if unknown:
        raise ValueError(f"unknown metric(s) {unknown}: allowed are {', '.join([*METRICS, *DISTANCE_COLUMNS])}")
    rows = []
    order_s = {n: i for i, n in enumerate(dict.fromkeys(runs["scenario"]))}
    order_c = {n: i for i, n in enumerate(dict.fromkeys(runs["controller"]))}
    groups = sorted(runs.groupby(["scenario", "controller"], sort=False),
                    key=lambda kv: (order_s[kv[0][0]], order_c[kv[0][1]]))
    for (scenario, controller), g in groups:
        invalid = g["outcome"] == Outcome.INVALID.value
        row = {"scenario": scenario, "controller": controller, "n_runs": len(g),
               "n_ok": int((g["outcome"] == Outcome.OK.value).sum()), "n_invalid": int(invalid.sum())}
        if "sensitive" in g.columns:
            row["n_sensitive"] = int(g["sensitive"].fillna(False).astype(bool).sum())
        # a run outside the validity envelope is counted, never averaged in
        row.update({m: _mean(g.loc[~invalid, m]) for m in cols})
        rows.append(row)
    return pd.DataFrame(rows)


def comparison_table(runs, metrics: Sequence[str] = TABLE_METRICS):
    """The summary restricted to ``metrics``, with headers ``label [unit]``.

    With floors computed (an ``excess_mse`` column with values, :func:`studies.analysis.floors.attach_floors`)
    the excess MSE is shown beside the MSE, and so are the distances to the hindsight frontier
    when computed (:data:`DISTANCE_COLUMNS`, :func:`studies.analysis.frontier_distances.attach_frontier`;
    with a last column ``reference`` naming what they are taken against, ``hindsight`` or ``causal``, per
    scenario); with runs outside their validity envelope, their number (``invalid runs``).

    Returns
    -------
    pandas.DataFrame
        Columns ``scenario``, ``controller``, then one per metric, named by its label and unit.
    """
    metrics = list(metrics)
    if ("mse" in metrics and "excess_mse" not in metrics and "excess_mse" in runs.columns
            and runs["excess_mse"].notna().any()):
        metrics.insert(metrics.index("mse") + 1, "excess_mse")  # floors computed: beside the raw value
    if "mse" in metrics:
        at = metrics.index("mse") + 1 + ("excess_mse" in metrics)
        for col in reversed([c for c in DISTANCE_COLUMNS if c not in metrics and c in runs.columns
                             and runs[c].notna().any()]):
            metrics.insert(at, col)  # frontier computed: beside the MSE
    s = summarize(runs, metrics)
    invalid = ["n_invalid"] if s["n_invalid"].any() else []  # shown whenever a run is invalid
    # shown whenever a run is sensitive: its values hold on another CPU only to its spread
    sensitive = ["n_sensitive"] if "n_sensitive" in s.columns and s["n_sensitive"].any() else []
    reference = []
    if "reference" in runs.columns and any(c in metrics for c in DISTANCE_COLUMNS):  # what the distances are against
        s = s.assign(reference=s.scenario.map(runs.groupby("scenario", sort=False)["reference"].agg(
            lambda r: "/".join(sorted(set(r) - {""})))))
        reference = ["reference"]
    s = s[["scenario", "controller", *invalid, *sensitive, *metrics, *reference]]
    return s.rename(columns={m: metric_header(m) for m in metrics} | {"n_invalid": "invalid runs",
                                                               "n_sensitive": "sensitive runs"})


def metric_header(m: str) -> str:
    """``label [unit]`` of a metric or distance column (a table header, a figure axis)."""
    if m in DISTANCE_COLUMNS:
        label, unit = DISTANCE_COLUMNS[m]
        return f"{label} [{unit}]"
    meta = METRICS[m]
    return f"{meta.label} [{meta.unit}]"


def format_value(v, digits: int = 4) -> str:
    """A cell: ``∞`` for inf, ``—`` for nan, ``digits`` significant digits otherwise."""
    if isinstance(v, str):
        return v
    if v is None:
        return "—"
    if isinstance(v, (bool, np.bool_)):
        return str(bool(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "—"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    if v == 0:
        return "0"
    if 1e-3 <= abs(v) < 1e4:
        return f"{v:.{digits}g}"
    return f"{v:.{digits - 1}e}"


def finite_text(finite_controller: float, finite_baseline: float) -> str:
    """``a / b %``: the percentage of kept runs with a finite value, controller / baseline.

    For a settling time, the settled fraction (:func:`studies.analysis.statistics.paired_effect`'s
    ``finite_controller`` and ``finite_baseline``, fractions in [0, 1], ``nan`` when undefined).
    """
    return f"{format_value(100 * finite_controller, 3)} / {format_value(100 * finite_baseline, 3)} %"


def what_finite_means(metric: str) -> str:
    """What a non-finite value of ``metric`` means, as a past participle (``settled``)."""
    if "settl" in metric:
        return "settled"
    if metric == "rise_time":
        return "reached 90 %"
    return "had a finite value"


def _undefined_cause(metric: str) -> str:
    """Why a value of ``metric`` is undefined (``nan``): its window, or a failed run."""
    label = METRICS[metric].label if metric in METRICS else ""
    return ("it is measured after settling: runs that never settled, or failed" if "settling" in label
            else "failed runs, or an empty window")


def undefined_reason(metric: str, controller: str, baseline: str, *, n: int, n_total: int,
                     finite_controller: float, finite_baseline: float, n_undefined: int = 0) -> str:
    """Why a paired comparison of means uses fewer than all pairs, or ``""`` when it uses them all.

    Parameters
    ----------
    metric, controller, baseline : str
    n : int
        Pairs with both values finite (those the ratio of means uses).
    n_total : int
        Pairs in all (used and dropped).
    finite_controller, finite_baseline : float
        Fraction of kept runs with a finite value per arm, in [0, 1] (``nan``: none kept).
    n_undefined : int
        Pairs in which a value is undefined (``nan``) in either run (``paired_effect``'s
        ``n_failed``): with all of the dropped pairs undefined, the line says so instead of
        "survivors only".

    Returns
    -------
    str
        E.g. ``"hsmc never settled (0 of 100 runs)"``, ``"n = 0: no run settled in either arm (of 100
        pairs)"``, ``"n = 31 of 100 pairs: survivors only"``, ``"n = 0 of 100 pairs: undefined in the
        others (it is measured after settling: runs that never settled, or failed)"``, ``"n = 34 of
        100 pairs: defined in both runs (it is measured after settling: ...)"``.
    """
    if n >= n_total:
        return ""
    verb = what_finite_means(metric)
    if n < 2:
        fc, fb = finite_controller, finite_baseline
        if fc == 0 and fb == 0:
            return f"n = {n}: no run {verb} in either arm (of {n_total} pairs)"
        if fc == 0:
            return f"{controller} never {verb} (0 of {n_total} runs)"
        if fb == 0:
            return f"{baseline} never {verb} (0 of {n_total} runs)"
        if math.isnan(fc) or math.isnan(fb):  # no pair with both values defined
            return f"n = {n} of {n_total} pairs: undefined in the others ({_undefined_cause(metric)})"
        return f"n = {n} of {n_total} pairs: too few pairs with both runs finite"
    if n_undefined >= n_total - n:  # every dropped pair is undefined, none only infinite
        return f"n = {n} of {n_total} pairs: defined in both runs ({_undefined_cause(metric)})"
    return f"n = {n} of {n_total} pairs: survivors only"


def never_finite_notes(runs, metrics: Sequence[str] = ("settling_time", "rise_time")) -> list[str]:
    """One line per (scenario, controller, metric) whose mean is ``∞`` because some runs never settled.

    Parameters
    ----------
    runs : pandas.DataFrame
        A runs table (``scenario``, ``controller``, ``outcome``, metric columns); runs outside
        their validity envelope are left out, as in :func:`summarize`.
    metrics : sequence of str
        The metrics whose ``inf`` means "never" (:func:`what_finite_means`).

    Returns
    -------
    list of str
        E.g. ``"hsmc on random: settling_time: settled in 31 of 100 runs (31 %): its mean is ∞"``.
    """
    lines = []
    valid = runs[runs["outcome"] != Outcome.INVALID.value]
    for (scenario, controller), g in valid.groupby(["scenario", "controller"], sort=False):
        for m in (m for m in metrics if m in g.columns):
            v = g[m].to_numpy(dtype=float)
            v = v[~np.isnan(v)]
            k = int(np.isfinite(v).sum())
            if v.size and k < v.size:
                lines.append(f"{controller} on {scenario}: {m}: {what_finite_means(m)} in {k} of {v.size} runs "
                             f"({format_value(100 * k / v.size, 3)} %): its mean is ∞")
    return lines


def comparison_lines(comparisons, effects=None) -> list[str]:
    """One printed line per comparison row, saying why where a ratio of means is undefined or partial.

    Parameters
    ----------
    comparisons : pandas.DataFrame
        Rows of :func:`studies.analysis.statistics.compare_controllers`.
    effects : pandas.DataFrame, optional
        Rows of :func:`studies.analysis.statistics.compare_effects` (the every-pair-kept table of
        the docs' study page): where a comparison drops pairs, its line gives the reason, the
        finite (settled) percentage of each arm and the median paired ratio with every pair kept
        (every pair *with a value*, and how many, when some have none: a metric measured after
        settling has none for a run that never settled); where no run of either arm settled, only ``not comparable: neither arm settled (n pairs)``
        (every pair is ``inf / inf``, a tie by construction, not an equivalence).

    Returns
    -------
    list of str
    """
    eff = {} if effects is None or not len(effects) else {
        (r.scenario, r.metric, r.controller): r for r in effects.itertuples()}
    lines = []
    for r in comparisons.itertuples():
        head = f"  {r.scenario:<12} {r.metric:<18} {r.controller:>9} / {r.baseline:<9}"
        n_total = int(r.n + r.n_dropped)
        e = eff.get((r.scenario, r.metric, r.controller))
        fc = e.finite_controller if e is not None else math.nan
        fb = e.finite_baseline if e is not None else math.nan
        if e is not None and e.verdict == "not comparable":  # every pair inf / inf: a tie that says nothing
            lines.append(f"{head} not comparable: neither arm {what_finite_means(r.metric)} ({e.n_pairs} pairs)")
            continue
        undefined = int(e.n_failed) if e is not None else 0
        why = undefined_reason(r.metric, r.controller, r.baseline, n=int(r.n), n_total=n_total,
                               finite_controller=fc, finite_baseline=fb, n_undefined=undefined)
        kept = ""
        if e is not None and why and e.n_pairs >= 2:  # with < 2 pairs kept it adds nothing
            ratio = (f"median ratio {format_value(e.median_ratio)} [{format_value(e.median_ratio_low)}, "
                     f"{format_value(e.median_ratio_high)}]")
            finite = f"{'settled' if 'settl' in r.metric else 'finite'} {finite_text(fc, fb)}, "
            if not undefined:
                kept = f"; every pair kept: {ratio}, {finite}{e.verdict}"
            else:  # pairs without a value cannot be kept: say how many are, and no vacuous 100 / 100 %
                finite = finite if fc < 1 or fb < 1 else ""
                kept = f"; every pair with a value ({e.n_pairs} of {n_total}): {ratio}, {finite}{e.verdict}"
        if r.n < 2:
            lines.append(f"{head} {why}{kept}")
            continue
        lines.append(f"{head} ratio {r.ratio:.4g} [{r.ratio_low:.4g}, {r.ratio_high:.4g}]  Wilcoxon p = "
                     f"{r.wilcoxon_p:.3g}  ({why or f'n = {r.n}'}){kept}")
    return lines


def _is_numeric(dtype) -> bool:
    from pandas.api.types import is_bool_dtype, is_numeric_dtype

    return is_numeric_dtype(dtype) and not is_bool_dtype(dtype)


def _cells(df, digits, formats=None):
    header = [str(c) for c in df.columns]
    cell = [_formatter((formats or {}).get(c), digits) for c in df.columns]
    body = [[f(v) for f, v in zip(cell, row)] for row in df.itertuples(index=False)]
    return header, body


def _formatter(fmt, digits):
    """A cell formatter: ``fmt`` a callable, a ``str.format`` spec such as ``"{:.1e}"`` (nan and
    inf still as ``—`` and ``∞``), or None for :func:`format_value` with ``digits``."""
    if callable(fmt):
        return fmt
    if fmt is None:
        return lambda v: format_value(v, digits)

    def cell(v):
        if v is None or isinstance(v, str) or (isinstance(v, (float, np.floating)) and not math.isfinite(v)):
            return format_value(v, digits)
        return fmt.format(v)
    return cell


def to_markdown(df, *, digits: int = 4, formats: dict | None = None) -> str:
    """A GitHub-flavoured Markdown table (text columns left-aligned, numbers right-aligned).

    Parameters
    ----------
    df : pandas.DataFrame
    digits : int
        Significant digits of :func:`format_value`.
    formats : dict, optional
        Per column: a ``str.format`` spec (``"{:.1e}"``) or a callable ``value -> str``
        replacing :func:`format_value` (NaN and inf keep ``—`` and ``∞`` with a spec).
    """
    header, body = _cells(df, digits, formats)
    numeric = [_is_numeric(t) for t in df.dtypes]
    esc = [[c.replace("|", "\\|") for c in row] for row in [header] + body]
    widths = [max(len(r[i]) for r in esc) for i in range(len(header))]

    def line(cells):
        return "| " + " | ".join(c.rjust(w) if num else c.ljust(w)
                                 for c, w, num in zip(cells, widths, numeric)) + " |"

    # a delimiter cell needs a hyphen besides its colon, even under a one-character column
    rule = "| " + " | ".join(("-" * max(w - 1, 1) + ":") if num else "-" * w
                             for w, num in zip(widths, numeric)) + " |"
    return "\n".join([line(esc[0]), rule] + [line(r) for r in esc[1:]]) + "\n"


_LATEX = (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("_", r"\_"), ("#", r"\#"),
          ("²", "$^2$"), ("Σ", r"$\Sigma$"), ("Δ", r"$\Delta$"), ("∫", r"$\int$"), ("|", "$|$"),
          ("∞", r"$\infty$"), ("—", "--"), ("→", r"$\to$"), ("·", r"$\cdot$"), ("π", r"$\pi$"))


def _latex_escape(s: str) -> str:
    for a, b in _LATEX:
        s = s.replace(a, b)
    return s


def _column_scale(values) -> int:
    """Power of ten ``k`` that a column is printed in (0 when its values read well as they are)."""
    a = np.abs(np.asarray([v for v in values if isinstance(v, (int, float, np.number))
                           and not isinstance(v, (bool, np.bool_))], dtype=float))
    a = a[np.isfinite(a) & (a > 0)]
    if not a.size:
        return 0
    k = int(math.floor(math.log10(a.max())))
    return 3 * (k // 3) if (k >= 4 or k <= -3) else 0


def _sig(v, digits: int, scale: int) -> str:
    """``v / 10^scale`` with exactly ``digits`` significant figures (trailing zeros kept)."""
    if isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if not isinstance(v, (float, np.floating)) or not math.isfinite(v) or v == 0:
        return format_value(v, digits)
    x = float(v) / 10.0 ** scale
    text = f"{x:#.{digits}g}"
    if "e" in text:  # a value far below the column's largest: plain decimals, same digits
        decimals = max(0, digits - 1 - int(math.floor(math.log10(abs(x)))))
        text = f"{x:.{decimals}f}"
    return text.rstrip(".")


def to_latex(df, *, caption: str = "", label: str = "", digits: int = 3, group: str | None = None) -> str:
    """A booktabs LaTeX ``table`` (needs ``\\usepackage{booktabs}``) with consistent figures.

    Every number has ``digits`` significant figures (trailing zeros kept); a numeric column
    whose values are large or small is printed in a power of ten stated in its header
    (``[10^6 N²/s]``), never in per-cell exponents. A header ``label [unit]`` is split over two
    rows (label, unit) to keep the table narrow.

    Parameters
    ----------
    df : pandas.DataFrame
    caption, label : str
        LaTeX caption and label.
    digits : int
        Significant figures of every number.
    group : str, optional
        A column whose runs of equal values become group rows (e.g. ``"scenario"``) instead
        of a column.
    """
    import re

    cols = [c for c in df.columns if c != group]
    numeric = {c: _is_numeric(df[c].dtype) for c in cols}
    scales = {c: _column_scale(df[c]) if numeric[c] else 0 for c in cols}
    names, units = [], []
    for c in cols:
        m = re.match(r"^(.*?)\s*\[(.*)\]$", str(c))
        name, unit = (m.group(1), m.group(2)) if m else (str(c), "")
        if scales[c]:
            unit = f"10^{scales[c]} {unit}".strip() if unit not in ("", "-") else f"10^{scales[c]}"
        names.append(_latex_escape(name))
        units.append(_latex_escape(f"[{unit}]") if unit else "")
    units = [re.sub(r"10\^(-?\d+)", r"$10^{\1}$", u) for u in units]
    spec = "".join("r" if numeric[c] else "l" for c in cols)
    lines = [r"\begin{table}[h!]", r"\centering"]
    if caption:
        lines.append(rf"\caption{{{_latex_escape(caption)}}}")
    lines += [rf"\begin{{tabular}}{{{spec}}}", r"\toprule", " & ".join(names) + r" \\"]
    if any(units):
        lines.append(" & ".join(units) + r" \\")
    lines.append(r"\midrule")
    last = object()
    for row in df.itertuples(index=False):
        rec = dict(zip(df.columns, row))
        if group is not None and rec[group] != last:
            if lines[-1] != r"\midrule":
                lines.append(r"\midrule")
            lines.append(rf"\multicolumn{{{len(cols)}}}{{l}}{{\emph{{{_latex_escape(str(rec[group]))}}}}} \\")
            last = rec[group]
        cells = [_sig(rec[c], digits, scales[c]) if numeric[c] else format_value(rec[c]) for c in cols]
        lines.append(" & ".join(_latex_escape(x) for x in cells) + r" \\")
    lines += [r"\bottomrule", r"\end{tabular}"]
    if label:
        lines.append(rf"\label{{{label}}}")
    lines.append(r"\end{table}")
    return "\n".join(lines) + "\n"


def write_tables(result, out, *, stem: str = "comparison", metrics: Sequence[str] = TABLE_METRICS,
                 caption: str = "Controller comparison (means over seeds)") -> dict[str, Path]:
    """Write ``<stem>.md``, ``<stem>.csv``, ``<stem>.tex`` and ``summary.csv`` (all metrics) of a
    result, each CSV with its ``*.units.json`` (:func:`studies.units.write_units`).

    Parameters
    ----------
    result : studies.run.campaign_result.CampaignResult
    out : path
        Folder (created).

    Returns
    -------
    dict of str to pathlib.Path
        ``{"md", "csv", "tex", "summary"}`` paths.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    runs = result.runs
    table = comparison_table(runs, [m for m in metrics if m in runs.columns])
    paths = {"md": out / f"{stem}.md", "csv": out / f"{stem}.csv", "tex": out / f"{stem}.tex",
             "summary": out / "summary.csv"}
    paths["md"].write_text(to_markdown(table))
    from ..units import write_units

    table.to_csv(paths["csv"], index=False)
    write_units(paths["csv"], table.columns)
    paths["tex"].write_text(to_latex(table, caption=caption, label=f"tab:{stem}", group="scenario"))
    summary = summarize(runs)
    summary.to_csv(paths["summary"], index=False)
    write_units(paths["summary"], summary.columns)
    return paths
