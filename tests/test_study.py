"""The study preset (studies.run.study): batching, identical disturbances, output folder, failures."""

import json

import numpy as np
import pytest

from controllers import Controller, ControllerError
from studies.metrics import METRICS
from studies.experiment import ControllerSpec
from studies.result import Move
from studies.run import load_result
from studies.run import run_study
from studies.experiment import SCENARIOS


class PD(Controller):
    """u = -Kp (x - x_d) - Kd x' : enough to move the trolley in the tests."""

    signal_names = ("e",)

    def __init__(self, name="pd", Kp=300.0, Kd=400.0, **kw):
        super().__init__(**kw)
        self.name, self.Kp, self.Kd = name, Kp, Kd

    def _reset(self, rngs):
        pass

    def _step(self, t, y, r):
        e = y[:, 0] - r[:, 0]
        return -self.Kp * e - self.Kd * y[:, 1], {"e": e}


class Broken(PD):
    def _step(self, t, y, r):
        u, s = super()._step(t, y, r)
        return (u if t < 1.0 else u * np.nan), s


def spec(name, cls=PD, **gains):
    return ControllerSpec(name, lambda sc: cls(name=name, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max, **gains))


SHORT = {n: SCENARIOS[n].with_(duration=4.0) for n in ("none-v1", "low-v1", "random-v1")}


@pytest.fixture(scope="module")
def study():
    return run_study([spec("soft", Kp=200.0), spec("stiff", Kp=600.0)], list(SHORT.values()), n_seeds=2,
                     progress=False)


def test_the_run_table_is_tidy(study):
    runs = study.runs
    assert len(runs) == 2 * 3 * 2 == len(study.series)
    assert {"run", "controller", "scenario", "draw", "seed", "status", "outcome", *METRICS} <= set(runs.columns)
    assert not runs.duplicated(["controller", "scenario", "draw"]).any() and list(runs["run"]) == list(range(12))
    assert (runs["status"] == "ok").all() and (runs["outcome"] == "ok").all()
    # the table's metrics are the metrics of the stored results
    r = study.select(controller="stiff", scenario="low-v1", draw=1)[0]
    row = runs[(runs.controller == "stiff") & (runs.scenario == "low-v1") & (runs.draw == 1)].iloc[0]
    assert row["mse"] == METRICS["mse"](r) and row["seed"] == r.seed
    assert r.move == Move(time=0.0, start=None, target=1.2) and (r.u_min, r.u_max) == (-200.0, 200.0)


def test_two_controllers_see_bit_identical_disturbance_samples(study):
    for i in range(2):
        a = study.select(controller="soft", scenario="random-v1", draw=i)[0]
        b = study.select(controller="stiff", scenario="random-v1", draw=i)[0]
        assert a.seed == b.seed
        np.testing.assert_array_equal(a.disturbance, b.disturbance)
        assert not np.array_equal(a.position, b.position)  # the controllers did differ
    s0, s1 = (study.select(controller="soft", scenario="random-v1", draw=i)[0] for i in range(2))
    assert not np.array_equal(s0.disturbance, s1.disturbance)  # seeds differ, realizations differ


def test_a_batched_run_equals_the_same_run_alone(study):
    alone = run_study([spec("stiff", Kp=600.0)], [SHORT["random-v1"]], n_seeds=2, progress=False)
    for i in range(2):
        a = alone.select(draw=i)[0]
        b = study.select(controller="stiff", scenario="random-v1", draw=i)[0]
        np.testing.assert_allclose(a.states, b.states, rtol=1e-12, atol=1e-14)


def test_write_and_read_back(study, tmp_path):
    study.write(tmp_path)
    back = load_result(tmp_path)
    assert back.runs.shape == study.runs.shape and back.name == study.name
    np.testing.assert_allclose(back.runs["mse"], study.runs["mse"], rtol=1e-12)
    assert back.provenance["packages"]["numpy"] == np.__version__ and back.config_hash == study.config_hash
    assert back.config["campaign"]["draws"] == 2
    assert list(back.runs.loc[back.runs.scenario == "random-v1", "seed"][:2]) == SCENARIOS["random-v1"].run_seeds(2)
    assert back.config["scenarios"]["low-v1"]["disturbance"]["sines"][0]["amplitude"] == -50.0
    r = study.select(controller="soft", scenario="low-v1", draw=0)[0]
    ts = back.result_of("low-v1", "soft", 0)
    np.testing.assert_allclose(ts.position, r.position, rtol=1e-12)
    np.testing.assert_allclose(ts.time, r.time)
    np.testing.assert_allclose(ts.states, r.states, rtol=1e-12)
    assert (ts.u_min, ts.u_max, ts.outcome, ts.status) == (r.u_min, r.u_max, r.outcome, r.status)
    assert set(back.series) == set(study.series)
    assert not list(tmp_path.rglob("*.pkl")) and json.loads((tmp_path / "provenance.json").read_text())


def test_a_failing_controller_is_recorded_and_the_study_goes_on():
    res = run_study([spec("broken", cls=Broken), spec("fine")], [SHORT["none-v1"]], progress=False)
    status = dict(zip(res.runs["controller"], res.runs["status"]))
    # the broken run alone stops, at the sample whose input is NaN (t = 1 s); its metrics are NaN
    assert status["fine"] == "ok" and status["broken"] == (
        "controller failed: broken: u is not finite at sample 10 (t = 1.0000 s)")
    assert np.isnan(res.runs.loc[res.runs.controller == "broken", "mse"]).all()
    broken = res.select(controller="broken")[0]
    assert broken.time[-1] == 1.0 and np.isnan(broken.inputs[-1]) and np.all(np.isfinite(broken.inputs[:-1]))
    with pytest.raises(ControllerError):
        run_study([spec("broken", cls=Broken)], [SHORT["none-v1"]], throw=True, progress=False)


def test_bad_study_arguments():
    with pytest.raises(ValueError, match="unknown controller 'nope'"):
        run_study(["nope"], ["none"])
    with pytest.raises(ValueError, match="unknown scenario"):
        run_study([spec("a")], ["storm"])
    with pytest.raises(ValueError, match="n_seeds"):
        run_study([spec("a")], ["none"], n_seeds=0)
