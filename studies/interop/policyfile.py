"""Policy files: a trained policy as plain weights and a checked description, never a pickle.

A policy file is two files side by side: a TOML description (what ``crane compare --gains``
and a study file's ``gains_file`` name) and the weights it names, in the
`safetensors <https://huggingface.co/docs/safetensors>`_ format (a JSON header and raw
little-endian arrays: nothing in it is executed or unpickled)::

    format = "ocp-crane-policy-v1"
    name = "ppo"                        # the name in tables
    algorithm = "ppo"                   # what trained it (ppo, sac)
    actions = "normalised"              # the policy's output: a in [-1, 1] (the env's actions)
    weights = "ppo.safetensors"         # a file name in the description's folder
    weights_sha256 = "9c1f..."          # the weights file's SHA-256: an edited file is refused
    config_hash = "3f2a..."             # of the training configuration
    code_version = "0.9.0"

    [architecture]
    hidden = [64, 64]                   # widths of the hidden layers
    activation = "tanh"                 # of the hidden layers: tanh or relu
    squash = "none"                     # of the output: none (clipped to [-1, 1]) or tanh

    [normalisation]                     # observation statistics (VecNormalize's)
    mean = [...]                        # 8 values
    var = [...]                         # 8 values, > 0
    clip = 10.0
    epsilon = 1e-8

    [training]                          # the training configuration (plain values)
    ...

The weights hold ``layer<i>.weight`` (out, in) and ``layer<i>.bias`` (out,) for every hidden
layer and the output layer, float32. A file is untrusted input: the description is read by
the project's one TOML checker with its limits (:func:`~studies.experiment.tomlfile.read_toml`),
every key and value checked, the weights file bounded (:data:`WEIGHTS_LIMIT`), its hash,
tensor names, shapes, dtypes and finiteness checked; every problem is one line naming the
file (:class:`PolicyFileError`). A Stable-Baselines3 ``.zip`` (or any file holding a pickle:
``torch.save`` archives, pickles) is refused unless the caller says it is trusted
(``allow_pickle=True``, ``--allow-pickle`` on the command line): loading one runs its code.
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ocp_crane.batched import matvec_rows

from ..experiment.tomlfile import Checker, TomlFileError, first_line, read_regular, read_toml

__all__ = ["MlpPolicy", "PolicyFileError", "POLICY_FORMAT", "save_policy", "load_policy_file",
           "is_policy_file", "policy_file_spec", "from_sb3"]

#: The ``format`` line of a policy description.
POLICY_FORMAT = "ocp-crane-policy-v1"
#: Largest weights file read [bytes] (a 2 x 256 MLP is 0.3 MB).
WEIGHTS_LIMIT = 64 * 2**20
#: Largest hidden layer and number of hidden layers.
MAX_WIDTH, MAX_LAYERS = 4096, 8
ACTIVATIONS = ("tanh", "relu")
SQUASHES = ("none", "tanh")
N_OBS, N_ACT = 8, 1
_PICKLE_MAGIC = (b"\x80", b"PK\x03\x04")  # a pickle's protocol byte; a zip (SB3 archive, torch.save)

_SCHEMA = {"format": ("str", True), "name": ("str", True), "algorithm": ("str", True), "actions": ("str", True),
           "weights": ("str", True), "weights_sha256": ("str", True), "config_hash": ("str", False),
           "code_version": ("str", False), "architecture": ("table", True), "normalisation": ("table", True),
           "training": ("table", False), "heldout": ("table", False)}
_ARCH = {"hidden": ("any", True), "activation": ("str", True), "squash": ("str", True)}
_NORM = {"mean": ("any", True), "var": ("any", True), "clip": ("float", True), "epsilon": ("float", True)}


class PolicyFileError(TomlFileError):
    """A policy file is invalid or not allowed (one line naming the file and the problem)."""


@dataclass(frozen=True, eq=False)
class MlpPolicy:
    """A feed-forward policy ``observation -> normalised action``, evaluated without torch.

    ``z = clip((o - mean) / sqrt(var + epsilon), -clip, clip)``, then every hidden layer
    ``h = act(W h + b)``, then the output ``a = W h + b`` squashed (``tanh``) or clipped to
    ``[-1, 1]`` (``none``): what Stable-Baselines3's deterministic ``predict`` computes for
    its MLP policies under ``VecNormalize``. The products are the sums of
    :func:`ocp_crane.batched.matvec_rows` in float64 (each product rounded once, summed over the
    input index in order), so a run's action does not depend on its batch (``check_controller``
    demands it bit for bit); for small layers as one ``np.add.accumulate`` over the products
    (:func:`_ordered_matvec`: the same bits, a tenth of the time for one run).

    Parameters
    ----------
    weights : tuple of ndarray
        ``(out, in)`` float32 per layer, the last one the output layer (1 row).
    biases : tuple of ndarray
        ``(out,)`` float32 per layer.
    activation : {"tanh", "relu"}
    squash : {"none", "tanh"}
    obs_mean, obs_var : ndarray, shape (8,)
        Observation statistics (``var > 0``), in the observation's units (and their squares).
    obs_clip : float
        Bound of the normalised observation, > 0.
    epsilon : float
        Added to the variance, >= 0.
    """

    weights: tuple
    biases: tuple
    activation: str = "tanh"
    squash: str = "none"
    obs_mean: np.ndarray = None
    obs_var: np.ndarray = None
    obs_clip: float = 10.0
    epsilon: float = 1e-8

    def __post_init__(self):
        W = tuple(np.asarray(w, dtype=np.float32) for w in self.weights)
        b = tuple(np.asarray(v, dtype=np.float32) for v in self.biases)
        if not 2 <= len(W) <= MAX_LAYERS + 1 or len(b) != len(W):
            raise ValueError(f"MlpPolicy.weights has {len(W)} layers and biases {len(b)}: must be equal, "
                             f"2 to {MAX_LAYERS + 1} (hidden layers and the output)")
        n_in = N_OBS
        for i, (w, v) in enumerate(zip(W, b)):
            n_out = N_ACT if i == len(W) - 1 else (w.shape[0] if w.ndim == 2 else -1)
            if w.shape != (n_out, n_in) or v.shape != (n_out,) or not 1 <= n_out <= MAX_WIDTH:
                raise ValueError(f"MlpPolicy layer {i} has weight {w.shape} and bias {v.shape}: expected "
                                 f"({n_out}, {n_in}) and ({n_out},), widths 1 to {MAX_WIDTH}")
            if not (np.all(np.isfinite(w)) and np.all(np.isfinite(v))):
                raise ValueError(f"MlpPolicy layer {i} is not allowed: its weights must be finite")
            n_in = n_out
        if self.activation not in ACTIVATIONS:
            raise ValueError(f"MlpPolicy.activation = {self.activation!r} is not allowed: must be one of "
                             f"{', '.join(ACTIVATIONS)}")
        if self.squash not in SQUASHES:
            raise ValueError(f"MlpPolicy.squash = {self.squash!r} is not allowed: must be one of {', '.join(SQUASHES)}")
        mean = np.zeros(N_OBS) if self.obs_mean is None else np.asarray(self.obs_mean, dtype=float)
        var = np.ones(N_OBS) if self.obs_var is None else np.asarray(self.obs_var, dtype=float)
        for field, v in (("obs_mean", mean), ("obs_var", var)):
            if v.shape != (N_OBS,) or not np.all(np.isfinite(v)):
                raise ValueError(f"MlpPolicy.{field} has shape {v.shape}: must be {N_OBS} finite values")
        if not np.all(var > 0):
            raise ValueError(f"MlpPolicy.obs_var = {var.tolist()} is not allowed: must be > 0")
        for field, lo in (("obs_clip", 0.0), ("epsilon", None)):
            v = getattr(self, field)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v) and \
                (v > 0 if lo is not None else v >= 0)
            if not ok:
                raise ValueError(f"MlpPolicy.{field} = {v!r} is not allowed: must be finite and "
                                 f"{'> 0' if lo is not None else '>= 0'}")
        for field, value in (("weights", W), ("biases", b), ("obs_mean", mean), ("obs_var", var),
                             ("obs_clip", float(self.obs_clip)), ("epsilon", float(self.epsilon))):
            object.__setattr__(self, field, value)
        object.__setattr__(self, "_scale", np.sqrt(var + self.epsilon))
        object.__setattr__(self, "_W64", tuple(w.astype(float) for w in W))
        object.__setattr__(self, "_b64", tuple(v.astype(float) for v in b))

    @property
    def hidden(self) -> tuple[int, ...]:
        """Widths of the hidden layers."""
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    def normalise(self, observations) -> np.ndarray:
        """Normalised observations (B, 8) float64 of ``observations`` (B, 8)."""
        z = (np.asarray(observations, dtype=float) - self.obs_mean) / self._scale
        return np.clip(z, -self.obs_clip, self.obs_clip)

    def __call__(self, observations) -> np.ndarray:
        """Normalised actions (B,) in [-1, 1] for ``observations`` (B, 8) (or (8,): then (1,))."""
        h = self.normalise(np.atleast_2d(observations))
        last = len(self._W64) - 1
        for i, (W, b) in enumerate(zip(self._W64, self._b64)):
            h = _ordered_matvec(h, W) + b
            if i < last:
                h = np.tanh(h) if self.activation == "tanh" else np.maximum(h, 0.0)
        a = h[:, 0]
        return np.tanh(a) if self.squash == "tanh" else np.clip(a, -1.0, 1.0)

    def tensors(self) -> dict[str, np.ndarray]:
        """The weights as safetensors names them (``layer<i>.weight``, ``layer<i>.bias``)."""
        out = {}
        for i, (w, b) in enumerate(zip(self.weights, self.biases)):
            out[f"layer{i}.weight"], out[f"layer{i}.bias"] = np.ascontiguousarray(w), np.ascontiguousarray(b)
        return out


#: Above this many products (batch x outputs x inputs) a layer goes through matvec_rows' loop.
_ACCUMULATE_LIMIT = 2_000_000


def _ordered_matvec(X, M) -> np.ndarray:
    """:func:`ocp_crane.batched.matvec_rows` (``(B, n) x (m, n) -> (B, m)``), bit for bit: the
    products ``X[b, j] M[i, j]`` each rounded once, then added in order of ``j`` by
    ``np.add.accumulate`` (a running sum, ``r_j = r_(j-1) + p_j``: the loop's additions), in a
    few array operations instead of one per input; large layers take the loop (memory)."""
    B, n = X.shape
    if n == 0 or B * M.shape[0] * n > _ACCUMULATE_LIMIT:
        return matvec_rows(X, M)
    return np.add.accumulate(X[:, None, :] * M[None, :, :], axis=2)[..., -1]


def save_policy(path, policy: MlpPolicy, *, name: str, algorithm: str, training: dict | None = None,
                config_hash: str | None = None, heldout: dict | None = None) -> Path:
    """Write ``policy`` as a description ``path`` (.toml) and its weights beside it (.safetensors).

    Parameters
    ----------
    path : path-like
        The description; the weights are ``<stem>.safetensors`` in the same folder.
    policy : MlpPolicy
    name, algorithm : str
        Name in tables; what trained it.
    training : dict, optional
        The training configuration (plain values: strings, numbers, booleans, arrays, tables).
    config_hash : str, optional
        Its hash.
    heldout : dict, optional
        The held-out judgement recorded at the end of the training (plain values).

    Returns
    -------
    Path
        The description's path.
    """
    from safetensors.numpy import save

    import ocp_crane

    from ..experiment.gainsfile import to_toml

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    weights = path.with_suffix(".safetensors")
    blob = save(policy.tensors())
    tmp = weights.with_name(weights.name + ".tmp")
    tmp.write_bytes(blob)
    tmp.replace(weights)
    top = {"format": POLICY_FORMAT, "name": name, "algorithm": algorithm, "actions": "normalised",
           "weights": weights.name, "weights_sha256": hashlib.sha256(blob).hexdigest(),
           "config_hash": config_hash, "code_version": ocp_crane.__version__}
    tables = {"architecture": {"hidden": list(policy.hidden), "activation": policy.activation,
                               "squash": policy.squash},
              "normalisation": {"mean": [float(v) for v in policy.obs_mean], "var": [float(v) for v in policy.obs_var],
                                "clip": policy.obs_clip, "epsilon": policy.epsilon}}
    if training:
        tables["training"] = dict(training)
    if heldout:
        tables["heldout"] = dict(heldout)
    text = "# A trained policy written by `crane train`: the weights are the .safetensors file named below.\n"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text + to_toml(top, tables))
    tmp.replace(path)
    return path


def _pickled(raw: bytes) -> bool:
    return raw.startswith(_PICKLE_MAGIC)


def is_policy_file(path) -> bool:
    """Whether ``path`` is meant as a policy: a ``.zip`` archive, or a TOML file whose ``format``
    line is :data:`POLICY_FORMAT` (a cheap look; :func:`load_policy_file` checks the rest)."""
    path = Path(path)
    if path.suffix.lower() == ".zip":
        return True
    try:
        head = read_regular(path, 4096)
    except TomlFileError:
        return False
    return _pickled(head) or POLICY_FORMAT.encode() in head


def _floats(ck, where, key, value, n):
    if not (isinstance(value, list) and len(value) == n and
            all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in value)):
        ck.value(where, key, value, f"must be an array of {n} numbers")
    for v in value:
        ck.plain(where, key, v)
    return np.array(value, dtype=float)


def load_policy_file(path, *, allow_pickle: bool = False) -> tuple[MlpPolicy, dict]:
    """Read and check a policy file.

    Parameters
    ----------
    path : path-like
        A policy description (TOML), or with ``allow_pickle`` a Stable-Baselines3 ``.zip``.
    allow_pickle : bool
        Load a Stable-Baselines3 archive (it unpickles Python objects: code of whoever wrote it
        runs here). Without it such a file is refused.

    Returns
    -------
    policy : MlpPolicy
    meta : dict
        ``name``, ``algorithm``, ``config_hash``, ``training``, ... of the description.

    Raises
    ------
    PolicyFileError
        One line: unreadable, bad TOML, an unknown or missing key, a bad value, a weights file
        that is missing, too large, edited (hash), holding a pickle, or with other tensors
        or shapes than the architecture says.
    """
    path = Path(path)
    head = read_regular(path, 16, error=PolicyFileError)
    if path.suffix.lower() == ".zip" or _pickled(head):
        if not allow_pickle:
            raise PolicyFileError(f"{path.name}: holds pickled Python objects (a Stable-Baselines3 archive, "
                                  "torch.save or pickle): loading it runs its code; refused unless you trust the "
                                  "file (--allow-pickle); a policy file from `crane train` is plain weights")
        return _load_sb3(path)
    doc = read_toml(path, error=PolicyFileError, what="a policy description is a page of TOML")
    ck = Checker(path.name, PolicyFileError)
    ck.keys("top level:", doc, _SCHEMA)
    if doc["format"] != POLICY_FORMAT:
        ck.value("top level:", "format", doc["format"], f"must be {POLICY_FORMAT!r}")
    if doc["actions"] != "normalised":
        ck.value("top level:", "actions", doc["actions"], "must be 'normalised' (a in [-1, 1])")
    if not doc["name"] or len(doc["name"]) > 64:
        ck.value("top level:", "name", doc["name"], "must be a name of 1 to 64 characters")
    arch, norm = doc["architecture"], doc["normalisation"]
    ck.keys("[architecture]", arch, _ARCH)
    ck.keys("[normalisation]", norm, _NORM)
    hidden = arch["hidden"]
    if not (isinstance(hidden, list) and 1 <= len(hidden) <= MAX_LAYERS and
            all(isinstance(h, int) and not isinstance(h, bool) and 1 <= h <= MAX_WIDTH for h in hidden)):
        ck.value("[architecture]", "hidden", hidden, f"must be 1 to {MAX_LAYERS} integers in [1, {MAX_WIDTH}]")
    for key, allowed in (("activation", ACTIVATIONS), ("squash", SQUASHES)):
        if arch[key] not in allowed:
            ck.value("[architecture]", key, arch[key], f"must be one of {', '.join(allowed)}")
    mean = _floats(ck, "[normalisation]", "mean", norm["mean"], N_OBS)
    var = _floats(ck, "[normalisation]", "var", norm["var"], N_OBS)
    for table in ("training", "heldout"):
        for key, value in doc.get(table, {}).items():
            ck.plain(f"[{table}]", key, value)
    wname = doc["weights"]
    if not wname or "/" in wname or "\\" in wname or wname in (".", "..") or not wname.endswith(".safetensors"):
        ck.value("top level:", "weights", wname, "must be the name of a .safetensors file in the description's folder")
    raw = read_regular(path.parent / wname, WEIGHTS_LIMIT, error=PolicyFileError)
    if len(raw) > WEIGHTS_LIMIT:
        raise PolicyFileError(f"{path.name}: weights {wname} is larger than {WEIGHTS_LIMIT} bytes")
    if hashlib.sha256(raw).hexdigest() != doc["weights_sha256"]:
        ck.value("top level:", "weights_sha256", doc["weights_sha256"],
                 f"is not the SHA-256 of {wname}: the weights were changed after the description was written")
    if _pickled(raw):
        raise PolicyFileError(f"{path.name}: weights {wname} holds pickled Python objects, not safetensors: refused")
    tensors = _safetensors(path.name, wname, raw)
    n_layers = len(hidden) + 1
    expected = {f"layer{i}.{k}" for i in range(n_layers) for k in ("weight", "bias")}
    if set(tensors) != expected:
        extra, missing = sorted(set(tensors) - expected), sorted(expected - set(tensors))
        raise PolicyFileError(f"{path.name}: weights {wname} hold tensors {sorted(tensors)[:6]}: expected "
                              f"layer0..layer{n_layers - 1} weight and bias for hidden = {hidden}"
                              + (f" (unexpected {extra[:3]})" if extra else "") + (f" (missing {missing[:3]})" if missing else ""))
    for key, t in tensors.items():
        if t.dtype != np.float32:
            raise PolicyFileError(f"{path.name}: weights {wname}: {key} is {t.dtype}: must be float32")
    try:
        policy = MlpPolicy(weights=tuple(tensors[f"layer{i}.weight"] for i in range(n_layers)),
                           biases=tuple(tensors[f"layer{i}.bias"] for i in range(n_layers)),
                           activation=arch["activation"], squash=arch["squash"], obs_mean=mean, obs_var=var,
                           obs_clip=norm["clip"], epsilon=norm["epsilon"])
    except ValueError as exc:
        raise PolicyFileError(f"{path.name}: {first_line(exc)} (hidden = {hidden})") from None
    if policy.hidden != tuple(hidden):
        raise PolicyFileError(f"{path.name}: weights {wname} have hidden widths {list(policy.hidden)}: the "
                              f"description says hidden = {hidden}")
    meta = {k: v for k, v in doc.items() if k not in ("format", "architecture", "normalisation", "weights",
                                                      "weights_sha256")}
    return policy, meta


def _safetensors(source, wname, raw) -> dict:
    from safetensors.numpy import load

    try:
        return load(raw)
    except Exception as exc:  # safetensors raises its own SafetensorError for a bad header
        raise PolicyFileError(f"{source}: weights {wname} are not a safetensors file: {first_line(exc)[:120]}") from None


def from_sb3(model, vec_normalize=None) -> MlpPolicy:
    """The deterministic policy of a Stable-Baselines3 PPO or SAC ``model`` as an :class:`MlpPolicy`.

    Parameters
    ----------
    model : stable_baselines3.PPO or stable_baselines3.SAC
        With the default MLP policy (separate actor network: ``net_arch`` of one activation).
    vec_normalize : stable_baselines3.common.vec_env.VecNormalize, optional
        Its observation statistics (``norm_obs``); without it, none.
    """
    import torch

    pol = model.policy
    if hasattr(pol, "actor") and hasattr(pol.actor, "mu"):  # SAC: latent_pi -> mu -> tanh
        body, head, squash = pol.actor.latent_pi, pol.actor.mu, "tanh"
    else:  # PPO: mlp_extractor.policy_net -> action_net, clipped
        body, head, squash = pol.mlp_extractor.policy_net, pol.action_net, "none"
    layers = [m for m in body if isinstance(m, torch.nn.Linear)] + [head]
    acts = {type(m).__name__ for m in body if not isinstance(m, torch.nn.Linear)}
    if acts - {"Tanh", "ReLU"} or len(acts) > 1:
        raise ValueError(f"from_sb3: activations {sorted(acts)} are not supported: one of Tanh or ReLU")
    activation = "relu" if acts == {"ReLU"} else "tanh"
    mean = var = None
    clip, eps = 10.0, 1e-8
    if vec_normalize is not None and vec_normalize.norm_obs:
        mean, var = vec_normalize.obs_rms.mean, vec_normalize.obs_rms.var
        clip, eps = float(vec_normalize.clip_obs), float(vec_normalize.epsilon)
    with torch.no_grad():
        W = tuple(m.weight.detach().cpu().numpy().astype(np.float32) for m in layers)
        b = tuple(m.bias.detach().cpu().numpy().astype(np.float32) for m in layers)
    return MlpPolicy(weights=W, biases=b, activation=activation, squash=squash, obs_mean=mean, obs_var=var,
                     obs_clip=clip, epsilon=eps)


def _load_sb3(path) -> tuple[MlpPolicy, dict]:
    """A Stable-Baselines3 archive (trusted by the caller): PPO or SAC, whichever loads."""
    try:
        from stable_baselines3 import PPO, SAC
    except ImportError:
        raise PolicyFileError(f"{path.name}: a Stable-Baselines3 archive needs stable-baselines3: "
                              "pip install -e '.[rl]'") from None
    errors = []
    for cls in (PPO, SAC):
        try:
            model = cls.load(path, device="cpu")
        except Exception as exc:  # another algorithm's archive, or not one at all
            errors.append(f"{cls.__name__}: {first_line(exc)[:80]}")
            continue
        return from_sb3(model), {"name": path.stem, "algorithm": cls.__name__.lower()}
    raise PolicyFileError(f"{path.name}: not a PPO or SAC archive ({'; '.join(errors)})")


def policy_file_spec(path, *, label: str | None = None, allow_pickle: bool = False):
    """A :class:`~studies.experiment.specs.ControllerSpec` running the policy of a policy file
    (:func:`~studies.interop.policy.policy_spec`, normalised actions), labelled ``label`` or its name."""
    from .policy import policy_spec

    policy, meta = load_policy_file(path, allow_pickle=allow_pickle)
    return policy_spec(policy, name=label or meta.get("name", "policy"), actions="normalised")
