"""A Gymnasium vector environment: ``B`` runs of a scenario stepped by one compiled plant call.

:class:`CraneVectorEnv` is ``B`` copies of :class:`~studies.interop.env.CraneEnv` whose
plants advance together through the batched :meth:`ocp_crane.Plant.step` (one call per
period while the copies are in step; copies that fell out of step after an early
termination are grouped by their sample index, so every copy sees the same time as its
single environment would). While they are in step, the kernel is bound to the copies' arrays
and what follows it (violation counts, the envelope check, rewards, observations) is one
compiled call (:mod:`studies.interop.post_step`, the same bits as the NumPy path). Copy ``i``
equals a single ``CraneEnv`` given the same seeds.

Seeding and autoreset follow Gymnasium 1.x:

- ``reset(seed=s)`` gives copy ``i`` the seed ``s + i`` (a list gives one per copy);
  ``reset()`` lets every copy draw its next run seed from its own generator.
- Autoreset mode :attr:`gymnasium.vector.AutoresetMode.NEXT_STEP` (``metadata["autoreset_mode"]``):
  the step at which a copy terminates or truncates returns that episode's last observation;
  the next :meth:`~CraneVectorEnv.step` ignores the copy's action, resets it (its next run
  seed from its generator, as ``CraneEnv.reset()`` does) and returns the new first
  observation with reward 0 and ``terminated = truncated = False``.

``info`` holds arrays over the copies, each with its ``_<key>`` mask, as Gymnasium's vector
environments do: ``time`` [s], ``run_seed``, ``observation_exact`` (B, 8), and the single
environment's ``reward_tracking``, ``reward_effort`` (after a step; 0 for a copy that was
reset) and the episode's violation counts ``input_at_bound``, ``tip_beyond_envelope`` (a
copy's counts are those of the episode its observation belongs to).
"""

from __future__ import annotations

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from ocp_crane.batched import matvec_rows

from .env import OBSERVATION_LABELS, EpisodeSource
from .post_step import PostStep, post_step_library

__all__ = ["CraneVectorEnv"]


class CraneVectorEnv(VectorEnv):
    """``num_envs`` copies of a scenario's run, batched (see the module docstring).

    Parameters
    ----------
    scenario : Scenario or str
        Default ``"none-v1"``.
    num_envs : int
        Number of copies ``B``, >= 1.
    parameters : sequence of studies.experiment.specs.ParameterRange, optional
        Plant parameters drawn at every reset of a copy (as :class:`~studies.interop.env.CraneEnv`).
    envelope : ValidityEnvelope, optional
    reward : RewardWeights, optional
    actions : {"force", "normalised"}
        The action space (as :class:`~studies.interop.env.CraneEnv`).
    draws : dict, optional
        ``{run_seed: CraneParams}``: fixed plants of given run seeds (as
        :class:`~studies.interop.env.EpisodeSource`).
    max_episode_steps : int, optional
        Truncate after this many steps, at most the scenario's ``K`` (default; what
        ``gymnasium.make_vec`` passes from the registration).
    render_mode : None
        Rendering is the single environment's.

    Attributes
    ----------
    states : ndarray, shape (B, nx)
        A copy of the plant states.

    Examples
    --------
    >>> envs = CraneVectorEnv("low-v1", num_envs=3)
    >>> obs, info = envs.reset(seed=10)
    >>> obs.shape, info["run_seed"].tolist()
    ((3, 8), [10, 11, 12])
    >>> obs, reward, terminated, truncated, info = envs.step(np.full((3, 1), 50.0))
    >>> reward.shape, terminated.tolist()
    ((3,), [False, False, False])
    """

    metadata = {"render_modes": [], "autoreset_mode": AutoresetMode.NEXT_STEP}

    def __init__(self, scenario="none-v1", num_envs: int = 1, *, parameters=(), envelope=None,
                 reward=None, actions="force", draws=None, max_episode_steps=None, render_mode=None):
        if isinstance(num_envs, bool) or not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs = {num_envs!r} is not allowed: must be an integer >= 1")
        if render_mode is not None:
            raise ValueError(f"render_mode = {render_mode!r} is not allowed: the vector environment "
                             "does not render (render a CraneEnv)")
        self.source = src = EpisodeSource(scenario, parameters=parameters, envelope=envelope, reward=reward,
                                          actions=actions, draws=draws)
        T = src.K if max_episode_steps is None else max_episode_steps
        if isinstance(T, bool) or not isinstance(T, (int, np.integer)) or not 1 <= T <= src.K:
            raise ValueError(f"max_episode_steps = {max_episode_steps!r} is not allowed: must be an integer in "
                             f"[1, {src.K}] (the scenario's number of periods)")
        self.max_episode_steps = int(T)
        self.scenario = src.scenario
        self.num_envs = B = int(num_envs)
        self.single_observation_space, self.single_action_space = src.spaces()
        self.observation_space = batch_space(self.single_observation_space, B)
        self.action_space = batch_space(self.single_action_space, B)
        self.render_mode = None
        self._rngs = [None] * B
        self._X = None
        self._k = np.zeros(B, dtype=int)
        self._seeds = np.zeros(B, dtype=np.int64)
        self._autoreset = np.zeros(B, dtype=bool)
        self._status = ["ok"] * B
        self._forcing = self._P = self._noise = None
        self._exact = None
        # the counts and the reward terms are rows of one block each: an info copies each block once
        self._count_block, self._term_block = np.zeros((2, B), dtype=np.int64), np.zeros((2, B))
        self._counts = dict(zip(("input_at_bound", "tip_beyond_envelope"), self._count_block))
        self._terms = dict(zip(("reward_tracking", "reward_effort"), self._term_block))
        self._in_step = self._bound = self._pairs = None
        #: The bound path's counts, envelope check, rewards and observations in one compiled call
        #: (:mod:`studies.interop.post_step`; the same bits as the NumPy path, which ``False`` selects).
        self.compiled_post_step = True
        (lo, hi, w_max), sc, w = src.limits, src.scenario, src.weights
        self._post_constants = np.array([lo, hi, w_max, sc.u_min, sc.u_max, src.reference[0, 0], w.tracking,
                                         src.K + 1, w.effort * src.dt], dtype=float)
        self._post, self._post_out = {}, None
        # one parameter column for every copy when nothing is drawn: the plant broadcasts it
        self._shared_P = not src.parameters and not src.draws

    # -- the Gymnasium API ------------------------------------------------------------
    def reset(self, *, seed=None, options: dict | None = None):
        """Start a run in every copy.

        Parameters
        ----------
        seed : int or sequence of B int, optional
            ``s``: copy ``i`` gets ``s + i``; ``None``: each copy's next run seed.
        options : dict, optional
            Unused.

        Returns
        -------
        observations : ndarray, shape (B, 8), float32
        info : dict
            Arrays over the copies with their masks (see the module docstring).
        """
        B = self.num_envs
        if seed is None:
            seeds = [None] * B
        elif np.isscalar(seed):
            seeds = [int(seed) + i for i in range(B)]
        else:
            seeds = [None if s is None else int(s) for s in seed]
            if len(seeds) != B:
                raise ValueError(f"seed has {len(seeds)} entries: expected one per copy (num_envs = {B})")
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seeds[0])
        src = self.source
        self._X = np.empty((B, src.plant.model.nx))
        # sample-major memory (a period's forcing of every copy contiguous, as the kernel reads it),
        # indexed [copy, sample]
        self._forcing = np.empty((src.K, B, src.plant.n_forcing)).transpose(1, 0, 2)
        self._P = np.empty((B, len(src.nominal_vector)))
        self._noise = None if src.noise_std is None else np.empty((B, src.K + 1, 5))
        self._Y = np.empty((B, src.plant.model.output_matrix.shape[0]))  # the outputs C x of the states
        self._bound = None  # the kernel bound to these arrays, at the first step in step
        self._pairs = None  # the current and the spare (states, outputs) buffers of the bound path
        self._reset_copies(np.arange(B), seeds)
        self._autoreset[:] = False
        self._in_step = 0  # the sample every copy is at (None: out of step or a copy waits for its reset)
        return self._observations(), self._info()

    def step(self, actions):
        """Hold the forces ``actions`` (B, 1) [N] over one period in every copy.

        Returns
        -------
        observations : ndarray, shape (B, 8), float32
        rewards : ndarray, shape (B,)
        terminations, truncations : ndarray of bool, shape (B,)
        info : dict
            Arrays over the copies with their masks (see the module docstring).
        """
        if self._X is None:
            raise RuntimeError("call reset() before step()")
        src, B = self.source, self.num_envs
        u = src.clip(actions, B)
        if self._in_step is not None:  # every copy at the same sample: one call, bound arrays
            return self._step_in_step(self._in_step, u)
        rewards = np.zeros(B)
        terminated = np.zeros(B, dtype=bool)
        truncated = np.zeros(B, dtype=bool)
        restart = np.flatnonzero(self._autoreset)
        live = np.flatnonzero(~self._autoreset)
        k = self._k[live]
        if live.size:
            X_prev = self._X[live]
            X_next = self._advance(live, k, u[live])
            tip = src.tips(X_next)
            bad, reasons = src.validate(X_next, (k + 1) * src.dt, tip=tip)
            self._count_violations(live, u[live], tip)
            if bad.any():
                X_next[bad] = X_prev[bad]  # hold the last valid state
                for j, msg in reasons.items():
                    self._status[live[j]] = msg
            rewards[live], self._terms["reward_tracking"][live], self._terms["reward_effort"][live] = \
                src.rewards(X_prev, X_next, u[live], k)
            self._X[live] = X_next
            self._Y[live] = matvec_rows(X_next, src.plant.model.output_matrix)
            self._k[live] = k + 1
            terminated[live] = bad
            truncated[live] = ~bad & (k + 1 == self.max_episode_steps)
        if restart.size:
            self._reset_copies(restart, [None] * restart.size)
        self._autoreset = terminated | truncated
        self._sync_in_step()
        return self._observations(), rewards, terminated, truncated, self._info()

    def reset_copies(self, indices, seeds) -> np.ndarray:
        """Start new runs in copies ``indices`` now, with run seeds ``seeds`` (one each), instead
        of at their next step (what a same-step autoreset, Stable-Baselines3's, needs).

        Returns
        -------
        observations : ndarray, shape (B, 8), float32
            Of every copy (the others unchanged).
        """
        idx = np.asarray(indices, dtype=int)
        seeds = [int(s) for s in seeds]
        if len(seeds) != idx.size:
            raise ValueError(f"seeds has {len(seeds)} entries: expected one per index ({idx.size})")
        self._reset_copies(idx, seeds)
        self._autoreset[idx] = False
        self._sync_in_step()
        return self._observations()

    def _sync_in_step(self):
        """The bound path's sample: every copy's, when all are at one and none waits for its reset."""
        k = self._k
        self._in_step = int(k[0]) if not self._autoreset.any() and (k == k[0]).all() else None

    def _count_violations(self, idx, u: np.ndarray, tip: np.ndarray):
        """Add the steps of copies ``idx`` (indices or a slice) whose force ``u`` was at a bound or whose
        tip deflection ``tip`` [m] (before any hold) lay beyond the envelope."""
        self._counts["input_at_bound"][idx] += self.source.at_bound(u)
        self._counts["tip_beyond_envelope"][idx] += np.abs(tip) > self.source.limits[2]

    def _step_in_step(self, k: int, u: np.ndarray):
        """:meth:`step` of copies that are all at sample ``k``, none waiting for its reset: one kernel
        call into the spare buffers, which then become the current ones (no copy in or out)."""
        src, B = self.source, self.num_envs
        X_prev, Y_prev = self._X, self._Y
        X_next, Y_next, diverged = self._advance_bound(k, u)
        k_next = k + 1
        ended = k_next == self.max_episode_steps
        noise = None if self._noise is None else self._noise[:, k_next]
        post = self._post.get(id(X_next)) if self.compiled_post_step else None
        if post is not None:  # counts, envelope, rewards and observations in one compiled pass
            inside = not post(k_next) and not diverged
            reward, self._exact, obs = self._post_out
            rewards, obs = reward.copy(), obs.copy()  # the caller's own (the exact values: _info copies)
        else:
            self._count_violations(slice(None), u, Y_next[:, 2])
            inside = not diverged and src.envelope.all_inside(X_next[:, 0], Y_next[:, 2], src.limits)
        if inside:
            terminated = np.zeros(B, dtype=bool)
        else:
            terminated, reasons = src.validate(X_next, np.full(B, k_next) * src.dt, tip=Y_next[:, 2],
                                               diverged=diverged)
            if terminated.any():  # hold the last valid state (then rewards and observations of the held states)
                X_next[terminated], Y_next[terminated] = X_prev[terminated], Y_prev[terminated]
                for j, msg in reasons.items():
                    self._status[j] = msg
                ended = True
                post = None
        if post is None:
            rewards = src.rewards(X_prev, X_next, u, k, terms=self._term_block)[0]
            obs, self._exact = src.observe(Y_next, k_next, noise)
        self._X, self._Y = X_next, Y_next
        self._k += 1
        truncated = ~terminated if k_next == self.max_episode_steps else np.zeros(B, dtype=bool)
        self._autoreset = terminated | truncated
        self._in_step = None if ended else k_next
        return obs, rewards, terminated, truncated, self._info()

    def close_extras(self, **kwargs):
        """Nothing to release (no subprocesses, no figures)."""

    # -- helpers ------------------------------------------------------------------------
    @property
    def states(self) -> np.ndarray:
        """A copy of the plant states (B, nx), or None before reset."""
        return None if self._X is None else self._X.copy()

    @property
    def status(self) -> list[str]:
        """Per copy: ``"ok"`` or why its current episode terminated."""
        return list(self._status)

    def _advance_bound(self, k: int, u):
        """Every copy from sample ``k`` through the kernel bound to the copies' arrays: ``(X_next, Y_next,
        diverged)``, the new states (B, nx) and outputs (B, ny) in the spare buffers.

        Two pairs of buffers (states, outputs) and two bindings, one from each pair into the other:
        the caller makes the spare pair the current one (:meth:`_step_in_step`), so nothing is copied.
        """
        if self._bound is None:
            src = self.source
            K, B = src.K, self.num_envs

            def every_sample(a):  # the same memory at every sample index the kernel reads or writes
                return np.lib.stride_tricks.as_strided(a, (K,) + a.shape, (0,) + a.strides)

            current = (self._X, self._Y)
            if self._pairs is None or all(X is not self._X for X, _ in self._pairs):
                self._U = np.empty(B)
                self._pairs = (current, (np.empty_like(self._X), np.empty_like(self._Y)))
            spare = self._pairs[1] if self._pairs[0][0] is self._X else self._pairs[0]
            P = src.nominal_vector if self._shared_P else self._P
            forcing = self._forcing.transpose(1, 0, 2)
            # keyed by the current states' buffer (both buffers are kept alive by the values)
            self._bound = {id(a[0]): (src.plant.bind(P, x=every_sample(a[0]), u=every_sample(self._U),
                                                     forcing=forcing, out=every_sample(b[0]),
                                                     outputs=every_sample(b[1])), b)
                           for a, b in ((current, spare), (spare, current))}
            self._post = {}
            fn = post_step_library()
            if fn is not None:  # keyed by the new states' buffer
                if self._post_out is None:
                    self._post_out = (np.empty(B), np.empty((B, len(OBSERVATION_LABELS))),
                                      np.empty((B, len(OBSERVATION_LABELS)), dtype=np.float32))
                reward, exact, obs = self._post_out
                self._post = {id(b[0]): PostStep(fn, X_next=b[0], X_prev=a[0], Y=b[1], u=self._U, noise=self._noise,
                                                 reference=src.reference, constants=self._post_constants,
                                                 low32=src.obs_low, high32=src.obs_high, counts=self._count_block,
                                                 reward=reward, terms=self._term_block, exact=exact, obs=obs)
                              for a, b in ((current, spare), (spare, current))}
        bound, (X_next, Y_next) = self._bound[id(self._X)]
        self._U[...] = u
        diverged = bound.step(k, k * self.source.dt) > 0
        return X_next, Y_next, diverged

    def _advance(self, idx, k, u):
        # one compiled call per distinct sample index (one call while the copies are in step)
        src, plant = self.source, self.source.plant
        X = self._X[idx]
        out = np.empty_like(X)
        groups = [slice(None)] if (k == k[0]).all() else [k == v for v in np.unique(k)]
        for g in groups:
            kg = int(k[g][0])
            rows = idx[g]
            if rows.size == 1:  # the plant's one-run path: same compiled code, no batch overhead
                r = int(rows[0])
                P = src.nominal_vector if self._shared_P else self._P[r]
                out[g] = plant.step(self._X[r], float(u[g][0]), kg * src.dt, self._forcing[r, kg], P)
                continue
            P = src.nominal_vector if self._shared_P else self._P[rows]
            out[g] = plant.step(X[g], u[g], kg * src.dt, self._forcing[rows, kg], P)
        return out

    def _reset_copies(self, idx, seeds):
        src = self.source
        run_seeds = []
        for i, s in zip(idx, seeds):
            if s is not None:
                self._rngs[i], _ = seeding.np_random(s)
                run_seeds.append(s)
            else:
                if self._rngs[i] is None:
                    self._rngs[i], _ = seeding.np_random(None)
                run_seeds.append(int(self._rngs[i].integers(2**32)))
        forcing, _, P, noise = src.episodes(run_seeds)
        self._forcing[idx], self._P[idx] = forcing, P
        if noise is not None:
            self._noise[idx] = noise
        self._seeds[idx] = run_seeds
        self._X[idx] = src.x0
        self._Y[idx] = matvec_rows(self._X[idx], src.plant.model.output_matrix)
        self._k[idx] = 0
        for v in (*self._counts.values(), *self._terms.values()):
            v[idx] = 0
        if not self._shared_P:
            self._bound = None  # other parameters: the kernel's constants are laid out again
        for i in idx:
            self._status[i] = "ok"

    def _observations(self):
        k = self._k
        noise = None if self._noise is None else self._noise[np.arange(self.num_envs), k]
        obs, self._exact = self.source.observe(self._Y, k, noise)
        return obs

    def _info(self):
        # every value its own memory (rows of fresh blocks), every mask too (all True: each copy has
        # them); written out, not built in a loop: this runs at every step of every copy
        terms, counts = self._term_block.copy(), self._count_block.copy()
        masks = np.ones((7, self.num_envs), dtype=bool)
        return {"time": self._k * self.source.dt, "_time": masks[0],
                "run_seed": self._seeds.copy(), "_run_seed": masks[1],
                "observation_exact": self._exact.copy(), "_observation_exact": masks[2],
                "reward_tracking": terms[0], "_reward_tracking": masks[3],
                "reward_effort": terms[1], "_reward_effort": masks[4],
                "input_at_bound": counts[0], "_input_at_bound": masks[5],
                "tip_beyond_envelope": counts[1], "_tip_beyond_envelope": masks[6]}
