"""The validity envelope: a run outside the physical limits is invalid, with time and state,
counted in the tables and left out of their means."""

import dataclasses

import numpy as np
import pytest

from studies.analysis.audit import printed_sign_spec
from studies.analysis import comparison_table, summarize
from studies.experiment import DEFAULT_ENVELOPE, ValidityEnvelope
from studies.experiment import get_scenario
from studies.run import run_study


@pytest.fixture(scope="module")
def runaway():
    spec = printed_sign_spec()
    if spec is None:
        pytest.skip("the proposed controller with the printed sign is not available")
    return run_study(["pid", spec], ["none-v1"], progress=False)


def test_printed_sign_runaway_is_invalid_with_time_and_state(runaway):
    runs = runaway.runs.set_index("controller")
    status = runs.loc["proposed-printed", "status"]
    assert status.startswith("invalid: at t = ") and "x = " in status and "w(L) = " in status
    assert runs.loc["proposed-printed", "outcome"] == "invalid"
    assert runs.loc["pid", "status"] == "ok" and runs.loc["pid", "outcome"] == "ok"
    r = runaway.select(controller="proposed-printed")[0]
    assert r.invalid == status
    # the state named is the first sample outside: x beyond 1.2 + 5 m or |w(L)| > 2 m
    lo, hi, w_max = DEFAULT_ENVELOPE.limits(get_scenario("none-v1"))
    assert (lo, hi, w_max) == (-5.0, 6.2, 2.0)
    out = (r.position < lo) | (r.position > hi) | (np.abs(r.tip_deflection) > w_max)
    k = int(np.argmax(out))
    assert out.any() and not out[:k].any() and f"t = {r.time[k]:.2f} s" in status
    # the run continued to the end: the runaway is visible (~279 m)
    assert r.time[-1] == pytest.approx(20.0) and np.abs(r.position).max() > 100


def test_tables_count_invalid_runs_and_leave_them_out_of_the_means(runaway):
    s = summarize(runaway.runs, ["mse"]).set_index("controller")
    assert s.loc["proposed-printed", "n_invalid"] == 1 and s.loc["pid", "n_invalid"] == 0
    assert np.isnan(s.loc["proposed-printed", "mse"])   # no valid run: no mean
    table = comparison_table(runaway.runs, ["mse"])
    assert "invalid runs" in table.columns


def test_envelope_checks_and_hash():
    sc = get_scenario("none-v1")
    assert sc.envelope is None and "envelope" not in sc.to_dict()
    assert sc.with_(envelope=ValidityEnvelope()).envelope is None      # the default, spelled once
    tight = sc.with_(envelope=ValidityEnvelope(tip_fraction=0.01, track=(-1.0, 2.0)))
    assert tight.to_dict()["envelope"]["tip_fraction"] == 0.01
    for bad in (dict(tip_fraction=0.0), dict(tip_fraction=2.0), dict(track=(3.0, 1.0)), dict(track_margin=-1.0)):
        with pytest.raises(ValueError, match="ValidityEnvelope"):
            ValidityEnvelope(**bad)
    r = run_study(["pid"], [tight], progress=False)
    assert r.runs.status.iloc[0].startswith("invalid") and "0.01 L = 0.1 m" in r.runs.status.iloc[0]


def test_all_inside_is_no_state_outside_nan_included():
    limits = (-1.0, 2.0, 0.5)
    rng = np.random.default_rng(3)
    for _ in range(200):
        x = rng.uniform(-1.2, 2.2, size=7)
        w = rng.uniform(-0.6, 0.6, size=7)
        if rng.random() < 0.1:
            (x if rng.random() < 0.5 else w)[rng.integers(7)] = np.nan
        if rng.random() < 0.5:  # mostly inside, the case the shortcut is for
            x, w = np.clip(x, -1.0, 2.0), np.clip(w, -0.5, 0.5)
        assert ValidityEnvelope.all_inside(x, w, limits) == (not ValidityEnvelope.outside(x, w, limits).any())
    # the bounds themselves are inside, as in outside()
    assert ValidityEnvelope.all_inside(np.array([-1.0, 2.0]), np.array([0.5, -0.5]), limits)
