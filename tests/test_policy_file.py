"""Policy files are untrusted input: plain weights (safetensors) and a checked TOML description,
nothing unpickled without --allow-pickle; a saved policy reloads bit for bit and gives the same
closed loop; a tampered description is one line, exit 2; a policy file works in `crane compare --gains`."""

from __future__ import annotations

import hashlib
import pickle
import re

import numpy as np
import pytest

pytest.importorskip("safetensors")

from controllers import check_controller  # noqa: E402
from studies import get_scenario, run_study  # noqa: E402
from studies.cli import main  # noqa: E402
from studies.interop import PolicyController, policy_spec  # noqa: E402
from studies.interop.policyfile import (MlpPolicy, PolicyFileError, is_policy_file,  # noqa: E402
                                        load_policy_file, policy_file_spec, save_policy)


def _random_policy(seed=0, hidden=(16, 16), activation="tanh", squash="none"):
    rng = np.random.default_rng(seed)
    dims = (8,) + hidden + (1,)
    W = tuple((0.6 * rng.standard_normal((dims[i + 1], dims[i]))).astype(np.float32) for i in range(len(dims) - 1))
    b = tuple((0.1 * rng.standard_normal(dims[i + 1])).astype(np.float32) for i in range(len(dims) - 1))
    return MlpPolicy(weights=W, biases=b, activation=activation, squash=squash,
                     obs_mean=0.1 * rng.standard_normal(8), obs_var=rng.uniform(0.2, 2.0, 8))


@pytest.fixture
def saved(tmp_path):
    policy = _random_policy()
    path = save_policy(tmp_path / "agent.toml", policy, name="agent", algorithm="ppo",
                       training={"timesteps": 4096, "scenarios": ["none-v1"], "seed": 0}, config_hash="0" * 64)
    return policy, path


def test_the_forward_pass_is_the_documented_closed_form():
    p = _random_policy(1, hidden=(5,), activation="relu", squash="tanh")
    obs = np.random.default_rng(2).standard_normal((3, 8)).astype(np.float32)
    z = np.clip((obs.astype(float) - p.obs_mean) / np.sqrt(p.obs_var + p.epsilon), -10, 10)
    h = np.maximum(z @ p.weights[0].astype(float).T + p.biases[0], 0.0)
    expected = np.tanh(h @ p.weights[1].astype(float).T + p.biases[1])[:, 0]
    np.testing.assert_allclose(p(obs), expected, rtol=1e-14, atol=1e-15)
    with pytest.raises(ValueError, match="MlpPolicy.obs_var"):
        MlpPolicy(weights=p.weights, biases=p.biases, obs_var=np.zeros(8))
    with pytest.raises(ValueError, match="layer 1"):
        MlpPolicy(weights=(p.weights[0], np.zeros((2, 5), np.float32)), biases=p.biases)


def test_the_fast_layer_product_is_matvec_rows_bit_for_bit():
    from ocp_crane.batched import matvec_rows
    from studies.interop import policyfile

    rng = np.random.default_rng(3)
    for B, m, n in ((1, 32, 8), (7, 64, 32), (40, 1, 64), (3, 5, 1)):
        X = rng.standard_normal((B, n)) * 10.0 ** rng.uniform(-4, 4, (B, n))
        M = rng.standard_normal((m, n)) * 10.0 ** rng.uniform(-2, 2, (m, n))
        assert policyfile._ordered_matvec(X, M).tobytes() == matvec_rows(X, M).tobytes(), (B, m, n)


def test_a_saved_policy_reloads_bit_identically_and_gives_the_same_closed_loop(saved):
    policy, path = saved
    assert is_policy_file(path) and (path.parent / "agent.safetensors").is_file()
    loaded, meta = load_policy_file(path)
    assert meta["name"] == "agent" and meta["training"]["timesteps"] == 4096 and meta["config_hash"] == "0" * 64
    for a, b in zip(policy.weights + policy.biases, loaded.weights + loaded.biases):
        assert a.dtype == b.dtype == np.float32 and np.array_equal(a, b)
    assert np.array_equal(policy.obs_mean, loaded.obs_mean) and np.array_equal(policy.obs_var, loaded.obs_var)
    obs = np.random.default_rng(3).standard_normal((50, 8)).astype(np.float32)
    assert np.array_equal(policy(obs), loaded(obs))
    sc = get_scenario("low").with_(duration=6.0, name="low-short-v1")
    study = run_study([policy_spec(policy, name="saved", actions="normalised"), policy_file_spec(path)], [sc],
                      n_seeds=2)
    for draw in range(2):
        a = study.select(controller="saved", draw=draw)[0]
        b = study.select(controller="agent", draw=draw)[0]
        assert np.array_equal(a.states, b.states) and np.array_equal(a.inputs, b.inputs)
        assert a.status == "ok"


def test_a_policy_controller_passes_check_controller():
    for squash in ("none", "tanh"):
        policy = _random_policy(4, hidden=(32, 32), squash=squash)
        check_controller(lambda: PolicyController(policy, actions="normalised", name="mlp"), batch_size=21)


def _one_line_exit_2(capsys, argv):
    code = main(argv)
    err = capsys.readouterr().err.strip()
    assert code == 2 and len(err.splitlines()) == 1, err
    return err


def _rewrite(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


@pytest.mark.parametrize("old, new, message", [
    ("hidden = [16, 16]", "hidden = [16, 8]", r"hidden widths \[16, 16\].*hidden = \[16, 8\]|layer 1 has weight"),
    ("hidden = [16, 16]", "hidden = [16]", r"expected layer0..layer1"),
    ("squash = \"none\"", "squash = \"none\"\ndropout = 0.1", r"\[architecture\] unknown key 'dropout'"),
    ("algorithm = \"ppo\"", "algorithm = \"ppo\"\nloader = \"os:system\"", r"top level: unknown key 'loader'"),
    ("clip = 10.0", "clip = -1.0", r"MlpPolicy.obs_clip = -1.0"),
    ("weights = \"agent.safetensors\"", "weights = \"../agent.safetensors\"", r"weights = \"../agent.safetensors\""),
    ("mean = [", "mean = [1.0, ", r"mean = .* must be an array of 8 numbers"),
])
def test_a_tampered_description_is_one_line_exit_2(saved, capsys, old, new, message):
    _, path = saved
    _rewrite(path, old, new)
    with pytest.raises(PolicyFileError, match=message):
        load_policy_file(path)
    err = _one_line_exit_2(capsys, ["compare", "--gains", str(path), "--controllers", "pid", "--quiet"])
    assert err.startswith("crane compare: error: agent.toml:") and re.search(message, err), err


def test_edited_weights_and_pickles_are_refused(saved, tmp_path, capsys):
    _, path = saved
    weights = path.parent / "agent.safetensors"
    blob = bytearray(weights.read_bytes())
    blob[-1] ^= 1
    weights.write_bytes(bytes(blob))
    with pytest.raises(PolicyFileError, match="weights_sha256 .* the weights were changed"):
        load_policy_file(path)
    # a pickle in place of the weights, with a matching hash: still refused, never unpickled
    evil = pickle.dumps({"layer0.weight": np.zeros((16, 8), np.float32)})
    weights.write_bytes(evil)
    _rewrite(path, path.read_text().split('weights_sha256 = "')[1][:64], hashlib.sha256(evil).hexdigest())
    with pytest.raises(PolicyFileError, match="holds pickled Python objects, not safetensors"):
        load_policy_file(path)
    # a pickle (or SB3/torch zip) given as the policy file: refused without the flag, one line, exit 2
    (tmp_path / "model.zip").write_bytes(b"PK\x03\x04" + b"\0" * 60)
    (tmp_path / "model.pkl").write_bytes(evil)
    for name in ("model.zip", "model.pkl"):
        assert is_policy_file(tmp_path / name)
        with pytest.raises(PolicyFileError, match="--allow-pickle"):
            load_policy_file(tmp_path / name)
        err = _one_line_exit_2(capsys, ["compare", "--gains", str(tmp_path / name), "--controllers", "pid"])
        assert "refused unless you trust the file (--allow-pickle)" in err


@pytest.mark.slow  # importing Stable-Baselines3 and building a PPO: ~10 s (the refusal is tested above without it)
def test_an_sb3_archive_loads_only_with_the_flag_and_matches_sb3s_actions(tmp_path):
    sb3 = pytest.importorskip("stable_baselines3")
    import torch

    from studies.interop import CraneEnv

    torch.set_num_threads(1)
    env = CraneEnv("none", actions="normalised")
    model = sb3.PPO("MlpPolicy", env, seed=0, n_steps=64, batch_size=32, n_epochs=1, device="cpu",
                    policy_kwargs={"net_arch": [8, 8]})
    model.save(tmp_path / "ppo.zip")
    with pytest.raises(PolicyFileError, match="refused unless you trust"):
        load_policy_file(tmp_path / "ppo.zip")
    policy, meta = load_policy_file(tmp_path / "ppo.zip", allow_pickle=True)
    assert meta["algorithm"] == "ppo" and policy.hidden == (8, 8)
    obs = np.stack([env.observation_space.sample() for _ in range(20)]) * np.float32(0.01)
    expected, _ = model.predict(obs, deterministic=True)  # torch float32: the same to float32 rounding
    np.testing.assert_allclose(policy(obs), expected[:, 0], rtol=0, atol=1e-5)


def test_a_policy_file_in_crane_compare(saved, tmp_path, capsys):
    _, path = saved
    out = tmp_path / "cmp"
    code = main(["compare", "--gains", str(path), "--controllers", "pid", "--scenarios", "none", "--seeds", "1",
                 "--duration", "3", "--out", str(out), "--quiet", "--no-figures", "--no-timeseries"])
    text = capsys.readouterr().out
    assert code == 0 and "agent" in text
    assert "agent" in (out / "comparison.csv").read_text()
