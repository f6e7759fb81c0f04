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

Every controller has one public record (:class:`ControllerRecord`, :mod:`controllers.registry`):
its name, entry point, group, gains class and search space; whatever lists or builds
controllers reads it. Names are case-insensitive. Controllers of other packages join by name
through the ``ocp_crane.controllers`` entry-point group, and a ``module:Class`` path loads one
directly (:mod:`controllers.plugins`); both are run through the contract check when they load.
"""

from __future__ import annotations

from .base import Controller, ControllerError
from .check import ControllerCheckError, ControllerCheckReport, check_controller
from .registry import (ABLATION_NAMES, CONTROLLER_NAMES, ControllerRecord, controller_class, controller_names,
                       controller_record)
from .search import Choice, Constraint, SearchSpace, SearchSpaceError, Tunable

__all__ = ["CONTROLLER_NAMES", "ABLATION_NAMES", "ControllerRecord", "controller_record", "controller_class",
           "controller_names", "make_controller", "check_controller", "ControllerCheckError", "ControllerCheckReport",
           "Controller", "ControllerError", "SearchSpace", "Tunable", "Choice", "Constraint",
           "SearchSpaceError"]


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
