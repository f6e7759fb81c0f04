"""One result type: every execution returns a CampaignResult, and every writer, reader, plotter,
page and exporter takes the output of each of them (and of the reader)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies import Campaign, CampaignResult, ControllerSpec, load_result, run_campaign, run_study
from studies.experiment import get_scenario
from studies.experiment import ParameterRange
from studies.experiment import StatisticsSettings

SHORT = get_scenario("none-v1").with_(name="none-short-v1", duration=2.0)


def _study():
    return run_study(["pid", "lqr"], [SHORT], n_seeds=2)


def _campaign():
    c = Campaign(name="one-type", controllers=(ControllerSpec("pid"), ControllerSpec("lqr")), scenarios=("none",),
                 parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),), draws=3, duration=2.0,
                 metrics=("mse", "control_energy"))
    return run_campaign(c, statistics=StatisticsSettings(baseline="pid", resamples=199))


def _robustness():
    from studies.robustness import RobustnessConfig, run_robustness

    return run_robustness(RobustnessConfig(controllers=("pid",), scenarios=("none",), duration=2.0, model_swap=False,
                                           design_modes=(), parameters=(), noise_levels=(), input_delays=(1,),
                                           rate_limits=(), worst_case_box=0.0))


def _tuning_evaluation():
    from studies.tuning import DrawSpec, Tuning, evaluate_gains

    rng = (ParameterRange(name="C_d", low=0.6, high=1.0),)
    tuning = Tuning(name="one-type", controllers=("pid",), trials=1,
                    training=DrawSpec(scenarios=("none",), draws=2, seed=1, parameters=rng, duration=2.0),
                    heldout=DrawSpec(scenarios=("none", "low"), draws=2, seed=2, parameters=rng, duration=2.0))
    return evaluate_gains(tuning, "pid", {"Kp": 500.0})


PRODUCERS = {"run_study": _study, "run_campaign": _campaign, "robustness": _robustness,
             "tuning evaluation": _tuning_evaluation}


@pytest.fixture(scope="module", params=list(PRODUCERS))
def produced(request):
    return request.param, PRODUCERS[request.param]()


def test_every_consumer_takes_every_execution_and_its_read_back(produced, tmp_path):
    from studies.analysis import comparison_table, write_tables
    from scipy.io import loadmat

    from studies.interop import export_result, load_netcdf, result_to_dataset, write_netcdf
    from studies.report import pages
    from studies.report import save_figures
    from studies.report import plot_scenarios

    name, result = produced
    assert isinstance(result, CampaignResult)
    runs = result.runs
    assert {"run", "draw", "scenario", "controller", "seed", "status", "outcome"} <= set(runs.columns)
    assert list(runs["run"]) == sorted(set(runs["run"])) and len(runs) > 0  # one run index, unique
    assert result.config_hash == runs["config_hash"].iloc[0] and result.metrics
    # the one writer, then the one reader: the same runs, the same series
    back = load_result(result.write(tmp_path / "out"))
    assert isinstance(back, CampaignResult) and back.runs.shape == runs.shape and back.name == result.name
    np.testing.assert_array_equal(back.runs["mse"].to_numpy(dtype=float), runs["mse"].to_numpy(dtype=float))
    assert set(back.series) == set(result.series) and back.config_hash == result.config_hash
    assert (name == "run_study") == bool(result.series)  # a study keeps its series
    for i, r in enumerate((result, back)):
        folder = tmp_path / f"consumers-{i}"
        assert set(write_tables(r, folder)) == {"md", "csv", "tex", "summary"}
        assert len(comparison_table(r.runs, r.metrics)) == r.runs.groupby(["scenario", "controller"]).ngroups
        figures = plot_scenarios(r, folder / "figures")
        assert len(figures) == (len(set(r.runs["scenario"])) if r.series else 0)
        assert save_figures(r, folder / "campaign", metrics=r.metrics[:1])
        assert pages.comparison_page(r).startswith("# Controller comparison")
        assert f"`{r.config_hash[:12]}`" in pages.campaign_page(r)
        ds = load_netcdf(write_netcdf(result_to_dataset(r), folder / "r.nc"))
        assert ds.sizes["run"] == len(r.runs) and ("time" in ds.sizes) == bool(r.series)
        assert json.loads(ds.attrs["provenance"])["config_hash"] == result.config_hash
        mat = loadmat(export_result(r, folder / "r", "mat"))  # built without xarray: the same columns
        np.testing.assert_array_equal(mat["mse"].ravel(), ds["mse"].values)
        assert ("time" in mat) == bool(r.series) and json.loads(str(mat["provenance"][0]))["config_hash"] == \
            result.config_hash
