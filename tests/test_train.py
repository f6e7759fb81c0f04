"""crane train: a short PPO run improves the held-out objective over the untrained policy,
deterministically (fixed seed, one thread); a training interrupted (stopped, or killed with SIGKILL)
and restarted ends with the planned steps and the same policy bit for bit; the policy file it writes
reloads and runs in crane compare."""

from __future__ import annotations

import json
import re
import os
import signal
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import pytest

pytest.importorskip("stable_baselines3")
pytest.importorskip("safetensors")

from studies.interop.policyfile import load_policy_file  # noqa: E402
from studies.interop.training import (CHECKPOINT, TrainFileError, load_train_file,  # noqa: E402
                                      parse_train_file, plan, read_checkpoint, train)

ROOT = Path(__file__).resolve().parent.parent
TINY = ROOT / "examples" / "train_tiny.toml"
BUDGET = 64.0  # 4 rollouts of 16 simulated seconds: 640 steps


def _tiny(tmp_path, name, budget=BUDGET, evaluate_every=2):
    tf = load_train_file(TINY)
    settings = replace(tf.settings, budget=budget, evaluate_every=evaluate_every)
    return replace(tf, settings=settings, output=tmp_path / name)


@pytest.fixture(scope="module")
def uninterrupted(tmp_path_factory):
    tf = _tiny(tmp_path_factory.mktemp("train"), "whole")
    return tf, train(tf, progress=False)


def test_a_short_ppo_run_improves_the_heldout_objective(uninterrupted):
    tf, out = uninterrupted
    p = plan(tf)
    assert p["rollouts"] == 4 and p["timesteps"] == 4 * 4 * 40 and out["finished"]
    curve = out["curve"]
    assert [r["rollout"] for r in curve] == [0, 2, 4]
    assert curve[-1]["heldout_objective"] < 0.8 * curve[0]["heldout_objective"], curve
    assert all(r["failed"] == 0 for r in curve)
    policy, meta = load_policy_file(out["policy"])
    assert meta["config_hash"] == tf.config_hash and meta["training"]["timesteps"] == p["timesteps"]
    assert meta["heldout"]["objective"] == curve[-1]["heldout_objective"]


def _weights(out):
    return (Path(out["policy"]).with_suffix(".safetensors")).read_bytes()


def test_stopped_and_resumed_equals_uninterrupted_bit_for_bit(uninterrupted, tmp_path):
    _, whole = uninterrupted
    tf = _tiny(tmp_path, "resumed")
    part = train(tf, progress=False, stop_after=3)
    assert not part["finished"] and "policy" not in part
    meta, _ = read_checkpoint(tf.output, tf.config_hash)
    assert meta["iteration"] == 3
    rest = train(tf, progress=False)
    assert rest["rollouts_done"] == 4 and rest["finished"]
    assert _weights(rest) == _weights(whole)  # the same policy, bit for bit (and so the same judgement)
    assert rest["curve"] == whole["curve"]
    # another configuration in the same folder is refused, and an edited checkpoint too
    other = replace(tf, settings=replace(tf.settings, learning_rate=5e-4), config={**tf.config, "x": 1})
    with pytest.raises(TrainFileError, match="another configuration"):
        train(other, progress=False)
    tensors = tf.output / json.loads((tf.output / CHECKPOINT).read_text())["tensors"]
    tensors.write_bytes(tensors.read_bytes()[:-1] + b"\0")
    with pytest.raises(TrainFileError, match="hash differs"):
        read_checkpoint(tf.output, tf.config_hash)


def test_a_bad_training_file_is_one_line_exit_2(tmp_path, capsys):
    from studies.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.read_text().replace('algorithm = "ppo"', 'algorithm = "a2c"'))
    assert main(["train", str(bad), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == "crane train: error: bad.toml: [train] algorithm = 'a2c' is not allowed: must be one of ppo, sac", err
    bad.write_text(TINY.read_text().replace("draws = 4", "draws = 0"))
    assert main(["train", str(bad), "--check"]) == 2
    assert "[training] draws = 0" in capsys.readouterr().err
    assert main(["train", str(TINY), "--check", "--output", str(tmp_path / "o")]) == 0
    assert "6400 steps, 640 simulated closed-loop seconds" in capsys.readouterr().out
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("output", ["../elsewhere", "/tmp/elsewhere", "~/elsewhere", "a/../../b"])
def test_a_training_files_output_stays_inside_its_folder(tmp_path, output):
    # a file you receive must not write elsewhere: the rule of study and tuning files
    text = TINY.read_text().replace("[train]\n", f"[train]\noutput = {output!r}\n", 1)
    assert f"output = {output!r}" in text
    (tmp_path / "t.toml").write_text(text)
    with pytest.raises(TrainFileError, match="must stay inside the training file's folder"):
        load_train_file(tmp_path / "t.toml")
    (tmp_path / "t.toml").write_text(TINY.read_text().replace("[train]\n", "[train]\noutput = 'out/x'\n", 1))
    assert load_train_file(tmp_path / "t.toml").output == tmp_path / "out" / "x"


@pytest.mark.parametrize("path", sorted((ROOT / "examples").glob("train_*.toml")), ids=lambda p: p.name)
def test_the_example_training_files_validate(path):
    tf = load_train_file(path)
    assert plan(tf)["simulated_seconds"] == pytest.approx(tf.settings.budget, rel=0.05)


def _tiny_sac(folder, budget=32.0):
    """The tiny file with SAC (its PPO-only keys dropped): 2 rollouts of 160 steps."""
    import tomllib

    doc = tomllib.loads(TINY.read_text())
    for k in ("n_epochs", "log_std_init"):
        doc["train"].pop(k)
    doc["train"].update(algorithm="sac", budget=budget, evaluate_every=2, learning_starts=100, batch_size=32)
    return replace(parse_train_file(doc, source="sac.toml", base=ROOT / "examples"), output=folder)


def test_sac_trains_and_resumes_bit_for_bit_with_its_replay_buffer(tmp_path):
    whole = train(_tiny_sac(tmp_path / "whole"), progress=False)
    assert whole["finished"] and [r["rollout"] for r in whole["curve"]] == [0, 2]
    policy, meta = load_policy_file(whole["policy"])
    assert meta["algorithm"] == "sac" and policy.squash == "tanh" and "n_epochs" not in meta["training"]
    assert all(r["failed"] == 0 for r in whole["curve"])
    tf = _tiny_sac(tmp_path / "resumed")
    train(tf, progress=False, stop_after=1)
    ck, tensors = read_checkpoint(tf.output, tf.config_hash)
    assert ck["buffer"] == {"pos": 40, "full": False} and tensors["buffer.observations"].shape == (40, 4, 8)
    rest = train(tf, progress=False)  # the second rollout samples the first one's transitions
    assert _weights(rest) == _weights(whole) and rest["curve"] == whole["curve"]


def test_a_key_of_the_other_algorithm_is_one_line(tmp_path, capsys):
    from studies.cli import main

    bad = tmp_path / "bad.toml"
    bad.write_text(TINY.read_text().replace('algorithm = "ppo"', 'algorithm = "sac"'))
    assert main(["train", str(bad), "--check"]) == 2
    err = capsys.readouterr().err.strip()
    assert err == ("crane train: error: bad.toml: [train] n_epochs is a PPO setting: not used by "
                   "algorithm = 'sac'"), err


@pytest.mark.slow  # two crane processes (imports, compile cache) and a full tiny training: ~1 min
def test_killed_with_sigkill_and_restarted_ends_with_the_same_policy(uninterrupted, tmp_path):
    _, whole = uninterrupted
    cfg = tmp_path / "tiny.toml"
    cfg.write_text(TINY.read_text().replace("budget = 640.0", f"budget = {BUDGET}")
                   .replace("evaluate_every = 10", "evaluate_every = 2"))
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "studies.cli", "train", str(cfg), "--output", str(out), "--quiet", "--no-figures"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:
        ck = out / CHECKPOINT
        if ck.exists() and json.loads(ck.read_text())["iteration"] >= 2:
            break
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    meta = json.loads((out / CHECKPOINT).read_text())
    assert 2 <= meta["iteration"] < 4, meta["iteration"]  # killed mid-training, its checkpoint intact
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert (out / "policy.safetensors").read_bytes() == _weights(whole)
    assert json.loads((out / CHECKPOINT).read_text())["iteration"] == 4


# -- training seeds as bands, deadline misses, both information settings ----------------------
def _two_seeds_doc():
    """The tiny file with seeds = [0, 1] (and nothing else changed)."""
    import tomllib

    doc = tomllib.loads(TINY.read_text())
    doc["train"].pop("seed")
    doc["train"].update(seeds=[0, 1])
    return doc


def test_seeds_give_one_training_per_seed_with_the_one_seed_files_hash():
    from studies.interop.training import per_seed

    tf = parse_train_file(_two_seeds_doc(), source="t.toml", base=ROOT / "examples")
    runs = per_seed(tf)
    assert [r.settings.seed for r in runs] == [0, 1] and all(not r.settings.seeds for r in runs)
    assert [r.output for r in runs] == [tf.output / "seed-0", tf.output / "seed-1"]
    # seed 0's training is the one of the shipped one-seed file (the same hash: the same checkpoints and policy)
    assert runs[0].config_hash == load_train_file(TINY).config_hash == (
        "79c25bb6e7f0065c702a3578c78ced6673840558d9a618454f69f7b1f2f88151")
    assert runs[1].config_hash != runs[0].config_hash
    assert per_seed(load_train_file(TINY)) == [load_train_file(TINY)]
    with pytest.raises(ValueError, match="train each of per_seed"):
        train(tf, progress=False)
    for bad, msg in (({"seed": 0}, "seed and seeds are both given"), ({"seeds": []}, "seeds = [] is not allowed"),
                     ({"seeds": [1, 1]}, "seeds = [1, 1] is not allowed: must be up to 64 distinct")):
        doc = _two_seeds_doc()
        doc["train"].update(bad)
        with pytest.raises(TrainFileError, match=re.escape(msg)):
            parse_train_file(doc, source="t.toml")


def test_the_curve_bands_are_the_median_lowest_and_highest_over_seeds():
    import pandas as pd

    from studies.interop.training import curve_bands

    curve = pd.DataFrame({"seed": [0, 0, 1, 1, 2, 2], "simulated_seconds": [0.0, 16.0] * 3,
                          "heldout_objective": [3.0, 1.0, 5.0, 2.0, 4.0, 0.5]})
    b = curve_bands(curve)
    assert b.simulated_seconds.tolist() == [0.0, 16.0] and b.seeds.tolist() == [3, 3]
    assert b["median"].tolist() == [4.0, 1.0] and b.low.tolist() == [3.0, 0.5] and b.high.tolist() == [5.0, 2.0]


def test_crane_train_with_two_seeds_sample_by_sample_writes_bands_and_deadline_misses(tmp_path, capsys):
    import pandas as pd

    from studies.cli import main

    cfg = tmp_path / "two.toml"
    cfg.write_text(TINY.read_text().replace("seed = 0\n", "seeds = [0, 1]\n").replace("budget = 640.0", "budget = 16.0")
                   .replace("evaluate_every = 10", "evaluate_every = 1"))
    assert main(["train", str(cfg), "--output", str(tmp_path / "o"), "--quiet", "--information", "sample"]) == 0
    text = capsys.readouterr().out
    assert "2 training seeds [0, 1], one training each" in text and "over the 2 seeds: final held-out" in text
    out = tmp_path / "o"
    curve, heldout = pd.read_csv(out / "curve.csv"), pd.read_csv(out / "heldout.csv")
    assert sorted(curve.seed.unique()) == [0, 1] and curve.groupby("seed").size().tolist() == [2, 2]
    assert (out / "learning_curve.png").stat().st_size > 0
    for s in (0, 1):
        assert load_policy_file(out / f"seed-{s}" / "policy.toml")[1]["training"]["seed"] == s
        assert pd.read_csv(out / f"seed-{s}" / "curve.csv").heldout_objective.tolist() == \
            curve[curve.seed == s].heldout_objective.tolist()
    assert set(heldout.information) == {"sample"} and sorted(heldout.seed.unique()) == [0, 1]
    # a deadline miss is a step whose compute time exceeds dt: a run misses iff its slowest step does
    dt = load_train_file(TINY).tuning.training_campaign().scenario("none").dt
    assert heldout.deadline_miss_fraction.between(0.0, 1.0).all()
    assert ((heldout.deadline_miss_fraction > 0) == (heldout.compute_time_max > dt)).all()


def test_a_policy_is_judged_the_same_in_both_information_settings_a_previewing_controller_not(uninterrupted):
    from studies.interop.policy import policy_spec
    from studies.interop.trainpage import heldout_comparison

    tf, out = uninterrupted
    spec = policy_spec(out["mlp"], name="agent", actions="normalised")
    # the reference switches at 9 s (a constant one gives a previewing controller nothing to see ahead)
    tuning = replace(tf.tuning, heldout=replace(tf.tuning.heldout, scenarios=("switch-none",), duration=12.0))
    tables = {i: heldout_comparison(replace(tuning, information=i), [spec, "lq-preview"])[0].set_index(
        ["controller", "scenario"]) for i in ("preview", "sample")}
    p, s = tables["preview"], tables["sample"]
    assert set(p.information) == {"preview"} and set(s.information) == {"sample"}
    assert (p.loc["agent", "mse"] == s.loc["agent", "mse"]).all()  # bit for bit: it sees the current sample only
    assert (p.loc["agent", "objective"] == s.loc["agent", "objective"]).all()
    assert (p.loc["lq-preview", "mse"] != s.loc["lq-preview", "mse"]).all()
    assert p.deadline_miss_fraction.between(0.0, 1.0).all()
