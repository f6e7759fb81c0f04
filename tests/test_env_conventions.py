"""The environment's conventions for RL code: float32 observations in finite bounds, the normalised
action space, max_episode_steps, the constraint-violation counts and reward terms in info, and the
bit identity of the normalised environment with closed_loop (through PolicyController)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")

from studies import get_scenario, run_study  # noqa: E402
from studies.experiment import ValidityEnvelope  # noqa: E402
from studies.interop import CraneEnv, CraneVectorEnv, policy_spec  # noqa: E402
from studies.interop.env import ENV_IDS, force_from_normalised, observation_bounds  # noqa: E402

NOISE = (1e-3, 2e-3, 1e-3, 2e-3, 1e-4)


def _noisy(name="random", **changes):
    sc = get_scenario(name)
    return sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, **changes)


def _agent(obs):
    """A fixed nonlinear 'trained' policy in normalised actions (float32 in, as an agent's)."""
    obs = np.atleast_2d(obs)
    return np.tanh(1.3 * (obs[:, 5] - obs[:, 0]) - 2.1 * obs[:, 1] + 0.7 * obs[:, 2])


@pytest.mark.parametrize("env_id", ["OcpCrane/Track-random-v0", "OcpCrane/Switch-v0"])
def test_check_env_passes_with_warnings_as_errors(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id, actions="normalised").unwrapped
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)
    env.close()
    assert env.observation_space.dtype == np.float32 and np.all(np.isfinite(env.observation_space.low))
    assert np.all(np.isfinite(env.observation_space.high))
    assert env.action_space.low.tolist() == [-1.0] and env.action_space.high.tolist() == [1.0]


def test_observations_are_float32_within_bounds_that_contain_the_exact_values():
    sc = _noisy("random")
    env = CraneEnv(sc, actions="normalised")
    low, high = observation_bounds(sc)
    assert np.array_equal(env.observation_space.low, low) and low.dtype == np.float32
    # the documented bounds: the track and the tip from the validity envelope, widened by 8 sigma
    lo_x, hi_x, w_max = sc.validity.limits(sc)
    assert low[0] <= lo_x - 8e-3 < low[0] + 1e-6 and high[2] >= w_max + 8e-3 > high[2] - 1e-6
    ref = sc.reference_array()
    assert np.all(low[5:] <= ref.min(axis=0)) and np.all(high[5:] >= ref.max(axis=0))
    obs, info = env.reset(seed=4)
    n = 0
    while True:
        exact = info["observation_exact"]
        assert obs.dtype == np.float32 and obs in env.observation_space
        assert np.all((exact >= low) & (exact <= high))  # nothing clipped in an ordinary episode
        assert np.array_equal(obs, exact.astype(np.float32))
        obs, r, term, trunc, info = env.step(_agent(obs))
        n += 1
        if term or trunc:
            break
    assert n == sc.n_periods and trunc


def test_max_episode_steps_is_registered_and_the_vector_env_takes_it():
    for eid, name in ENV_IDS.items():
        assert gym.spec(eid).max_episode_steps == get_scenario(name).n_periods, eid
    env = gym.make("OcpCrane/Track-low-v0")
    assert isinstance(env, gym.wrappers.TimeLimit)
    venv = gym.make_vec("OcpCrane/Track-low-v0", num_envs=2)
    assert venv.max_episode_steps == get_scenario("low").n_periods
    short = CraneVectorEnv("low", num_envs=2, max_episode_steps=3, actions="normalised")
    short.reset(seed=0)
    truncs = [short.step(np.zeros((2, 1), dtype=np.float32))[3].tolist() for _ in range(3)]
    assert truncs == [[False, False], [False, False], [True, True]]
    for bad in (0, get_scenario("low").n_periods + 1, 2.5, True):
        with pytest.raises(ValueError, match="max_episode_steps"):
            CraneVectorEnv("low", num_envs=1, max_episode_steps=bad)
    with pytest.raises(ValueError, match="actions = 'newtons'"):
        CraneEnv("low", actions="newtons")


def test_normalised_actions_map_to_the_bounds():
    env = CraneEnv("none", actions="normalised")
    sc = env.scenario
    env.reset(seed=0)
    assert force_from_normalised(np.array([-1.0, 0.0, 0.5, 1.0, 3.0]), sc.u_min, sc.u_max).tolist() == \
        [sc.u_min, 0.0, 0.5 * sc.u_max, sc.u_max, sc.u_max]
    assert force_from_normalised(np.array([-1.0, 0.0, 1.0]), -100.0, 300.0).tolist() == [-100.0, 100.0, 300.0]
    # the effort term is the force's: a = 0.5 is u = u_max / 2
    *_, info = env.step(np.array([0.5], dtype=np.float32))
    u = 0.5 * sc.u_max
    assert info["reward_effort"] == -(env.source.weights.effort * sc.dt * u * u)


def test_info_counts_violations_and_gives_the_reward_terms():
    sc = get_scenario("none")
    env = CraneEnv(sc, actions="normalised", envelope=ValidityEnvelope(tip_fraction=0.02))
    obs, info = env.reset(seed=0)
    assert info["input_at_bound"] == 0 and info["tip_beyond_envelope"] == 0
    steps, total = 0, 0.0
    while True:  # full force: every step at the bound, until the tip leaves the envelope
        obs, r, term, trunc, info = env.step(np.array([1.0 if steps % 3 else 2.0], dtype=np.float32))
        steps += 1
        assert r == info["reward_tracking"] + info["reward_effort"] and info["reward_effort"] < 0
        total += r
        if term or trunc:
            break
    assert term and "w(L)" in info["status"]
    assert info["input_at_bound"] == steps and info["tip_beyond_envelope"] == 1
    env.reset(seed=0)
    *_, info = env.step(np.array([0.25], dtype=np.float32))
    assert info["input_at_bound"] == 0 and info["tip_beyond_envelope"] == 0  # counts are per episode

    # the vector env's info equals the single env's, per copy (counts, terms, exact observations)
    envelope = ValidityEnvelope(tip_fraction=0.02)
    venv = CraneVectorEnv(sc, num_envs=3, actions="normalised", envelope=envelope)
    singles = [CraneEnv(sc, actions="normalised", envelope=envelope) for _ in range(3)]
    venv.reset(seed=10)
    for i, e in enumerate(singles):
        e.reset(seed=10 + i)
    levels = np.array([[1.0], [0.1], [-1.0]], dtype=np.float32)
    done = np.zeros(3, dtype=bool)
    ended = np.zeros(3, dtype=bool)
    for _ in range(12):  # copies 0 and 2 terminate (tip) and autoreset, copy 1 goes on
        _, _, term, trunc, vinfo = venv.step(levels)
        for i, e in enumerate(singles):
            if done[i]:  # next-step autoreset: a new episode, nothing counted, no reward
                _, info = e.reset()
                info = {**info, "reward_tracking": 0.0, "reward_effort": 0.0}
            else:
                *_, info = e.step(levels[i])
            for key in ("input_at_bound", "tip_beyond_envelope", "reward_tracking", "reward_effort"):
                assert vinfo[key][i] == info[key] and vinfo["_" + key][i], key
            assert np.array_equal(vinfo["observation_exact"][i], info["observation_exact"])
        done = term | trunc
        ended |= term
    assert ended.tolist() == [True, False, True] and vinfo["input_at_bound"][1] == 0


def test_normalised_env_and_closed_loop_are_bit_identical():
    sc = _noisy("low")
    study = run_study([policy_spec(_agent, name="agent", actions="normalised")], [sc], n_seeds=2)
    env = CraneEnv(sc, actions="normalised")
    for i, seed in enumerate(sc.run_seeds(2)):
        res = study.select(controller="agent", draw=i)[0]
        obs, info = env.reset(seed=seed)
        states, forces = [env.state], []
        while True:
            a = _agent(obs)
            forces.append(float(force_from_normalised(a, sc.u_min, sc.u_max)[0]))
            obs, r, term, trunc, info = env.step(a)
            states.append(env.state)
            if term or trunc:
                break
        assert np.array_equal(np.array(states), res.states)
        assert np.array_equal(np.array(forces), res.inputs[:-1])
