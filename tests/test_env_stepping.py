"""The environments' stepping paths, bit for bit: the one-run stepper bound to the kernel
(:meth:`ocp_crane.Plant.bind_run`), the single environment against ``closed_loop``, the vector
environment's bound path against single environments."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from controllers import make_controller  # noqa: E402
from ocp_crane.batched import matvec_rows  # noqa: E402
from studies import closed_loop, get_scenario, plant_for  # noqa: E402
from studies.experiment import ParameterRange, ValidityEnvelope  # noqa: E402
from studies.interop import ControllerPolicy, CraneEnv, CraneVectorEnv  # noqa: E402

NOISE = (1e-3, 2e-3, 1e-3, 2e-3, 1e-4)


def test_run_stepper_equals_the_plants_step_and_holds():
    sc = get_scenario("high")
    plant = plant_for(sc.plant, sc.dt)
    F = sc.forcing([7], plant.n_sines)[:, 0]  # (K, n_forcing)
    p = plant.param_vector(sc.plant)
    run = plant.bind_run(p, forcing=F[:6], x0=plant.model.rest_state(sc.x0))
    x = run.states[0].copy()
    for k, u in enumerate([150.0, -80.0, 0.0, 200.0, -200.0]):
        assert run.step(k, u) == 0
        x = plant.step(x, u, k * sc.dt, F[k], p)
        assert np.array_equal(run.states[k + 1], x)
        assert np.array_equal(run.outputs[k + 1], matvec_rows(x[None], plant.model.output_matrix)[0])
    run.hold(5)
    assert np.array_equal(run.states[6], run.states[5]) and np.array_equal(run.outputs[6], run.outputs[5])
    # a state far outside the plant's envelope is counted
    bad = plant.bind_run(p, forcing=F[:1], x0=np.full(plant.model.nx, 1e4))
    assert bad.step(0, 0.0) == 1
    with pytest.raises(ValueError, match="forcing has shape"):
        plant.bind_run(p, forcing=F[0], x0=x)
    with pytest.raises(ValueError, match="params has shape"):
        plant.bind_run(p[:3], forcing=F, x0=x)


def test_single_env_equals_closed_loop_bit_for_bit():
    # the env's states and measurements are the kernel's, with closed_loop's fixed-order outputs
    sc = get_scenario("random")
    sc = sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, duration=5.0)
    seed = sc.run_seeds(2)[1]
    plant = plant_for(sc.plant, sc.dt)
    ref = closed_loop(plant, make_controller("pid", design_params=sc.design_params, dt=sc.dt),
                      reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                      x0=plant.model.rest_state(sc.x0), seeds=[seed], measurement_noise=sc.measurement_noise,
                      params=[sc.plant])[0]
    env = CraneEnv(sc)
    policy = ControllerPolicy(make_controller("pid", design_params=sc.design_params, dt=sc.dt))
    policy.reset(seed=seed)
    obs, info = env.reset(seed=seed)
    states, observations, actions = [env.state], [info["observation_exact"]], []
    truncated = False
    while not truncated:
        a = policy(obs, info)
        obs, _, terminated, truncated, info = env.step(a)
        assert not terminated
        actions.append(float(np.asarray(a).reshape(-1)[0]))
        states.append(env.state)
        observations.append(info["observation_exact"])
    O = np.array(observations)
    assert np.array_equal(np.array(states), ref.states)
    assert np.array_equal(O[:, :5], ref.measurements)
    assert np.array_equal(O[:, 5:], ref.reference)
    assert np.array_equal(np.array(actions), ref.inputs[:-1])


def test_vector_env_bound_path_equals_single_envs_bit_for_bit():
    # copies in step (the kernel bound to the copies' arrays), drawn parameters, sensor noise,
    # until they truncate together and restart
    sc = get_scenario("high")
    sc = sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, duration=0.5)
    kw = dict(parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),),
              envelope=ValidityEnvelope(tip_fraction=1.0, track=(-100.0, 100.0)))
    B = 6  # one block of four runs and two on the scalar path
    venv = CraneVectorEnv(sc, num_envs=B, **kw)
    envs = [CraneEnv(sc, **kw) for _ in range(B)]
    obs, _ = venv.reset(seed=40)
    assert np.array_equal(obs, np.stack([e.reset(seed=40 + i)[0] for i, e in enumerate(envs)]))
    rng = np.random.default_rng(1)
    done = np.zeros(B, dtype=bool)
    for step in range(sc.n_periods + 3):
        actions = rng.uniform(-250.0, 250.0, size=(B, 1))
        obs, rew, term, trunc, _ = venv.step(actions)
        for i, e in enumerate(envs):
            o, r = (e.reset()[0], 0.0) if done[i] else e.step(actions[i])[:2]
            assert np.array_equal(obs[i], o) and rew[i] == r
            assert np.array_equal(venv.states[i], e.state)
        assert not term.any()
        done = term | trunc
    assert venv._bound is not None  # the bound path ran


def test_vector_env_terminations_in_step_equal_single_envs_bit_for_bit():
    # a narrow track: copies leave it while in step (the bound path holds their last valid state
    # in the buffers it swaps), fall out of step, restart; every step equals the single envs
    sc = get_scenario("random")
    sc = sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, duration=1.0)
    kw = dict(envelope=ValidityEnvelope(track=(-0.5, 0.05)))
    B = 5
    venv = CraneVectorEnv(sc, num_envs=B, **kw)
    envs = [CraneEnv(sc, **kw) for _ in range(B)]
    venv.reset(seed=100)
    for i, e in enumerate(envs):
        e.reset(seed=100 + i)
    rng = np.random.default_rng(0)
    done = np.zeros(B, dtype=bool)
    terminated_in_step = False
    for _ in range(27):
        in_step = venv._in_step is not None
        actions = rng.uniform(-200, 250, size=(B, 1)) * np.array([[1.0], [0.2], [1.0], [0.1], [0.5]])
        obs, rew, term, trunc, info = venv.step(actions)
        terminated_in_step |= in_step and term.any()
        for i, e in enumerate(envs):
            o, r, te, tr = (e.reset()[0], 0.0, False, False) if done[i] else e.step(actions[i])[:4]
            assert np.array_equal(obs[i], o) and rew[i] == r and term[i] == te and trunc[i] == tr
            assert np.array_equal(venv.states[i], e.state)
            if te:
                assert venv.status[i] == e._status != "ok"
        done = term | trunc
    assert terminated_in_step and len(set(venv._k.tolist())) > 1


def test_vector_env_compiled_post_step_equals_its_numpy_path_bit_for_bit():
    # the bound path's counts, envelope check, rewards and observations in C against NumPy: sensor
    # noise, drawn parameters, a narrow track (terminations in step take the exact path), every
    # array of every step and info
    from studies.interop.post_step import post_step_library

    if post_step_library() is None:
        pytest.skip("no C compiler: the vector env has only its NumPy path")
    sc = get_scenario("random")
    sc = sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, duration=1.0)
    kw = dict(parameters=(ParameterRange(name="C_d", low=0.6, high=1.0),), envelope=ValidityEnvelope(track=(-0.5, 0.05)))
    B = 7
    fast, slow = CraneVectorEnv(sc, num_envs=B, **kw), CraneVectorEnv(sc, num_envs=B, **kw)
    slow.compiled_post_step = False
    for a, b in zip(fast.reset(seed=5), slow.reset(seed=5)):
        assert a is not b
    rng = np.random.default_rng(3)
    compiled = 0
    for _ in range(40):
        in_step = fast._in_step is not None
        actions = rng.uniform(-250.0, 250.0, size=(B, 1)) * np.linspace(0.1, 1.0, B)[:, None]
        got, want = fast.step(actions), slow.step(actions)
        compiled += in_step and bool(fast._post)
        for x, y in zip(got[:4], want[:4]):
            assert x.dtype == y.dtype and np.array_equal(x, y)
        assert got[4].keys() == want[4].keys()
        for key in want[4]:
            assert np.array_equal(got[4][key], want[4][key]), key
        assert np.array_equal(fast.states, slow.states) and fast.status == slow.status
    assert compiled >= 4
