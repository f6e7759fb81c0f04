"""Paired statistics: Wilcoxon against an exact enumeration and scipy, bootstrap CIs against
closed forms, claims judged on the ratio interval."""

import itertools
import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats

from studies.analysis.statistics import (bootstrap_ci, compare_controllers, evaluate_claims, paired_comparison,
                                         wilcoxon_pvalue)
from studies.experiment import PAPER_CLAIMS, Claim


def _exact_wilcoxon_p(d):
    """Two-sided exact signed-rank p-value by enumerating all 2^n sign patterns (no ties)."""
    d = np.asarray(d, dtype=float)
    ranks = stats.rankdata(np.abs(d))
    w_obs = ranks[d > 0].sum()
    n = d.size
    total = ranks.sum()
    ws = np.array([sum(r for r, s in zip(ranks, signs) if s) for signs in itertools.product((0, 1), repeat=n)])
    # two-sided: as extreme as observed in either tail of the symmetric distribution
    dev = abs(w_obs - total / 2)
    return float(np.mean(np.abs(ws - total / 2) >= dev - 1e-12))


def test_wilcoxon_matches_exact_enumeration_and_scipy():
    rng = np.random.default_rng(3)
    a = rng.normal(1.0, 1.0, 10)
    b = a - rng.normal(0.4, 0.7, 10)  # no ties in |a - b|
    exact = _exact_wilcoxon_p(a - b)
    p = wilcoxon_pvalue(a, b)
    assert p == pytest.approx(exact, rel=1e-12)
    assert p == pytest.approx(stats.wilcoxon(a, b).pvalue, rel=1e-12)


def test_wilcoxon_all_zero_differences_is_no_evidence():
    a = np.arange(5.0)
    assert wilcoxon_pvalue(a, a) == 1.0


@pytest.mark.parametrize("method", ["BCa", "percentile"])
def test_bootstrap_ci_of_mean_difference_matches_normal_theory(method):
    # d ~ N(0.3, 1): the CI of the mean is mean +- 1.96 s / sqrt(n) up to bootstrap error.
    rng = np.random.default_rng(11)
    n = 400
    b = rng.normal(5.0, 2.0, n)
    a = b + rng.normal(0.3, 1.0, n)
    d = a - b
    lo, hi = bootstrap_ci((a, b), lambda x, y, axis=-1: np.mean(x - y, axis=axis), method=method,
                          n_resamples=4000, seed=0)
    half = stats.norm.ppf(0.975) * d.std(ddof=1) / math.sqrt(n)
    assert lo == pytest.approx(d.mean() - half, abs=0.1 * half)
    assert hi == pytest.approx(d.mean() + half, abs=0.1 * half)


def test_ci_of_difference_with_known_sign_excludes_zero_and_is_reproducible():
    rng = np.random.default_rng(5)
    base = rng.lognormal(0.0, 1.0, 60)  # large shared component: pairing matters
    better = base - 0.2 - 0.05 * rng.random(60)  # always lower by 0.2..0.25
    c = paired_comparison(better, base, metric="mse", controller="x", baseline="y", n_resamples=2000, seed=1)
    assert c.diff_high < 0 and c.diff_low < c.mean_difference < c.diff_high
    assert c.mean_difference == pytest.approx(np.mean(better - base))
    assert c.wilcoxon_p < 1e-6
    again = paired_comparison(better, base, metric="mse", controller="x", baseline="y", n_resamples=2000, seed=1)
    assert (again.diff_low, again.diff_high, again.ratio_low) == (c.diff_low, c.diff_high, c.ratio_low)
    # Unpaired resampling would not exclude 0: the shared spread swamps the 0.2 shift.
    unpaired = stats.bootstrap((better, base), lambda x, y, axis=-1: x.mean(axis) - y.mean(axis),
                               n_resamples=2000, rng=np.random.default_rng(1), method="percentile")
    assert unpaired.confidence_interval.high > 0


def test_non_finite_pairs_are_dropped_and_counted():
    a = np.array([1.0, 2.0, np.nan, 4.0, 5.0, np.inf])
    b = np.array([2.0, 3.0, 1.0, 5.0, 6.5, 1.0])
    c = paired_comparison(a, b, n_resamples=500)
    assert (c.n, c.n_dropped) == (4, 2)
    assert c.mean_difference == pytest.approx(-1.125)
    assert c.ratio == pytest.approx(12.0 / 16.5)


def test_degenerate_sample_gives_point_interval():
    a = np.full(5, 2.0)
    b = np.full(5, 4.0)
    c = paired_comparison(a, b, n_resamples=500)
    assert (c.diff_low, c.diff_high) == (-2.0, -2.0)
    assert (c.ratio_low, c.ratio_high) == (0.5, 0.5)


def _table(ratio, noise, n=80, seed=0):
    rng = np.random.default_rng(seed)
    pid = rng.lognormal(-4.0, 0.5, n)
    prop = pid * ratio * np.exp(noise * rng.standard_normal(n))  # E[ratio] = ratio exp(noise^2 / 2)
    rows = [{"scenario": "s", "draw": i, "controller": c, "mse": v}
            for i in range(n) for c, v in (("pid", pid[i]), ("proposed", prop[i]))]
    return pd.DataFrame(rows)


@pytest.mark.parametrize("ratio, noise, verdict", [(0.03, 0.05, "holds"), (0.3, 0.05, "fails"),
                                                   (0.064 * math.exp(-0.8 ** 2 / 2), 0.8, "inconclusive")])
def test_paper_claim_verdicts(ratio, noise, verdict):
    res = evaluate_claims(_table(ratio, noise), PAPER_CLAIMS, n_resamples=2000)
    assert list(res["name"]) == ["MSE >= 93.6 % lower than PID"]  # absent controllers skipped
    row = res.iloc[0]
    assert row["verdict"] == verdict
    assert row["reduction_low"] <= row["reduction"] <= row["reduction_high"]


def test_compare_controllers_pairs_by_draw_not_by_row_order():
    t = _table(0.5, 0.0, n=20)
    shuffled = t.sample(frac=1.0, random_state=1)
    a = compare_controllers(t, metrics=["mse"], baseline="pid", n_resamples=500)
    b = compare_controllers(shuffled, metrics=["mse"], baseline="pid", n_resamples=500)
    assert a.iloc[0]["ratio"] == pytest.approx(0.5, rel=1e-12)
    assert a.iloc[0]["ratio_low"] == pytest.approx(0.5) and a.iloc[0]["ratio_high"] == pytest.approx(0.5)
    pd.testing.assert_frame_equal(a, b)


def test_bad_settings_are_value_errors():
    with pytest.raises(ValueError, match="confidence = 1.5"):
        paired_comparison([1, 2], [2, 3], confidence=1.5)
    with pytest.raises(ValueError, match="method = 'bca'"):
        paired_comparison([1, 2], [2, 3], method="bca")
    with pytest.raises(ValueError, match="1 finite pairs"):
        paired_comparison([1, np.nan], [2, 3])
    with pytest.raises(ValueError, match="min_reduction"):
        Claim(name="x", metric="mse", controller="a", baseline="b", min_reduction=1.2)


def test_table_with_no_finite_pairs_gives_a_nan_row_not_an_error():
    t = _table(0.5, 0.1, n=6)
    t.loc[t["controller"] == "pid", "mse"] = np.inf  # e.g. a settling time never reached
    res = compare_controllers(t, metrics=["mse"], baseline="pid", n_resamples=200)
    row = res.iloc[0]
    assert (row["n"], row["n_dropped"]) == (0, 6) and np.isnan(row["ratio"])
    claims = evaluate_claims(t, PAPER_CLAIMS, n_resamples=200)
    assert claims.iloc[0]["verdict"] == "inconclusive"


def test_bootstrap_memory_is_bounded_and_batching_keeps_the_bits():
    """10,000 pairs once peaked at 4.9 GB (resamples x pairs at once); batched it stays small."""
    import tracemalloc

    from scipy import stats as sps

    from studies.analysis import statistics as st

    rng = np.random.default_rng(3)
    a = rng.lognormal(size=4000)
    b = a * rng.lognormal(0.1, 0.2, size=4000)
    tracemalloc.start()
    low, high = st.bootstrap_ci((a, b), st._mean_difference, n_resamples=2000, method="percentile", seed=4)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 128e6, f"peak {peak / 1e6:.0f} MB"  # measured: 64 MB batched, 256 MB unbatched
    ref = sps.bootstrap((a, b), st._mean_difference, n_resamples=2000, paired=True, vectorized=True,
                        method="percentile", rng=np.random.default_rng(4))
    assert (low, high) == (ref.confidence_interval.low, ref.confidence_interval.high)


def test_resamples_are_bounded():
    from studies.analysis import statistics as st

    with pytest.raises(ValueError, match=r"n_resamples = 10000000 is not allowed: .*\[100, 100000\]"):
        st.bootstrap_ci(([1.0, 2.0], [2.0, 1.0]), st._mean_difference, n_resamples=10_000_000)
