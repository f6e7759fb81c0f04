"""Paired statistics over a campaign: differences, bootstrap intervals, Wilcoxon, claims.

A campaign is paired: run ``i`` of every controller saw the same plant parameters and the
same disturbance realization. So each metric gives, per controller, a vector over the
runs, and a controller is compared with a baseline through the *paired* differences
``d_i = m_i(controller) - m_i(baseline)``:

- the mean difference with a bootstrap confidence interval (resampling the pairs; BCa by
  default, percentile on request; seeded, so the interval is reproducible);
- the ratio of means ``mean(controller) / mean(baseline)`` with its own paired bootstrap
  interval (the relative reduction is ``1 - ratio``);
- the Wilcoxon signed-rank p-value of the differences (:func:`scipy.stats.wilcoxon`).

The paper's claims become :class:`Claim` objects ("the proposed controller's MSE is at
least 93.6 % lower than PID's") judged on the interval of the ratio: the claim *holds* when
the whole interval is on its side, *fails* when the whole interval is on the other side,
and is *inconclusive* otherwise.

Runs whose metric is not finite (a diverged run has no meaningful MSE) are dropped pairwise
and counted in ``n_dropped``; they are never silently averaged in.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import asdict, dataclass

import numpy as np
from scipy import stats

from ..experiment.claims import BOOTSTRAP_METHODS, MAX_RESAMPLES

__all__ = ["PairedComparison", "paired_comparison", "bootstrap_ci", "wilcoxon_pvalue", "compare_controllers",
           "evaluate_claims", "DEFAULT_MARGIN", "EFFECT_VERDICTS", "EFFECT_RULE", "paired_ratios",
           "median_ratio_ci", "rank_pvalue", "effect_verdict", "paired_effect", "holm_adjust", "compare_effects",
           "claims_across_scenarios", "ACROSS_RULE"]

#: Array elements one vectorized bootstrap call may hold (resamples x pairs): 2e6 floats are
#: 16 MB, so the memory stays bounded whatever the number of pairs (10,000 pairs once took 4.9 GB).
_BATCH_ELEMENTS = 2_000_000


def _check_settings(confidence, n_resamples, method):
    if not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
        raise ValueError(f"confidence = {confidence!r} is not allowed: must be in (0, 1)")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) \
            or not 100 <= n_resamples <= MAX_RESAMPLES:
        raise ValueError(f"n_resamples = {n_resamples!r} is not allowed: must be an integer in [100, {MAX_RESAMPLES}]")
    if method not in BOOTSTRAP_METHODS:
        raise ValueError(f"method = {method!r} is not allowed: must be one of {BOOTSTRAP_METHODS}")


def _mean_difference(a, b, axis=-1):
    return np.mean(a - b, axis=axis)


def _ratio_of_means(a, b, axis=-1):
    return np.mean(a, axis=axis) / np.mean(b, axis=axis)


def bootstrap_ci(samples, statistic, *, confidence: float = 0.95, n_resamples: int = 9999,
                 method: str = "BCa", seed: int = 0) -> tuple[float, float]:
    """Paired bootstrap confidence interval of ``statistic(*samples)``.

    Parameters
    ----------
    samples : sequence of array_like, each shape (n,)
        Paired samples (resampled together, index by index).
    statistic : callable
        ``statistic(*samples, axis=-1) -> float`` (vectorized along ``axis``).
    confidence : float
        Confidence level in (0, 1).
    n_resamples : int
        Bootstrap resamples, in [100, :data:`MAX_RESAMPLES`]. They are drawn in batches of
        at most ``2e6 / n`` so that the memory is bounded (about 16 MB per array).
    method : {"BCa", "percentile", "basic"}
        Interval method of :func:`scipy.stats.bootstrap`.
    seed : int
        Seed of the resampling generator: the same seed gives the same interval.

    Returns
    -------
    (low, high) : tuple of float
        A degenerate sample (every resample gives the same value) returns that value twice.

    Raises
    ------
    ValueError
        Bad settings, unequal lengths or fewer than 2 pairs.
    """
    _check_settings(confidence, n_resamples, method)
    samples = [np.asarray(s, dtype=float) for s in samples]
    n = samples[0].shape[0]
    if any(s.shape != (n,) for s in samples):
        raise ValueError(f"samples have shapes {[s.shape for s in samples]}: expected equal 1-D shapes")
    if n < 2:
        raise ValueError(f"bootstrap needs at least 2 pairs, got {n}")
    point = float(statistic(*samples, axis=-1))
    if all(np.all(s == s[0]) for s in samples):
        return point, point
    with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
        # BCa warns (and returns NaN) when the resampled statistic is degenerate.
        warnings.simplefilter("ignore", stats.DegenerateDataWarning)
        warnings.simplefilter("ignore", RuntimeWarning)
        # batch: the same resamples (the generator is consumed in order), in bounded memory;
        # it also bounds BCa's jackknife (n x (n - 1) otherwise)
        kw = dict(n_resamples=int(n_resamples), paired=True, vectorized=True, confidence_level=confidence,
                  method=method, batch=max(1, _BATCH_ELEMENTS // n))
        try:
            res = stats.bootstrap(tuple(samples), statistic, rng=np.random.default_rng(seed), **kw)
        except TypeError:  # scipy < 1.15 calls it ``random_state``
            res = stats.bootstrap(tuple(samples), statistic, random_state=np.random.default_rng(seed), **kw)
    low, high = float(res.confidence_interval.low), float(res.confidence_interval.high)
    if not (math.isfinite(low) and math.isfinite(high)) and method == "BCa":
        # BCa is undefined when the jackknife is degenerate: fall back to the percentile interval.
        return bootstrap_ci(samples, statistic, confidence=confidence, n_resamples=n_resamples,
                            method="percentile", seed=seed)
    return low, high


def wilcoxon_pvalue(a, b) -> float:
    """Two-sided Wilcoxon signed-rank p-value of the paired differences ``a - b``.

    Zero differences are dropped (``zero_method="wilcox"``); the exact distribution is used
    for small samples without ties, the normal approximation otherwise (scipy's ``"auto"``).

    Parameters
    ----------
    a, b : array_like, shape (n,)

    Returns
    -------
    float
        The p-value; 1.0 when every difference is zero (no evidence of a difference).
    """
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if np.all(d == 0):
        return 1.0
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="two-sided").pvalue)


@dataclass(frozen=True)
class PairedComparison:
    """A controller against a baseline on one metric, over the paired runs.

    Attributes
    ----------
    metric, controller, baseline : str
    n : int
        Pairs used (both runs finite).
    n_dropped : int
        Pairs dropped because a value was not finite (failed runs).
    mean_controller, mean_baseline : float
        Means over the used pairs (units of the metric).
    mean_difference, diff_low, diff_high : float
        Mean of ``controller - baseline`` and its bootstrap interval.
    ratio, ratio_low, ratio_high : float
        ``mean_controller / mean_baseline`` and its bootstrap interval.
    reduction : float
        ``1 - ratio``: the relative reduction against the baseline.
    wilcoxon_p : float
        Two-sided Wilcoxon signed-rank p-value.
    confidence : float
    method : str
        Bootstrap interval method.
    """

    metric: str
    controller: str
    baseline: str
    n: int
    n_dropped: int
    mean_controller: float
    mean_baseline: float
    mean_difference: float
    diff_low: float
    diff_high: float
    ratio: float
    ratio_low: float
    ratio_high: float
    reduction: float
    wilcoxon_p: float
    confidence: float
    method: str

    def as_dict(self) -> dict:
        """The fields as a plain dict (one table row)."""
        return asdict(self)


def paired_comparison(values, baseline_values, *, metric: str = "", controller: str = "",
                      baseline: str = "", confidence: float = 0.95, n_resamples: int = 9999,
                      method: str = "BCa", seed: int = 0) -> PairedComparison:
    """Compare paired samples of one metric: mean difference, ratio of means, Wilcoxon.

    Parameters
    ----------
    values, baseline_values : array_like, shape (n,)
        The metric of the controller and of the baseline; entry ``i`` of both comes from
        the same draw and disturbance realization.
    metric, controller, baseline : str
        Names recorded in the result.
    confidence, n_resamples, method, seed
        See :func:`bootstrap_ci`.

    Returns
    -------
    PairedComparison

    Raises
    ------
    ValueError
        Unequal lengths, or fewer than 2 finite pairs.
    """
    a = np.asarray(values, dtype=float)
    b = np.asarray(baseline_values, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"values have shapes {a.shape} and {b.shape}: expected equal 1-D shapes")
    keep = np.isfinite(a) & np.isfinite(b)
    a, b = a[keep], b[keep]
    n = int(a.size)
    if n < 2:
        raise ValueError(f"{metric or 'metric'}: {controller} vs {baseline} has {n} finite pairs, need >= 2")
    kw = dict(confidence=confidence, n_resamples=n_resamples, method=method, seed=seed)
    d_low, d_high = bootstrap_ci((a, b), _mean_difference, **kw)
    mb = float(np.mean(b))
    if mb != 0:
        ratio = float(np.mean(a)) / mb
        r_low, r_high = bootstrap_ci((a, b), _ratio_of_means, **kw)
    else:
        ratio = r_low = r_high = math.nan
    return PairedComparison(
        metric=metric, controller=controller, baseline=baseline, n=n, n_dropped=int((~keep).sum()),
        mean_controller=float(np.mean(a)), mean_baseline=mb, mean_difference=float(np.mean(a - b)),
        diff_low=d_low, diff_high=d_high, ratio=ratio, ratio_low=r_low, ratio_high=r_high,
        reduction=1.0 - ratio, wilcoxon_p=wilcoxon_pvalue(a, b), confidence=float(confidence),
        method=method)


def _comparison_or_empty(a, b, **kw) -> PairedComparison:
    """:func:`paired_comparison`, or a row of NaN (with the pair counts) when fewer than 2
    pairs are finite (e.g. a settling time that is ``inf`` for every run of a controller)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    keep = np.isfinite(a) & np.isfinite(b)
    if keep.sum() >= 2:
        return paired_comparison(a, b, **kw)
    nan = math.nan
    return PairedComparison(
        metric=kw.get("metric", ""), controller=kw.get("controller", ""), baseline=kw.get("baseline", ""),
        n=int(keep.sum()), n_dropped=int((~keep).sum()), mean_controller=nan, mean_baseline=nan,
        mean_difference=nan, diff_low=nan, diff_high=nan, ratio=nan, ratio_low=nan, ratio_high=nan,
        reduction=nan, wilcoxon_p=nan, confidence=float(kw.get("confidence", 0.95)),
        method=kw.get("method", "BCa"))


def _paired_matrix(table, metric, key):
    """Pivot a long results table into (pairing key) x controller for one metric.

    A run outside its validity envelope (outcome ``invalid``) counts as missing (``nan``):
    dropped and counted, never averaged in."""
    if "outcome" in table.columns:
        invalid = table["outcome"] == "invalid"
        if invalid.any():
            table = table.assign(**{metric: table[metric].where(~invalid)})
    wide = table.pivot_table(index=key, columns="controller", values=metric, aggfunc="first",
                             dropna=False)
    return wide


def _paired_columns(table, metrics, baseline, key):
    """Yield ``(scenario, metric, controller, wide)`` for every controller but ``baseline``, per
    scenario and metric: ``wide`` is the paired table (:func:`_paired_matrix`), one column per
    controller.

    Raises
    ------
    ValueError
        If ``baseline`` or a metric is absent.
    """
    if baseline not in set(table["controller"]):
        raise ValueError(f"baseline = {baseline!r} is not a controller of this table: "
                         f"{sorted(set(table['controller']))}")
    for scenario, sub in table.groupby("scenario", sort=True):
        for metric in metrics:
            if metric not in table.columns:
                raise ValueError(f"metric {metric!r} is not a column of the table")
            wide = _paired_matrix(sub, metric, list(key))
            for ctrl in wide.columns:
                if ctrl != baseline:
                    yield scenario, metric, ctrl, wide


def compare_controllers(table, *, metrics, baseline: str, key=("scenario", "draw"),
                        confidence: float = 0.95, n_resamples: int = 9999, method: str = "BCa",
                        seed: int = 0):
    """Every controller against ``baseline`` on every metric, per scenario.

    Parameters
    ----------
    table : pandas.DataFrame
        One row per run with columns ``controller``, the pairing ``key`` columns and the
        metric columns.
    metrics : sequence of str
        Metric columns to compare.
    baseline : str
        The controller every other one is compared with.
    key : sequence of str
        Columns that identify a pair (``scenario``, ``draw``): rows with equal keys saw
        the same parameters and disturbance.
    confidence, n_resamples, method, seed
        See :func:`bootstrap_ci`.

    Returns
    -------
    pandas.DataFrame
        One row per (scenario, metric, controller): the :class:`PairedComparison` fields
        plus ``scenario``. With fewer than 2 finite pairs the row holds the pair counts and
        NaN (a claim on it is "inconclusive").

    Raises
    ------
    ValueError
        If ``baseline`` or a metric is absent.
    """
    import pandas as pd

    rows = []
    for scenario, metric, ctrl, wide in _paired_columns(table, metrics, baseline, key):
        c = _comparison_or_empty(wide[ctrl].to_numpy(), wide[baseline].to_numpy(), metric=metric,
                                 controller=ctrl, baseline=baseline, confidence=confidence,
                                 n_resamples=n_resamples, method=method, seed=seed)
        rows.append({"scenario": scenario, **c.as_dict()})
    return pd.DataFrame(rows)


def evaluate_claims(table, claims, *, confidence: float = 0.95, n_resamples: int = 9999,
                    method: str = "BCa", seed: int = 0):
    """Judge claims on a long results table, per scenario.

    Claims whose controller, baseline or metric is not in the table are skipped.

    Parameters
    ----------
    table : pandas.DataFrame
        As for :func:`compare_controllers`.
    claims : sequence of Claim
    confidence, n_resamples, method, seed
        See :func:`bootstrap_ci`.

    Returns
    -------
    pandas.DataFrame
        One row per (scenario, claim): the :class:`ClaimResult` fields plus ``scenario``.
    """
    import pandas as pd

    present = set(table["controller"]) if len(table) else set()
    rows = []
    for claim in claims:
        if claim.controller not in present or claim.baseline not in present or claim.metric not in table:
            continue
        for scenario, sub in table.groupby("scenario", sort=True):
            wide = _paired_matrix(sub, claim.metric, ["scenario", "draw"])
            comp = _comparison_or_empty(wide[claim.controller].to_numpy(), wide[claim.baseline].to_numpy(),
                                        metric=claim.metric, controller=claim.controller,
                                        baseline=claim.baseline, confidence=confidence,
                                        n_resamples=n_resamples, method=method, seed=seed)
            a = wide[claim.controller].to_numpy(dtype=float)
            b = wide[claim.baseline].to_numpy(dtype=float)
            rows.append({"scenario": scenario, **asdict(claim.judge(comp)),
                         "p_value": _claim_pvalue(a, b, 1.0 - claim.min_reduction)})
    df = pd.DataFrame(rows)
    if len(df):
        # the claims are one family: Holm-Bonferroni over every (claim, scenario) row; a claim
        # whose interval holds but whose adjusted p-value is not below 1 - confidence is inconclusive
        df["p_holm"] = holm_adjust(df["p_value"].to_numpy())
        weak = (df["verdict"] == "holds") & ~(df["p_holm"] < 1.0 - confidence)
        df.loc[weak, "verdict"] = "inconclusive"
    return df


def _claim_pvalue(a, b, bound: float) -> float:
    """One-sided Wilcoxon p-value of "``a_i < bound b_i``" over the finite pairs (``nan``: < 2 pairs)."""
    keep = np.isfinite(a) & np.isfinite(b)
    d = a[keep] - bound * b[keep]
    if d.size < 2:
        return math.nan
    if np.all(d == 0):
        return 1.0
    return float(stats.wilcoxon(d, zero_method="wilcox", alternative="less").pvalue)


# -- effects with never-settled runs kept, a practical-equivalence margin, Holm ------------------

#: Default practical-equivalence margin on ratios: within ``[1 - 0.05, 1 + 0.05]`` is "no difference".
DEFAULT_MARGIN = 0.05
#: Verdicts of a comparison "controller lower than baseline" (:func:`paired_effect`).
EFFECT_VERDICTS = ("holds", "fails", "equivalent", "inconclusive")
#: The rule of :func:`paired_effect`'s verdict, as printed beside the tables.
EFFECT_RULE = ("verdict on the CI of the median paired ratio r = median(a_i / b_i) (inf kept: a run "
               "that never settles is worse than any that does): holds if CI < 1 - margin, fails if "
               "CI > 1 + margin, equivalent if CI within [1 - margin, 1 + margin], else inconclusive")
#: Resamples per chunk of :func:`median_ratio_ci` (bounds memory: chunk x n indices).
_CHUNK = 1000


def _check_margin(margin):
    if isinstance(margin, bool) or not (isinstance(margin, (int, float)) and math.isfinite(margin)
                                        and 0 <= margin < 1):
        raise ValueError(f"margin = {margin!r} is not allowed: must be in [0, 1) (a fraction, 0.05 = 5 %)")


def paired_ratios(values, baseline_values) -> np.ndarray:
    """Paired ratios ``a_i / b_i`` of non-negative metrics, with ``inf`` kept as a value.

    ``inf / inf = 1`` (both never settled: a tie), ``inf / b = inf``, ``a / inf = 0``,
    ``0 / 0 = 1``, ``a / 0 = inf``. A pair with a ``nan`` (a failed run) gives ``nan``.

    Parameters
    ----------
    values, baseline_values : array_like, shape (n,)

    Returns
    -------
    ndarray, shape (n,)
    """
    a = np.asarray(values, dtype=float)
    b = np.asarray(baseline_values, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = a / b
    tie = (a == b) & ~np.isnan(a)  # inf == inf and 0 == 0
    r[tie] = 1.0
    r[np.isnan(a) | np.isnan(b)] = np.nan
    return r


def median_ratio_ci(ratios, *, confidence: float = 0.95, n_resamples: int = 9999,
                    seed: int = 0) -> tuple[float, float, float]:
    """Median of paired ratios and its percentile bootstrap interval (``inf`` allowed).

    Resamples the pairs in chunks of 1000 (memory ``O(1000 n)``, not ``O(n_resamples n)``);
    the order statistics are taken without interpolation (``inverted_cdf``), so an ``inf``
    median stays ``inf`` and never becomes ``nan``.

    Returns
    -------
    (median, low, high) : tuple of float
    """
    _check_settings(confidence, n_resamples, "percentile")
    r = np.asarray(ratios, dtype=float)
    n = r.size
    if n < 2 or np.isnan(r).any():
        raise ValueError(f"median_ratio_ci needs >= 2 ratios and no nan, got {n} with "
                         f"{int(np.isnan(r).sum())} nan")
    point = float(np.quantile(r, 0.5, method="inverted_cdf"))
    rng = np.random.default_rng(seed)
    meds = np.empty(int(n_resamples))
    for start in range(0, int(n_resamples), _CHUNK):
        m = min(_CHUNK, int(n_resamples) - start)
        idx = rng.integers(0, n, size=(m, n))
        meds[start:start + m] = np.quantile(r[idx], 0.5, axis=1, method="inverted_cdf")
    alpha = 1.0 - confidence
    low, high = np.quantile(meds, [alpha / 2, 1 - alpha / 2], method="inverted_cdf")
    return point, float(low), float(high)


def rank_pvalue(values, baseline_values) -> float:
    """Two-sided Wilcoxon signed-rank p-value with never-settled (``inf``) runs kept.

    ``inf - inf`` is a tie (difference 0); ``inf - b`` ranks above every finite difference
    (the infinities are replaced by a value larger than every finite one: only ranks
    matter). Pairs with ``nan`` are left out.
    """
    a = np.asarray(values, dtype=float)
    b = np.asarray(baseline_values, dtype=float)
    keep = ~(np.isnan(a) | np.isnan(b))
    a, b = a[keep], b[keep]
    finite = np.concatenate([a[np.isfinite(a)], b[np.isfinite(b)], [0.0]])
    big = 2.0 * (np.abs(finite).max() + 1.0) * 10.0
    a = np.where(np.isposinf(a), big, a)
    b = np.where(np.isposinf(b), big, b)
    return wilcoxon_pvalue(a, b) if a.size else math.nan


def effect_verdict(low: float, high: float, margin: float = DEFAULT_MARGIN) -> str:
    """``holds`` / ``fails`` / ``equivalent`` / ``inconclusive`` from a ratio's interval (:data:`EFFECT_RULE`).

    For "controller lower than baseline": *holds* when the whole interval is below
    ``1 - margin``, *fails* when it is above ``1 + margin``, *equivalent* when it lies within
    ``[1 - margin, 1 + margin]`` (a difference too small to matter), else *inconclusive*.
    """
    _check_margin(margin)
    if not (low <= high) or math.isnan(low) or math.isnan(high):
        return "inconclusive"
    if high < 1.0 - margin:
        return "holds"
    if low > 1.0 + margin:
        return "fails"
    if low >= 1.0 - margin and high <= 1.0 + margin:
        return "equivalent"
    return "inconclusive"


def paired_effect(values, baseline_values, *, margin: float = DEFAULT_MARGIN, confidence: float = 0.95,
                  n_resamples: int = 9999, seed: int = 0) -> dict:
    """The effect of a controller against a baseline with every pair kept (never-settled too).

    Parameters
    ----------
    values, baseline_values : array_like, shape (n,)
        A non-negative metric (lower is better), paired by run; ``inf`` (never settled) is a
        value, ``nan`` (a failed run) is left out and counted.
    margin : float
        Practical-equivalence margin on the ratio, in [0, 1) (default 0.05: +-5 %).
    confidence, n_resamples, seed
        Of the bootstrap interval (:func:`median_ratio_ci`).

    Returns
    -------
    dict
        ``n_pairs`` (pairs kept), ``n_failed`` (left out), ``finite_controller`` and
        ``finite_baseline`` (fraction of kept runs with a finite value: for a settling time,
        the fraction that settled), ``median_controller``, ``median_baseline``,
        ``median_ratio`` with ``median_ratio_low``/``median_ratio_high``, ``rank_p``
        (:func:`rank_pvalue`), ``margin`` and ``verdict`` (:func:`effect_verdict`).
    """
    _check_margin(margin)
    a = np.asarray(values, dtype=float)
    b = np.asarray(baseline_values, dtype=float)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"values have shapes {a.shape} and {b.shape}: expected equal 1-D shapes")
    r = paired_ratios(a, b)
    keep = ~np.isnan(r)
    a, b, r = a[keep], b[keep], r[keep]
    out = {"n_pairs": int(keep.sum()), "n_failed": int((~keep).sum()), "margin": float(margin)}
    nan = math.nan
    if a.size < 2:
        out.update(finite_controller=nan, finite_baseline=nan, median_controller=nan, median_baseline=nan,
                   median_ratio=nan, median_ratio_low=nan, median_ratio_high=nan, rank_p=nan,
                   verdict="inconclusive")
        return out
    med, lo, hi = median_ratio_ci(r, confidence=confidence, n_resamples=n_resamples, seed=seed)
    out.update(finite_controller=float(np.isfinite(a).mean()), finite_baseline=float(np.isfinite(b).mean()),
               median_controller=float(np.quantile(a, 0.5, method="inverted_cdf")),
               median_baseline=float(np.quantile(b, 0.5, method="inverted_cdf")),
               median_ratio=med, median_ratio_low=lo, median_ratio_high=hi, rank_p=rank_pvalue(a, b),
               verdict=effect_verdict(lo, hi, margin))
    return out


def holm_adjust(pvalues) -> np.ndarray:
    """Holm-Bonferroni adjusted p-values of one family (``nan`` entries stay ``nan``, not counted).

    ``p_(i)`` sorted ascending over the ``m`` finite entries is adjusted to
    ``max_{j <= i} min(1, (m - j + 1) p_(j))``; rejecting where the adjusted value is below
    ``alpha`` controls the family-wise error at ``alpha``.
    """
    p = np.asarray(pvalues, dtype=float)
    out = np.full(p.shape, np.nan)
    ok = np.flatnonzero(~np.isnan(p))
    m = ok.size
    if m == 0:
        return out
    order = ok[np.argsort(p[ok], kind="stable")]
    adj = np.minimum(1.0, (m - np.arange(m)) * p[order])
    out[order] = np.maximum.accumulate(adj)
    return out


def compare_effects(table, *, metrics, baseline: str, key=("scenario", "draw"), margin: float = DEFAULT_MARGIN,
                    confidence: float = 0.95, n_resamples: int = 9999, seed: int = 0):
    """Every controller against ``baseline`` on every metric, per scenario, every pair kept.

    The companion of :func:`compare_controllers` (which drops non-finite pairs and reports
    the mean difference and the ratio of means): one row per (scenario, metric, controller)
    with the :func:`paired_effect` fields, the ratio of means over the finite pairs beside
    the median paired ratio, the rank p-value Holm-adjusted over the whole table
    (``rank_p_holm``, one family) and the rule of the verdict (``rule``). With a ``sensitive``
    column (:attr:`Campaign.sensitivity <studies.experiment.campaign.Campaign>`), also
    ``n_sensitive_pairs``: pairs in which either run is sensitive (its values are reproducible
    on another CPU only to its measured spread, docs/reproducibility.md).
    """
    import pandas as pd

    sensitive = {}
    if "sensitive" in table.columns:
        flags = table.assign(sensitive=table["sensitive"].fillna(False).astype(float))
        sensitive = {sc: sub.pivot_table(index=list(key), columns="controller", values="sensitive",
                                         aggfunc="first", dropna=False)
                     for sc, sub in flags.groupby("scenario", sort=True)}
    rows = []
    for scenario, metric, ctrl, wide in _paired_columns(table, metrics, baseline, key):
        a, b = wide[ctrl].to_numpy(dtype=float), wide[baseline].to_numpy(dtype=float)
        fin = np.isfinite(a) & np.isfinite(b)
        rom = float(a[fin].mean() / b[fin].mean()) if fin.sum() and b[fin].mean() != 0 else math.nan
        eff = paired_effect(a, b, margin=margin, confidence=confidence, n_resamples=n_resamples,
                            seed=seed)
        row = {"scenario": scenario, "metric": metric, "controller": ctrl, "baseline": baseline,
               **eff, "ratio_of_means": rom, "n_finite_pairs": int(fin.sum())}
        if scenario in sensitive:
            flags = sensitive[scenario].reindex(wide.index)
            row["n_sensitive_pairs"] = int(((flags[ctrl] > 0) | (flags[baseline] > 0)).sum())
        rows.append(row)
    df = pd.DataFrame(rows)
    if len(df):
        df["rank_p_holm"] = holm_adjust(df["rank_p"].to_numpy())
        df["rule"] = EFFECT_RULE
    return df


#: How :func:`claims_across_scenarios` combines a claim's per-scenario verdicts.
ACROSS_RULE = ("holds if it holds in every scenario; fails if it fails in at least one; "
               "otherwise inconclusive")


def claims_across_scenarios(claims):
    """One verdict per claim across scenarios (:data:`ACROSS_RULE`), from :func:`evaluate_claims`' rows.

    Returns
    -------
    pandas.DataFrame
        One row per claim: ``name``, ``verdict``, ``scenarios`` (how many), ``holds``,
        ``fails``, ``inconclusive`` (counts), the smallest and largest measured reduction and
        ``rule``.
    """
    import pandas as pd

    rows = []
    if claims is None or not len(claims):
        return pd.DataFrame(rows)
    for name, sub in claims.groupby("name", sort=False):
        v = list(sub["verdict"])
        verdict = "fails" if "fails" in v else ("holds" if all(x == "holds" for x in v) else "inconclusive")
        rows.append({"name": name, "verdict": verdict, "scenarios": len(v), "holds": v.count("holds"),
                     "fails": v.count("fails"), "inconclusive": v.count("inconclusive"),
                     "reduction_min": float(sub["reduction"].min()), "reduction_max": float(sub["reduction"].max()),
                     "rule": ACROSS_RULE})
    return pd.DataFrame(rows)
