"""Interoperability: Gymnasium environments, controller/policy wrappers, NetCDF and .mat export.

Importing this package imports Gymnasium (when it is installed) and registers the environments
(:data:`~studies.interop.env.ENV_IDS`), one versioned id per ready-made scenario and one per
scenario family (no disturbance)::

    import gymnasium as gym
    import studies.interop                        # registers OcpCrane/Track-v0, ...
    env = gym.make("OcpCrane/Track-low-v0")       # the step under the low-frequency force
    envs = gym.make_vec("OcpCrane/Track-low-v0", num_envs=1024)   # batched: CraneVectorEnv

``gym.make("studies.interop:OcpCrane/Track-v0")`` imports it for you. ``import studies``
does not import this package (nor Gymnasium or xarray). The exports need no Gymnasium:
without it this package still gives them, and the environment classes raise an
``ImportError`` naming the extra to install.

- :class:`CraneEnv`, :class:`CraneVectorEnv`: a scenario's run with the agent choosing the force.
- :class:`ControllerPolicy`: a shipped controller acting in the environment;
  :class:`PolicyController` and :func:`policy_spec`: an agent as a controller in
  :func:`~studies.run.study.run_study`.
- :func:`result_to_dataset`, :func:`write_netcdf`, :func:`write_mat`, :func:`export_result`: a
  result's runs and time series for xarray, NetCDF readers and MATLAB (``crane compare
  --export netcdf|mat``, ``crane study --export``); :func:`to_dataset`: any runs' time series.
"""

from .export import EXPORT_FORMATS, export_result, load_netcdf, result_to_dataset, to_dataset, write_mat, write_netcdf
from .policy import ControllerPolicy, PolicyController, policy_spec

_ENV_NAMES = ("CraneEnv", "CraneVectorEnv", "RewardWeights", "OBSERVATION_LABELS", "ENV_IDS",
              "env_id", "register_envs")

__all__ = ["CraneEnv", "CraneVectorEnv", "RewardWeights", "OBSERVATION_LABELS", "ENV_IDS",
           "env_id", "register_envs", "ControllerPolicy", "PolicyController", "policy_spec", "to_dataset",
           "result_to_dataset", "write_netcdf", "load_netcdf", "write_mat", "export_result", "EXPORT_FORMATS"]

try:
    import gymnasium as _gymnasium  # noqa: F401  (only the environments need it)
except ImportError:
    _gymnasium = None

if _gymnasium is not None:
    from .env import ENV_IDS, OBSERVATION_LABELS, CraneEnv, RewardWeights, env_id, register_envs
    from .vector_env import CraneVectorEnv

    register_envs()
else:
    def __getattr__(name):
        if name in _ENV_NAMES:
            raise ImportError(f"studies.interop.{name} needs gymnasium, which is not installed: "
                              "pip install 'ocp-crane[interop]'")
        raise AttributeError(f"module 'studies.interop' has no attribute {name!r}")
