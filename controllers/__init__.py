"""Controllers for the deep-sea crane, all following :class:`controllers.base.Controller`.

The registry maps names to lazy import strings, so ``import controllers`` imports neither
torch nor any controller module::

    from controllers import make_controller
    ctrl = make_controller("pid", dt=0.1)

============  ================================================  =========================================
name          class                                             what it is
============  ================================================  =========================================
``pid``       :class:`controllers.pid.PidController`            PID on ``e1`` (derivative on measurement)
``lqr``       :class:`controllers.lqr.LqrController`            LQR + steady-state Kalman filter
``hsmc``      :class:`controllers.hsmc.HsmcController`          fixed-gain hierarchical SMC (one mode)
``nnsmc``     :class:`controllers.nnsmc.NnSmcController`        RBF-network SMC, no sway feedback
``proposed``  :class:`controllers.proposed.ProposedController`  the paper's adaptive HSMC + NN
``nmpc``      :class:`controllers.nmpc.NmpcController`          NMPC on the CasADi model
============  ================================================  =========================================

:func:`check_controller` checks any controller (a new one first) against the contract of
:class:`controllers.base.Controller`.
"""

from __future__ import annotations

import importlib

from .check import ControllerCheckError, ControllerCheckReport, check_controller

__all__ = ["CONTROLLER_NAMES", "controller_class", "make_controller", "check_controller",
           "ControllerCheckError", "ControllerCheckReport"]

#: Registered controller names, in table order.
CONTROLLER_NAMES = ("pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc")

_REGISTRY = {
    "pid": "controllers.pid:PidController",
    "lqr": "controllers.lqr:LqrController",
    "hsmc": "controllers.hsmc:HsmcController",
    "nnsmc": "controllers.nnsmc:NnSmcController",
    "proposed": "controllers.proposed:ProposedController",
    "nmpc": "controllers.nmpc:NmpcController",
}


def controller_class(name: str):
    """The controller class registered as ``name`` (imported on first use).

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLER_NAMES`.

    Returns
    -------
    type
        A subclass of :class:`controllers.base.Controller`.

    Raises
    ------
    ValueError
        For an unknown name, listing the allowed ones.
    """
    if name not in _REGISTRY:
        raise ValueError(f"controller {name!r} is not known: must be one of {CONTROLLER_NAMES}")
    module, _, attr = _REGISTRY[name].partition(":")
    return getattr(importlib.import_module(module), attr)


def make_controller(name: str, *, design_params=None, dt: float = 0.1, gains=None,
                    u_min: float = -200.0, u_max: float = 200.0, **options):
    """Build the controller registered as ``name``.

    Parameters
    ----------
    name : str
        One of :data:`CONTROLLER_NAMES`.
    design_params : ocp_crane.CraneParams, optional
        Parameters of the controller's own design model (model-based controllers; default
        :class:`~ocp_crane.CraneParams`). Never the plant itself.
    dt : float
        Sample period [s].
    gains : frozen dataclass, optional
        The controller's gains object (``PidGains``, ``LqrWeights``, ...); ``None`` for
        SPEC's defaults.
    u_min, u_max : float
        Input bounds [N].
    **options
        Keyword options of that controller class (a misspelt one raises ``TypeError``).

    Returns
    -------
    controllers.base.Controller
    """
    cls = controller_class(name)
    return cls(gains=gains, design_params=design_params, dt=dt, u_min=u_min, u_max=u_max, **options)
