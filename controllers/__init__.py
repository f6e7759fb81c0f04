"""Controllers for the deep-sea crane, all following :class:`controllers.base.Controller`.

The registry maps names to lazy import strings, so ``import controllers`` imports neither
torch nor any controller module::

    from controllers import make_controller
    ctrl = make_controller("pid", dt=0.1)

==============  ===================================================  ===========================================
name            class                                                what it is
==============  ===================================================  ===========================================
``pid``         :class:`controllers.pid.PidController`               PID on ``e1`` (derivative on measurement)
``lqr``         :class:`controllers.lqr.LqrController`               LQR + steady-state Kalman filter
``hsmc``        :class:`controllers.hsmc.HsmcController`             fixed-gain hierarchical SMC (one mode)
``nnsmc``       :class:`controllers.nnsmc.NnSmcController`           RBF-network SMC, no sway feedback
``proposed``    :class:`controllers.proposed.ProposedController`     the paper's adaptive HSMC + NN
``nmpc``        :class:`controllers.nmpc.NmpcController`             NMPC on the CasADi model
``lq-preview``  :class:`controllers.lq_preview.LqPreviewController`  NMPC's cost, linear, unconstrained, clipped
==============  ===================================================  ===========================================

Ablations of the proposed law (:mod:`controllers.ablations`) are registered too, under
:data:`ABLATION_NAMES` (``proposed-nn-off``, ``proposed-sigma-off``, ``proposed-theta-fixed``,
``proposed-theta-projection``, ``proposed-eta-1e3``, ``proposed-eta-1e4``); they are accepted
wherever a name is, but are not in the default set :data:`CONTROLLER_NAMES`.

:func:`check_controller` checks any controller (a new one first) against the contract of
:class:`controllers.base.Controller`.

Names are case-insensitive. Controllers of other packages join by name through the
``ocp_crane.controllers`` entry-point group, and a ``module:Class`` path loads one directly
(:mod:`controllers.plugins`); both are run through the contract check when they load.
"""

from __future__ import annotations

import importlib

from .check import ControllerCheckError, ControllerCheckReport, check_controller

__all__ = ["CONTROLLER_NAMES", "ABLATION_NAMES", "controller_class", "controller_names", "make_controller",
           "check_controller",
           "ControllerCheckError", "ControllerCheckReport"]

#: Registered controller names, in table order.
CONTROLLER_NAMES = ("pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc", "lq-preview")
#: Registered ablations of the proposed law (:mod:`controllers.ablations`), in table order.
ABLATION_NAMES = ("proposed-nn-off", "proposed-sigma-off", "proposed-theta-fixed", "proposed-theta-projection",
                  "proposed-eta-1e3", "proposed-eta-1e4")

_REGISTRY = {
    "pid": "controllers.pid:PidController",
    "lqr": "controllers.lqr:LqrController",
    "hsmc": "controllers.hsmc:HsmcController",
    "nnsmc": "controllers.nnsmc:NnSmcController",
    "proposed": "controllers.proposed:ProposedController",
    "nmpc": "controllers.nmpc:NmpcController",
    "lq-preview": "controllers.lq_preview:LqPreviewController",
    "proposed-nn-off": "controllers.ablations:ProposedNnOff",
    "proposed-sigma-off": "controllers.ablations:ProposedSigmaOff",
    "proposed-theta-fixed": "controllers.ablations:ProposedThetaFixed",
    "proposed-theta-projection": "controllers.ablations:ProposedThetaProjection",
    "proposed-eta-1e3": "controllers.ablations:ProposedEta1e3",
    "proposed-eta-1e4": "controllers.ablations:ProposedEta1e4",
}


def controller_names() -> tuple[str, ...]:
    """Every name :func:`controller_class` accepts: :data:`CONTROLLER_NAMES`, :data:`ABLATION_NAMES`,
    then the installed plug-ins', without importing any."""
    from .plugins import plugin_names

    return CONTROLLER_NAMES + ABLATION_NAMES + tuple(n for n in plugin_names() if n not in _REGISTRY)


def controller_class(name: str):
    """The controller class registered as ``name`` (imported on first use).

    Parameters
    ----------
    name : str
        One of :func:`controller_names` (:data:`CONTROLLER_NAMES`, :data:`ABLATION_NAMES`, the
        installed plug-ins; case-insensitive), or a ``module:Class`` path.

    Returns
    -------
    type
        A subclass of :class:`controllers.base.Controller`.

    Raises
    ------
    ValueError
        For an unknown name (with the closest known one and the allowed ones), or a plug-in
        that fails to load or breaks the contract (:class:`controllers.plugins.PluginError`).
    """
    from . import plugins

    if not isinstance(name, str):
        raise ValueError(f"controller {name!r} is not allowed: must be a name")
    if plugins.is_import_path(name):
        return plugins.import_controller(name)
    key = name.strip().lower()
    if key in _REGISTRY:
        module, _, attr = _REGISTRY[key].partition(":")
        return getattr(importlib.import_module(module), attr)
    if key in plugins.plugin_names():
        return plugins.load_plugin(key)
    import difflib

    allowed = controller_names()
    close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"controller {name!r} is not known{hint}: must be one of {allowed}")


def make_controller(name: str, *, design_params=None, dt: float = 0.1, gains=None,
                    u_min: float = -200.0, u_max: float = 200.0, **options):
    """Build the controller registered as ``name``.

    Parameters
    ----------
    name : str
        One of :func:`controller_names` (case-insensitive), or a ``module:Class`` path.
    design_params : ocp_crane.CraneParams, optional
        Parameters of the controller's own design model (model-based controllers; default
        :class:`~ocp_crane.CraneParams`). Never the plant itself.
    dt : float
        Sample period [s].
    gains : frozen dataclass, optional
        The controller's gains object (``PidGains``, ``LqrWeights``, ...); ``None`` for
        the documented defaults (docs/decisions.md#default-gains).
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
