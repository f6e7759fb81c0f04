"""Effects with every pair kept, the equivalence margin, Holm-Bonferroni, verdicts across scenarios."""

import math

import numpy as np
import pandas as pd
import pytest

from studies.analysis import statistics as S
from studies.experiment import Claim


def _rng(seed=0):
    return np.random.default_rng(seed)


def test_identical_samples_are_equivalent():
    b = _rng().lognormal(0.0, 0.3, 40)
    e = S.paired_effect(b.copy(), b, n_resamples=500)
    assert e["median_ratio"] == 1.0 and e["median_ratio_low"] == e["median_ratio_high"] == 1.0
    assert e["verdict"] == "equivalent"
    assert e["rank_p"] == 1.0


@pytest.mark.parametrize("factor,verdict", [(0.9, "holds"), (1.1, "fails")])
def test_a_known_ten_percent_effect_is_judged_by_its_sign(factor, verdict):
    b = _rng(1).lognormal(0.0, 0.3, 60)
    a = factor * b * _rng(2).lognormal(0.0, 0.005, 60)  # 10 % effect, 0.5 % scatter
    e = S.paired_effect(a, b, margin=0.05, n_resamples=1000)
    assert e["median_ratio"] == pytest.approx(factor, rel=0.01)
    assert e["verdict"] == verdict
    # a margin wider than the effect makes it a practical equivalence
    assert S.paired_effect(a, b, margin=0.15, n_resamples=1000)["verdict"] == "equivalent"


def test_never_settled_runs_are_kept():
    # half of the controller's runs never settle (inf): every pair stays, the settled fraction says so
    b = _rng(3).uniform(5.0, 8.0, 40)
    a = b * 0.8
    a[::2] = np.inf
    e = S.paired_effect(a, b, n_resamples=500)
    assert e["n_pairs"] == 40 and e["n_failed"] == 0
    assert e["finite_controller"] == 0.5 and e["finite_baseline"] == 1.0
    assert math.isfinite(S.rank_pvalue(a, b))
    # the ratios: 20 at 0.8 and 20 at inf, none nan; the (lower) median is 0.8, the interval
    # reaches inf: a faster settling when settled, but half never settle: no conclusion
    assert not np.isnan(S.paired_ratios(a, b)).any()
    assert e["median_ratio"] == pytest.approx(0.8) and e["median_ratio_high"] == np.inf
    assert e["verdict"] == "inconclusive"
    # most never settle: the median is inf and the comparison fails
    a[1:20:2] = np.inf  # 30 of 40
    assert S.paired_effect(a, b, n_resamples=500)["verdict"] == "fails"
    # the old comparison would use 20 of 40 pairs; both never settled is a tie
    assert S.paired_ratios([np.inf, 0.0, np.nan], [np.inf, 0.0, 1.0]).tolist()[:2] == [1.0, 1.0]
    assert np.isnan(S.paired_ratios([np.nan], [1.0])[0])


def test_effect_verdict_rule_and_margin_checks():
    assert S.effect_verdict(0.80, 0.90) == "holds"
    assert S.effect_verdict(1.06, 1.20) == "fails"
    assert S.effect_verdict(0.97, 1.03) == "equivalent"
    assert S.effect_verdict(0.90, 1.00) == "inconclusive"
    assert S.effect_verdict(1.000, 1.006, 0.0) == "inconclusive"
    assert S.effect_verdict(1.000, 1.006, 0.05) == "equivalent"
    with pytest.raises(ValueError, match="margin"):
        S.effect_verdict(0.9, 1.0, 1.5)


def test_holm_adjust_closed_form():
    p = [0.01, 0.04, 0.03, np.nan, 0.005]
    # sorted: 0.005 (x4), 0.01 (x3), 0.03 (x2), 0.04 (x1), monotone
    assert S.holm_adjust(p)[[4, 0, 2, 1]].tolist() == pytest.approx([0.02, 0.03, 0.06, 0.06])
    assert np.isnan(S.holm_adjust(p)[3])


def test_median_ratio_ci_memory_is_chunked_and_reproducible():
    r = _rng(4).lognormal(0, 0.2, 200)
    one = S.median_ratio_ci(r, n_resamples=2500, seed=7)
    assert one == S.median_ratio_ci(r, n_resamples=2500, seed=7)
    assert one[1] <= one[0] <= one[2]


def _table(values):
    rows = []
    for sc, per in values.items():
        for ctrl, v in per.items():
            rows += [{"scenario": sc, "controller": ctrl, "draw": i, "mse": x} for i, x in enumerate(v)]
    return pd.DataFrame(rows)


def test_compare_effects_and_one_verdict_per_claim_across_scenarios():
    b = _rng(5).lognormal(0, 0.3, 30)
    t = _table({"s1": {"pid": b, "p": 0.5 * b}, "s2": {"pid": b, "p": 0.55 * b}, "s3": {"pid": b, "p": 1.3 * b}})
    eff = S.compare_effects(t, metrics=["mse"], baseline="pid", n_resamples=500)
    assert list(eff.verdict) == ["holds", "holds", "fails"]
    assert (eff.rank_p_holm >= eff.rank_p).all() and eff.rule.iloc[0] == S.EFFECT_RULE
    claim = Claim(name="MSE -40 %", metric="mse", controller="p", baseline="pid", min_reduction=0.4)
    rows = S.evaluate_claims(t, [claim], n_resamples=500)
    assert list(rows.verdict) == ["holds", "holds", "fails"] and "p_holm" in rows
    across = S.claims_across_scenarios(rows)
    assert across.verdict.tolist() == ["fails"] and across.fails.iloc[0] == 1
    assert across.rule.iloc[0] == S.ACROSS_RULE
    ok = S.claims_across_scenarios(rows[rows.scenario != "s3"])
    assert ok.verdict.tolist() == ["holds"]


def test_exact_median_interval_equals_every_resample_enumerated():
    """The exact bootstrap distribution of the median: every one of the 6^6 resamples of 6
    ratios (ties and an inf among them), their medians' inverted-cdf quantiles, equal it exactly."""
    import itertools

    r = np.array([0.8, 1.1, 0.8, np.inf, 0.95, 1.3])
    idx = np.array(list(itertools.product(range(6), repeat=6)))
    meds = np.quantile(r[idx], 0.5, axis=1, method="inverted_cdf")
    for confidence in (0.5, 0.8, 0.95):
        alpha = (1 - confidence) / 2
        want = np.quantile(meds, [alpha, 1 - alpha], method="inverted_cdf")
        assert S._median_interval_exact(r, alpha) == tuple(want)


def test_median_interval_path_by_size_and_monte_carlo_agreement(monkeypatch):
    r = _rng(6).lognormal(0.0, 0.3, 500)
    exact = S._median_interval_exact(r, 0.025)
    med, lo, hi, method = S.median_ratio_interval(r, n_resamples=4000, seed=1)  # 2e6 values: Monte Carlo
    assert method == "percentile, 4000 resamples"
    # Monte Carlo error: at most two order statistics (spacing 0.0016 here, interval width 0.08; equal here)
    assert lo == pytest.approx(exact[0], abs=0.004) and hi == pytest.approx(exact[1], abs=0.004)
    monkeypatch.setattr(S, "MAX_MEDIAN_MONTE_CARLO_VALUES", 1_000_000)
    assert S.median_ratio_interval(r, n_resamples=4000, seed=1) == (med, *exact, "percentile, exact bootstrap distribution")
    e = S.paired_effect(r, np.ones_like(r), n_resamples=4000)
    assert e["ci_method"] == "percentile, exact bootstrap distribution" and e["rank_method"] == "normal approximation"
