"""Summaries and figures that say why a metric is undefined, never a bare ``nan`` (issue 29, must show 3)."""

import math
import re

import numpy as np
import pandas as pd

from studies.analysis import statistics as S
from studies.analysis.tables import comparison_lines, undefined_reason


def _campaign(n=40):
    """A paired campaign on one scenario: ``pid`` always settles, ``hsmc`` never, ``lqr`` in 1 of 4 runs."""
    rng = np.random.default_rng(3)
    base = rng.lognormal(1.0, 0.2, n)
    lqr = np.where(np.arange(n) % 4 == 0, 0.8 * base, math.inf)
    rows = []
    for ctrl, v in {"pid": base, "hsmc": np.full(n, math.inf), "lqr": lqr}.items():
        rows += [{"scenario": "random", "controller": ctrl, "draw": i, "outcome": "ok", "settling_time": x,
                  "mse": 1.0 + 0.1 * i} for i, x in enumerate(v)]
    return pd.DataFrame(rows)


def _lines(runs):
    kw = dict(metrics=["settling_time", "mse"], baseline="pid", n_resamples=300)
    return comparison_lines(S.compare_controllers(runs, **kw), S.compare_effects(runs, **kw))


def test_an_arm_that_never_settles_prints_the_reason_not_nan():
    lines = _lines(_campaign())
    assert len(lines) == 4 and not any("nan" in line for line in lines), lines
    never = next(x for x in lines if "hsmc" in x and "settling_time" in x)
    assert "hsmc never settled (0 of 40 runs)" in never
    # the every-pair-kept effect beside it: the never-settled runs count as inf, so the ratio is inf
    assert "every pair kept: median ratio ∞" in never and "settled 0 / 100 %" in never
    assert never.rstrip().endswith("fails")
    partial = next(x for x in lines if "lqr" in x and "settling_time" in x)
    assert "n = 10 of 40 pairs: survivors only" in partial and "settled 25 / 100 %" in partial
    # a complete comparison says only its n, no reason and no every-pair-kept addition
    full = next(x for x in lines if "lqr" in x and " mse " in x)
    assert "(n = 40)" in full and "every pair kept" not in full


def test_reason_when_no_arm_settles_and_when_all_pairs_are_used():
    assert undefined_reason("settling_time", "a", "b", n=0, n_total=100, finite_controller=0.0,
                            finite_baseline=0.0) == "n = 0: no run settled in either arm (of 100 pairs)"
    assert undefined_reason("rise_time", "a", "b", n=0, n_total=8, finite_controller=1.0,
                            finite_baseline=0.0) == "b never reached 90 % (0 of 8 runs)"
    assert undefined_reason("settling_time", "a", "b", n=5, n_total=5, finite_controller=1.0,
                            finite_baseline=1.0) == ""


def test_when_neither_arm_settles_the_pairs_are_not_comparable_not_ties():
    runs = _campaign(12)
    runs.loc[runs["controller"] != "hsmc", "settling_time"] = math.inf  # now no arm settles in any pair
    kw = dict(metrics=["settling_time"], baseline="pid", n_resamples=200)
    effects = S.compare_effects(runs, **kw)
    assert set(effects["verdict"]) == {"not comparable"}  # not "equivalent": every ratio is inf / inf = 1
    lines = comparison_lines(S.compare_controllers(runs, **kw), effects)
    assert [x.split("/ pid", 1)[1].strip() for x in lines] == ["not comparable: neither arm settled (12 pairs)"] * 2
    # one arm settling in a single pair is evidence again: the rule applies
    runs.loc[(runs["controller"] == "pid") & (runs["draw"] == 0), "settling_time"] = 3.0
    e = S.paired_effect(runs.loc[runs["controller"] == "hsmc", "settling_time"],
                        runs.loc[runs["controller"] == "pid", "settling_time"], n_resamples=200)
    assert e["verdict"] != "not comparable" and e["finite_baseline"] == 1 / 12
    # identical finite arms stay equivalent
    assert S.paired_effect([2.0, 3.0, 4.0], [2.0, 3.0, 4.0], n_resamples=200)["verdict"] == "equivalent"
    assert S.paired_effect([math.inf] * 3, [math.inf] * 3, n_resamples=200)["verdict"] == "not comparable"
    assert "not comparable" in S.EFFECT_VERDICTS and "not comparable" in S.EFFECT_RULE


def test_a_metric_measured_after_settling_counts_the_pairs_with_a_value_not_every_pair():
    """``max_error_settled`` has no value for a run that never settled: the line says how many pairs have
    one, not "survivors only" (no run failed) nor "every pair kept ... settled 100 / 100 %"."""
    runs = _campaign(40)
    runs["max_error_settled"] = np.where(np.isfinite(runs["settling_time"]), 0.02, math.nan)
    kw = dict(metrics=["max_error_settled"], baseline="pid", n_resamples=200)
    lines = comparison_lines(S.compare_controllers(runs, **kw), S.compare_effects(runs, **kw))
    lqr = next(x for x in lines if "lqr" in x)  # lqr settles in 10 of 40 runs, pid in all
    assert "(n = 10 of 40 pairs: defined in both runs (it is measured after settling" in lqr, lqr
    assert "; every pair with a value (10 of 40): median ratio 1 [1, 1], equivalent" in lqr, lqr
    assert "every pair kept" not in lqr and "survivors" not in lqr and "100 / 100" not in lqr
    # a settling time keeps every pair (never settled = inf) and stays "survivors only" for the ratio of means
    line = next(x for x in _lines(_campaign(40)) if "lqr" in x and "settling_time" in x)
    assert "survivors only" in line and "every pair kept" in line, line


def test_a_metric_measured_after_settling_is_undefined_not_failed_when_no_run_settled():
    runs = _campaign(6).assign(max_error_settled=math.nan)  # no run settled: no window after settling
    kw = dict(metrics=["max_error_settled"], baseline="pid", n_resamples=200)
    lines = comparison_lines(S.compare_controllers(runs, **kw), S.compare_effects(runs, **kw))
    assert [x.split("/ pid", 1)[1].strip() for x in lines] == [
        "n = 0 of 6 pairs: undefined in the others (it is measured after settling: runs that never settled, "
        "or failed)"] * 2  # and no every-pair-kept addition: no pair was kept
    assert undefined_reason("mse", "a", "b", n=0, n_total=4, finite_controller=math.nan,
                            finite_baseline=math.nan) == "n = 0 of 4 pairs: undefined in the others (failed runs, or an empty window)"


def test_box_plot_marks_the_never_settled_arm_and_carries_units():
    from studies.report.campaign_figures import distribution_figure

    fig = distribution_figure(_campaign(), "settling_time", scenario="random")
    ax = fig.axes[0]
    texts = [t.get_text() for t in ax.texts]
    assert texts == ["never settled\n(0 of 40 runs)"]
    # the text stands in hsmc's column (the second), the partial arm's tick says how many settled
    assert ax.texts[0].get_position()[0] == 2
    ticks = [t.get_text() for t in ax.get_xticklabels()]
    assert ticks == ["pid", "hsmc\n0 of 40", "lqr\n10 of 40"]
    assert ax.get_ylabel() == "2 % settling time [s]" and ax.get_xlabel() == "controller"
    import matplotlib.pyplot as plt

    plt.close(fig)


STUDY = """
[study]
name = "never"
seed = 3
draws = 3
scenarios = ["none"]
duration = 1.0
output = "study"
metrics = ["mse", "settling_time"]

[[controllers]]
name = "pid"

[[controllers]]
name = "lqr"

[executor]
kind = "serial"

[statistics]
resamples = 200
claims = [{ name = "c", metric = "mse", controller = "lqr", baseline = "pid", min_reduction = 0.1 }]
"""


def test_crane_study_says_why_says_what_it_does_and_lists_every_file(tmp_path, capsys):
    """A 1 s campaign: no run settles; the summary says so, each phase prints a line, every file is listed."""
    from studies.cli import main

    (tmp_path / "s.toml").write_text(STUDY)
    assert main(["study", str(tmp_path / "s.toml")]) == 0
    cap = capsys.readouterr()
    out, err = cap.out, cap.err
    assert not re.search(r"\bnan\b", out, re.IGNORECASE), out
    # neither arm settled: not comparable, not "equivalent" (the ties inf / inf say nothing), in effects.csv too
    line = next(x for x in out.splitlines() if "settling_time" in x and "lqr" in x)
    assert line.endswith("not comparable: neither arm settled (3 pairs)") and "equivalent" not in line, line
    effects = pd.read_csv(tmp_path / "study" / "effects.csv")
    assert effects.set_index("metric").loc["settling_time", "verdict"] == "not comparable"
    # no silence between the header and the first chunk, the last chunk and the tables, the tables and the figures
    for phase in ("setting up: serial executor", "statistics: 1 controller(s) against the baseline on 2 metric(s)",
                  f"figures: drawing into {tmp_path / 'study' / 'figures'}"):
        assert phase in err, err
    assert err.index("setting up") < err.index("chunk 1/1 stored") < err.index("statistics:")
    folder = tmp_path / "study"
    wrote = next(line for line in out.splitlines() if line.startswith("wrote "))
    listed = ["runs.csv", "statistics.csv", "claims.csv", "effects.csv", "claims_across.csv", "provenance.json"]
    assert all(name in wrote for name in listed) and "figures/ (3 PNG)" in wrote, wrote
    assert all((folder / name).is_file() for name in listed)
    assert len(list((folder / "figures").glob("*.png"))) == 3


def test_compare_notes_how_many_runs_settled_where_a_mean_is_infinite():
    from studies.analysis.tables import never_finite_notes

    notes = never_finite_notes(_campaign())
    assert notes == ["hsmc on random: settling_time: settled in 0 of 40 runs (0 %): its mean is ∞",
                     "lqr on random: settling_time: settled in 10 of 40 runs (25 %): its mean is ∞"]
