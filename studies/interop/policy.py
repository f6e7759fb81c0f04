"""Controllers and policies, both ways.

- :class:`ControllerPolicy`: a project controller acting in :class:`~studies.interop.env.CraneEnv`
  (or in step-locked copies of :class:`~studies.interop.vector_env.CraneVectorEnv`):
  ``action = policy(observation, info)``.
- :class:`PolicyController`: any policy ``observation -> action`` (a trained agent) on the
  :class:`~controllers.base.Controller` contract, so :func:`~studies.run.study.run_study`
  compares it with the shipped controllers on the same scenarios, seeds and metrics.

An observation is ``[y, r]``: the five measurements and the reference
(:data:`~studies.interop.env.OBSERVATION_LABELS`), which is exactly what a controller's
``step(t, y, r)`` receives; the sample time comes from ``info["time"]``.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from controllers import Controller, ControllerError

from .conventions import ACTION_KINDS, force_from_normalised, observation_bounds, to_observation32

__all__ = ["ControllerPolicy", "PolicyController", "policy_spec"]


class ControllerPolicy:
    """A controller as a policy: ``action = policy(observation, info)``.

    Parameters
    ----------
    controller : controllers.base.Controller
        Built for the environment's scenario (its ``dt`` and bounds), e.g.
        ``make_controller("lqr", design_params=sc.design_params, dt=sc.dt)``.
    actions : {"force", "normalised"}
        The environment's action space: the force [N], or the force mapped to ``[-1, 1]`` by the
        controller's bounds (the inverse of :func:`~studies.interop.env.force_from_normalised`,
        exact up to one rounding).

    The controller reads ``info["observation_exact"]`` when the environment gives it (the
    float64 measurements ``closed_loop`` gives a controller, so the episode reproduces it bit
    for bit), else the observation.

    Examples
    --------
    >>> from controllers import make_controller
    >>> from studies.interop import CraneEnv
    >>> env = CraneEnv("none-v1")
    >>> policy = ControllerPolicy(make_controller("pid", dt=env.scenario.dt))
    >>> obs, info = env.reset(seed=0)
    >>> policy.reset(seed=0)
    >>> action = policy(obs, info)
    >>> action.shape, bool(action[0] > 0)     # the reference is ahead: push
    ((1,), True)
    """

    def __init__(self, controller: Controller, actions: str = "force"):
        if not isinstance(controller, Controller):
            raise ValueError(f"controller = {controller!r} is not allowed: must be a controllers.base.Controller")
        if actions not in ACTION_KINDS:
            raise ValueError(f"actions = {actions!r} is not allowed: must be one of {', '.join(ACTION_KINDS)}")
        self.controller = controller
        self.actions = actions
        self.last_info_ = None

    def reset(self, *, seed=None, batch_size: int | None = None) -> None:
        """Reset the controller (:meth:`Controller.reset`); use the environment's run seed(s)."""
        self.controller.reset(seed=seed, batch_size=batch_size)

    def __call__(self, observation, info: dict) -> np.ndarray:
        """The controller's input for ``observation`` (8,) or (B, 8) at ``info["time"]`` [s].

        Returns
        -------
        ndarray, shape (1,) or (B, 1)
            The force [N], as the action space wants it.

        Raises
        ------
        ValueError
            If the copies of a vector environment are at different times (a batched
            controller steps all its runs at one time).
        """
        obs = np.asarray(info.get("observation_exact", observation), dtype=float)
        single = obs.ndim == 1
        obs2 = obs[None, :] if single else obs
        t = np.asarray(info["time"], dtype=float)
        if t.ndim and not np.all(t == t.flat[0]):
            raise ValueError("the copies are at different times: a batched controller steps every run at "
                             "one time (reset them together, or use one policy per copy)")
        u, self.last_info_ = self.controller.step(float(t.flat[0]), obs2[:, :5], obs2[:, 5:8])
        u = np.asarray(u, dtype=float).reshape(-1, 1)
        if self.actions == "normalised":
            c = self.controller
            u = (u - 0.5 * (c.u_max + c.u_min)) / (0.5 * (c.u_max - c.u_min))
        return u[0] if single else u


class PolicyController(Controller):
    """A policy ``observation -> action`` on the controller contract.

    Parameters
    ----------
    policy : callable
        ``policy(observations) -> actions`` with observations (B, 8) float32 as the environment
        gives them (:data:`~studies.interop.env.OBSERVATION_LABELS`, rounded to float32 and
        clipped to ``observation_bounds``, :func:`~studies.interop.env.to_observation32`) and
        actions (B,) or (B, 1): forces [N], or normalised actions in ``[-1, 1]`` with
        ``actions="normalised"``; the force is clipped to ``[u_min, u_max]`` by the contract.
    dt : float
        Sample period [s].
    u_min, u_max : float
        Input bounds [N].
    name : str
        Name in tables (default ``"policy"``).
    reset : callable, optional
        ``reset(rngs)`` called at every :meth:`reset` with one generator per run (for a
        stateful or stochastic policy).
    actions : {"force", "normalised"}
        What the policy returns (the environment's ``actions``): a normalised action is mapped
        to the force as the environment maps it (:func:`~studies.interop.env.force_from_normalised`).
    observation_bounds : (ndarray, ndarray), optional
        ``(low, high)`` (8,) float32 the observations are clipped to (the environment's,
        :func:`~studies.interop.env.observation_bounds`); without them, only rounded.

    With the same scenario, seeds, ``actions`` and bounds, a closed loop of this controller
    equals the environment stepped by ``policy`` bit for bit.

    Examples
    --------
    >>> ctrl = PolicyController(lambda obs: 100.0 * (obs[:, 5] - obs[:, 0]), dt=0.1, name="p-law")
    >>> ctrl.reset(seed=0)
    >>> u, info = ctrl.step(0.0, np.zeros((1, 5)), np.array([[1.25, 0.0, 0.0]]))
    >>> u.tolist(), info["u_raw"].tolist()       # the policy saw float32 observations
    ([125.0], [125.0])
    """

    def __init__(self, policy: Callable, *, dt: float = 0.1, u_min: float = -200.0, u_max: float = 200.0,
                 name: str = "policy", reset: Callable | None = None, actions: str = "force",
                 observation_bounds=None):
        super().__init__(dt=dt, u_min=u_min, u_max=u_max)
        if actions not in ACTION_KINDS:
            raise ValueError(f"actions = {actions!r} is not allowed: must be one of {', '.join(ACTION_KINDS)}")
        if observation_bounds is None:
            low = high = None
        else:
            low, high = (np.asarray(b, dtype=np.float32) for b in observation_bounds)
            if low.shape != (8,) or high.shape != (8,) or not np.all(low <= high):
                raise ValueError(f"observation_bounds = {observation_bounds!r} is not allowed: must be "
                                 "(low, high), 8 values each, low <= high")
        self.actions, self.observation_bounds = actions, (low, high)
        if not callable(policy):
            raise ValueError(f"policy = {policy!r} is not allowed: must be callable observations -> actions")
        if not isinstance(name, str) or not name:
            raise ValueError(f"name = {name!r} is not allowed: must be a non-empty string")
        self.policy = policy
        self.name = name
        self._reset_hook = reset

    def _reset(self, rngs):
        if self._reset_hook is not None:
            self._reset_hook(rngs)

    def _step(self, t, y, r):
        low, high = self.observation_bounds
        obs = np.concatenate([y, r], axis=1).astype(np.float32)
        if low is not None:
            obs = to_observation32(obs, low, high)
        u = np.asarray(self.policy(obs), dtype=float)
        B = y.shape[0]
        if u.size != B:
            raise ControllerError(f"{self.name}: the policy returned shape {u.shape} for {B} observation(s): "
                                  f"expected ({B},) or ({B}, 1)")
        u = u.reshape(B)
        if self.actions == "normalised":
            if not np.all(np.isfinite(u)):  # the contract reports a non-finite input; clip would hide it
                return u, {}
            u = force_from_normalised(u, self.u_min, self.u_max)
        return u, {}


def policy_spec(policy: Callable, name: str = "policy", reset: Callable | None = None, actions: str = "force"):
    """A :class:`~studies.experiment.specs.ControllerSpec` for ``run_study`` that wraps ``policy``.

    Each scenario gets a :class:`PolicyController` with its ``dt``, input bounds and the
    environment's observation bounds (:func:`~studies.interop.env.observation_bounds`), so
    the policy sees in a study what it sees in :class:`~studies.interop.env.CraneEnv`.

    Examples
    --------
    >>> from studies import run_study
    >>> study = run_study([policy_spec(lambda obs: 200.0 * (obs[:, 5] - obs[:, 0]) - 300.0 * obs[:, 1],
    ...                                name="pd-agent"), "pid"], ["none"])
    >>> study.runs[["controller", "status"]].values.tolist()
    [['pd-agent', 'ok'], ['pid', 'ok']]
    """
    from ..experiment.specs import ControllerSpec

    def factory(sc):
        return PolicyController(policy, dt=sc.dt, u_min=sc.u_min, u_max=sc.u_max, name=name, reset=reset,
                                actions=actions, observation_bounds=observation_bounds(sc))

    return ControllerSpec(name, factory)
