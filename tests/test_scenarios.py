"""Scenarios, references and disturbances (docs/decisions.md#scenario-definitions)."""

import dataclasses
import math

import numpy as np
import pytest

from ocp_crane import CraneParams
from studies.experiment.disturbances import DISTURBANCES, Disturbance, noise_rng
from studies.experiment import Quintic, Step, TargetSwitching
from studies.experiment import PAPER_CONDITIONS, SCENARIOS, Scenario, get_scenario
from studies.run import plant_for
from studies.run import closed_loop


def test_named_scenarios_are_versioned_and_cover_the_paper():
    assert set(PAPER_CONDITIONS) <= set(SCENARIOS)
    for name, sc in SCENARIOS.items():
        assert sc.name == name and name.endswith(f"-v{sc.version}")
    assert get_scenario("low").name == "low-v1"
    assert get_scenario("switch-high-v1").reference == TargetSwitching()
    assert get_scenario("random-prose").disturbance.noise_std == 5.0
    with pytest.raises(ValueError, match="unknown scenario 'storm'.*allowed are"):
        get_scenario("storm")


@pytest.mark.parametrize("change,field", [
    ({"name": "Low"}, "name"), ({"name": "low"}, "name"), ({"duration": 20.05}, "duration"),
    ({"dt": -0.1}, "dt"), ({"seed": -1}, "seed"), ({"u_min": 300.0}, "u_max"),
    ({"measurement_noise": (1, 2)}, "measurement_noise"), ({"plant": "faithful"}, "plant")])
def test_bad_scenario_fields_name_the_field(change, field):
    with pytest.raises(ValueError, match=rf"Scenario\.{field} = "):
        dataclasses.replace(SCENARIOS["none-v1"], **change)


def test_references_closed_forms():
    t = np.linspace(0, 6, 601)
    q = Quintic().sample(t)
    assert q[0].tolist() == [0.0, 0.0, 0.0] and q[-1].tolist() == pytest.approx([1.2, 0.0, 0.0], abs=1e-15)
    assert q[250, 0] == pytest.approx(0.6) and q[:, 1].max() == pytest.approx(1.875 * 1.2 / 5)
    # velocity and acceleration are the derivatives of the position (central differences)
    h = t[1] - t[0]
    np.testing.assert_allclose(np.gradient(q[:, 0], h)[1:-1], q[1:-1, 1], atol=2e-4)
    np.testing.assert_allclose(np.gradient(q[:, 1], h)[1:-1], q[1:-1, 2], atol=2e-3)
    assert abs(q[:, 2]).max() == pytest.approx(10 / math.sqrt(3) * 1.2 / 25, rel=1e-4)
    assert Step(target=1.2, time=2.0).sample(np.array([1.9, 2.0]))[:, 0].tolist() == [0.0, 1.2]
    sw = get_scenario("switch-none").reference_array()
    assert sw.shape == (301, 3)
    assert sw[[0, 99, 100, 199, 200, 300], 0].tolist() == [1.0, 1.0, 2.0, 2.0, 3.0, 3.0]
    with pytest.raises(ValueError, match="times"):
        TargetSwitching(targets=(1.0, 2.0), times=(0.0, 0.0))


@pytest.mark.parametrize("name,formula", [
    ("none", lambda t: 0 * t), ("low", lambda t: -50 * np.sin(2 * np.pi * 0.3 * t)),
    ("high", lambda t: 50 * np.sin(2 * np.pi * 8 * t))])
def test_deterministic_disturbances_are_the_printed_formulas(plant, name, formula):
    d = DISTURBANCES[name]
    F = d.forcing(50, seeds=[0], n_sines=plant.n_sines)[:, 0]
    t = np.arange(50) * 0.1 + 0.037  # inside the periods too: the plant sees the force continuously
    np.testing.assert_allclose(plant.force(t, F)[:, 0], formula(t), atol=1e-12)
    np.testing.assert_array_equal(plant.force(t, F)[:, 1], 0.0)
    dist = d.at("distributed").forcing(50, seeds=[0], n_sines=plant.n_sines)[:, 0]
    np.testing.assert_allclose(plant.force(t, dist)[:, 1], formula(t), atol=1e-12)
    np.testing.assert_array_equal(plant.force(t, dist)[:, 0], 0.0)


def test_random_disturbance_noise_is_held_seeded_and_has_the_stated_spread(plant):
    d = DISTURBANCES["random"]
    K = 20000
    F = d.forcing(K, seeds=[3, 4], n_sines=plant.n_sines)
    k = np.arange(K)
    sines = 20 * np.sin(2 * np.pi * 0.3 * k * 0.1) + 20 * np.sin(2 * np.pi * 5 * k * 0.1)
    noise = plant.force(k * 0.1, F[:, 0])[:, 0] - sines
    # held over the period: the same value at the start and in the middle of each period
    np.testing.assert_allclose(plant.force(k * 0.1 + 0.05, F[:, 0])[:, 0]
                               - 20 * np.sin(2 * np.pi * 0.3 * (k * 0.1 + 0.05))
                               - 20 * np.sin(2 * np.pi * 5 * (k * 0.1 + 0.05)), noise, atol=1e-9)
    # N(0, 20^2): the sample std of 20000 draws is within 5 of its standard error (0.1 N)
    assert abs(noise.std() - 20.0) < 0.5 and abs(noise.mean()) < 0.7
    expected = 20.0 * noise_rng(3).standard_normal(K)
    np.testing.assert_allclose(noise, expected, atol=1e-9)
    np.testing.assert_array_equal(F[:, 0, 3 * plant.n_sines], expected)  # the trolley's held slot, bitwise
    assert not np.allclose(F[:, 0], F[:, 1])  # another seed, another realization
    prose = DISTURBANCES["random-prose"].noise(K, 3)
    assert abs(prose.std() - 5.0) < 0.15
    with pytest.raises(ValueError, match="noise_std"):
        Disturbance(name="x", noise_std=-1.0)
    with pytest.raises(ValueError, match="entry"):
        Disturbance(name="x", entry="keel")


def test_run_seeds_are_fixed_by_the_scenario_seed():
    sc = SCENARIOS["random-v1"]
    assert sc.run_seeds(3) == sc.run_seeds(3) and len(set(sc.run_seeds(3))) == 3
    assert sc.run_seeds(2) == sc.run_seeds(3)[:2]
    assert sc.with_(seed=1).run_seeds(1) != sc.run_seeds(1)


def test_mismatch_is_explicit_and_recorded():
    sc = SCENARIOS["none-v1"]
    assert not sc.mismatch and sc.design_params is sc.plant
    heavy = sc.with_(name="none-heavy-v1", plant=CraneParams(m_t=130.0))
    assert heavy.mismatch is False and heavy.design_params.m_t == 130.0
    mis = heavy.with_(design=CraneParams())
    assert mis.mismatch and mis.design_params.m_t == 100.0 and mis.to_dict()["mismatch"] is True


def test_one_plant_per_structure_and_parameters_at_run_time(plant):
    a = plant_for(CraneParams(), 0.1)
    assert plant_for(CraneParams(m_t=200.0, c=20.0), 0.1) is a  # physical fields: same compiled plant
    assert plant_for(CraneParams(model="consistent"), 0.1) is not a
    # ... and the physical parameters do reach the plant: a heavier trolley accelerates less,
    # exactly as in a plant built with them
    ref = np.zeros((11, 3))
    heavy = CraneParams(m_t=300.0)
    from controllers import Controller

    class Push(Controller):
        name = "push"

        def _reset(self, rngs):
            pass

        def _step(self, t, y, r):
            return np.full(y.shape[0], 100.0), {}

    light_run, heavy_run = closed_loop(a, Push(), reference=ref, seeds=[0, 1], params=[CraneParams(), heavy])
    assert heavy_run.position[-1] < 0.6 * light_run.position[-1]
    from ocp_crane import CraneModel, Plant

    own = Plant(CraneModel(heavy), dt=0.1, compiled=False)  # the parameters built in instead
    np.testing.assert_allclose(heavy_run.states, closed_loop(own, Push(), reference=ref)[0].states,
                               rtol=1e-10, atol=1e-13)
