"""MSE floors (studies.analysis.floors): below every controller, reproduced by their own input,
cached as validated data."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from helpers import Replay
from studies import metrics as M
from studies.experiment import get_scenario
from studies.analysis import floors as F
from studies.run import plant_for
from studies.run import closed_loop
from studies.run import run_study


@pytest.fixture(scope="module")
def short():
    """low-v1 (a 0.3 Hz force on the trolley) cut to 4 s, its first seed and its floor."""
    sc = get_scenario("low-v1").with_(name="low-short-v1", duration=4.0)
    return sc, sc.run_seeds(1)[0]


@pytest.fixture(scope="module")
def floor(short, tmp_path_factory):
    folder = tmp_path_factory.mktemp("floors")
    mp = pytest.MonkeyPatch()
    mp.setattr(F, "floor_folder", lambda: folder)
    yield F.mse_floor(*short)
    mp.undo()


def test_floor_input_replayed_through_the_closed_loop_reproduces_it(short, floor):
    sc, seed = short
    assert floor.inputs.shape == (sc.n_periods,)
    assert np.all(floor.inputs >= sc.u_min) and np.all(floor.inputs <= sc.u_max)
    plant = plant_for(sc.plant, sc.dt)
    r = closed_loop(plant, Replay(floor.inputs, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max),
                    reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                    x0=plant.model.rest_state(sc.x0), seeds=[seed], params=[sc.plant])[0]
    assert M.mse(r) == pytest.approx(floor.mse, rel=1e-12)       # the same computation
    assert M.mse(r) == pytest.approx(floor.objective, rel=1e-6)   # the optimizer's own value
    # the optimum rides the bound at the start of the step (a minimum-time-like move)
    assert M.time_at_bound(r) > 0


def test_floor_is_below_every_controller(short, floor):
    sc, seed = short
    study = run_study(["pid", "lqr", "hsmc", "nnsmc", "proposed"], [sc], progress=False)
    assert (study.runs.seed == seed).all()
    mses = dict(zip(study.runs.controller, study.runs.mse))
    for c, m in mses.items():
        assert floor.mse <= m, f"{c}: MSE {m} below the floor {floor.mse}"
    # a different disturbance realization is a different problem
    assert F.floor_key(sc, seed) != F.floor_key(sc.with_(disturbance=get_scenario("high-v1").disturbance), seed)


def test_cached_floor_is_validated_on_read(short, floor, tmp_path, monkeypatch):
    sc, seed = short
    monkeypatch.setattr(F, "floor_folder", lambda: tmp_path)
    F._write_cached(tmp_path / "x.json", floor)
    path = next(tmp_path.glob("x.json")).rename(tmp_path / f"{sc.name}-{seed}-{floor.key[:24]}.json")
    hit = F.mse_floor(sc, seed, cache=True)
    assert hit.cached and hit.mse == floor.mse
    body = json.loads(path.read_text())
    # a lower floor than its input achieves, an input outside the bounds, a wrong key: all refused
    for change in ({"mse": floor.mse * 0.5}, {"inputs": [1e4] * sc.n_periods}, {"key": "0" * 64},
                   {"inputs": "nope"}, {"extra": 1}):
        path.write_text(json.dumps({**body, **change}))
        with pytest.warns(RuntimeWarning, match="ignoring the cached floor"):
            assert F._read_cached(path, floor.key, sc, seed, None) is None


def test_excess_mse_from_a_floor(short, floor):
    import dataclasses

    sc, seed = short
    study = run_study(["pid"], [sc], progress=False)
    r = dataclasses.replace(study.select()[0], mse_floor=floor.mse)
    assert M.excess_mse(r) == pytest.approx(M.mse(r) / floor.mse - 1)
    assert M.excess_mse(r) >= 0
    assert math.isnan(M.excess_mse(study.select()[0]))


def test_tables_show_the_excess_beside_the_mse(short, floor, monkeypatch):
    from studies.analysis import comparison_table

    sc, seed = short
    monkeypatch.setattr(F, "mse_floor", lambda *a, **k: floor)  # the fixture's floor: no solve
    study = F.attach_floors(run_study(["pid", "lqr"], [sc], progress=False))
    assert (study.runs.mse_floor == floor.mse).all() and all(r.mse_floor == floor.mse for r in study.select())
    assert np.allclose(study.runs.excess_mse, study.runs.mse / floor.mse - 1)
    cols = list(comparison_table(study.runs, ["mse", "settling_time"]).columns)
    assert cols[2:4] == ["MSE [m²]", "MSE / floor - 1 [-]"]


# -- the paper's conditions, both plant variants: floors from a fixture, controllers live --------
FIXTURE = Path(__file__).resolve().parent / "golden" / "floors.json"
FAST = ("pid", "lqr", "hsmc", "nnsmc", "proposed")


def _fixture():
    return json.loads(FIXTURE.read_text())


def _scenario(entry):
    from ocp_crane import CraneParams

    return get_scenario(entry["scenario"]).with_(plant=CraneParams(model=entry["variant"]))


def test_fixture_floors_are_achieved_by_their_inputs():
    # written by benchmarks/bench_floors.py (IPOPT over the whole run); here each stored input is
    # replayed through the plant: it must give the stored floor (so the floor is achievable)
    from studies.experiment import PAPER_CONDITIONS
    from ocp_crane import MODEL_VARIANTS

    entries = _fixture()
    assert {(e["scenario"], e["variant"]) for e in entries} == {(s, v) for s in PAPER_CONDITIONS
                                                                for v in MODEL_VARIANTS}
    for e in entries:
        sc = _scenario(e)
        assert e["seed"] == sc.run_seeds(1)[0]
        u = np.asarray(e["inputs"])
        assert u.shape == (sc.n_periods,) and u.min() >= sc.u_min and u.max() <= sc.u_max
        assert F.replay_mse(sc, e["seed"], u) == pytest.approx(e["mse"], rel=1e-9), (e["scenario"], e["variant"])


@pytest.mark.slow  # 80 runs; test_floor_is_below_every_controller checks one condition by default
def test_floor_is_below_every_controller_on_every_paper_condition():
    # the two variants share scenario names: one study per variant
    entries = _fixture()
    for variant in sorted({e["variant"] for e in entries}):
        sub = [e for e in entries if e["variant"] == variant]
        study = run_study(list(FAST), [_scenario(e) for e in sub], progress=False)
        for e in sub:
            rows = study.runs[study.runs.scenario == e["scenario"]]
            assert len(rows) == len(FAST) and (rows.seed == e["seed"]).all()
            for c, m in zip(rows.controller, rows.mse):
                assert e["mse"] <= m, f"{c} on {e['scenario']} ({variant}): MSE {m} below the floor {e['mse']}"


@pytest.mark.slow
def test_floor_is_below_nmpc_on_every_paper_condition():
    for e in _fixture():
        study = run_study(["nmpc"], [_scenario(e)], progress=False)
        assert e["mse"] <= study.runs.mse.iloc[0], (e["scenario"], e["variant"])
