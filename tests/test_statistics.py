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


# -- statistics that scale: O(n) jackknives, scipy's resamples, the signed-rank path ------------------

def _scipy_interval(samples, statistic, n_resamples, method, seed):
    """The previous implementation: scipy's bootstrap with the batch it was given (2e6 / n)."""
    n = len(samples[0])
    res = stats.bootstrap(tuple(samples), statistic, n_resamples=n_resamples, paired=True, vectorized=True,
                          method=method, batch=max(1, 2_000_000 // n), rng=np.random.default_rng(seed))
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def _brute_jackknife(samples, statistic):
    n = len(samples[0])
    return np.array([float(statistic(*[np.delete(s, i) for s in samples], axis=-1)) for i in range(n)])


@pytest.mark.parametrize("n", [2, 3, 40, 41])
def test_closed_form_jackknives_equal_the_brute_force_jackknife(n):
    from studies.analysis import statistics as st

    rng = np.random.default_rng(n)
    b = rng.lognormal(0.0, 0.5, n)
    a = b * rng.lognormal(-0.3, 0.3, n)
    for f in (st._mean_difference, st._ratio_of_means):
        brute = _brute_jackknife((a, b), f)
        assert f.jackknife(a, b) == pytest.approx(brute, rel=1e-12, abs=1e-15), f
        assert st._jackknife_by_evaluation((a, b), f) == pytest.approx(brute, rel=1e-12, abs=1e-15), f
    # the median (no interpolation): two distinct leave-one-out values, ties and inf included
    x = np.round(rng.normal(size=n), 1)
    x[:: 5] = np.inf
    assert np.array_equal(st._median.jackknife(x), _brute_jackknife((x,), st._median))
    if n > 3:
        assert np.unique(st._median.jackknife(x)).size <= 2


def test_bca_matches_the_previous_implementation_at_2000_pairs():
    """Same resamples (scipy's generator stream and batches), acceleration from the O(n)
    jackknife: the interval is the old one to 1e-12 (measured: equal or 3e-16)."""
    from studies.analysis import statistics as st

    rng = np.random.default_rng(21)
    b = rng.lognormal(-3.0, 0.5, 2000)
    a = b * rng.lognormal(-0.5, 0.4, 2000)
    for f in (st._mean_difference, st._ratio_of_means):
        new = st.bootstrap_intervals((a, b), [f], n_resamples=2000, seed=5)[0]
        old = _scipy_interval((a, b), f, 2000, "BCa", 5)
        assert new.method == "BCa" and new.resamples == 2000
        assert (new.low, new.high) == pytest.approx(old, rel=1e-12, abs=0)
    both = st.bootstrap_intervals((a, b), [st._mean_difference, st._ratio_of_means], n_resamples=2000, seed=5)
    assert [(i.low, i.high) for i in both] == [st.bootstrap_ci((a, b), f, n_resamples=2000, seed=5)
                                                for f in (st._mean_difference, st._ratio_of_means)]
    # a statistic without a closed form is jackknifed by evaluation: scipy's interval too
    med = lambda x, y, axis=-1: np.median(x - y, axis=axis)  # noqa: E731
    assert st.bootstrap_ci((a[:300], b[:300]), med, n_resamples=300, seed=2) == pytest.approx(
        _scipy_interval((a[:300], b[:300]), med, 300, "BCa", 2), rel=1e-12, abs=0)


class _Counting:
    """Counts the values a statistic is evaluated on (the work), closed form or not."""

    def __init__(self, statistic, closed_form):
        from studies.analysis import statistics as st

        counter = self
        self.values = 0

        class Counted(st.PairedStatistic):
            def __call__(self, a, b, axis=-1):
                counter.values += np.size(a)
                return statistic(a, b, axis=axis)

            def jackknife(self, a, b):
                counter.values += np.size(a)
                return statistic.jackknife(a, b)

        def plain(a, b, axis=-1):
            counter.values += np.size(a)
            return statistic(a, b, axis=axis)
        self.statistic = Counted() if closed_form else plain


def test_bca_work_is_linear_in_the_pairs():
    """Must show 3 of issue 28, counted (not timed): 10^5 pairs are 10x the work of 10^4 with the
    closed-form jackknife; the jackknife by evaluation (scipy's, O(n^2)) is ~85x from 500 to 5000
    pairs (at 10^5 it would evaluate 10^10 values): the count tells them apart."""
    from studies.analysis import statistics as st

    def work(n, closed_form):
        rng = np.random.default_rng(n)
        b = rng.lognormal(size=n)
        c = _Counting(st._ratio_of_means, closed_form)
        iv = st.bootstrap_intervals((b * rng.lognormal(0, 0.2, n), b), [c.statistic], n_resamples=200, seed=0)[0]
        assert iv.method == "BCa" and iv.resamples == 200
        return c.values

    linear = work(10**5, True) / work(10**4, True)
    quadratic = work(5000, False) / work(500, False)
    assert 9.9 < linear < 10.1, linear
    assert quadratic > 50, quadratic


@pytest.mark.slow
def test_bca_time_at_1e5_pairs_is_less_than_10x_the_time_at_1e4():
    """Wall time, alternated, best of 2: default settings (9999 resamples, 2000 above 1e5 pairs)
    and the same 2000 resamples at both sizes (linear work: 10x, with a margin for caches)."""
    import time

    from studies.analysis import statistics as st

    rng = np.random.default_rng(0)
    data = {}
    for n in (10**4, 10**5):
        b = rng.lognormal(-3, 0.5, n)
        data[n] = (b * rng.lognormal(-0.5, 0.4, n), b)

    def best(n, resamples):
        out = []
        for _ in range(2):
            t = time.process_time()
            st.paired_comparison(*data[n], n_resamples=resamples)
            out.append(time.process_time() - t)
        return min(out)
    default = best(10**5, 9999) / best(10**4, 9999)
    same = best(10**5, 2000) / best(10**4, 2000)
    assert default < 10, default
    assert same < 20, same  # quadratic: about 100


def test_fewer_resamples_above_the_cap_are_a_prefix_of_the_same_stream(monkeypatch):
    from studies.analysis import statistics as st

    assert [st.bootstrap_resamples(n, 9999) for n in (2_000, 20_000, 50_000, 100_000, 10**6)] == \
        [9999, 9999, 4000, 2000, 2000]
    assert st.bootstrap_resamples(10**6, 500) == 500  # never more than asked
    rng = np.random.default_rng(8)
    b = rng.lognormal(size=1000)
    a = b * rng.lognormal(0.1, 0.2, 1000)
    full = st.paired_comparison(a, b, n_resamples=2000, seed=3)
    monkeypatch.setattr(st, "MAX_RESAMPLED_VALUES", 200_000)  # 200 resamples of 1000 pairs; floor 2000
    capped = st.paired_comparison(a, b, n_resamples=9999, seed=3)
    assert capped.resamples == 2000 and full.resamples == 2000
    assert (capped.diff_low, capped.diff_high, capped.ratio_low, capped.ratio_high) == \
        (full.diff_low, full.diff_high, full.ratio_low, full.ratio_high)


def test_the_method_that_ran_is_stated(monkeypatch):
    from studies.analysis import statistics as st

    rng = np.random.default_rng(9)
    b = rng.lognormal(size=40)
    a = b * rng.lognormal(-0.2, 0.1, 40)
    c = st.paired_comparison(a, b, n_resamples=500)
    assert (c.method, c.resamples, c.wilcoxon_method) == ("BCa", 500, "exact")
    c = st.paired_comparison(np.r_[a, a], np.r_[b, b], n_resamples=500)
    assert c.wilcoxon_method == "normal approximation (ties corrected)"  # 80 pairs, each twice
    # no closed form and too many pairs for the jackknife by evaluation: percentile, said so
    monkeypatch.setattr(st, "MAX_GENERIC_JACKKNIFE", 20)
    med = lambda x, y, axis=-1: np.median(x - y, axis=axis)  # noqa: E731
    iv = st.bootstrap_intervals((a, b), [med], n_resamples=500)[0]
    assert iv.method == "percentile" and "above 20 pairs" in iv.note
    assert (iv.low, iv.high) == st.bootstrap_ci((a, b), med, n_resamples=500, method="percentile")
    # an exact ratio: every leave-one-out ratio is 2, BCa's acceleration is 0/0: percentile, said so
    c = st.paired_comparison(2 * b, b, n_resamples=500)
    assert c.method == "BCa (difference), percentile (ratio)" and (c.ratio_low, c.ratio_high) == (2.0, 2.0)
    iv = st.bootstrap_intervals((2 * b, b), [st._ratio_of_means], n_resamples=500)[0]
    assert iv.method == "percentile" and iv.note.startswith("BCa undefined")


def _enumerated_signed_rank(d, alternative):
    """p-value of W+ by enumerating every sign pattern of the non-zero differences."""
    d = d[d != 0]
    ranks = stats.rankdata(np.abs(d))
    w_obs = ranks[d > 0].sum()
    signs = np.array(list(itertools.product((0, 1), repeat=d.size)), dtype=float)
    w = signs @ ranks
    less, greater = np.mean(w <= w_obs + 1e-9), np.mean(w >= w_obs - 1e-9)
    return {"less": less, "greater": greater, "two-sided": min(1.0, 2 * min(less, greater))}[alternative]


@pytest.mark.parametrize("alternative", ["two-sided", "less", "greater"])
def test_signed_rank_exact_with_ties_and_zeros_matches_enumeration(alternative):
    from studies.analysis.statistics import signed_rank_test

    d = np.array([0.5, -0.5, 1.0, 1.0, 1.5, -2.0, 2.0, 2.0, 0.0, 3.0, -0.5, 2.5, 4.0, 0.0, 1.0])
    p, method = signed_rank_test(d, np.zeros_like(d), alternative=alternative)
    assert method == "exact (ties)"
    assert p == pytest.approx(_enumerated_signed_rank(d, alternative), rel=1e-12)
    nan_p, nan_method = signed_rank_test(np.r_[d, np.nan], np.zeros(d.size + 1), alternative=alternative)
    assert math.isnan(nan_p) and nan_method.startswith("undefined")


def test_signed_rank_normal_approximation_matches_scipy_in_bounded_memory():
    import tracemalloc

    from studies.analysis.statistics import signed_rank_test

    rng = np.random.default_rng(4)
    d = np.round(rng.normal(0.05, 1.0, 400), 1)  # ties and zeros
    for alt in ("two-sided", "less", "greater"):
        p, method = signed_rank_test(d, np.zeros_like(d), alternative=alt)
        assert method == "normal approximation (ties corrected)"
        assert p == pytest.approx(stats.wilcoxon(d, zero_method="wilcox", alternative=alt,
                                                 method="asymptotic").pvalue, rel=1e-12)
    big = np.round(rng.normal(0.0, 1.0, 200_000), 2)
    tracemalloc.start()
    signed_rank_test(big, np.zeros_like(big))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert peak < 48 * big.size, f"{peak / big.size:.0f} bytes per pair"  # measured: 33 at 10^6


def _mirrored_claim_tables(n):
    """The same pairs, once with the controller 30 % below the claimed bound and once 30 % above."""
    from studies.analysis import statistics as st

    claim = Claim(name="c", metric="mse", controller="p", baseline="pid", min_reduction=0.5)
    base = np.random.default_rng(n).lognormal(0.0, 0.3, n)
    noise = np.exp(0.01 * np.random.default_rng(n + 1).standard_normal(n))
    tables = {}
    for name, factor in (("below", 0.5 * 0.7 * noise), ("above", 0.5 / (0.7 * noise))):
        rows = [{"scenario": "s", "draw": i, "controller": c, "mse": v}
                for i in range(n) for c, v in (("pid", base[i]), ("p", base[i] * factor[i]))]
        tables[name] = st.evaluate_claims(pd.DataFrame(rows), [claim], n_resamples=1000).iloc[0]
    return tables


def test_claims_hold_and_fail_by_one_rule_even_with_four_pairs():
    """Issue 24: with 4 pairs the whole interval lies beyond the claimed bound in both
    directions, and the same rule gives "inconclusive" both ways (the smallest one-sided
    signed-rank p of 4 pairs is 1/16 > 0.05); with 8 pairs it gives "holds" and "fails"."""
    from studies.analysis.statistics import CLAIM_RULE

    four = _mirrored_claim_tables(4)
    assert four["below"].reduction_low > 0.5 and four["above"].reduction_high < 0.5  # CI beyond, both ways
    assert (four["below"].p_side, four["above"].p_side) == ("holds", "fails")
    assert four["below"].p_value == four["above"].p_value == 1 / 16
    assert four["below"].verdict == four["above"].verdict == "inconclusive"
    eight = _mirrored_claim_tables(8)
    assert eight["below"].p_value == eight["above"].p_value == 1 / 256
    assert (eight["below"].verdict, eight["above"].verdict) == ("holds", "fails")
    assert eight["below"].rule == CLAIM_RULE and eight["below"].p_method == "exact"


def test_a_claim_fails_only_with_its_test_significant():
    """The Holm step applies to "fails" as to "holds": in a family of 20 rows with 6 pairs each
    (smallest p 1/64, times 20 > 0.05) nothing is decided, though every interval is beyond."""
    from studies.analysis import statistics as st

    rng = np.random.default_rng(3)
    rows = []
    for sc in range(20):
        base = rng.lognormal(0.0, 0.3, 6)
        rows += [{"scenario": f"s{sc}", "draw": i, "controller": c, "mse": v}
                 for i in range(6) for c, v in (("pid", base[i]), ("p", 0.9 * base[i]))]
    claim = Claim(name="c", metric="mse", controller="p", baseline="pid", min_reduction=0.5)
    res = st.evaluate_claims(pd.DataFrame(rows), [claim], n_resamples=200)
    assert (res.reduction_high < 0.5).all() and (res.p_side == "fails").all()
    assert (res.p_value == 1 / 64).all() and (res.p_holm > 0.05).all()
    assert (res.verdict == "inconclusive").all()
