"""studies.interop: the Gymnasium environments against closed_loop, the vector environment against
single environments, the controller/policy wrappers, the NetCDF and .mat exports."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
pytest.importorskip("xarray")

from controllers import make_controller  # noqa: E402
from studies import closed_loop, get_scenario, plant_for, run_study  # noqa: E402
from studies.experiment import DEFAULT_ENVELOPE, ValidityEnvelope  # noqa: E402
from studies.experiment import ParameterRange  # noqa: E402
from studies.interop import (ENV_IDS, ControllerPolicy, CraneEnv, CraneVectorEnv, PolicyController,  # noqa: E402
                             RewardWeights, export_result, load_netcdf, policy_spec,
                             result_to_dataset, write_mat, write_netcdf)
from studies.metrics import control_energy, mse  # noqa: E402

TOL = 0.0  # bit for bit: the env and closed_loop compute the same operations
NOISE = (1e-3, 2e-3, 1e-3, 2e-3, 1e-4)


def _noisy(name="random", **changes):
    sc = get_scenario(name)
    return sc.with_(name=f"{sc.base_name}-noisy-v1", measurement_noise=NOISE, **changes)


def _episode(env, act, seed):
    """Run one episode; ``act(obs, info) -> action``; return the stacked trajectory (with the
    exact float64 observations, ``info["observation_exact"]``)."""
    obs, info = env.reset(seed=seed)
    states, observations, actions, rewards = [env.state], [info["observation_exact"]], [], []
    while True:
        a = act(obs, info)
        obs, r, terminated, truncated, info = env.step(a)
        actions.append(float(np.asarray(a).reshape(-1)[0]))
        states.append(env.state)
        observations.append(info["observation_exact"])
        rewards.append(r)
        if terminated or truncated:
            return (np.array(states), np.array(observations), np.array(actions), np.array(rewards),
                    terminated, truncated, info)


# -- 1. Gymnasium's checker, registration --------------------------------------------------
# the force action space (the default, what a controller gives) is not normalised: Gymnasium says so;
# actions="normalised" has no warning at all (tests/test_env_conventions.py)
_EXPECTED = ("For Box action spaces, we recommend using a symmetric and normalized space",)


@pytest.mark.parametrize("env_id", ["OcpCrane/Track-random-v0", "OcpCrane/Switch-v0"])
def test_check_env_passes(env_id):
    from gymnasium.utils.env_checker import check_env

    env = gym.make(env_id).unwrapped
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)  # with the spec: also renders with render_mode="rgb_array"
    unexpected = [str(w.message) for w in caught if not any(e in str(w.message) for e in _EXPECTED)]
    assert not unexpected, unexpected
    env.close()


def test_every_ready_made_scenario_has_an_id_and_make_vec_gives_the_batched_env():
    assert set(ENV_IDS.values()) >= {"none-v1", "low-v1", "high-v1", "random-v1", "smooth-v1", "switch-high-v1"}
    assert ENV_IDS["OcpCrane/Track-low-v0"] == "low-v1" and ENV_IDS["OcpCrane/Track-v0"] == "none-v1"
    env = gym.make("OcpCrane/Track-high-v0")
    assert env.unwrapped.scenario.name == "high-v1"
    envs = gym.make_vec("OcpCrane/Track-high-v0", num_envs=4)
    assert isinstance(envs, CraneVectorEnv) and envs.num_envs == 4 and envs.scenario.name == "high-v1"
    assert envs.observation_space.shape == (4, 8) and envs.action_space.shape == (4, 1)


def test_import_is_lazy_and_the_module_prefix_registers(fresh_imports):
    assert not {"gymnasium", "xarray", "torch"} & set(fresh_imports["studies"]), fresh_imports
    assert fresh_imports["gym_prefix"] == "low-v1"


# -- 2. the environment reproduces closed_loop -----------------------------------------------
@pytest.mark.parametrize("controller", ["lqr", "pid"])
def test_env_stepped_by_a_controller_reproduces_closed_loop(controller):
    sc = _noisy("random")
    seed = sc.run_seeds(2)[1]
    plant = plant_for(sc.plant, sc.dt)
    ref = closed_loop(plant, make_controller(controller, design_params=sc.design_params, dt=sc.dt),
                      reference=sc.reference_array(), forcing=sc.forcing([seed], plant.n_sines),
                      x0=plant.model.rest_state(sc.x0), seeds=[seed], measurement_noise=sc.measurement_noise,
                      params=[sc.plant])[0]
    weights = RewardWeights(tracking=2.0, effort=3e-7)
    env = CraneEnv(sc, reward=weights)
    policy = ControllerPolicy(make_controller(controller, design_params=sc.design_params, dt=sc.dt))
    policy.reset(seed=seed)
    X, O, U, R, terminated, truncated, info = _episode(env, policy, seed)
    assert truncated and not terminated and info["status"] == "ok" and len(X) == sc.n_periods + 1
    np.testing.assert_allclose(X, ref.states, rtol=0, atol=TOL)
    np.testing.assert_allclose(O[:, :5], ref.measurements, rtol=0, atol=TOL)
    np.testing.assert_allclose(O[:, 5:], ref.reference, rtol=0, atol=TOL)
    np.testing.assert_allclose(U, ref.inputs[:-1], rtol=0, atol=TOL)
    assert np.abs(O[:, :5] - X @ plant.model.output_matrix[:5].T).max() > 1e-4  # the noise is there
    # the rewards sum to the documented cost, computed by the metric functions
    expected = -(weights.tracking * mse(ref) + weights.effort * control_energy(ref))
    assert R.sum() == pytest.approx(expected, rel=1e-12)


def test_reset_seeding_draws_parameters_and_is_reproducible():
    rng_C_d = ParameterRange(name="C_d", low=0.6, high=1.0)
    rng_EI = ParameterRange(name="EI", low=1e6, high=2e6, scale="log")
    env = CraneEnv("low", parameters=(rng_C_d, rng_EI))
    _, i1 = env.reset(seed=5)
    _, i2 = env.reset()
    _, i3 = env.reset(seed=5)
    _, i4 = env.reset()
    assert i1["run_seed"] == i3["run_seed"] == 5 and i2["run_seed"] == i4["run_seed"] != 5
    assert i1["params"] == i3["params"] and i2["params"] == i4["params"] and i1["params"] != i2["params"]
    for info in (i1, i2):
        assert 0.6 <= info["params"].C_d <= 1.0 and 1e6 <= info["params"].EI <= 2e6
    # the drawn plant is the one simulated: an episode equals closed_loop with those parameters
    sc = get_scenario("low")
    ctrl = make_controller("pid", dt=sc.dt)
    policy = ControllerPolicy(make_controller("pid", dt=sc.dt))
    policy.reset(seed=5)
    X, *_ = _episode(env, policy, 5)
    plant = plant_for(sc.plant, sc.dt)
    ref = closed_loop(plant, ctrl, reference=sc.reference_array(), forcing=sc.forcing([5], plant.n_sines),
                      seeds=[5], params=[i1["params"]])[0]
    np.testing.assert_allclose(X, ref.states, rtol=0, atol=TOL)


def test_an_episode_and_a_study_share_the_scenarios_envelope():
    # the scenario's envelope (tip <= 0.2 L, the reference's range +- 5 m) ends the episode where
    # the study marks the run invalid
    sc = get_scenario("none").with_(envelope=ValidityEnvelope(tip_fraction=0.05))
    env = CraneEnv(sc)
    assert env.source.limits == sc.validity.limits(sc) == (-5.0, 6.2, 0.5)
    assert CraneEnv("none").source.limits == DEFAULT_ENVELOPE.limits(get_scenario("none"))
    *_, terminated, _, info = _episode(env, lambda obs, info: np.array([200.0]), 0)
    assert terminated and "0.05 L = 0.5 m" in info["status"]


def test_leaving_the_validity_envelope_terminates_with_the_reason():
    env = CraneEnv("none", envelope=ValidityEnvelope(track=(-1.0, 0.5)))
    X, O, U, R, terminated, truncated, info = _episode(env, lambda obs, info: np.array([200.0]), 0)
    assert terminated and not truncated
    assert "outside the track [-1, 0.5] m" in info["status"] and "at t = " in info["status"]
    assert X[-1, 0] <= 0.5 and np.array_equal(X[-1], X[-2])  # the last valid state is held
    with pytest.raises(gym.error.ResetNeeded):
        env.step(np.array([0.0]))
    env = CraneEnv("none", envelope=ValidityEnvelope(tip_fraction=0.001))
    *_, terminated, _, info = _episode(env, lambda obs, info: np.array([200.0]), 0)
    assert terminated and "tip deflection" in info["status"]


@pytest.mark.parametrize("field,value", [("tip_fraction", 0.0), ("tip_fraction", 1.5), ("track", (1.0, -6.0)),
                                         ("track", (float("nan"), 1.0)), ("track_margin", -1.0)])
def test_validity_envelope_rejects_bad_values(field, value):
    with pytest.raises(ValueError, match=f"ValidityEnvelope.{field}"):
        ValidityEnvelope(**{field: value})
    with pytest.raises(ValueError, match="RewardWeights.effort"):
        RewardWeights(effort=-1.0)


def test_actions_are_clipped_and_non_finite_actions_refused():
    a, b = CraneEnv("none"), CraneEnv("none")
    a.reset(seed=1), b.reset(seed=1)
    assert np.array_equal(a.step(np.array([1e6]))[0], b.step(np.array([200.0]))[0])
    with pytest.raises(ValueError, match="finite"):
        a.step(np.array([np.nan]))


def test_render_draws_the_crane():
    env = CraneEnv("high", render_mode="rgb_array")
    env.reset(seed=0)
    first = env.render()
    for _ in range(5):
        env.step(np.array([200.0]))
    later = env.render()
    assert first.dtype == np.uint8 and first.ndim == 3 and first.shape[2] == 3
    assert first.shape == later.shape and not np.array_equal(first, later)  # the trolley moved
    env.close()
    env.close()


# -- 3. the vector environment equals single environments ------------------------------------
def test_vector_env_equals_single_envs_with_autoreset():
    # a 1 s scenario (10 steps) with sensor noise, drawn parameters and a narrow track: copies
    # terminate early at different steps, so they fall out of step and reset at different times
    sc = _noisy("random", duration=1.0)
    kw = dict(parameters=(ParameterRange(name="C_a", low=0.8, high=1.2),),
              envelope=ValidityEnvelope(track=(-0.5, 0.05)))
    B, n_steps = 5, 27
    venv = CraneVectorEnv(sc, num_envs=B, **kw)
    envs = [CraneEnv(sc, **kw) for _ in range(B)]
    assert venv.metadata["autoreset_mode"] == gym.vector.AutoresetMode.NEXT_STEP
    obs, info = venv.reset(seed=100)
    assert obs in venv.observation_space
    singles = [e.reset(seed=100 + i) for i, e in enumerate(envs)]
    np.testing.assert_allclose(obs, np.stack([o for o, _ in singles]), rtol=0, atol=TOL)
    assert info["run_seed"].tolist() == [100 + i for i in range(B)]
    rng = np.random.default_rng(0)
    done = np.zeros(B, dtype=bool)
    seen_terminated = seen_truncated = seen_restart = False
    for _ in range(n_steps):
        actions = rng.uniform(-200, 250, size=(B, 1)) * np.array([[1.0], [0.2], [1.0], [0.1], [0.5]])
        obs, rew, term, trunc, info = venv.step(actions)
        assert obs in venv.observation_space and rew.dtype == float
        for i, e in enumerate(envs):
            if done[i]:  # next-step autoreset: the action is ignored, the copy starts again
                o, inf = e.reset()
                r, te, tr = 0.0, False, False
                seen_restart = True
            else:
                o, r, te, tr, inf = e.step(actions[i])
            np.testing.assert_allclose(obs[i], o, rtol=0, atol=TOL)
            np.testing.assert_allclose(venv.states[i], e.state, rtol=0, atol=TOL)
            assert abs(rew[i] - r) <= TOL and term[i] == te and trunc[i] == tr
            assert info["time"][i] == pytest.approx(inf["time"]) and info["run_seed"][i] == inf["run_seed"]
            if te:
                assert venv.status[i] == inf["status"] != "ok"
        seen_terminated |= term.any()
        seen_truncated |= trunc.any()
        done = term | trunc
    assert seen_terminated and seen_truncated and seen_restart
    assert len(set(venv._k.tolist())) > 1  # the copies really were out of step


def test_vector_env_reset_seeding_matches_gymnasium_conventions():
    venv = CraneVectorEnv("random", num_envs=3)
    o1, i1 = venv.reset(seed=7)
    o2, i2 = venv.reset()
    o3, i3 = venv.reset(seed=7)
    o4, i4 = venv.reset()
    assert np.array_equal(o1, o3) and np.array_equal(o2, o4)
    assert i1["run_seed"].tolist() == [7, 8, 9] and i2["run_seed"].tolist() == i4["run_seed"].tolist()
    _, i5 = venv.reset(seed=[3, 1, 4])
    assert i5["run_seed"].tolist() == [3, 1, 4]
    with pytest.raises(ValueError, match="one per copy"):
        venv.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="num_envs"):
        CraneVectorEnv("none", num_envs=0)
    venv.action_space.seed(0)
    obs, *_ = venv.step(venv.action_space.sample())
    assert obs.shape == (3, 8) and obs.dtype == np.float32


# -- the wrappers: an agent in a study ---------------------------------------------------------
def _pd_agent(obs):
    obs = np.atleast_2d(obs)
    return 250.0 * (obs[:, 5] - obs[:, 0]) - 400.0 * obs[:, 1]


def test_an_agent_in_a_study_equals_the_agent_in_the_env():
    sc = _noisy("low")
    study = run_study([policy_spec(_pd_agent, name="pd-agent"), "pid"], [sc], n_seeds=2)
    assert study.runs["controller"].tolist() == ["pd-agent", "pd-agent", "pid", "pid"]
    assert (study.runs["status"] == "ok").all()
    env = CraneEnv(sc)
    for i, seed in enumerate(sc.run_seeds(2)):
        res = study.select(controller="pd-agent", draw=i)[0]
        X, O, U, *_ = _episode(env, lambda obs, info: np.clip(_pd_agent(obs), -200, 200), seed)
        np.testing.assert_allclose(X, res.states, rtol=0, atol=TOL)
        np.testing.assert_allclose(U, res.inputs[:-1], rtol=0, atol=TOL)


def test_policy_controller_contract():
    ctrl = PolicyController(lambda obs: np.zeros((obs.shape[0], 2)), dt=0.1, name="bad")
    ctrl.reset(batch_size=2)
    with pytest.raises(ValueError, match="expected \\(2,\\) or \\(2, 1\\)"):
        ctrl.step(0.0, np.zeros((2, 5)), np.zeros((2, 3)))
    seen = []
    ctrl = PolicyController(_pd_agent, reset=lambda rngs: seen.append(len(rngs)))
    ctrl.reset(seed=[1, 2, 3])
    u, info = ctrl.step(0.0, np.zeros((3, 5)), np.tile([2.0, 0.0, 0.0], (3, 1)))
    assert seen == [3] and u.tolist() == [200.0] * 3 and info["u_raw"].tolist() == [500.0] * 3
    venv = CraneVectorEnv("none", num_envs=2)
    obs, info = venv.reset(seed=0)
    policy = ControllerPolicy(make_controller("pid", dt=0.1))
    policy.reset(seed=[0, 1])
    assert policy(obs, info).shape == (2, 1)
    info = {**info, "time": np.array([0.0, 0.1])}
    with pytest.raises(ValueError, match="different times"):
        policy(obs, info)


# -- 4. exports ---------------------------------------------------------------------------
@pytest.fixture(scope="module")
def study():
    # two durations (20 s and 30 s) and a signal only some controllers have
    return run_study(["pid", "lqr"], ["low", "switch-none"], n_seeds=2)


def test_netcdf_round_trip_keeps_values_units_and_provenance(study, tmp_path):
    ds = result_to_dataset(study)
    assert dict(ds.sizes) == {"run": 8, "time": 301}
    path = write_netcdf(ds, tmp_path / "s.nc")
    back = load_netcdf(path)
    for name in ds.data_vars:
        np.testing.assert_array_equal(back[name].values, ds[name].values)
        assert back[name].attrs["units"] == ds[name].attrs["units"]
    assert back["u"].attrs["units"] == "N" and back["x_dot"].attrs["units"] == "m s-1"
    assert back["mse"].attrs["units"] == "m2"
    for name in ("controller", "scenario", "status", "outcome", "seed", "draw", "run_index", "n_samples"):
        assert back[name].values.tolist() == ds[name].values.tolist(), name
    assert back["seed"].dtype == np.int64
    prov = json.loads(back.attrs["provenance"])
    assert prov["config_hash"] == study.config_hash and prov["packages"]["numpy"] == np.__version__
    assert prov["config"]["campaign"]["draws"] == 2
    # values are the study's, run by run (rows of its runs table); a 20 s run is NaN after its 201 samples
    for i, row in enumerate(study.runs.itertuples()):
        r = study.result_of(row.scenario, row.controller, row.draw)
        n = len(r.time)
        assert int(back["n_samples"][i]) == n and float(back["mse"][i]) == row.mse
        np.testing.assert_array_equal(back["x"].values[i, :n], r.position)
        np.testing.assert_array_equal(back["sig_u_raw"].values[i, :n], r.signals["u_raw"])
        np.testing.assert_array_equal(back["state_q2_dot"].values[i, :n], r.states[:, r.state_labels.index("q2_dot")])
        assert np.isnan(back["u"].values[i, n:]).all()
        assert back["scenario"].values[i] == r.scenario and int(back["seed"][i]) == r.seed


def test_mat_file_loads_and_equals_the_time_series(study, tmp_path):
    from scipy.io import loadmat

    path = write_mat(result_to_dataset(study), tmp_path / "s.mat")
    m = loadmat(path, simplify_cells=True)
    assert m["time"].shape == (301,) and m["u"].shape == (8, 301)
    for i, row in enumerate(study.runs.itertuples()):
        r = study.result_of(row.scenario, row.controller, row.draw)
        n = len(r.time)
        np.testing.assert_array_equal(m["time"][:n], r.time)
        np.testing.assert_array_equal(m["u"][i, :n], r.inputs)
        np.testing.assert_array_equal(m["w_tip"][i, :n], r.tip_deflection)
        np.testing.assert_array_equal(m["F_trolley"][i, :n], r.disturbance[:, 0])
        assert m["controller"][i] == r.controller and m["scenario"][i] == r.scenario
        assert int(m["seed"][i]) == r.seed and m["status"][i] == "ok"
    assert m["units"]["u"] == "N" and m["units"]["time"] == "s"
    assert json.loads(m["provenance"])["seeds"] == study.provenance["seeds"]


def test_export_result_and_crane_compare_export(study, tmp_path, capsys):
    from studies.cli import main

    assert export_result(study, tmp_path / "x", "mat").name == "x.mat"
    with pytest.raises(ValueError, match="netcdf, mat"):
        export_result(study, tmp_path / "x", "csv")
    out = tmp_path / "cmp"
    assert main(["compare", "--controllers", "pid", "--scenarios", "none", "--no-figures", "--no-progress",
                 "--export", "netcdf", "--export", "mat", "--out", str(out)]) == 0
    assert f"wrote {out / 'study.nc'}" in capsys.readouterr().out
    ds = load_netcdf(out / "study.nc")
    assert ds["controller"].values.tolist() == ["pid"] and ds.sizes["time"] == 201
    assert (out / "study.mat").is_file()


def test_campaign_table_exports_with_units_and_provenance(tmp_path):
    from scipy.io import loadmat

    from studies.experiment import Campaign
    from studies.experiment import ControllerSpec
    from studies.run import execute_campaign
    from studies.run import SerialExecutor
    from studies.run import ResultStore

    camp = Campaign(name="exp", controllers=(ControllerSpec(name="pid"),), scenarios=("low",),
                    parameters=(ParameterRange(name="EI", low=1e6, high=2e6),), draws=3, seed=4, duration=2.0,
                    metrics=("mse", "control_energy"))
    store = ResultStore(tmp_path / "c", config=camp.resolved_config(), plan=camp.chunks(),
                        seeds=camp.seeds, name=camp.name)
    result = execute_campaign(camp, store=store, executor=SerialExecutor())
    table = result.runs
    ds = result_to_dataset(result)
    assert "time" not in ds.sizes  # a campaign in a folder keeps metrics, not time series
    assert ds["mse"].attrs["units"] == "m2" and ds["control_energy"].attrs["units"] == "N2 s"
    assert ds["p_EI"].attrs["units"] == "N m2"
    back = load_netcdf(write_netcdf(ds, tmp_path / "c.nc"))
    np.testing.assert_array_equal(back["mse"].values, table["mse"].to_numpy())
    np.testing.assert_array_equal(back["p_EI"].values, table["p_EI"].to_numpy())
    assert back["seed"].values.tolist() == table["seed"].tolist() and back["seed"].dtype == np.int64
    assert json.loads(back.attrs["provenance"])["config_hash"] == camp.config_hash
    m = loadmat(write_mat(ds, tmp_path / "c.mat"), simplify_cells=True)
    np.testing.assert_array_equal(m["control_energy"], table["control_energy"].to_numpy())
    assert list(m["controller"]) == ["pid"] * 3 and m["units"]["p_EI"] == "N m2"
