"""The closed loop: one failing run in a batch stops alone, the others are unaffected."""

import numpy as np
import pytest

from controllers import make_controller
from controllers import ControllerError
from ocp_crane import SimulationDiverged
from studies.experiment import get_scenario
from studies.run import plant_for
from studies.run import closed_loop

FIELDS = ("time", "states", "outputs", "measurements", "reference", "inputs", "disturbance")


@pytest.fixture(scope="module")
def setting():
    sc = get_scenario("random").with_(duration=4.0)
    plant = plant_for(sc.plant, sc.dt)
    seeds = sc.run_seeds(3)
    return sc, plant, seeds, np.array(sc.forcing(seeds, plant.n_sines))


def run(setting, sel, name="pid", **kw):
    sc, plant, seeds, F = setting
    x0 = kw.pop("x0", np.zeros((3, plant.model.nx)))
    F = kw.pop("forcing", F)
    return closed_loop(plant, make_controller(name, dt=sc.dt), reference=sc.reference_array(),
                       forcing=F[:, sel], x0=x0[sel], seeds=[seeds[i] for i in sel], throw=False,
                       measurement_noise=[1e-3] * 5, params=sc.plant, **kw)


def assert_same_run(a, b):
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert a.signals.keys() == b.signals.keys()
    for k in a.signals:
        np.testing.assert_array_equal(a.signals[k], b.signals[k], err_msg=k)
    assert a.status == b.status == "ok"


# hsmc and lqr read the tip measurements, which mix the modal states (rounding that BLAS
# could make depend on the batch size). lqr's own batched matrix products round differently
# in a batch of one: its runs are compared with the same batch without the NaN only.
@pytest.mark.parametrize("name,alone", [("pid", True), ("hsmc", True), ("lqr", False)])
def test_one_nan_run_in_a_batch_of_three_marks_only_that_run(setting, name, alone):
    sc, plant, _, _ = setting
    x0 = np.zeros((3, plant.model.nx))
    x0[1, 0] = np.nan  # run 1 starts from a NaN state: its controller's first input is NaN
    batch = run(setting, [0, 1, 2], name, x0=x0)
    assert [r.ok for r in batch] == [True, False, True]
    bad = batch[1]
    assert "t = 0.0000 s" in bad.status and "not finite" in bad.status and name in bad.status
    assert len(bad.time) == 1  # the result ends at the sample where the input failed
    clean = run(setting, [0, 1, 2], name)
    for i in (0, 2):  # the others: bit-identical to the batch without the NaN, and to running alone
        assert len(batch[i].time) == sc.n_periods + 1
        assert_same_run(batch[i], clean[i])
        if alone:
            assert_same_run(batch[i], run(setting, [i], name)[0])


def test_a_run_whose_plant_diverges_mid_batch_stops_alone(setting):
    sc, plant, _, F = setting
    F = np.array(F)
    F[25:, 2, plant.n_forcing // 2 :] = np.nan  # run 2's load force turns NaN at t = 2.5 s
    batch = run(setting, [0, 1, 2], forcing=F)
    assert [r.ok for r in batch] == [True, True, False]
    assert "t = 2.6000 s" in batch[2].status and "not finite" in batch[2].status
    assert len(batch[2].time) == 26 and np.all(np.isfinite(batch[2].states))
    for i in (0, 1):
        assert_same_run(batch[i], run(setting, [i])[0])


def test_throw_raises_for_the_whole_batch(setting):
    sc, plant, seeds, F = setting
    x0 = np.zeros((3, plant.model.nx))
    x0[1, 0] = np.nan
    with pytest.raises(ControllerError, match="not finite at sample 0"):
        closed_loop(plant, make_controller("pid", dt=sc.dt), reference=sc.reference_array(), forcing=F,
                    x0=x0, seeds=seeds)
    F = np.array(F)
    F[25:, 2, plant.n_forcing // 2 :] = np.nan
    with pytest.raises(SimulationDiverged, match="run 2 of the batch"):
        closed_loop(plant, make_controller("pid", dt=sc.dt), reference=sc.reference_array(), forcing=F,
                    seeds=seeds)


def test_result_batch_equals_the_constructor_and_checks_its_fields_once():
    import dataclasses

    from studies.result import Outcome, Result

    t = np.arange(3) * 0.1
    common = {"controller": "pid", "scenario": "s", "u_min": -1.0, "u_max": 2.0}
    runs = [{"time": t, "states": np.full((3, 2), i), "outputs": np.zeros((3, 6)), "measurements": np.zeros((3, 5)),
             "reference": np.zeros((3, 3)), "inputs": np.full(3, i), "disturbance": np.zeros((3, 2)),
             "signals": {"p": np.ones(3)}, "compute_time": np.zeros(3), "seed": i,
             "outcome": Outcome.DIVERGED if i else Outcome.OK} for i in range(2)]
    made = Result.batch(common, runs)
    direct = [Result(**common, **run) for run in runs]
    for a, b in zip(made, direct):
        for f in dataclasses.fields(Result):
            x, y = getattr(a, f.name), getattr(b, f.name)
            assert type(x) is type(y) and (x is y or np.array_equal(x, y) if isinstance(x, np.ndarray) else x == y), f.name
    assert made[0].meta is not made[1].meta  # a fresh dict per run, as the default factory gives
    assert made[1].ok is False and made[0].ok is True
    with pytest.raises(dataclasses.FrozenInstanceError):
        made[0].seed = 3
    with pytest.raises(ValueError, match="unknown \\['colour'\\]"):
        Result.batch({**common, "colour": 1}, runs)
    with pytest.raises(ValueError, match="missing \\['time'\\]"):
        Result.batch(common, [{k: v for k, v in r.items() if k != "time"} for r in runs])
    with pytest.raises(ValueError, match="first run's"):
        Result.batch(common, [runs[0], {**runs[1], "status": "x"}])
    assert Result.batch(common, []) == []


def test_a_shared_reference_is_one_frozen_array_and_per_run_references_stay_each_runs(setting):
    sc, plant, seeds, F = setting
    R = sc.reference_array()

    def loop(reference):
        return closed_loop(plant, make_controller("pid", dt=sc.dt), reference=reference, forcing=F, seeds=seeds,
                           params=sc.plant)

    shared = loop(R)
    assert shared[0].reference is shared[2].reference and np.array_equal(shared[1].reference, R)
    assert not shared[0].reference.flags.writeable and not shared[0].signals["p"].flags.writeable
    # a per-run reference (K+1, B, 3): each run its own rows, the runs' bits as with the shared one
    own = np.stack([R, R + 0.25, R], axis=1)
    per_run = loop(own)
    for i, r in enumerate(per_run):
        assert np.array_equal(r.reference, own[:, i]) and not r.reference.flags.writeable
    for name in FIELDS[1:]:
        assert np.array_equal(getattr(per_run[2], name), getattr(shared[2], name))
    assert not np.array_equal(per_run[1].inputs, shared[1].inputs)
