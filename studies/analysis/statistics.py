"""Paired statistics over a campaign: differences, bootstrap intervals, Wilcoxon, claims.

A campaign is paired: run ``i`` of every controller saw the same plant parameters and the
same disturbance realization. So each metric gives, per controller, a vector over the
runs, and a controller is compared with a baseline through the *paired* differences
``d_i = m_i(controller) - m_i(baseline)``:

- the mean difference with a bootstrap confidence interval (resampling the pairs; BCa by
  default, percentile on request; seeded, so the interval is reproducible);
- the ratio of means ``mean(controller) / mean(baseline)`` with its own paired bootstrap
  interval (the relative reduction is ``1 - ratio``), from the same resamples;
- the Wilcoxon signed-rank p-value of the differences (:func:`signed_rank_test`).

The paper's claims become :class:`Claim` objects ("the proposed controller's MSE is at
least 93.6 % lower than PID's") judged by one rule both ways (:data:`CLAIM_RULE`): the claim
*holds* when the whole interval of the ratio is on its side and the one-sided signed-rank
test on that side is significant after Holm's adjustment, *fails* when the whole interval is
on the other side and the same test on the other side is, and is *inconclusive* otherwise.

At scale (docs/decisions.md#statistics): BCa's acceleration comes from closed-form
leave-one-out values (:class:`PairedStatistic`, ``O(n)``, not scipy's ``O(n^2)``); the
resamples are scipy's own stream, fewer above 2e8 resampled values
(:func:`bootstrap_resamples`); the median's interval uses its exact bootstrap distribution
above 2e7; the signed-rank test is exact up to 50 pairs, the normal approximation with the ties
correction above. Every result says which method ran.

Runs whose metric is not finite (a diverged run has no meaningful MSE) are dropped pairwise
and counted in ``n_dropped``; they are never silently averaged in.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from scipy import special, stats

from ..experiment.claims import BOOTSTRAP_METHODS, MAX_RESAMPLES

__all__ = ["PairedComparison", "paired_comparison", "bootstrap_ci", "wilcoxon_pvalue",
           "compare_controllers", "evaluate_claims", "DEFAULT_MARGIN", "EFFECT_VERDICTS", "EFFECT_RULE", "paired_ratios",
           "median_ratio_ci", "rank_pvalue", "effect_verdict", "paired_effect", "holm_adjust",
           "compare_effects", "claims_across_scenarios", "ACROSS_RULE", "CLAIM_RULE", "PairedStatistic",
           "BootstrapInterval", "bootstrap_intervals", "bootstrap_resamples", "bca_acceleration",
           "signed_rank_test", "median_ratio_interval", "MAX_RESAMPLED_VALUES", "MIN_RESAMPLES_AT_SCALE",
           "MAX_GENERIC_JACKKNIFE", "MAX_MEDIAN_MONTE_CARLO_VALUES", "MAX_EXACT_SIGNED_RANK"]

#: Array elements one vectorized bootstrap call may hold (resamples x pairs): 2e6 floats are
#: 16 MB, so the memory stays bounded whatever the number of pairs (10,000 pairs once took 4.9 GB).
_BATCH_ELEMENTS = 2_000_000
#: Most resampled values (resamples x pairs) one bootstrap interval draws before it uses fewer
#: resamples than asked: 9999 resamples up to 20,000 pairs, then ``2e8 / n`` (:func:`bootstrap_resamples`).
MAX_RESAMPLED_VALUES = 200_000_000
#: The fewest resamples a large sample is given (BCa's adjusted quantiles need about 2000);
#: above ``MAX_RESAMPLED_VALUES / 2000 = 1e5`` pairs the work grows linearly with ``n``.
MIN_RESAMPLES_AT_SCALE = 2000
#: Most pairs for which a statistic without a closed-form jackknife gets a BCa interval: its
#: leave-one-out values cost ``n`` evaluations of ``n - 1`` values (``n^2``: 0.4 s at 5000 pairs);
#: above, the percentile interval, stated in the result.
MAX_GENERIC_JACKKNIFE = 5000
#: Most resampled values of :func:`median_ratio_ci`'s Monte Carlo path (its cost at 2000 pairs
#: with 9999 resamples); above, the exact bootstrap distribution of the median (no resampling).
MAX_MEDIAN_MONTE_CARLO_VALUES = 20_000_000
#: Most non-zero differences for which the signed-rank test uses its exact null distribution
#: (conditional on the tied ranks); above, the normal approximation with the ties correction.
MAX_EXACT_SIGNED_RANK = 50


def _check_settings(confidence, n_resamples, method):
    if not (isinstance(confidence, (int, float)) and 0 < confidence < 1):
        raise ValueError(f"confidence = {confidence!r} is not allowed: must be in (0, 1)")
    if isinstance(n_resamples, bool) or not isinstance(n_resamples, (int, np.integer)) \
            or not 100 <= n_resamples <= MAX_RESAMPLES:
        raise ValueError(f"n_resamples = {n_resamples!r} is not allowed: must be an integer in [100, {MAX_RESAMPLES}]")
    if method not in BOOTSTRAP_METHODS:
        raise ValueError(f"method = {method!r} is not allowed: must be one of {BOOTSTRAP_METHODS}")


# -- statistics with a closed-form jackknife ------------------------------------------------------

class PairedStatistic:
    """A statistic of paired samples that knows its leave-one-out (jackknife) values in O(n).

    ``statistic(*samples, axis=-1)`` is vectorized along ``axis`` (as :func:`bootstrap_ci`
    needs); :meth:`jackknife` gives the ``n`` values with one pair left out each, which BCa's
    acceleration needs, without evaluating the statistic ``n`` times (``O(n^2)``).
    """

    name = "statistic"

    def __call__(self, *samples, axis=-1):
        raise NotImplementedError

    def jackknife(self, *samples) -> np.ndarray:
        """Leave-one-out values, shape (n,): entry ``i`` is the statistic without pair ``i``."""
        raise NotImplementedError

    def __repr__(self):
        return f"<{self.name}>"


class _MeanDifference(PairedStatistic):
    """``mean(a - b)``; without pair ``i``: ``(S - d_i) / (n - 1)`` with ``S = sum(d)``."""

    name = "mean difference"

    def __call__(self, a, b, axis=-1):
        return np.mean(a - b, axis=axis)

    def jackknife(self, a, b):
        d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
        return (d.sum() - d) / (d.size - 1)


class _RatioOfMeans(PairedStatistic):
    """``mean(a) / mean(b)``; without pair ``i``: ``(A - a_i) / (B - b_i)`` with the sums ``A``, ``B``."""

    name = "ratio of means"

    def __call__(self, a, b, axis=-1):
        return np.mean(a, axis=axis) / np.mean(b, axis=axis)

    def jackknife(self, a, b):
        a = np.asarray(a, dtype=float)
        b = np.asarray(b, dtype=float)
        with np.errstate(divide="ignore", invalid="ignore"):
            return (a.sum() - a) / (b.sum() - b)


class _Median(PairedStatistic):
    """The median of one sample without interpolation (``inverted_cdf``: the ``ceil(n/2)``-th
    smallest value, so an ``inf`` median stays ``inf``).

    Without one value, ``n - 1`` remain and the median is their ``k = ceil((n - 1)/2)``-th
    smallest: ``x_(k+1)`` when the value left out is among the ``k`` smallest, else ``x_(k)``;
    the leave-one-out values take these two values only (one ``O(n)`` partition).
    """

    name = "median"

    def __call__(self, x, axis=-1):
        return np.quantile(x, 0.5, axis=axis, method="inverted_cdf")

    def jackknife(self, x):
        x = np.asarray(x, dtype=float)
        k = math.ceil((x.size - 1) / 2)  # 1-based rank of the median of the n - 1 left
        part = np.partition(x, [k - 1, k])
        low, high = part[k - 1], part[k]  # x_(k) and x_(k+1)
        # with low < high exactly k values are <= low: leaving one of them out moves the median up
        return np.where(x <= low, high, low)


_mean_difference = _MeanDifference()
_ratio_of_means = _RatioOfMeans()
_median = _Median()


def _jackknife_by_evaluation(samples, statistic) -> np.ndarray:
    """Leave-one-out values of any vectorized statistic: ``n`` evaluations of ``n - 1`` pairs
    (``O(n^2)``), in batches of at most ``_BATCH_ELEMENTS`` values. Row ``i`` keeps the pairs
    ``0..n-1`` but ``i`` in their order (as :func:`scipy.stats.bootstrap` does)."""
    n = samples[0].shape[0]
    out = np.empty(n)
    rows = max(1, _BATCH_ELEMENTS // n)
    keep = np.arange(n - 1)
    for start in range(0, n, rows):
        left_out = np.arange(start, min(n, start + rows))[:, None]
        idx = keep + (keep >= left_out)
        out[start:start + idx.shape[0]] = statistic(*[s[idx] for s in samples], axis=-1)
    return out


def bca_acceleration(jackknife_values) -> float:
    """BCa's acceleration from leave-one-out values (Efron and Tibshirani 1993, eq. 14.15).

    ``a = sum(U^3) / (6 sum(U^2)^(3/2))`` with ``U_i = (n - 1)(mean(theta_(.)) - theta_(i))``,
    written as :func:`scipy.stats.bootstrap` writes it. ``nan`` when every value is the same
    (the jackknife is degenerate: BCa is undefined).
    """
    theta = np.asarray(jackknife_values, dtype=float)
    n = float(theta.size)
    u = (n - 1) * (np.mean(theta) - theta)
    with np.errstate(invalid="ignore", divide="ignore"):
        return float(1 / 6 * (np.sum(u ** 3) / n ** 3) / (np.sum(u ** 2) / n ** 2) ** (3 / 2))


def bootstrap_resamples(n: int, n_resamples: int) -> int:
    """Resamples a bootstrap of ``n`` pairs draws when ``n_resamples`` are asked for.

    ``n_resamples`` while ``n_resamples x n <= MAX_RESAMPLED_VALUES`` (2e8: 9999 resamples up to
    20,000 pairs); above, ``max(MIN_RESAMPLES_AT_SCALE, MAX_RESAMPLED_VALUES // n)`` and never
    more than asked: 4000 at 5e4 pairs, 2000 from 1e5 pairs on. The resamples drawn are the
    first ones of the same generator stream, so a smaller count is a prefix of the larger.
    """
    return int(min(n_resamples, max(MIN_RESAMPLES_AT_SCALE, MAX_RESAMPLED_VALUES // max(1, n))))


@dataclass(frozen=True)
class BootstrapInterval:
    """A bootstrap confidence interval and how it was computed.

    Attributes
    ----------
    low, high : float
        The interval (units of the statistic).
    method : str
        The method that ran: the one asked for, or ``"percentile"`` when BCa is undefined
        (degenerate jackknife or bootstrap distribution) or too costly (a statistic without a
        closed-form jackknife above :data:`MAX_GENERIC_JACKKNIFE` pairs).
    resamples : int
        Resamples drawn (:func:`bootstrap_resamples`); 0 for a constant sample.
    note : str
        Why ``method`` is not the one asked for, or why no resample was drawn ("" otherwise).
    """

    low: float
    high: float
    method: str
    resamples: int
    note: str = ""


def _percentile_of_score(theta, score) -> float:
    """Fraction of the bootstrap distribution below ``score``, ties counted half (as scipy's BCa)."""
    return (np.count_nonzero(theta < score) + np.count_nonzero(theta <= score)) / (2 * theta.size)


def _interval_from_distribution(theta, point, alpha, method, jackknife) -> tuple:
    """``(low, high, method, note)`` of one statistic from its bootstrap distribution ``theta``.

    ``jackknife`` is a callable giving the leave-one-out values, or a string saying why there
    are none (then BCa falls back to the percentile interval)."""
    note = ""
    if method == "BCa":
        if isinstance(jackknife, str):
            note = jackknife
        else:
            with np.errstate(invalid="ignore", divide="ignore"):
                z0 = float(special.ndtri(_percentile_of_score(theta, point)))
                a_hat = bca_acceleration(jackknife())
                z_alpha = float(special.ndtri(alpha))
                num1, num2 = z0 + z_alpha, z0 - z_alpha
                levels = np.array([special.ndtr(z0 + num1 / (1 - a_hat * num1)),
                                   special.ndtr(z0 + num2 / (1 - a_hat * num2))])
            if np.all(np.isfinite(levels)):
                ci = stats.quantile(theta, levels, axis=-1)
                if np.all(np.isfinite(ci)):
                    return float(ci[0]), float(ci[1]), "BCa", ""
            note = "BCa undefined (degenerate jackknife or bootstrap distribution)"
        method = "percentile"
    ci = stats.quantile(theta, np.array([alpha, 1 - alpha]), axis=-1)
    low, high = float(ci[0]), float(ci[1])
    if method == "basic":
        low, high = 2 * point - high, 2 * point - low
    return low, high, method, note


def bootstrap_intervals(samples, statistics, *, confidence: float = 0.95, n_resamples: int = 9999,
                        method: str = "BCa", seed: int = 0) -> tuple[BootstrapInterval, ...]:
    """Paired bootstrap intervals of several statistics from one set of resamples.

    The resamples are those of :func:`scipy.stats.bootstrap` with ``paired=True`` and
    ``batch = 2e6 // n`` (the same generator stream, the same resampled values, so the
    percentile interval is bit-identical to scipy's); BCa's acceleration comes from the
    statistic's closed-form jackknife (:class:`PairedStatistic`, ``O(n)``) instead of ``n``
    evaluations (``O(n^2)``), so the interval matches scipy's to rounding.

    Parameters
    ----------
    samples : sequence of array_like, each shape (n,)
        Paired samples (resampled together, index by index).
    statistics : sequence of callable
        Each ``statistic(*samples, axis=-1) -> float`` (vectorized along ``axis``); a
        :class:`PairedStatistic` brings its jackknife, another callable is jackknifed by
        evaluation up to :data:`MAX_GENERIC_JACKKNIFE` pairs.
    confidence, n_resamples, method, seed
        As for :func:`bootstrap_ci`; fewer resamples than ``n_resamples`` are drawn above
        2e8 resampled values (:func:`bootstrap_resamples`).

    Returns
    -------
    tuple of BootstrapInterval
        One per statistic, in order.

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
    statistics = list(statistics)
    with np.errstate(invalid="ignore", divide="ignore"):
        points = [float(f(*samples, axis=-1)) for f in statistics]
    if all(np.all(s == s[0]) for s in samples):
        return tuple(BootstrapInterval(p, p, method, 0, "every pair is the same: the interval is the point")
                     for p in points)
    resamples = bootstrap_resamples(n, int(n_resamples))
    theta = np.empty((len(statistics), resamples))
    rng = np.random.default_rng(seed)
    rows = max(1, _BATCH_ELEMENTS // n)
    pair = None
    if len(samples) == 2:  # one gather of 16-byte pairs, not two of 8 bytes: half the cache misses
        pair = np.empty(n, dtype=complex)
        pair.real, pair.imag = samples
    with np.errstate(invalid="ignore", divide="ignore"):
        for start in range(0, resamples, rows):
            m = min(rows, resamples - start)
            idx = rng.integers(0, n, (m, n))  # scipy's draw: rng_integers(rng, 0, n, (m, n))
            if pair is not None:
                both = np.take(pair, idx)
                resampled = [both.real, both.imag]  # the same values as samples[k][idx]
            else:
                resampled = [np.take(s, idx) for s in samples]
            for j, f in enumerate(statistics):
                theta[j, start:start + m] = f(*resampled, axis=-1)
            del idx, resampled
    alpha = (1.0 - confidence) / 2
    out = []
    for f, point, th in zip(statistics, points, theta):
        if isinstance(f, PairedStatistic):
            def jackknife(f=f):
                return f.jackknife(*samples)
        elif n <= MAX_GENERIC_JACKKNIFE:
            def jackknife(f=f):
                return _jackknife_by_evaluation(samples, f)
        else:
            jackknife = (f"BCa needs the jackknife of a statistic without a closed form: {n} evaluations "
                         f"of {n - 1} pairs, above {MAX_GENERIC_JACKKNIFE} pairs the percentile interval")
        low, high, ran, note = _interval_from_distribution(th, point, alpha, method, jackknife)
        out.append(BootstrapInterval(low, high, ran, resamples, note))
    return tuple(out)


def bootstrap_ci(samples, statistic, *, confidence: float = 0.95, n_resamples: int = 9999,
                 method: str = "BCa", seed: int = 0) -> tuple[float, float]:
    """Paired bootstrap confidence interval of ``statistic(*samples)``.

    Parameters
    ----------
    samples : sequence of array_like, each shape (n,)
        Paired samples (resampled together, index by index).
    statistic : callable
        ``statistic(*samples, axis=-1) -> float`` (vectorized along ``axis``); a
        :class:`PairedStatistic` (the mean difference, the ratio of means, the median) gives
        BCa its jackknife in ``O(n)``.
    confidence : float
        Confidence level in (0, 1).
    n_resamples : int
        Bootstrap resamples, in [100, :data:`MAX_RESAMPLES`]. They are drawn in batches of
        at most ``2e6 / n`` so that the memory is bounded (about 16 MB per array); above 2e8
        resampled values fewer are drawn (:func:`bootstrap_resamples`).
    method : {"BCa", "percentile", "basic"}
        Interval method (those of :func:`scipy.stats.bootstrap`). BCa falls back to the
        percentile interval where it is undefined or too costly; :func:`bootstrap_intervals`
        says which ran.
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
    res = bootstrap_intervals(samples, [statistic], confidence=confidence, n_resamples=n_resamples,
                              method=method, seed=seed)[0]
    return res.low, res.high


# -- the signed-rank test, its path chosen by n ------------------------------------------------------

_ALTERNATIVES = ("two-sided", "less", "greater")


def _exact_signed_rank_counts(doubled_ranks) -> np.ndarray:
    """Counts of every value of ``2 W+`` over the ``2^n`` sign patterns (``W+``: the sum of the
    ranks of the positive differences), given the doubled (integer) ranks; exact in float64
    below ``2^53`` (``n <= 50``)."""
    counts = np.zeros(int(doubled_ranks.sum()) + 1)
    counts[0] = 1.0
    top = 0
    for r in doubled_ranks:
        counts[r:top + r + 1] += counts[:top + 1].copy()
        top += r
    return counts


def signed_rank_test(a, b, *, alternative: str = "two-sided") -> tuple[float, str]:
    """Wilcoxon signed-rank test of the paired differences ``d = a - b``, its path chosen by n.

    Zero differences are dropped (``zero_method="wilcox"``); ranks of ``|d|`` are averaged over
    ties. With ``n`` non-zero differences:

    - ``n <= MAX_EXACT_SIGNED_RANK`` (50): the exact null distribution of ``W+`` given the
      ranks, enumerated over the ``2^n`` sign patterns by convolution (``O(n^3)``); without ties
      it is Wilcoxon's exact distribution (scipy's ``"exact"``), with ties the exact
      conditional one (scipy's permutation test does the same up to 13 pairs);
    - above: the normal approximation with the ties correction, no continuity correction
      (scipy's ``"asymptotic"``): ``z = (W+ - n(n+1)/4) / sqrt((n(n+1)(2n+1) - sum(t^3 - t)/2) / 24)``.
      One sort of ``|d|`` (``O(n log n)`` time, a few arrays of ``n``: about 33 bytes per pair).

    Parameters
    ----------
    a, b : array_like, shape (n,)
    alternative : {"two-sided", "less", "greater"}
        ``"less"``: the differences tend to be negative (``a < b``).

    Returns
    -------
    (p, method) : tuple of float and str
        The p-value (1.0 when every difference is zero: no evidence) and the path that ran:
        ``"exact"``, ``"exact (ties)"``, ``"normal approximation"``, ``"normal approximation
        (ties corrected)"``, ``"none (every difference is zero)"`` or, with a ``nan`` difference
        (p is ``nan``), ``"undefined (a difference is nan)"``.
    """
    if alternative not in _ALTERNATIVES:
        raise ValueError(f"alternative = {alternative!r} is not allowed: must be one of {_ALTERNATIVES}")
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    if np.isnan(d).any():  # as scipy's nan_policy="propagate": the caller drops failed runs first
        return math.nan, "undefined (a difference is nan)"
    d = d[d != 0]
    n = d.size
    if n == 0:
        return 1.0, "none (every difference is zero)"
    order = np.argsort(np.abs(d), kind="stable")
    sorted_abs = np.abs(d)[order]
    starts = np.flatnonzero(np.r_[True, sorted_abs[1:] != sorted_abs[:-1]])
    sizes = np.diff(np.r_[starts, n])
    doubled = 2 * starts + sizes + 1  # twice the average rank of each tie group (ranks 1..n)
    positives = np.add.reduceat((d[order] > 0).astype(np.int64), starts)
    del order, sorted_abs
    ties = bool((sizes > 1).any())
    w_doubled = int(np.dot(doubled, positives))  # 2 W+, an exact integer
    if n <= MAX_EXACT_SIGNED_RANK:
        counts = _exact_signed_rank_counts(np.repeat(doubled, sizes))
        total = 2.0 ** n
        p_less, p_greater = counts[:w_doubled + 1].sum() / total, counts[w_doubled:].sum() / total
        method = "exact (ties)" if ties else "exact"
    else:
        t = sizes.astype(float)
        se = math.sqrt((n * (n + 1.0) * (2.0 * n + 1.0) - float(np.sum(t ** 3 - t)) / 2) / 24)
        z = (w_doubled / 2 - n * (n + 1.0) * 0.25) / se
        p_less, p_greater = float(special.ndtr(z)), float(special.ndtr(-z))
        method = "normal approximation (ties corrected)" if ties else "normal approximation"
    if alternative == "less":
        return float(p_less), method
    if alternative == "greater":
        return float(p_greater), method
    return float(min(1.0, 2 * min(p_less, p_greater))), method


def wilcoxon_pvalue(a, b) -> float:
    """Two-sided Wilcoxon signed-rank p-value of the paired differences ``a - b``.

    Zero differences are dropped (``zero_method="wilcox"``); the exact distribution is used
    up to 50 non-zero differences (conditional on the ties), the normal approximation with the
    ties correction above (:func:`signed_rank_test`, which also says which ran).

    Parameters
    ----------
    a, b : array_like, shape (n,)

    Returns
    -------
    float
        The p-value; 1.0 when every difference is zero (no evidence of a difference).
    """
    return signed_rank_test(a, b)[0]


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
        The bootstrap interval method that ran (:class:`BootstrapInterval`): the one asked for,
        or e.g. ``"BCa (difference), percentile (ratio)"`` when BCa was undefined for one.
    resamples : int
        Bootstrap resamples drawn (:func:`bootstrap_resamples`: fewer than asked above 2e8
        resampled values).
    wilcoxon_method : str
        The path of the Wilcoxon test (:func:`signed_rank_test`): exact or normal approximation.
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
    resamples: int = 0
    wilcoxon_method: str = ""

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
    mb = float(np.mean(b))
    # one set of resamples for both statistics (the same as two calls with the same seed)
    statistics = [_mean_difference, _ratio_of_means] if mb != 0 else [_mean_difference]
    intervals = bootstrap_intervals((a, b), statistics, confidence=confidence, n_resamples=n_resamples,
                                    method=method, seed=seed)
    diff = intervals[0]
    if mb != 0:
        ratio, r_low, r_high = float(np.mean(a)) / mb, intervals[1].low, intervals[1].high
    else:
        ratio = r_low = r_high = math.nan
    ran = {iv.method for iv in intervals}
    ran = ran.pop() if len(ran) == 1 else f"{intervals[0].method} (difference), {intervals[1].method} (ratio)"
    wilcoxon_p, wilcoxon_method = signed_rank_test(a, b)
    return PairedComparison(
        metric=metric, controller=controller, baseline=baseline, n=n, n_dropped=int((~keep).sum()),
        mean_controller=float(np.mean(a)), mean_baseline=mb, mean_difference=float(np.mean(a - b)),
        diff_low=diff.low, diff_high=diff.high, ratio=ratio, ratio_low=r_low, ratio_high=r_high,
        reduction=1.0 - ratio, wilcoxon_p=wilcoxon_p, confidence=float(confidence), method=ran,
        resamples=diff.resamples, wilcoxon_method=wilcoxon_method)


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
        method=kw.get("method", "BCa"), resamples=0, wilcoxon_method="")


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


#: The rule of :func:`evaluate_claims`' verdicts, as printed beside the claims. One test decides
#: both ways, so a claim can fail only on the evidence that could make it hold, and the reverse.
CLAIM_RULE = ("bound = 1 - claimed reduction; holds if the whole CI of the ratio of means is <= bound, fails "
              "if it is > bound, and in either case only if the one-sided Wilcoxon signed-rank test of "
              "a_i - bound b_i in that same direction (< 0 to hold, > 0 to fail) has a Holm-adjusted p below "
              "1 - confidence (one family: every claim and scenario); otherwise inconclusive")


def evaluate_claims(table, claims, *, confidence: float = 0.95, n_resamples: int = 9999,
                    method: str = "BCa", seed: int = 0):
    """Judge claims on a long results table, per scenario (:data:`CLAIM_RULE`).

    A claim "``controller``'s metric is at least ``min_reduction`` lower" says ``r <= bound``
    for the ratio of means ``r`` and ``bound = 1 - min_reduction``. Each (claim, scenario) row
    is tested in the direction its measured ratio lies: ``r <= bound`` by the one-sided
    signed-rank test that ``a_i - bound b_i < 0`` (``p_side = "holds"``), ``r > bound`` by the
    test that it is ``> 0`` (``p_side = "fails"``). The p-values are Holm-adjusted over every
    row (``p_holm``). The verdict is the same rule both ways: *holds* (or *fails*) needs the
    whole CI on its side **and** ``p_holm < 1 - confidence`` for the test on that side; else
    *inconclusive*. So with 4 pairs (the smallest one-sided exact p is 1/16) no claim holds and
    none fails, whatever the interval.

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
        One row per (scenario, claim): the :class:`ClaimResult` fields plus ``scenario``,
        ``p_value`` (the one-sided test in the direction ``p_side``), ``p_method`` (its path,
        :func:`signed_rank_test`), ``p_holm``, ``method`` and ``resamples`` of the interval, and
        ``rule`` (:data:`CLAIM_RULE`).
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
            bound = 1.0 - claim.min_reduction
            side = "fails" if comp.ratio > bound else "holds"  # nan (no finite pairs): p is nan anyway
            p, p_method = _claim_pvalue(a, b, bound, "greater" if side == "fails" else "less")
            rows.append({"scenario": scenario, **asdict(claim.judge(comp)), "p_value": p, "p_side": side,
                         "p_method": p_method, "method": comp.method, "resamples": comp.resamples})
    df = pd.DataFrame(rows)
    if len(df):
        # the claims are one family: Holm-Bonferroni over every (claim, scenario) row; a verdict
        # whose interval is on its side but whose test on that side is not significant is inconclusive
        df["p_holm"] = holm_adjust(df["p_value"].to_numpy())
        decided = df["verdict"].isin(["holds", "fails"])
        weak = decided & ~((df["p_side"] == df["verdict"]) & (df["p_holm"] < 1.0 - confidence))
        df.loc[weak, "verdict"] = "inconclusive"
        df["rule"] = CLAIM_RULE
    return df


def _claim_pvalue(a, b, bound: float, alternative: str) -> tuple[float, str]:
    """One-sided signed-rank p-value of ``a_i - bound b_i`` (``"less"``: the claim's side) over
    the finite pairs, and the test's path; ``nan`` with fewer than 2 pairs."""
    keep = np.isfinite(a) & np.isfinite(b)
    if keep.sum() < 2:
        return math.nan, ""
    return signed_rank_test(a[keep], bound * b[keep], alternative=alternative)


# -- effects with never-settled runs kept, a practical-equivalence margin, Holm ------------------

#: Default practical-equivalence margin on ratios: within ``[1 - 0.05, 1 + 0.05]`` is "no difference".
DEFAULT_MARGIN = 0.05
#: Verdicts of a comparison "controller lower than baseline" (:func:`paired_effect`).
EFFECT_VERDICTS = ("holds", "fails", "equivalent", "inconclusive", "not comparable")
#: The rule of :func:`paired_effect`'s verdict, as printed beside the tables.
EFFECT_RULE = ("verdict on the CI of the median paired ratio r = median(a_i / b_i) (inf kept: a run "
               "that never settles is worse than any that does): holds if CI < 1 - margin, fails if "
               "CI > 1 + margin, equivalent if CI within [1 - margin, 1 + margin], else inconclusive; "
               "not comparable if no run of either arm has a finite value (neither settled)")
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


def _median_interval_exact(r, alpha) -> tuple[float, float]:
    """Percentile interval of the median from its exact bootstrap distribution (no resampling).

    A resample's median (the ``k = ceil(n/2)``-th smallest of ``n`` draws) is ``<= v`` exactly
    when at least ``k`` draws are ``<= v``, and the number of such draws is binomial
    ``(n, c(v)/n)`` with ``c(v) = #{r_i <= v}``. So the bootstrap cdf at a sample value is
    ``P(Bin(n, c/n) >= k) = I_{c/n}(k, n - k + 1)`` (the regularized incomplete beta), and the
    interval's ends are the smallest sample values whose cdf reaches ``alpha`` and ``1 - alpha``
    (``inverted_cdf``, as the Monte Carlo path takes them). One sort, then a bisection over the
    counts: ``O(n log n)``.
    """
    x = np.sort(r)
    n = x.size
    k = math.ceil(n / 2)
    # c(v) at each distinct value v: the count of values <= v (the last index of its tie group + 1)
    last = np.flatnonzero(np.r_[x[1:] != x[:-1], True])
    counts = last + 1

    def cdf(j):
        return float(special.betainc(k, n - k + 1, counts[j] / n))

    def first_reaching(level):
        lo, hi = 0, counts.size - 1  # cdf(last) = 1 >= level
        while lo < hi:
            mid = (lo + hi) // 2
            if cdf(mid) >= level:
                hi = mid
            else:
                lo = mid + 1
        return float(x[last[lo]])

    return first_reaching(alpha), first_reaching(1 - alpha)


def median_ratio_interval(ratios, *, confidence: float = 0.95, n_resamples: int = 9999,
                          seed: int = 0) -> tuple[float, float, float, str]:
    """Median of paired ratios, its percentile bootstrap interval and the path that computed it.

    While ``n_resamples x n <= MAX_MEDIAN_MONTE_CARLO_VALUES`` (2e7: 9999 resamples up to 2000
    pairs), ``n_resamples`` resamples of the pairs in chunks of 1000 (memory ``O(1000 n)``);
    above, the exact bootstrap distribution of the median (:func:`_median_interval_exact`:
    the interval those resamples approach, with no Monte Carlo error, in ``O(n log n)``). The
    order statistics are taken without interpolation (``inverted_cdf``), so an ``inf`` median
    stays ``inf`` and never becomes ``nan``.

    The percentile interval, not BCa: the jackknife of a median is not a consistent estimate
    of its spread (its leave-one-out values take two values only, :class:`PairedStatistic`
    ``_median``) and an ``inf`` value leaves BCa undefined.

    Returns
    -------
    (median, low, high, method) : tuple of three floats and a str
        ``method`` is ``"percentile, N resamples"`` or ``"percentile, exact bootstrap distribution"``.
    """
    _check_settings(confidence, n_resamples, "percentile")
    r = np.asarray(ratios, dtype=float)
    n = r.size
    if n < 2 or np.isnan(r).any():
        raise ValueError(f"median_ratio_ci needs >= 2 ratios and no nan, got {n} with "
                         f"{int(np.isnan(r).sum())} nan")
    point = float(np.quantile(r, 0.5, method="inverted_cdf"))
    alpha = 1.0 - confidence
    if int(n_resamples) * n > MAX_MEDIAN_MONTE_CARLO_VALUES:
        low, high = _median_interval_exact(r, alpha / 2)
        return point, low, high, "percentile, exact bootstrap distribution"
    rng = np.random.default_rng(seed)
    meds = np.empty(int(n_resamples))
    for start in range(0, int(n_resamples), _CHUNK):
        m = min(_CHUNK, int(n_resamples) - start)
        idx = rng.integers(0, n, size=(m, n))
        meds[start:start + m] = np.quantile(r[idx], 0.5, axis=1, method="inverted_cdf")
    low, high = np.quantile(meds, [alpha / 2, 1 - alpha / 2], method="inverted_cdf")
    return point, float(low), float(high), f"percentile, {int(n_resamples)} resamples"


def median_ratio_ci(ratios, *, confidence: float = 0.95, n_resamples: int = 9999,
                    seed: int = 0) -> tuple[float, float, float]:
    """Median of paired ratios and its percentile bootstrap interval (``inf`` allowed).

    Resamples the pairs in chunks of 1000 (memory ``O(1000 n)``, not ``O(n_resamples n)``)
    up to 2e7 resampled values, and uses the exact bootstrap distribution of the median above
    (:func:`median_ratio_interval`, which also says which ran); the order statistics are taken
    without interpolation (``inverted_cdf``), so an ``inf`` median stays ``inf`` and never
    becomes ``nan``.

    Returns
    -------
    (median, low, high) : tuple of float
    """
    return median_ratio_interval(ratios, confidence=confidence, n_resamples=n_resamples, seed=seed)[:3]


def _rank_test(values, baseline_values) -> tuple[float, str]:
    """:func:`rank_pvalue` and the path of its signed-rank test."""
    a = np.asarray(values, dtype=float)
    b = np.asarray(baseline_values, dtype=float)
    keep = ~(np.isnan(a) | np.isnan(b))
    a, b = a[keep], b[keep]
    if not a.size:
        return math.nan, ""
    finite = np.concatenate([a[np.isfinite(a)], b[np.isfinite(b)], [0.0]])
    big = 2.0 * (np.abs(finite).max() + 1.0) * 10.0
    a = np.where(np.isposinf(a), big, a)
    b = np.where(np.isposinf(b), big, b)
    return signed_rank_test(a, b)


def rank_pvalue(values, baseline_values) -> float:
    """Two-sided Wilcoxon signed-rank p-value with never-settled (``inf``) runs kept.

    ``inf - inf`` is a tie (difference 0); ``inf - b`` ranks above every finite difference
    (the infinities are replaced by a value larger than every finite one: only ranks
    matter). Pairs with ``nan`` are left out.
    """
    return _rank_test(values, baseline_values)[0]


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
        (:func:`rank_pvalue`), ``margin``, ``verdict`` (:func:`effect_verdict`; ``"not comparable"``
        when no kept run of either arm is finite: every pair is ``inf / inf``, a tie by
        construction that says nothing about the controllers), ``ci_method``
        (:func:`median_ratio_interval`) and ``rank_method`` (:func:`signed_rank_test`).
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
                   verdict="inconclusive", ci_method="", rank_method="")
        return out
    med, lo, hi, ci_method = median_ratio_interval(r, confidence=confidence, n_resamples=n_resamples, seed=seed)
    rank_p, rank_method = _rank_test(a, b)
    out.update(finite_controller=float(np.isfinite(a).mean()), finite_baseline=float(np.isfinite(b).mean()),
               median_controller=float(np.quantile(a, 0.5, method="inverted_cdf")),
               median_baseline=float(np.quantile(b, 0.5, method="inverted_cdf")),
               median_ratio=med, median_ratio_low=lo, median_ratio_high=hi, rank_p=rank_p,
               verdict=effect_verdict(lo, hi, margin), ci_method=ci_method, rank_method=rank_method)
    if not (np.isfinite(a).any() or np.isfinite(b).any()):  # neither arm settled: no evidence either way
        out["verdict"] = "not comparable"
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
