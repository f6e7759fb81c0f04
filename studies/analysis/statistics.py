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

from ..experiment.claims import BOOTSTRAP_METHODS, MAX_RESAMPLES, PAPER_CLAIMS, Claim, ClaimResult

__all__ = ["PairedComparison", "paired_comparison", "bootstrap_ci", "wilcoxon_pvalue",
           "compare_controllers", "Claim", "ClaimResult", "PAPER_CLAIMS", "evaluate_claims",
           "BOOTSTRAP_METHODS", "MAX_RESAMPLES"]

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
    """Pivot a long results table into (pairing key) x controller for one metric."""
    wide = table.pivot_table(index=key, columns="controller", values=metric, aggfunc="first",
                             dropna=False)
    return wide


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

    if baseline not in set(table["controller"]):
        raise ValueError(f"baseline = {baseline!r} is not a controller of this table: "
                         f"{sorted(set(table['controller']))}")
    rows = []
    for scenario, sub in table.groupby("scenario", sort=True):
        for metric in metrics:
            if metric not in table.columns:
                raise ValueError(f"metric {metric!r} is not a column of the table")
            wide = _paired_matrix(sub, metric, list(key))
            for ctrl in wide.columns:
                if ctrl == baseline:
                    continue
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
            rows.append({"scenario": scenario, **asdict(claim.judge(comp))})
    return pd.DataFrame(rows)
