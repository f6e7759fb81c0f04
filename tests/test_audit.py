"""The paper audit: verdicts are computed, from the paper's numbers and from ours."""

import copy
import math

import pandas as pd
import pytest

from studies.analysis import audit as A
from studies.analysis import paper as P


def rows_by_id(rows):
    return {r.id: r for r in rows}


def test_consistency_checks_recompute_the_papers_numbers():
    rows = rows_by_id(A.consistency_checks())
    # MSE <= max^2: 0.11625 > 0.156^2 = 0.024336 and 0.0153 > 0.05^2; 0.0008 <= 0.0556^2
    assert rows["check.mse_le_max2.lqr"].verdict == A.DOES_NOT_HOLD
    assert rows["check.mse_le_max2.lqr"].ours == pytest.approx(0.156**2)
    assert rows["check.mse_le_max2.pid"].verdict == A.DOES_NOT_HOLD
    assert rows["check.mse_le_max2.proposed"].verdict == A.HOLDS
    # the quoted reductions: the table gives 1 - 0.0008/0.0153 = 94.77 % and 1 - 0.0008/0.11625 = 99.31 %
    assert rows["check.mse_reduction_vs_pid"].ours == pytest.approx(100 * (1 - 0.0008 / 0.0153))
    assert rows["check.mse_reduction_vs_pid"].verdict == A.DOES_NOT_HOLD      # claimed 93.6
    assert rows["check.mse_reduction_vs_lqr"].ours == pytest.approx(100 * (1 - 0.0008 / 0.11625))
    assert rows["check.mse_reduction_vs_lqr"].verdict == A.DOES_NOT_HOLD      # claimed 94.8
    assert rows["check.mse_share_of_lqr"].verdict == A.HOLDS                  # 0.688 -> 0.69
    assert rows["check.mse_share_of_pid"].verdict == A.HOLDS                  # 5.229 -> 5.23
    assert rows["check.max_error_reduction_vs_lqr"].verdict == A.HOLDS        # 64.36 -> 64.4
    assert rows["check.max_error_vs_pid"].verdict == A.DOES_NOT_HOLD          # 0.0556 > 0.05
    assert rows["check.response_time_text_vs_table"].verdict == A.DOES_NOT_HOLD  # 7.6 vs 7.3
    # bang-bang: D = a T^2 / 4 with a = 200/150 m/s^2 gives T = 2 sqrt(0.9) = 1.897 s > 1.2 s
    assert rows["check.min_time.lqr"].ours == pytest.approx(2 * math.sqrt(0.9))
    assert rows["check.min_time.lqr"].verdict == A.DOES_NOT_HOLD
    assert rows["check.min_time.pid"].verdict == A.HOLDS
    assert rows["check.mse_reduction_vs_hsmc"].verdict == A.CANNOT_CHECK


def test_bang_bang_time_is_the_minimum_of_a_simulated_double_integrator():
    # full thrust then full braking reaches 1.2 m at rest exactly at T; half a step earlier it falls short
    T = P.min_rest_to_rest_time(1.2, 150.0, 200.0)
    a = 200.0 / 150.0
    assert 2 * (0.5 * a * (T / 2) ** 2) == pytest.approx(1.2)
    assert P.min_reach_time(1.2, 150.0, 200.0) == pytest.approx(math.sqrt(2 * 1.2 / a))


def test_changing_a_paper_number_changes_the_check():
    table = copy.deepcopy(A.PAPER_TABLE)
    table["lqr"]["response_time"] = "2.0"
    table["pid"]["mse"] = "0.0020"
    rows = rows_by_id(A.consistency_checks(table=table))
    assert rows["check.min_time.lqr"].verdict == A.HOLDS
    assert rows["check.mse_le_max2.pid"].verdict == A.HOLDS


MEASURED = {
    "pid": {"mse": 0.0153, "max_error": 0.05, "response_time": 17.0, "chattering_energy": 1e5},
    "lqr": {"mse": 0.11, "max_error": 0.15, "response_time": 1.3, "chattering_energy": 2e5},
    "proposed": {"mse": 0.0008, "max_error": 0.0556, "response_time": 7.5, "chattering_energy": 5e4},
    "nnsmc": {"mse": 0.002, "max_error": 0.06, "response_time": 5.0, "chattering_energy": 1e5},
}


def campaign_runs(factors, n=12, seed=0, settling=None, status=None):
    """A synthetic paired campaign: metric = base_i x factor[controller] x (1 + 0.2 % noise)."""
    import numpy as np

    rng = np.random.default_rng(seed)
    base = {m: rng.uniform(0.5, 1.5, n) for m in A.AUDIT_METRICS}
    rows = []
    for c, f in factors.items():
        for i in range(n):
            text = (status or {}).get(c, "ok")
            row = {"scenario": "none-v1", "controller": c, "draw": i, "status": text,
                   "outcome": "ok" if text == "ok" else "invalid"}
            for m in A.AUDIT_METRICS:
                row[m] = base[m][i] * f.get(m, f["all"]) * (1 + 0.002 * rng.standard_normal())
            if settling is not None and c in settling:
                row["settling_time"] = settling[c]
            rows.append(row)
    return pd.DataFrame(rows)


FACTORS = {"pid": {"all": 1.0}, "lqr": {"all": 1.0, "settling_time": 0.3},
           "proposed": {"all": 0.03, "settling_time": 0.5, "max_error_settled": 1.2},
           "nnsmc": {"all": 1.0, "chattering_energy": 2.0}}


def test_comparative_claims_come_from_the_paired_campaign():
    ev = A.CampaignEvidence(runs=campaign_runs(FACTORS), resamples=500)
    rows = rows_by_id(A.audit_claims(MEASURED, evidence=ev))
    assert rows["table.pid.mse"].verdict == A.HOLDS                # table cells: measured values
    assert rows["claim.mse_vs_pid"].verdict == A.HOLDS            # 97 % >= 93.6 - 5, whole CI
    assert rows["claim.mse_vs_pid"].ours == pytest.approx(97.0, abs=0.2)
    assert "CI over 12 paired plants" in rows["claim.mse_vs_pid"].basis
    assert rows["claim.chattering_vs_nnsmc"].verdict == A.HOLDS   # 98.5 %
    assert rows["claim.mse_vs_hsmc"].verdict == A.CANNOT_CHECK    # no HSMC in the campaign
    assert rows["claim.response_order"].verdict == A.HOLDS        # 0.3 < 0.5 < 1 (ratios)
    assert rows["claim.max_error_vs_pid"].verdict == A.DOES_NOT_HOLD  # 1.2x PID's
    assert rows["claim.printed_law_converges"].verdict == A.CANNOT_CHECK  # not run
    # the basis says which way the ratio lies, in both directions
    import re

    def ratio(row):
        return float(re.search(r"proposed/pid = ([0-9.]+)", row.basis).group(1))
    assert ratio(rows["claim.max_error_vs_pid"]) == pytest.approx(1.2, rel=0.01)
    assert ": fails" in rows["claim.max_error_vs_pid"].basis
    assert ratio(rows["claim.mse_lowest_vs_pid"]) == pytest.approx(0.03, rel=0.01)
    assert ": holds" in rows["claim.mse_lowest_vs_pid"].basis
    # without a campaign, nothing that compares controllers is judged
    single = rows_by_id(A.audit_claims(MEASURED))
    assert single["claim.mse_lowest_vs_pid"].verdict == A.CANNOT_CHECK
    assert single["claim.mse_vs_pid"].verdict == A.CANNOT_CHECK
    assert single["table.pid.mse"].verdict == A.HOLDS


def test_margin_decides_a_small_order_effect():
    # proposed 3 % below PID: within a 5 % margin it is "equivalent" (does not hold), beyond a 1 % one it holds
    runs = campaign_runs({"pid": {"all": 1.0}, "proposed": {"all": 0.97}})
    verdict = {m: rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=runs, margin=m,
                                                                                   resamples=500)))
               ["claim.mse_lowest_vs_pid"] for m in (0.05, 0.01)}
    assert verdict[0.05].verdict == A.DOES_NOT_HOLD and "equivalent" in verdict[0.05].basis
    assert verdict[0.01].verdict == A.HOLDS
    # a 0.3 % effect with a zero margin straddles 1 or not: never "holds" on the 5 % margin
    tiny = campaign_runs({"pid": {"all": 1.0}, "proposed": {"all": 1.003}})
    row = rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=tiny, resamples=500)))
    assert row["claim.mse_lowest_vs_pid"].verdict == A.DOES_NOT_HOLD


def test_quantities_that_do_not_exist_cannot_be_checked():
    import numpy as np

    runs = campaign_runs(FACTORS, settling={"lqr": np.inf, "proposed": np.inf, "pid": np.inf})
    rows = rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=runs, resamples=500)))
    assert rows["claim.response_order"].verdict == A.CANNOT_CHECK
    assert "does not exist" in rows["claim.response_order"].basis
    # the printed law: every run invalid -> does not hold, with the envelope's reason
    bad = "invalid: at t = 12.00 s x = 279 m, w(L) = 85 m: outside the validity envelope"
    runs = campaign_runs({**FACTORS, A.PRINTED_SIGN: {"all": 1.0}}, status={A.PRINTED_SIGN: bad})
    rows = rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=runs, resamples=500)))
    row = rows["claim.printed_law_converges"]
    assert row.verdict == A.DOES_NOT_HOLD and row.ours == 0.0 and "x = 279 m" in row.basis
    runs = campaign_runs({**FACTORS, A.PRINTED_SIGN: {"all": 1.0}})
    ok = rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=runs, resamples=500)))
    assert ok["claim.printed_law_converges"].verdict == A.HOLDS


def test_reductions_beyond_minus_100_percent_read_as_ratios():
    assert A.format_reduction(-392.673) == "393.7× the baseline"
    assert A.format_reduction(0.936) == "93.6 %"
    assert A.format_reduction(-0.5) == "-50.0 %"
    runs = campaign_runs({"pid": {"all": 1.0}, "proposed": {"all": 393.7}})
    rows = rows_by_id(A.audit_claims(MEASURED, evidence=A.CampaignEvidence(runs=runs, resamples=500)))
    assert "× the baseline" in rows["claim.mse_vs_pid"].basis and "%" not in rows["claim.mse_vs_pid"].basis.split("[")[0]
    tight = rows_by_id(A.audit_claims(MEASURED, A.AuditTolerances(value_rtol=0.01)))
    assert tight["table.lqr.mse"].verdict == A.DOES_NOT_HOLD       # 0.11 vs 0.11625 is 5 % off
    with pytest.raises(ValueError, match="value_rtol"):
        A.AuditTolerances(value_rtol=0.0)


def test_measured_values_come_from_the_run_table():
    runs = pd.DataFrame([
        {"controller": "pid", "scenario": "none-v1", "status": "ok", "outcome": "ok", "mse": 0.02, "max_error_settled": 0.01,
         "settling_time": 8.0, "chattering_energy": 1.0, "max_error": 1.2},
        {"controller": "pid", "scenario": "none-v1", "status": "ok", "outcome": "ok", "mse": 0.04, "max_error_settled": 0.03,
         "settling_time": 10.0, "chattering_energy": 3.0, "max_error": 1.2},
        {"controller": "pid", "scenario": "low-v1", "status": "ok", "outcome": "ok", "mse": 9.0, "max_error_settled": 9.0,
         "settling_time": 9.0, "chattering_energy": 9.0, "max_error": 9.0},
    ])
    m = A.measured_from_runs(runs, "none-v1")
    assert m == {"pid": {"mse": pytest.approx(0.03), "max_error": pytest.approx(0.02), "response_time": 9.0,
                         "chattering_energy": 2.0, "max_error_total": 1.2}}
    report = A.audit_report(m, "none-v1")
    md = report.to_markdown()
    assert "none-v1" in md and all(r.id in md for r in report.claims + report.consistency)
    assert sum(report.counts().values()) == len(report.claims) + len(report.consistency)


def test_step_mse_bound_is_the_integral_of_the_reach_limit():
    # |e| >= D - a t^2 / 2 until t_r = sqrt(2 D / a): integrate numerically and compare the closed form
    import numpy as np

    D, M, U, T = 1.2, 150.0, 200.0, 20.0
    a = U / M
    tr = math.sqrt(2 * D / a)
    t = np.linspace(0, tr, 200001)
    numeric = np.trapezoid((D - 0.5 * a * t**2) ** 2, t) / T
    assert P.min_step_mse(D, M, U, T) == pytest.approx(numeric, rel=1e-8)
    # the rigid, continuous bound is no bound for the flexible sampled plant: the reachability
    # rows use the plant's MSE floor, and cannot be checked without it
    rows = rows_by_id(A.consistency_checks())
    assert rows["check.min_mse.lqr"].verdict == A.CANNOT_CHECK
    rows = rows_by_id(A.consistency_checks(floor=(0.0523, "none-v1")))
    assert rows["check.min_mse.lqr"].verdict == A.HOLDS              # 0.11625 >= 0.0523
    assert rows["check.min_mse.pid"].verdict == A.DOES_NOT_HOLD      # 0.0153 < 0.0523
    assert rows["check.min_mse.proposed"].verdict == A.DOES_NOT_HOLD  # 0.0008 < 0.0523
