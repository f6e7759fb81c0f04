"""The "Learned controllers" page's sentences come from its table: ranks, ratios and ranges computed,
the scenarios absent from the training marked (studies.interop.trainpage.verdicts, a pure function)."""

from __future__ import annotations

import pandas as pd

from studies.interop.trainpage import verdicts


def _table():
    rows = []
    for sc, mse in (("none", {"agent": 0.5, "pid": 0.1, "lqr": 0.2}), ("high", {"agent": 0.05, "pid": 0.1, "lqr": 0.2})):
        for ctrl, m in mse.items():
            rows.append({"controller": ctrl, "scenario": sc, "mse": m, "failed": 0,
                         "chattering_energy": {"agent": 5.0, "pid": 1.0, "lqr": 2.0}[ctrl],
                         "saturation_fraction": {"agent": 0.2, "pid": 0.1, "lqr": 0.3}[ctrl],
                         "compute_time_mean": {"agent": 1e-5, "pid": 2e-5, "lqr": 3e-5}[ctrl]})
    return pd.DataFrame(rows)


def test_the_verdicts_are_the_tables_ranks_ratios_and_ranges():
    lines = verdicts(_table(), "agent", trained_on=("none",))
    assert lines[0] == "`none` (in its training): rank 3 of 3 by MSE, 0.5 m², 5x the best (pid, 0.1 m²)."
    assert lines[1] == ("`high` (**not in its training**): the lowest MSE of the 3 controllers, 0.05 m² "
                        "(2x below the next, pid).")
    assert lines[2] == ("On the scenarios absent from its training, its MSE is 0.1x its MSE on those in it (the "
                        "controllers: 1x to 1x).")
    assert lines[3] == "Mean chattering energy 5: above all of them (the controllers: 1 to 2)."
    assert lines[4] == "Mean saturation fraction 0.2: within their range (the controllers: 0.1 to 0.3)."
    assert lines[5] == "Mean compute time per step 1e-05: below all of them (the controllers: 2e-05 to 3e-05)."
    assert len(lines) == 6  # no deadline-miss column: no sentence on it
    t = _table().assign(deadline_miss_fraction=lambda d: d.controller.map({"agent": 0.0, "pid": 0.0, "lqr": 0.25}))
    assert verdicts(t, "agent", trained_on=("none",))[6] == (
        "Mean deadline-miss fraction (steps whose compute time > dt) 0: within their range (the controllers: 0 to 0.25).")


def test_a_failed_run_is_said_not_ranked():
    t = _table()
    t.loc[(t.controller == "agent") & (t.scenario == "none"), ["mse", "failed"]] = [float("inf"), 2]
    assert verdicts(t, "agent")[0] == "`none` (**not in its training**): 2 failed run(s)."


def test_the_curve_sentence_counts_the_rises():
    from studies.interop.trainpage import _monotone

    assert _monotone([3.0, 2.0, 1.0]).startswith("It fell at every evaluation")
    assert _monotone([1.2, 2.4, 1.1, 3.4, 0.44]).startswith("It rose at 2 of the 4 evaluations after the first")
