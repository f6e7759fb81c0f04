"""The one experiment pipeline: run_study is a campaign preset; typed run metadata; CampaignResult."""

import math

import numpy as np
import pytest

from golden.make_golden import CONTROLLERS, N_SEEDS, SCENARIOS
from studies import Campaign, ControllerSpec, run_campaign, run_study
from studies.experiment.campaign import UNREPRODUCIBLE_METRICS
from studies.metrics import METRICS, saturation_fraction
from studies.run import execute_campaign
from studies.run import ResultStore

REPRODUCIBLE = [m for m in METRICS if m not in UNREPRODUCIBLE_METRICS]


@pytest.fixture(scope="module")
def study(golden_study):
    return golden_study


def test_a_campaign_without_parameter_ranges_equals_run_study_to_the_bit(study):
    c = Campaign(name="grid", controllers=tuple(ControllerSpec(n) for n in CONTROLLERS), scenarios=SCENARIOS,
                 draws=N_SEEDS, seed=0, metrics=tuple(REPRODUCIBLE))
    runs = run_campaign(c).runs
    assert len(runs) == len(study.runs) == len(CONTROLLERS) * len(SCENARIOS) * N_SEEDS
    ref = study.runs.set_index(["controller", "scenario", "draw"])
    for r in runs.to_dict("records"):
        row = ref.loc[(r["controller"], r["scenario"], r["draw"])]
        assert r["seed"] == row["seed"] and r["status"] == row["status"] == "ok"
        for m in REPRODUCIBLE:
            assert r[m] == row[m] or (math.isnan(r[m]) and math.isnan(row[m])), (r["controller"], m)


def test_the_same_campaign_stored_in_a_folder_gives_the_same_rows(tmp_path):
    c = Campaign(name="small", controllers=(ControllerSpec("pid"), ControllerSpec("hsmc")), scenarios=("low",),
                 draws=3, duration=3.0, chunk_size=2, metrics=("mse", "chattering_energy"))
    in_memory = run_campaign(c)
    store = ResultStore(tmp_path, config=c.resolved_config(), plan=c.chunks(), name=c.name)
    stored = run_campaign(c, store=store)
    assert in_memory.runs.equals(stored.runs)
    assert in_memory.comparisons is not None and len(in_memory.comparisons) == 2  # hsmc vs pid, 2 metrics
    folder = stored.write(tmp_path / "out")
    assert {p.name for p in folder.iterdir()} >= {"runs.csv", "statistics.csv", "provenance.json"}


@pytest.mark.parametrize("bound", [150.0, 60.0])
def test_saturation_fraction_uses_the_controllers_own_bounds(bound):
    c = Campaign(name="bounds", controllers=(ControllerSpec("pid", options={"u_min": -bound, "u_max": bound}),),
                 scenarios=("none",), draws=1, duration=5.0, metrics=("saturation_fraction",))
    done = execute_campaign(c, keep_series=True)
    res = done.series[("none", "pid", 0)]  # the scenario as the campaign names it
    assert (res.u_min, res.u_max) == (-bound, bound) and np.max(np.abs(res.inputs)) <= bound
    raw = res.signals["u_raw"][:-1]
    at_own = np.mean((raw > bound) | (raw < -bound))
    at_200 = np.mean((raw > 200.0) | (raw < -200.0))
    assert done.runs["saturation_fraction"].iloc[0] == at_own == saturation_fraction(res)
    if bound < 100:  # the step saturates longer against +-60 N than against the default +-200 N
        assert at_own > at_200 > 0


def test_run_study_results_carry_typed_bounds_and_move(study):
    r = study.select(controller="pid", scenario="switch-low-v1", draw=1)[0]
    assert (r.u_min, r.u_max) == (-200.0, 200.0)
    assert (r.move.time, r.move.start, r.move.target) == (20.0, 2.0, 3.0)
    assert r.controller == "pid" and r.scenario == "switch-low-v1"


def test_factory_controllers_run_in_memory_only(tmp_path):
    from controllers.pid import PidController

    spec = ControllerSpec("my-pid", lambda sc: PidController(dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max))
    c = Campaign(name="factory", controllers=(spec,), scenarios=("none",), draws=1, duration=2.0,
                 metrics=("mse",))
    assert c.in_memory_only and run_campaign(c).runs["status"].tolist() == ["ok"]
    store = ResultStore(tmp_path, config=c.resolved_config(), n_chunks=1, name=c.name)
    with pytest.raises(ValueError, match="cannot be stored"):
        run_campaign(c, store=store)
