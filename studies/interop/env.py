"""A Gymnasium environment on the compiled plant of a scenario.

:class:`CraneEnv` is one closed-loop run of a :class:`~studies.experiment.scenarios.Scenario` with the
controller left out: the agent chooses the trolley force every period ``dt``. Everything
else is the scenario's, through the same objects :func:`~studies.run.simulation.closed_loop`
uses: the compiled plant (:func:`studies.run.batch.plant_for`), the disturbance
(:meth:`Scenario.forcing`), the reference (:meth:`Scenario.reference_array`), the initial
state, the sensor noise (:func:`~studies.run.simulation.measurement_rng`). Stepping it with a
shipped controller's actions reproduces ``closed_loop`` for the same scenario and seed.

==============  ===============================================================================
observation     ``[x, x', w(L), w_t(L), w_y(L)]`` measured (with the scenario's sensor noise),
                then ``[x_d, x_d', x_d'']``: shape (8,), float32, units
                m, m/s, m, m/s, -, m, m/s, m/s² (:data:`OBSERVATION_LABELS`), in finite bounds
                (:meth:`EpisodeSource.observation_bounds`): the trolley within the validity
                envelope's track, the tip within its ``|w(L)| <= w_max``, the other measurements
                within what the plant's :class:`~ocp_crane.StateEnvelope` allows (``sum_j |C_ij|
                limit_j``), each widened by 8 noise standard deviations, the reference within its
                own range (a constant entry within +-1); a noisy value beyond is clipped. ``info["observation_exact"]`` is the
                unrounded float64 observation (what ``closed_loop`` gives a controller)
action          ``actions="force"`` (default): the trolley force ``u`` [N], shape (1,), float64, in
                ``[u_min, u_max]`` of the scenario; ``actions="normalised"``: ``a`` in ``[-1, 1]``,
                float32, the force ``u = c + h a`` with ``c = (u_max + u_min) / 2`` and
                ``h = (u_max - u_min) / 2`` (``u = u_max a`` for symmetric bounds).
                Actions outside are clipped, like a controller's
reward          ``-(w_e (e_{k+1}^2 + [k = 0] e_0^2) / (K + 1) + w_u dt u_k^2)`` for the step from
                ``t_k`` to ``t_{k+1}``, ``e = x - x_d`` the true tracking error: over a whole
                episode the rewards sum to ``-(w_e mse + w_u control_energy)``, the metrics
                :func:`studies.metrics.mse` and :func:`studies.metrics.control_energy` of the same
                run (:class:`RewardWeights`). Its two terms are ``info["reward_tracking"]`` and
                ``info["reward_effort"]`` (their sum is the reward, bit for bit)
terminated      the state left the scenario's validity envelope
                (:class:`~studies.experiment.envelope.ValidityEnvelope`, the one a study marks
                invalid runs by) or the plant diverged; the state is then held at its last valid
                value and ``info["status"]`` says why
truncated       the scenario's duration is reached (``K = duration / dt`` steps, the registered
                ``max_episode_steps``)
==============  ===============================================================================

``reset(seed=s)`` starts the run with run seed ``s`` (the seed a study gives
``closed_loop``): the disturbance noise, the sensor noise and, if ``parameters`` are given,
the plant parameters are functions of it. ``reset()`` without a seed draws the next run
seed from the environment's generator, so a sequence of resets after ``reset(seed=s)`` is
reproducible. ``info`` carries ``time`` [s], ``run_seed``, ``status``, ``observation_exact``,
the step's reward terms ``reward_tracking`` and ``reward_effort``, the episode's constraint
violations so far (``input_at_bound``: steps whose force was at ``u_min`` or ``u_max`` after
clipping; ``tip_beyond_envelope``: steps that ended with ``|w(L)| > w_max``, which also
terminate the episode) and, after a reset, the plant parameters ``params``.

The registered ids (:data:`ENV_IDS`) are made by ``gymnasium.make`` after
``import studies.interop`` (or directly as ``gymnasium.make("studies.interop:OcpCrane/Track-v0")``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from ocp_crane import SimulationDiverged
from ocp_crane.batched import matvec_rows

from ..experiment.envelope import ValidityEnvelope
from .conventions import ACTION_KINDS, force_from_normalised, observation_bounds, to_observation32
from ..experiment.scenarios import SCENARIOS, Scenario, get_scenario
from ..run.batch import plant_for
from ..run.simulation import measurement_rng

__all__ = ["CraneEnv", "RewardWeights", "OBSERVATION_LABELS", "ENV_IDS", "ACTION_KINDS",
           "PARAMETER_STREAM", "register_envs", "env_id", "observation_bounds", "to_observation32",
           "force_from_normalised"]  # the last three from .conventions (no Gymnasium needed there)

#: Observation entries, in order: the five measurements, then the reference.
OBSERVATION_LABELS = ("x", "x_dot", "w_tip", "w_tip_dot", "w_tip_slope", "x_d", "x_d_dot", "x_d_ddot")
#: Second word of the parameter draw's seed, ``default_rng([run_seed, PARAMETER_STREAM])``.
PARAMETER_STREAM = 0xA9A
#: Version of the environments' definition (observation, action, reward, termination).
ENV_VERSION = 0
_FAMILIES = {"step": "Track", "quintic": "Smooth", "switching": "Switch"}
@dataclass(frozen=True, kw_only=True)
class RewardWeights:
    """Weights of the negative tracking-and-effort cost an episode's rewards sum to.

    ``sum_k r_k = -(tracking * mse + effort * control_energy)`` over a whole episode, with
    the metrics :func:`studies.metrics.mse` [m²] and :func:`studies.metrics.control_energy`
    [N² s] of the same run.

    Parameters
    ----------
    tracking : float
        Weight ``w_e`` [1/m²] of the mean squared tracking error, >= 0.
    effort : float
        Weight ``w_u`` [1/(N² s)] of the control energy, >= 0 (default 1e-7: a 20 s run at
        100 N costs 0.02, about the MSE of a good step response).

    Raises
    ------
    ValueError
        For a negative or non-finite weight.
    """

    tracking: float = 1.0
    effort: float = 1e-7

    def __post_init__(self):
        for f in ("tracking", "effort"):
            v = getattr(self, f)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
                raise ValueError(f"RewardWeights.{f} = {v!r} is not allowed: must be finite and >= 0")
            object.__setattr__(self, f, float(v))


class EpisodeSource:
    """What a run of ``scenario`` needs besides the actions, for one or many run seeds.

    Shared by :class:`CraneEnv` and :class:`~studies.interop.vector_env.CraneVectorEnv` so
    both compute the same episodes, and both from the scenario's own objects.

    Parameters
    ----------
    scenario : Scenario or str
        A scenario or a ready-made scenario's name (:func:`~studies.experiment.scenarios.get_scenario`).
    parameters : sequence of studies.experiment.specs.ParameterRange, optional
        Plant parameters drawn at every reset, independently and uniformly (log-uniformly
        for ``scale="log"``) in their ranges, from ``default_rng([run_seed, PARAMETER_STREAM])``.
    envelope : ValidityEnvelope, optional
        Default: the scenario's (:attr:`Scenario.validity`).
    reward : RewardWeights, optional
    actions : {"force", "normalised"}
        The action space (:data:`ACTION_KINDS`, see the module docstring).
    draws : dict, optional
        ``{run_seed: CraneParams}``: fixed plants of given run seeds (a campaign's draws, what
        ``crane train`` trains on); instead of ``parameters``.
    """

    def __init__(self, scenario="none-v1", *, parameters=(), envelope=None, reward=None, actions="force",
                 draws=None):
        from ..experiment.specs import ParameterRange

        sc = get_scenario(scenario) if isinstance(scenario, str) else scenario
        if not isinstance(sc, Scenario):
            raise ValueError(f"scenario = {scenario!r} is not allowed: give a Scenario or a scenario name")
        params = tuple(parameters)
        if not all(isinstance(p, ParameterRange) for p in params) or \
                len({p.name for p in params}) != len(params):
            raise ValueError(f"parameters = {parameters!r} is not allowed: must be "
                             "studies.experiment.specs.ParameterRange, one per name")
        envelope = sc.validity if envelope is None else envelope
        reward = RewardWeights() if reward is None else reward
        if not isinstance(envelope, ValidityEnvelope):
            raise ValueError(f"envelope = {envelope!r} is not allowed: must be a ValidityEnvelope")
        if not isinstance(reward, RewardWeights):
            raise ValueError(f"reward = {reward!r} is not allowed: must be a RewardWeights")
        if actions not in ACTION_KINDS:
            raise ValueError(f"actions = {actions!r} is not allowed: must be one of {', '.join(ACTION_KINDS)}")
        draws = dict(draws or {})
        if draws and params:
            raise ValueError("draws and parameters are not allowed together: give fixed draws or ranges")
        if not all(isinstance(p, type(sc.plant)) for p in draws.values()):
            raise ValueError("draws is not allowed: must map run seeds to CraneParams")
        self.actions, self.draws = actions, {int(k): v for k, v in draws.items()}
        self.scenario, self.parameters, self.envelope, self.weights = sc, params, envelope, reward
        self.limits = envelope.limits(sc)  # (x_min, x_max, w_max) [m]
        self.plant = plant_for(sc.plant, sc.dt)
        model = self.plant.model
        self.C = model.output_matrix[:5]  # measurements are linear in the state
        self.reference = sc.reference_array()
        self.x0 = model.rest_state(sc.x0)
        self.K = sc.n_periods
        self.dt = sc.dt
        self.L = sc.plant.L
        self.noise_std = None if sc.measurement_noise is None else np.asarray(sc.measurement_noise)
        self.nominal_vector = self.plant.param_vector(sc.plant)
        self.obs_low, self.obs_high = observation_bounds(sc, envelope)
        self._batch_bounds = None
        self._x_ref = self.reference[:, 0].tolist()  # x_d [m] per sample, as floats for the one-run path

    def draw_params(self, run_seed: int):
        """The plant parameters of the run with ``run_seed`` (a fixed draw's, or drawn from
        ``parameters``, else the scenario's)."""
        if int(run_seed) in self.draws:
            return self.draws[int(run_seed)]
        if not self.parameters:
            return self.scenario.plant
        u = np.random.default_rng([int(run_seed), PARAMETER_STREAM]).random(len(self.parameters))
        values = {p.name: float(p.scale_unit(u[j])) for j, p in enumerate(self.parameters)}
        return replace(self.scenario.plant, **values)

    def episodes(self, run_seeds):
        """Inputs of the runs with ``run_seeds`` (B of them).

        Returns
        -------
        forcing : ndarray, shape (B, K, n_forcing)
            The disturbance of each period (:meth:`Scenario.forcing`).
        params : list of CraneParams
        P : ndarray, shape (B, n_p)
            Their run-time parameter vectors (:meth:`ocp_crane.Plant.param_vector`).
        noise : ndarray, shape (B, K+1, 5), or None
            The sensor noise of every sample (what ``closed_loop`` adds), or None without noise.
        """
        seeds = [int(s) for s in run_seeds]
        forcing = np.ascontiguousarray(self.scenario.forcing(seeds, self.plant.n_sines).transpose(1, 0, 2))
        params = [self.draw_params(s) for s in seeds]
        P = np.stack([self.plant.param_vector(p) for p in params])
        noise = None
        if self.noise_std is not None:
            # closed_loop draws standard_normal(5) per sample: the same stream, drawn at once
            noise = np.stack([measurement_rng(s).standard_normal((self.K + 1, 5)) for s in seeds]) * self.noise_std
        return forcing, params, P, noise

    def observe(self, Y: np.ndarray, k, noise) -> tuple[np.ndarray, np.ndarray]:
        """Observations from the outputs ``Y`` (B, >= 5) (``C x``, :func:`ocp_crane.batched.matvec_rows`'s
        order, as the plant's kernel writes them) at samples ``k`` (B,), or one sample ``k`` (int) for all:
        the agent's (B, 8) float32 and the exact ones (B, 8) float64 (the measurements as ``closed_loop``
        computes them)."""
        obs = np.empty((Y.shape[0], len(OBSERVATION_LABELS)))
        if noise is None:
            obs[:, :5] = Y[:, :5]
        else:
            np.add(Y[:, :5], noise, out=obs[:, :5])
        obs[:, 5:] = self.reference[k]
        low, high = self._bounds_for(obs.shape[0])
        return to_observation32(obs, low, high), obs

    def _bounds_for(self, B: int) -> tuple[np.ndarray, np.ndarray]:
        # the bounds repeated for B runs (read-only, kept for the last B): the clip of a batch is
        # then one contiguous pass, not B passes of 8 values
        bounds = self._batch_bounds
        if bounds is None or bounds[0].shape[0] != B:
            bounds = self._batch_bounds = tuple(np.broadcast_to(b, (B, b.size)).copy() for b in
                                                (self.obs_low, self.obs_high))
            for b in bounds:
                b.flags.writeable = False
        return bounds

    def observe_one(self, y: np.ndarray, k: int, noise) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`observe` of one run: outputs ``y`` (>= 5,), sample ``k``, its noise (5,) or None;
        the agent's (8,) float32 and the exact (8,) float64 observation."""
        obs = np.empty(len(OBSERVATION_LABELS))
        if noise is None:
            obs[:5] = y[:5]
        else:
            np.add(y[:5], noise, out=obs[:5])
        obs[5:] = self.reference[k]
        return to_observation32(obs, self.obs_low, self.obs_high), obs

    def tips(self, X: np.ndarray) -> np.ndarray:
        """Tip deflections w(L) (B,) [m] of states ``X`` (B, nx)."""
        return matvec_rows(X, self.C[2:3])[:, 0]

    def rewards(self, X_prev: np.ndarray, X_next: np.ndarray, u: np.ndarray, k, terms=None):
        """Rewards (B,) of the steps from samples ``k`` (B,) to ``k + 1``, or one sample ``k`` (int) for all
        (see the module docstring), and their terms ``(tracking, effort)`` (B,) each
        (``reward = tracking + effort``, bit for bit), written into ``terms`` (two (B,) arrays) when given."""
        e1 = X_next[:, 0] - self.reference[k + 1, 0]
        sq = np.multiply(e1, e1, out=e1)
        first = k == 0  # (B,), or a bool for one sample k
        if first if type(first) is bool else first.any():
            e0 = X_prev[:, 0] - self.reference[0, 0]
            sq = sq + np.where(first, e0 * e0, 0.0)
        w = self.weights
        cost_e = np.multiply(w.tracking, sq, out=sq)
        cost_e /= self.K + 1
        cost_u = w.effort * self.dt * u
        cost_u *= u
        reward = np.add(cost_e, cost_u)
        tracking, effort = (None, None) if terms is None else terms
        # -(a + b) == -a + -b exactly: rounding is symmetric
        return (np.negative(reward, out=reward), np.negative(cost_e, out=tracking),
                np.negative(cost_u, out=effort))

    def reward_one(self, x_prev: float, x_next: float, u: float, k: int) -> tuple[float, float, float]:
        """:meth:`rewards` of one run on floats: trolley positions [m] at ``k`` and ``k + 1``,
        input [N] (the same operations in the same order: the same bits); ``(reward, tracking, effort)``."""
        e1 = x_next - self._x_ref[k + 1]
        sq = e1 * e1
        if k == 0:
            e0 = x_prev - self._x_ref[0]
            sq = sq + e0 * e0
        w = self.weights
        cost_e, cost_u = w.tracking * sq / (self.K + 1), w.effort * self.dt * u * u
        return -(cost_e + cost_u), -cost_e, -cost_u

    def outside_one(self, x: float, tip: float) -> bool:
        """:meth:`ValidityEnvelope.outside` of one state: trolley ``x`` and tip ``tip`` [m] (NaN: outside)."""
        lo, hi, w_max = self.limits
        return not (lo <= x <= hi and abs(tip) <= w_max)

    def validate(self, X_next: np.ndarray, t_next: np.ndarray, *, tip=None, diverged: bool = True):
        """``(bad, reasons)``: which runs (B,) stop at ``X_next`` (B, nx), and why (``{run: message}``).

        A run stops when it leaves the scenario's validity envelope or the plant's own
        :class:`~ocp_crane.StateEnvelope` (a non-finite or runaway state, :meth:`ocp_crane.Plant.check`).
        ``tip`` (B,) [m] is ``w(L)`` when known (the kernel's output); ``diverged=False`` says
        the plant's kernel found every run inside its envelope.
        """
        if tip is None:
            tip = self.tips(X_next)  # per run, not a BLAS product across the batch
        bad = self.envelope.outside(X_next[:, 0], tip, self.limits)
        try:
            if diverged:
                self.plant.check(X_next, 0.0)
        except SimulationDiverged:
            for i in range(X_next.shape[0]):
                try:
                    self.plant.check(X_next[i], 0.0)
                except SimulationDiverged:
                    bad[i] = True
        reasons = {}
        for i in np.flatnonzero(bad):
            t = float(t_next[i])
            try:
                self.plant.check(X_next[i], t)
            except SimulationDiverged as exc:
                reasons[int(i)] = str(exc)
                continue
            reasons[int(i)] = f"{self.envelope.describe(float(X_next[i, 0]), float(tip[i]), self.limits)} at t = {t:.4f} s"
        return bad, reasons

    def spaces(self):
        """``(observation_space, action_space)`` of one run."""
        sc = self.scenario
        obs = spaces.Box(self.obs_low, self.obs_high, shape=(len(OBSERVATION_LABELS),), dtype=np.float32)
        if self.actions == "normalised":
            act = spaces.Box(-1.0, 1.0, shape=(1,), dtype=np.float32)
        else:
            act = spaces.Box(sc.u_min, sc.u_max, shape=(1,), dtype=np.float64)
        return obs, act

    def at_bound(self, u: np.ndarray) -> np.ndarray:
        """Which forces ``u`` (B,) [N] (clipped) are at ``u_min`` or ``u_max``."""
        return (u <= self.scenario.u_min) | (u >= self.scenario.u_max)

    def clip(self, action, batch: int) -> np.ndarray:
        """Actions as forces (batch,) [N], clipped to the scenario's bounds (a normalised action
        mapped first, :func:`force_from_normalised`); non-finite or not numbers is an error."""
        raw = action if type(action) is np.ndarray else np.asarray(action)
        if raw.dtype.kind not in "fiu":  # "1" and True would pass float(): a string or a flag is no force
            raise ValueError(f"action {action!r} is not allowed: must be numbers (forces [N]), not "
                             f"{'booleans' if raw.dtype.kind == 'b' else 'strings or objects'}")
        if raw.size != batch:
            raise ValueError(f"action has shape {raw.shape}: expected {batch} value(s), (1,) per run")
        u = raw.reshape(batch)
        if u.dtype != np.float64:
            u = u.astype(float)
        # one sum first (finite when every force is; an overflow to inf only costs the exact look)
        if not math.isfinite(np.add.reduce(u)) and not np.isfinite(u).all():
            raise ValueError(f"action {u!r} is not allowed: must be finite forces [N]")
        if self.actions == "normalised":
            u = force_from_normalised(u, self.scenario.u_min, self.scenario.u_max)
        # np.clip's value on finite forces, without its Python wrapper (a vector env's every step);
        # a new array: the caller's actions are not written
        clipped = np.maximum(u, self.scenario.u_min)
        return np.minimum(clipped, self.scenario.u_max, out=clipped)

    def clip_one(self, action) -> float:
        """:meth:`clip` of one action, as a float [N] (a float64 array of one force: no array work)."""
        if (self.actions != "normalised" and type(action) is np.ndarray and action.dtype == np.float64
                and action.size == 1):
            u = action.item()
            if not math.isfinite(u):
                raise ValueError(f"action {action!r} is not allowed: must be finite forces [N]")
            return float(min(max(u, self.scenario.u_min), self.scenario.u_max))
        return float(self.clip(action, 1)[0])


class CraneEnv(gym.Env):
    """One run of a scenario as a Gymnasium environment (see the module docstring).

    Parameters
    ----------
    scenario : Scenario or str
        Default ``"none-v1"``.
    parameters : sequence of studies.experiment.specs.ParameterRange, optional
        Plant parameters drawn at every reset (:class:`EpisodeSource`).
    envelope : ValidityEnvelope, optional
        Default: the scenario's.
    reward : RewardWeights, optional
    actions : {"force", "normalised"}
        Forces [N] (default, what a controller gives) or ``[-1, 1]`` mapped to ``[u_min, u_max]``
        (what an agent's library expects).
    render_mode : {None, "rgb_array"}
        ``"rgb_array"``: :meth:`render` returns an image of the trolley and the deflected load.

    Examples
    --------
    >>> env = CraneEnv("low-v1")
    >>> obs, info = env.reset(seed=3)
    >>> obs.shape, info["time"], info["run_seed"]
    ((8,), 0.0, 3)
    >>> obs, reward, terminated, truncated, info = env.step(np.array([50.0]))
    >>> bool(obs[0] > 0), bool(reward < 0), terminated, truncated, round(info["time"], 9)
    (True, True, False, False, 0.1)
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, scenario="none-v1", *, parameters=(), envelope=None, reward=None, actions="force",
                 render_mode=None):
        self.source = EpisodeSource(scenario, parameters=parameters, envelope=envelope, reward=reward,
                                    actions=actions)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode = {render_mode!r} is not allowed: must be None or 'rgb_array'")
        self.render_mode = render_mode
        self.scenario = self.source.scenario
        self.metadata = {**self.metadata, "render_fps": 1.0 / self.scenario.dt}
        self.observation_space, self.action_space = self.source.spaces()
        self._X = None
        self._k = 0
        self._figure = None

    # -- the Gymnasium API ------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start a run: with run seed ``seed``, or the next one from the generator.

        Returns
        -------
        observation : ndarray, shape (8,), float32
        info : dict
            ``time`` [s], ``run_seed``, ``status``, ``observation_exact``, the violation counts
            (0), ``params`` (the plant's CraneParams).
        """
        super().reset(seed=seed)
        run_seed = int(seed) if seed is not None else int(self.np_random.integers(2**32))
        src = self.source
        forcing, params, P, noise = src.episodes([run_seed])
        self._forcing, self._P = forcing[0], P[0]
        self._noise = None if noise is None else noise[0]
        self._params, self._run_seed = params[0], run_seed
        # the episode bound to the plant's kernel once: a step is one call, no conversion
        self._run = src.plant.bind_run(P[0], forcing=forcing[0], x0=src.x0)
        self._X = self._run.states[0]
        self._k = 0
        self._status = "ok"
        self._counts = {"input_at_bound": 0, "tip_beyond_envelope": 0}
        self._terms = {}
        return self._observation(), self._info(params=params[0])

    def step(self, action):
        """Hold the force ``action`` [N] (or the normalised action's force) over one period.

        Returns
        -------
        observation : ndarray, shape (8,), float32
        reward : float
        terminated, truncated : bool
        info : dict
            ``time`` [s], ``run_seed``, ``status`` (``"ok"`` or why the run terminated),
            ``observation_exact``, ``reward_tracking``, ``reward_effort``, ``input_at_bound``,
            ``tip_beyond_envelope`` (see the module docstring).
        """
        if self._X is None:
            raise gym.error.ResetNeeded("call reset() before step()")
        src, k = self.source, self._k
        if k >= src.K or self._status != "ok":
            raise gym.error.ResetNeeded(f"the episode has ended (t = {k * src.dt:.4f} s): call reset()")
        u = src.clip_one(action)
        run = self._run
        diverged = run.step(k, u)
        X_next = run.states[k + 1]
        tip = run.outputs[k + 1, 2]
        self._count(u, tip)
        terminated = bool(diverged) or src.outside_one(X_next[0], tip)
        if terminated:
            self._status = src.validate(X_next[None, :], np.array([k + 1]) * src.dt)[1][0]
            run.hold(k)  # hold the last valid state, as closed_loop does
        reward, tracking, effort = src.reward_one(self._X[0], X_next[0], u, k)
        self._terms = {"reward_tracking": tracking, "reward_effort": effort}
        self._X = X_next
        self._k = k + 1
        truncated = not terminated and self._k == src.K
        return self._observation(), reward, terminated, truncated, self._info()

    def render(self):
        """An RGB image (H, W, 3) uint8 of the trolley and the deflected load, or None."""
        if self.render_mode != "rgb_array" or self._X is None:
            return None
        from ._render import render_crane

        self._figure, image = render_crane(self.source, self._X, self._k * self.source.dt, self._figure)
        return image

    def close(self):
        """Release the figure :meth:`render` keeps (closing twice is allowed)."""
        if self._figure is not None:
            import matplotlib.pyplot as plt

            plt.close(self._figure)
            self._figure = None

    # -- helpers ------------------------------------------------------------------------
    @property
    def state(self) -> np.ndarray:
        """A copy of the plant state (nx,) (:attr:`ocp_crane.CraneModel.state_labels`), or None before reset."""
        return None if self._X is None else self._X.copy()

    @property
    def time(self) -> float:
        """The current sample time ``k dt`` [s]."""
        return self._k * self.source.dt

    def _observation(self):
        k = self._k
        obs, self._exact = self.source.observe_one(self._run.outputs[k], k,
                                                   None if self._noise is None else self._noise[k])
        return obs

    def _count(self, u: float, tip: float):
        src = self.source
        self._counts["input_at_bound"] += int(u <= src.scenario.u_min or u >= src.scenario.u_max)
        self._counts["tip_beyond_envelope"] += int(abs(tip) > src.limits[2])

    def _info(self, **extra):
        return {"time": self.time, "run_seed": self._run_seed, "status": self._status,
                "observation_exact": self._exact.copy(), **self._terms, **self._counts, **extra}


def env_id(scenario: str) -> str:
    """The Gymnasium id of a ready-made scenario, e.g. ``"low-v1"`` -> ``"OcpCrane/Track-low-v0"``.

    The family (``Track`` for the step references, ``Smooth``, ``Switch``) and the
    disturbance name the environment; the version is :data:`ENV_VERSION` (the definition of
    observation, action, reward and termination), not the scenario's, which the
    environment's ``scenario`` keyword carries.
    """
    sc = get_scenario(scenario)
    kind = sc.reference.kind
    family = _FAMILIES.get(kind)
    if family is None:
        raise ValueError(f"scenario {sc.name!r} has reference kind {kind!r}: no environment family")
    name = sc.base_name
    rest = name.split("-", 1)[1] if name.startswith(("switch-", "smooth-")) else name
    rest = "" if name == "smooth" else rest
    return f"OcpCrane/{family}{'-' + rest if rest else ''}-v{ENV_VERSION}"


def _ids() -> dict[str, str]:
    out = {}
    for name in SCENARIOS:
        out[env_id(name)] = name
    # family defaults: no disturbance
    out[f"OcpCrane/Track-v{ENV_VERSION}"] = "none-v1"
    out[f"OcpCrane/Switch-v{ENV_VERSION}"] = "switch-none-v1"
    return out


#: Registered ids and the ready-made scenario each one runs (``gymnasium.make(id)``).
ENV_IDS: dict[str, str] = _ids()


def register_envs() -> list[str]:
    """Register :data:`ENV_IDS` with Gymnasium (ids already registered are left alone).

    Each id has the single environment :class:`CraneEnv` as entry point and
    :class:`~studies.interop.vector_env.CraneVectorEnv` as vector entry point
    (``gymnasium.make_vec(id, num_envs=B)``), and the scenario's number of periods as
    ``max_episode_steps``. ``gymnasium.make(id, actions="normalised")`` gives the action
    space in ``[-1, 1]``.

    Returns
    -------
    list of str
        The ids registered by this call.
    """
    new = []
    for eid, scenario in ENV_IDS.items():
        if eid in gym.registry:
            continue
        gym.register(id=eid, entry_point="studies.interop.env:CraneEnv",
                     vector_entry_point="studies.interop.vector_env:CraneVectorEnv",
                     max_episode_steps=get_scenario(scenario).n_periods,
                     kwargs={"scenario": scenario}, nondeterministic=False)
        new.append(eid)
    return new
