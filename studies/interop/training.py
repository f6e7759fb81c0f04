"""Training a learned controller: Stable-Baselines3 PPO or SAC on the tuner's training draws, resumable.

``crane train CONFIG.toml`` (:mod:`studies.cli.train`) reads a training file
(:func:`load_train_file`): a ``[train]`` table and the tables a tuning file has for its draws
and objective (``[parameters]``, ``[plant]``, ``[training]``, ``[heldout]``, ``[objective]``,
checked by the tuning file's rules, :mod:`studies.tuning.file`)::

    [train]
    name = "train-tiny"
    algorithm = "ppo"            # ppo or sac
    budget = 480.0               # simulated closed-loop seconds of experience [s]
    seed = 0                     # or seeds = [0, 1, 2]: one training (and policy file) per seed
    hidden = [64, 64]            # the actor's and the critic's hidden layers
    learning_rate = 3e-4
    batch_size = 64              # PPO: minibatch of a rollout; SAC: sampled from the replay buffer
    gamma = 0.99
    normalise_reward = true      # VecNormalize's reward scaling (observations are always normalised)
    checkpoint_every = 1         # rollouts between checkpoints
    evaluate_every = 5           # rollouts between held-out evaluations (the learning curve)
    output = "out/train"         # optional, relative to this file (default results/train/<name>)
    # PPO only
    n_epochs = 10
    gae_lambda = 0.95
    ent_coef = 0.0
    clip_range = 0.2
    log_std_init = -0.5          # initial exploration: std exp(-0.5) of the normalised action
    # SAC only (entropy coefficient tuned automatically, target entropy -1)
    buffer_size = 1000000        # replay buffer [transitions] (at most the planned steps are kept)
    learning_starts = 100        # steps of uniform random actions before the first update
    tau = 0.005                  # soft update of the target critics
    gradient_steps = 1           # updates per environment step of every copy

A key of the other algorithm is an error (one line), not ignored. With ``seeds`` (instead of
``seed``) every seed is a training of its own (:func:`per_seed`: its folder ``seed-<s>`` in the
output folder, its checkpoints, its policy file, its configuration hash: the one of the same file
with ``seed = s``); the learning curve then draws the median and the band (lowest to highest) over
the seeds (:func:`curve_bands`).

How it trains (:func:`train`). Every training draw (scenario x parameter draw x run seed, the
ones :meth:`studies.tuning.Tuning.training_campaign` runs) is one copy of a
:class:`~studies.interop.vector_env.CraneVectorEnv` (normalised actions), always running that
draw; a rollout is one episode of every copy (``n_steps = K``), so a rollout's experience is
``n_draws x duration`` simulated seconds and the budget is a whole number of rollouts. Every
rollout starts from a reset with its own seeds (``torch``, ``numpy`` and ``random`` seeded from
the training seed and the rollout's index), so the state between two rollouts is the
policy's and optimizer's tensors, VecNormalize's statistics and counters: what a checkpoint holds
(``checkpoint-<rollout>.safetensors`` and ``checkpoint.json``, written atomically, plain arrays
and JSON, nothing pickled). A training killed (even by SIGKILL) and started again resumes from
its last checkpoint and ends with the same policy bit for bit (one torch thread, the same
machine), having lost at most the rollouts since that checkpoint. For SAC the replay buffer is part
of that state (its filled rows, in the checkpoint's tensors), and so are the actor's, the critics'
and the entropy coefficient's optimizers (what Stable-Baselines3 itself saves,
``_get_torch_save_params``).

The learning curve is the held-out objective (:class:`studies.tuning.Objective` on the
``[heldout]`` draws inside the parameter box) of the deterministic policy
(:func:`~studies.interop.policyfile.from_sb3`, evaluated as every controller is, through
:class:`~studies.interop.policy.PolicyController`) against the simulated seconds of
experience, before the first rollout and every ``evaluate_every`` rollouts.
"""

from __future__ import annotations

import json
import math
import os
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from ..experiment import Checker, TomlFileError, config_hash, first_line, read_toml, stays_inside

__all__ = ["TrainSettings", "TrainFile", "TrainFileError", "load_train_file", "train", "DrawsVecEnv",
           "heldout_judgement", "TRAIN_ALGORITHMS", "per_seed", "curve_bands"]

#: What ``[train] algorithm`` may name.
TRAIN_ALGORITHMS = ("ppo", "sac")
#: Version of the training procedure (in the configuration hash).
TRAIN_VERSION = 2
#: The ``[train]`` keys of one algorithm only (given for the other: an error).
ONLY_FOR = {"n_epochs": "ppo", "gae_lambda": "ppo", "ent_coef": "ppo", "clip_range": "ppo", "log_std_init": "ppo",
            "buffer_size": "sac", "learning_starts": "sac", "tau": "sac", "gradient_steps": "sac"}
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]{0,63}$")
_TOP = {"train": ("table", True), "parameters": ("table", False), "plant": ("table", False),
        "training": ("table", True), "heldout": ("table", True), "objective": ("table", False)}
_TRAIN = {"name": ("str", True), "algorithm": ("str", False), "budget": ("float", True), "seed": ("int", False),
          "seeds": ("any", False),
          "hidden": ("any", False), "learning_rate": ("float", False), "n_epochs": ("int", False),
          "batch_size": ("int", False), "gamma": ("float", False), "gae_lambda": ("float", False),
          "ent_coef": ("float", False), "clip_range": ("float", False), "log_std_init": ("float", False),
          "normalise_reward": ("bool", False), "checkpoint_every": ("int", False),
          "evaluate_every": ("int", False), "output": ("str", False), "buffer_size": ("int", False),
          "learning_starts": ("int", False), "tau": ("float", False), "gradient_steps": ("int", False)}


class TrainFileError(TomlFileError):
    """A training file is invalid; one line naming file, key, value and what is allowed."""


def _in(cls, name, value, lo, hi, *, integer=False, open_low=False):
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (isinstance(value, int) if integer else True)
    ok = ok and (value > lo if open_low else value >= lo) and value <= hi
    if not ok:
        kind = "an integer" if integer else "a number"
        raise ValueError(f"{cls}.{name} = {value!r} is not allowed: must be {kind} in "
                         f"{'(' if open_low else '['}{lo:g}, {hi:g}]")


@dataclass(frozen=True, kw_only=True)
class TrainSettings:
    """The ``[train]`` table (see the module docstring; the budget in simulated seconds [s])."""

    name: str
    budget: float
    algorithm: str = "ppo"
    seed: int = 0
    seeds: tuple = ()
    hidden: tuple = (64, 64)
    learning_rate: float = 3e-4
    n_epochs: int = 10
    batch_size: int = 64
    gamma: float = 0.99
    gae_lambda: float = 0.95
    ent_coef: float = 0.0
    clip_range: float = 0.2
    log_std_init: float = -0.5
    normalise_reward: bool = True
    checkpoint_every: int = 1
    evaluate_every: int = 5
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    tau: float = 0.005
    gradient_steps: int = 1

    def __post_init__(self):
        if not isinstance(self.name, str) or not _NAME.match(self.name):
            raise ValueError(f"TrainSettings.name = {self.name!r} is not allowed: must be a plain name, up to 64 "
                             "letters, digits and ._+-")
        if self.algorithm not in TRAIN_ALGORITHMS:
            raise ValueError(f"TrainSettings.algorithm = {self.algorithm!r} is not allowed: must be one of "
                             f"{', '.join(TRAIN_ALGORITHMS)}")
        _in("TrainSettings", "budget", self.budget, 0.0, 1e9, open_low=True)
        _in("TrainSettings", "seed", self.seed, 0, 2**32 - 1, integer=True)
        seeds = tuple(self.seeds) if isinstance(self.seeds, (list, tuple)) else None
        if seeds is None or len(seeds) > 64 or len(set(seeds)) != len(seeds) or not all(
                isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= 2**32 - 1 for x in seeds):
            raise ValueError(f"TrainSettings.seeds = {self.seeds!r} is not allowed: must be up to 64 distinct "
                             "integers in [0, 4294967295]")
        if seeds and self.seed != seeds[0]:
            raise ValueError(f"TrainSettings.seed = {self.seed!r} is not allowed with seeds: give one of seed and "
                             "seeds")
        object.__setattr__(self, "seeds", seeds)
        hidden = tuple(self.hidden) if isinstance(self.hidden, (list, tuple)) else None
        if not hidden or len(hidden) > 8 or not all(isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= 4096
                                                    for h in hidden):
            raise ValueError(f"TrainSettings.hidden = {self.hidden!r} is not allowed: must be 1 to 8 integers in "
                             "[1, 4096]")
        object.__setattr__(self, "hidden", hidden)
        _in("TrainSettings", "learning_rate", self.learning_rate, 0.0, 1.0, open_low=True)
        _in("TrainSettings", "n_epochs", self.n_epochs, 1, 1000, integer=True)
        _in("TrainSettings", "batch_size", self.batch_size, 2, 10**6, integer=True)
        _in("TrainSettings", "gamma", self.gamma, 0.0, 1.0)
        _in("TrainSettings", "gae_lambda", self.gae_lambda, 0.0, 1.0)
        _in("TrainSettings", "ent_coef", self.ent_coef, 0.0, 1.0)
        _in("TrainSettings", "clip_range", self.clip_range, 0.0, 1.0, open_low=True)
        _in("TrainSettings", "log_std_init", self.log_std_init, -10.0, 2.0)
        if not isinstance(self.normalise_reward, bool):
            raise ValueError(f"TrainSettings.normalise_reward = {self.normalise_reward!r} is not allowed: must be "
                             "true or false")
        _in("TrainSettings", "checkpoint_every", self.checkpoint_every, 1, 10**6, integer=True)
        _in("TrainSettings", "evaluate_every", self.evaluate_every, 1, 10**6, integer=True)
        _in("TrainSettings", "buffer_size", self.buffer_size, 1, 10**8, integer=True)
        _in("TrainSettings", "learning_starts", self.learning_starts, 0, 10**9, integer=True)
        _in("TrainSettings", "tau", self.tau, 0.0, 1.0, open_low=True)
        _in("TrainSettings", "gradient_steps", self.gradient_steps, 1, 10**4, integer=True)

    def to_config(self) -> dict:
        """Plain values of the keys this algorithm uses (the policy file's ``[training]`` table)."""
        c = {k: v for k, v in asdict(self).items()
             if ONLY_FOR.get(k, self.algorithm) == self.algorithm and k != "seeds"}  # one seed's training
        c["hidden"] = list(self.hidden)
        return c


@dataclass(frozen=True, kw_only=True)
class TrainFile:
    """A validated training file: its settings, the draws and objective (a
    :class:`~studies.tuning.Tuning` with them), where it writes."""

    settings: TrainSettings
    tuning: object
    output: Path
    source: str = ""
    config: dict = field(default_factory=dict)

    @property
    def config_hash(self) -> str:
        """Hash of everything but the budget (a larger budget continues the same training)."""
        return config_hash(self.config)


def load_train_file(path) -> TrainFile:
    """Read and validate a training file (raises :class:`TrainFileError`, one line)."""
    path = Path(path)
    doc = read_toml(path, error=TrainFileError, what="a training file is a page of TOML")
    return parse_train_file(doc, source=path.name, base=path.parent)


def parse_train_file(doc: dict, *, source: str = "<train>", base=".") -> TrainFile:
    """Validate a parsed training document into a :class:`TrainFile`."""
    from ..experiment import default_output
    from ..tuning.file import TuningFileError, parse_tuning_file

    ck = Checker(source, TrainFileError)
    ck.keys("top level:", doc, _TOP)
    tr = doc["train"]
    ck.keys("[train]", tr, _TRAIN)
    kw = {k: v for k, v in tr.items() if k != "output"}
    if "seeds" in kw:
        if "seed" in kw:
            ck.fail("[train]", "seed and seeds are both given: give one (seeds = [..] trains one policy per seed)")
        if not isinstance(kw["seeds"], list) or not kw["seeds"]:
            ck.value("[train]", "seeds", kw["seeds"], "must be a non-empty list of integers")
        kw["seed"] = kw["seeds"][0]
    algorithm = kw.get("algorithm", "ppo")
    for k in kw:
        if ONLY_FOR.get(k, algorithm) != algorithm and algorithm in TRAIN_ALGORITHMS:
            ck.fail("[train]", f"{k} is a {ONLY_FOR[k].upper()} setting: not used by algorithm = {algorithm!r}")
    try:
        settings = TrainSettings(**kw)
    except ValueError as exc:
        ck.fail("[train]", first_line(exc).replace("TrainSettings.", ""))
    # the draws and the objective by the tuning file's rules, on a stand-in tuning
    stand_in = {"tuning": {"name": settings.name, "controllers": ["pid"], "trials": 1},
                **{k: doc[k] for k in ("parameters", "plant", "training", "heldout", "objective") if k in doc}}
    try:
        tuning = parse_tuning_file(stand_in, source=source, base=base).tuning
    except TuningFileError as exc:
        raise TrainFileError(str(exc)) from None
    campaign = tuning.training_campaign()
    K = {campaign.scenario(n).n_periods for n in campaign.scenario_names}
    if len(K) != 1:
        ck.fail("[training]", f"scenarios have {len(K)} durations: give one [training] duration (a rollout is one "
                              "episode of every draw)")
    if "output" in tr:
        out = tr["output"]
        if not stays_inside(out):  # a received file must not write elsewhere (as study and tuning files)
            ck.value("[train]", "output", out, "must stay inside the training file's folder (a relative path "
                                               "without ..); use crane train --output for another place")
        output = Path(os.path.normpath(Path(base) / out))
    else:
        output = default_output("train", settings.name)
    config = {"version": TRAIN_VERSION, "train": {k: v for k, v in settings.to_config().items() if k != "budget"},
              "training": tuning.training.to_config(), "heldout": tuning.heldout.to_config(),
              "objective": tuning.objective.to_config()}
    return TrainFile(settings=settings, tuning=tuning, output=output, source=source, config=config)


def per_seed(tf: TrainFile) -> list[TrainFile]:
    """One :class:`TrainFile` per training seed: ``[tf]`` for a file with one ``seed``; with
    ``seeds``, the file with ``seed = s`` writing into ``<output>/seed-<s>`` for every ``s``."""
    s = tf.settings
    if not s.seeds:
        return [tf]
    from dataclasses import replace

    return [replace(tf, settings=replace(s, seed=x, seeds=()), output=Path(tf.output) / f"seed-{x}",
                    config={**tf.config, "train": {**tf.config["train"], "seed": x}}) for x in s.seeds]


def curve_bands(curve):
    """The learning curve over training seeds: per evaluation, the median and the band.

    Parameters
    ----------
    curve : pandas.DataFrame
        Rows of :func:`train`'s ``curve`` with a ``seed`` column (one training per seed; the same
        evaluation points, as the seeds share the plan).

    Returns
    -------
    pandas.DataFrame
        Per ``simulated_seconds`` [s]: ``median``, ``low`` and ``high`` (the lowest and the highest
        held-out objective over the seeds [-]) and ``seeds`` (how many seeds have that point).
    """
    g = curve.groupby("simulated_seconds", sort=True).heldout_objective
    return (g.agg(median="median", low="min", high="max", seeds="size").reset_index())


# -- the environment Stable-Baselines3 steps ---------------------------------------------------
def _draws(tuning):
    """``[(scenario, run seeds, plants)]`` of the training draws, per scenario."""
    campaign = tuning.training_campaign()
    out = []
    for name in campaign.scenario_names:
        sc = campaign.scenario(name)
        out.append((sc, campaign.run_seeds(name), campaign.draw_params(sc, range(campaign.draws))))
    return out


def DrawsVecEnv(tuning):  # noqa: N802 (a class made on first use: Stable-Baselines3 is imported only here)
    """A Stable-Baselines3 ``VecEnv`` whose copies are the training draws of ``tuning``.

    One :class:`~studies.interop.vector_env.CraneVectorEnv` per training scenario (normalised
    actions), one copy per draw, each always running its draw (its plant and run seed); an
    episode that ends is restarted at once (Stable-Baselines3's autoreset, with
    ``terminal_observation`` and ``TimeLimit.truncated`` in its info).
    """
    return _vec_env_class()(tuning)


_VEC_ENV = None


def _vec_env_class():
    global _VEC_ENV
    if _VEC_ENV is not None:
        return _VEC_ENV
    from stable_baselines3.common.vec_env import VecEnv

    from .vector_env import CraneVectorEnv

    class _DrawsVecEnv(VecEnv):
        def __init__(self, tuning):
            self.parts = []
            for sc, seeds, plants in _draws(tuning):
                venv = CraneVectorEnv(sc, num_envs=len(seeds), actions="normalised", draws=dict(zip(seeds, plants)))
                self.parts.append((venv, list(seeds)))
            first = self.parts[0][0]
            self.n_periods, self.dt = first.source.K, first.source.dt
            self.render_mode = None  # no rendering (set before VecEnv asks for it)
            super().__init__(sum(v.num_envs for v, _ in self.parts), first.single_observation_space,
                             first.single_action_space)
            self._actions = None
            self.step_seconds = 0.0  # wall time inside step_wait (the environments' own cost)

        def reset(self):
            return np.concatenate([v.reset(seed=seeds)[0] for v, seeds in self.parts])

        def step_async(self, actions):
            self._actions = np.asarray(actions, dtype=float).reshape(self.num_envs, 1)

        def step_wait(self):
            t0 = time.perf_counter()
            obs, rews, dones, infos, start = [], [], [], [], 0
            for venv, seeds in self.parts:
                n = venv.num_envs
                o, r, term, trunc, _ = venv.step(self._actions[start:start + n])
                done = term | trunc
                info = [{} for _ in range(n)]
                if done.any():
                    idx = np.flatnonzero(done)
                    for i in idx:
                        info[i] = {"terminal_observation": o[i].copy(),
                                   "TimeLimit.truncated": bool(trunc[i] and not term[i])}
                    o = venv.reset_copies(idx, [seeds[i] for i in idx])
                obs.append(o)
                rews.append(r.astype(np.float32))
                dones.append(done)
                infos += info
                start += n
            self.step_seconds += time.perf_counter() - t0
            return np.concatenate(obs), np.concatenate(rews), np.concatenate(dones), infos

        def close(self):
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name)] * len(self._indices(indices))

        def set_attr(self, attr_name, value, indices=None):
            setattr(self, attr_name, value)

        def env_method(self, method_name, *args, indices=None, **kwargs):
            raise NotImplementedError("the draws' environments have no per-copy methods")

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False] * len(self._indices(indices))

        def _indices(self, indices):
            if indices is None:
                return range(self.num_envs)
            return [indices] if isinstance(indices, int) else list(indices)

        def seed(self, seed=None):
            return [None] * self.num_envs  # the draws fix every copy's run seed

    _VEC_ENV = _DrawsVecEnv
    return _VEC_ENV


# -- held-out judgement -----------------------------------------------------------------------
def heldout_judgement(tuning, policy, name: str, *, metrics=()):
    """The held-out runs of ``policy`` (an :class:`~studies.interop.policyfile.MlpPolicy`) on the
    draws inside the box, and their objective.

    Returns
    -------
    objective : float
        :meth:`studies.tuning.Objective.value` of their summary.
    summary : dict
        :meth:`studies.tuning.Objective.summarize` (means of the metrics, failures).
    runs : pandas.DataFrame
        The campaign's rows.
    """
    from ..run import execute_campaign
    from .policy import policy_spec

    spec = policy_spec(policy, name=name, actions="normalised")
    names = tuple(dict.fromkeys(tuple(tuning.objective.metrics) + tuple(metrics)))
    campaign = tuning.heldout.inside().campaign(f"{tuning.name}-heldout", [spec], names,
                                                information=tuning.information)
    runs = execute_campaign(campaign).runs
    summary = tuning.objective.summarize(runs)
    return tuning.objective.value(summary), summary, runs


# -- checkpoints ------------------------------------------------------------------------------
CHECKPOINT = "checkpoint.json"


def _iteration_seed(seed: int, iteration: int) -> int:
    return int(np.random.SeedSequence([seed, iteration, 0x7A1]).generate_state(1)[0])


def _torch_state(model):
    """``(modules and optimizers, tensors)``: the attribute paths Stable-Baselines3 saves."""
    from stable_baselines3.common.save_util import recursive_getattr

    state_dicts, variables = model._get_torch_save_params()
    return ({name: recursive_getattr(model, name) for name in state_dicts},
            {name: recursive_getattr(model, name) for name in variables})


#: The replay buffer's arrays a checkpoint holds (its filled rows).
_BUFFER = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _state_tensors(model, vecnorm) -> tuple[dict, dict]:
    """Everything a rollout boundary carries: ``(named numpy arrays, plain values for the json)``."""
    import torch

    out, extra = {}, {}
    objects, variables = _torch_state(model)
    for name, obj in objects.items():
        if isinstance(obj, torch.nn.Module):
            out.update({f"module.{name}.{k}": v.detach().cpu().numpy().copy() for k, v in obj.state_dict().items()})
        else:  # an optimizer: its per-parameter state (the hyperparameters are the configuration's)
            for i, st in obj.state_dict()["state"].items():
                for k, v in st.items():
                    out[f"optim.{name}.{i}.{k}"] = np.asarray(v.detach().cpu().numpy() if hasattr(v, "detach")
                                                              else v).copy()
    for name, var in variables.items():
        out[f"var.{name}"] = var.detach().cpu().numpy().copy()
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None:
        rows = buffer.buffer_size if buffer.full else buffer.pos
        out.update({f"buffer.{k}": np.ascontiguousarray(getattr(buffer, k)[:rows]) for k in _BUFFER})
        extra["buffer"] = {"pos": int(buffer.pos), "full": bool(buffer.full)}
    for part in ("obs_rms", "ret_rms"):
        rms = getattr(vecnorm, part)
        out[f"vecnorm.{part}.mean"] = np.asarray(rms.mean, dtype=float).reshape(-1)
        out[f"vecnorm.{part}.var"] = np.asarray(rms.var, dtype=float).reshape(-1)
        out[f"vecnorm.{part}.count"] = np.asarray([rms.count], dtype=float)
    return out, extra


def _load_state(model, vecnorm, tensors: dict, meta: dict) -> None:
    import torch

    objects, variables = _torch_state(model)
    for name, obj in objects.items():
        if isinstance(obj, torch.nn.Module):
            sd = obj.state_dict()
            prefix = f"module.{name}."
            if {prefix + k for k in sd} != {k for k in tensors if k.startswith(prefix)}:
                raise ValueError(f"the checkpoint's {name} tensors are not this configuration's")
            obj.load_state_dict({k: torch.from_numpy(tensors[prefix + k].copy()) for k in sd})
        else:
            opt, state, prefix = obj.state_dict(), {}, f"optim.{name}."
            for key, v in tensors.items():
                if key.startswith(prefix):
                    i, k = key[len(prefix):].split(".", 1)
                    state.setdefault(int(i), {})[k] = torch.from_numpy(v.copy())
            opt["state"] = state
            obj.load_state_dict(opt)
    with torch.no_grad():
        for name, var in variables.items():
            var.copy_(torch.from_numpy(tensors[f"var.{name}"].copy()))
    buffer = getattr(model, "replay_buffer", None)
    if buffer is not None:
        b = meta["buffer"]
        for k in _BUFFER:
            rows = tensors[f"buffer.{k}"]
            getattr(buffer, k)[:len(rows)] = rows
        buffer.pos, buffer.full = int(b["pos"]), bool(b["full"])
    for part in ("obs_rms", "ret_rms"):
        rms = getattr(vecnorm, part)
        shape = np.shape(rms.mean)
        rms.mean = tensors[f"vecnorm.{part}.mean"].reshape(shape).astype(float)
        rms.var = tensors[f"vecnorm.{part}.var"].reshape(shape).astype(float)
        rms.count = float(tensors[f"vecnorm.{part}.count"][0])


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
        fh.flush()
        os.fsync(fh.fileno())
    tmp.replace(path)


def _save_checkpoint(folder: Path, model, vecnorm, meta: dict) -> None:
    import hashlib

    from safetensors.numpy import save

    tensors, extra = _state_tensors(model, vecnorm)
    blob = save(tensors)
    name = f"checkpoint-{meta['iteration']:06d}.safetensors"
    _atomic_write(folder / name, blob)
    meta = {**meta, **extra, "tensors": name, "sha256": hashlib.sha256(blob).hexdigest()}
    _atomic_write(folder / CHECKPOINT, (json.dumps(meta, indent=1) + "\n").encode())
    for old in folder.glob("checkpoint-*.safetensors"):  # the one the json names is the only one kept
        if old.name != name:
            old.unlink(missing_ok=True)


def read_checkpoint(folder: Path, config_hash_: str):
    """``(meta, tensors)`` of the last checkpoint in ``folder``, or None; a checkpoint of another
    configuration or an edited one is an error (one line)."""
    import hashlib

    from safetensors.numpy import load

    from ..experiment import read_regular

    path = folder / CHECKPOINT
    if not path.exists():
        return None
    try:
        meta = json.loads(read_regular(path, 10_000_000, error=TrainFileError).decode())
    except (ValueError, UnicodeDecodeError) as exc:
        raise TrainFileError(f"{path}: not a checkpoint ({first_line(exc)[:100]}): remove the folder to start "
                             "again") from None
    if not isinstance(meta, dict) or meta.get("config_hash") != config_hash_:
        raise TrainFileError(f"{folder}: holds a training of another configuration (config "
                             f"{str(meta.get('config_hash') if isinstance(meta, dict) else None)[:12]}, this one "
                             f"{config_hash_[:12]}): give another output folder")
    name = str(meta.get("tensors", ""))
    if not re.fullmatch(r"checkpoint-[0-9]{6}\.safetensors", name):
        raise TrainFileError(f"{path}: names tensors {name[:60]!r}: not a checkpoint's")
    raw = read_regular(folder / name, 2**31, error=TrainFileError)
    if hashlib.sha256(raw).hexdigest() != meta.get("sha256"):
        raise TrainFileError(f"{folder / name}: is not the checkpoint {CHECKPOINT} names (its hash differs): "
                             "remove the folder to start again")
    return meta, load(raw)


# -- the training loop ------------------------------------------------------------------------
def _model(tf: TrainFile, env, *, fresh_seed: int, timesteps: int):
    from stable_baselines3.common.vec_env import VecNormalize

    s = tf.settings
    vecnorm = VecNormalize(env, norm_obs=True, norm_reward=s.normalise_reward, gamma=s.gamma)
    n_steps = env.n_periods
    common = {"learning_rate": s.learning_rate, "gamma": s.gamma, "seed": fresh_seed, "device": "cpu", "verbose": 0}
    if s.algorithm == "sac":
        from stable_baselines3 import SAC

        # the buffer holds whole rows of every copy: at most the planned steps
        buffer = max(env.num_envs, min(s.buffer_size, timesteps))
        model = SAC("MlpPolicy", vecnorm, buffer_size=buffer, learning_starts=s.learning_starts,
                    batch_size=s.batch_size, tau=s.tau, train_freq=1, gradient_steps=s.gradient_steps,
                    policy_kwargs={"net_arch": {"pi": list(s.hidden), "qf": list(s.hidden)}}, **common)
        return model, vecnorm
    from stable_baselines3 import PPO

    batch = min(s.batch_size, n_steps * env.num_envs)
    model = PPO("MlpPolicy", vecnorm, n_steps=n_steps, batch_size=batch, n_epochs=s.n_epochs,
                gae_lambda=s.gae_lambda, ent_coef=s.ent_coef, clip_range=s.clip_range,
                policy_kwargs={"net_arch": {"pi": list(s.hidden), "vf": list(s.hidden)},
                               "log_std_init": s.log_std_init}, **common)
    return model, vecnorm


def plan(tf: TrainFile) -> dict:
    """The planned training: draws, rollouts, steps and simulated seconds."""
    campaign = tf.tuning.training_campaign()
    n_envs = len(campaign.scenario_names) * campaign.draws
    sc = campaign.scenario(campaign.scenario_names[0])
    per = n_envs * sc.n_periods * sc.dt  # simulated seconds per rollout
    rollouts = max(1, int(round(tf.settings.budget / per)))
    return {"draws": n_envs, "steps_per_rollout": n_envs * sc.n_periods, "rollouts": rollouts,
            "timesteps": rollouts * n_envs * sc.n_periods, "simulated_seconds": rollouts * per,
            "seconds_per_rollout": per}


def train(tf: TrainFile, *, workers: int = 1, progress: bool = True, stop_after: int | None = None,
          log=None) -> dict:
    """Run (or resume) the training of ``tf`` to its budget; returns what it wrote and measured.

    Parameters
    ----------
    tf : TrainFile
    workers : int
        ``torch`` threads (1: bit-reproducible).
    progress : bool
        A tqdm bar on stderr.
    stop_after : int, optional
        Stop after this many rollouts of this call (tests: a training interrupted).
    log : callable, optional
        ``log(line)`` for the lines of the run (default: nothing).

    Returns
    -------
    dict
        ``policy`` (the policy file), ``curve`` (rows), ``plan``, ``rollouts_done``,
        ``steps_per_second`` (environment steps per wall second of this call's rollouts and
        updates, held-out evaluations excluded), ``env_steps_per_second`` (per wall second inside
        the vector environment's steps alone), ``learn_seconds``, ``evaluation_seconds`` and
        ``wall_seconds`` (this call's).
    """
    import torch

    from .policyfile import from_sb3, save_policy

    if tf.settings.seeds:
        raise ValueError(f"train: {tf.settings.name!r} has {len(tf.settings.seeds)} training seeds: train each of "
                         "per_seed(tf)")
    say = log or (lambda line: None)
    torch.set_num_threads(int(workers))
    folder = Path(tf.output)
    folder.mkdir(parents=True, exist_ok=True)
    p = plan(tf)
    s = tf.settings
    env = DrawsVecEnv(tf.tuning)
    model, vecnorm = _model(tf, env, fresh_seed=s.seed, timesteps=p["timesteps"])
    start, curve = 0, []
    ck = read_checkpoint(folder, tf.config_hash)
    if ck is not None:
        meta, tensors = ck
        _load_state(model, vecnorm, tensors, meta)
        start, curve = int(meta["iteration"]), list(meta["curve"])
        model.num_timesteps = int(meta["num_timesteps"])
        model._n_updates = int(meta.get("n_updates", 0))
        say(f"resuming from rollout {start} of {p['rollouts']} ({folder / CHECKPOINT})")

    t_eval = [0.0]

    def evaluate(iteration):
        t0 = time.perf_counter()
        policy = from_sb3(model, vecnorm)
        value, summary, _ = heldout_judgement(tf.tuning, policy, s.name)
        row = {"rollout": iteration, "timesteps": iteration * p["steps_per_rollout"],
               "simulated_seconds": iteration * p["seconds_per_rollout"], "heldout_objective": value,
               **{m: summary[m] for m in tf.tuning.objective.metrics}, "failed": summary["failed"]}
        curve.append(row)
        t_eval[0] += time.perf_counter() - t0
        say(f"rollout {iteration}: held-out objective {value:.6g}")

    t0 = time.perf_counter()
    if not curve:
        evaluate(0)
    from tqdm import tqdm

    bar = tqdm(total=p["rollouts"], initial=start, unit="rollout", disable=not progress, desc=s.name,
               dynamic_ncols=True)
    steps, done_here, t_learn = 0, 0, 0.0
    vecnorm.training = True
    for it in range(start, p["rollouts"]):
        if stop_after is not None and done_here >= stop_after:
            break
        model.set_random_seed(_iteration_seed(s.seed, it))  # random, numpy, torch, the action space (SAC's warm-up)
        model._last_obs = None  # every rollout starts from a reset: episodes align with rollouts
        t1 = time.perf_counter()
        model.learn(total_timesteps=p["steps_per_rollout"], reset_num_timesteps=False)
        t_learn += time.perf_counter() - t1
        steps += p["steps_per_rollout"]
        done_here += 1
        n = it + 1
        if n % s.evaluate_every == 0 or n == p["rollouts"]:
            vecnorm.training = False
            evaluate(n)
            vecnorm.training = True
        if n % s.checkpoint_every == 0 or n == p["rollouts"]:
            _save_checkpoint(folder, model, vecnorm, {"config_hash": tf.config_hash, "iteration": n,
                                                      "num_timesteps": int(model.num_timesteps),
                                                      "n_updates": int(model._n_updates), "curve": curve})
        bar.update(1)
        bar.set_postfix(heldout=f"{curve[-1]['heldout_objective']:.4g}")
    bar.close()
    wall = time.perf_counter() - t0
    finished = not (stop_after is not None and done_here >= stop_after and start + done_here < p["rollouts"])
    out = {"plan": p, "curve": curve, "rollouts_done": start + done_here, "wall_seconds": wall,
           "learn_seconds": t_learn, "evaluation_seconds": t_eval[0], "finished": finished,
           "steps_per_second": steps / t_learn if t_learn > 0 else float("nan"),
           "env_steps_per_second": steps / env.step_seconds if env.step_seconds > 0 else float("nan")}
    if finished:
        policy = from_sb3(model, vecnorm)
        last = curve[-1]
        out["policy"] = save_policy(folder / "policy.toml", policy, name=s.name, algorithm=s.algorithm,
                                    training={**s.to_config(), "draws": p["draws"], "rollouts": p["rollouts"],
                                              "timesteps": p["timesteps"],
                                              "simulated_seconds": p["simulated_seconds"]},
                                    config_hash=tf.config_hash,
                                    heldout={"objective": last["heldout_objective"],
                                             "simulated_seconds": last["simulated_seconds"]})
        out["mlp"] = policy
    return out
