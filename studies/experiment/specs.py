"""What a study is made of: controller specs, uncertain parameters, and the seed rule.

One :class:`ControllerSpec` says how to build a controller for a scenario (a registry name
with gains and options, or a factory); one :class:`ParameterRange` says how an uncertain
plant parameter is drawn; :func:`run_seed` is the one rule that turns a base seed and a run
index into the seed of that run's disturbance, sensor noise and controller initial state.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import KW_ONLY, dataclass, fields
from typing import Callable

import numpy as np

from ocp_crane import CraneParams
from ocp_crane.model import RUNTIME_PARAMETERS

__all__ = ["ControllerSpec", "ParameterRange", "controller_spec", "run_seed", "UNCERTAIN_PARAMETERS"]

#: Plant fields a campaign may draw (the run-time parameters of the compiled plant).
UNCERTAIN_PARAMETERS = tuple(RUNTIME_PARAMETERS)
_SCALES = ("linear", "log")


def run_seed(seed: int, index: int) -> int:
    """Seed of run ``index`` under base seed ``seed``: ``SeedSequence([seed, index])``, 32 bits.

    The one seed rule of the project: a scenario's runs (:meth:`Scenario.run_seeds`) and a
    campaign's draws use it, so run ``i`` of every controller sees the same disturbance.
    """
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


def check_number(owner, name, value, *, positive=False) -> float:
    """``value`` as a float, or a ``ValueError`` naming ``owner.name`` (finite; ``> 0`` if ``positive``)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
            or not math.isfinite(value) or (positive and value <= 0):
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be finite"
                         + (" and > 0" if positive else ""))
    return float(value)


def check_integer(owner, name, value, lo, hi=None) -> int:
    """``value`` as an int in ``[lo, hi]``, or a ``ValueError`` naming ``owner.name``."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lo \
            or (hi is not None and value > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{owner}.{name} = {value!r} is not allowed: must be an integer {rng}")
    return int(value)


@dataclass(frozen=True, kw_only=True)
class ParameterRange:
    """An uncertain plant parameter, drawn uniformly in ``[low, high]`` (or log-uniformly).

    Parameters
    ----------
    name : str
        A field of :class:`~ocp_crane.CraneParams` in :data:`UNCERTAIN_PARAMETERS`
        (e.g. ``"C_a"``, ``"C_d"``, ``"EI"``, ``"m_r"``, ``"c"``).
    low, high : float
        Bounds in the field's SI unit, ``low < high``; both must be valid values of the field.
    scale : {"linear", "log"}
        ``"log"`` draws ``log(value)`` uniformly (needs ``low > 0``).
    """

    name: str
    low: float
    high: float
    scale: str = "linear"

    def __post_init__(self):
        if self.name not in UNCERTAIN_PARAMETERS:
            raise ValueError(f"ParameterRange.name = {self.name!r} is not allowed: must be one of "
                             f"{', '.join(UNCERTAIN_PARAMETERS)}")
        low = check_number("ParameterRange", "low", self.low)
        high = check_number("ParameterRange", "high", self.high)
        if not low < high:
            raise ValueError(f"ParameterRange({self.name}).high = {high!r} is not allowed: must be > low = {low!r}")
        if self.scale not in _SCALES:
            raise ValueError(f"ParameterRange.scale = {self.scale!r} is not allowed: must be one of {_SCALES}")
        if self.scale == "log" and low <= 0:
            raise ValueError(f"ParameterRange({self.name}).low = {low!r} is not allowed with scale 'log': must be > 0")
        for v in (low, high):  # the bounds must be valid plant parameters
            try:
                CraneParams(**{self.name: v})
            except ValueError as exc:
                raise ValueError(f"ParameterRange({self.name}) bound {v!r} is not allowed: {exc}") from None
        object.__setattr__(self, "low", low)
        object.__setattr__(self, "high", high)

    def scale_unit(self, u: np.ndarray) -> np.ndarray:
        """Map unit-interval samples ``u`` to values in ``[low, high]``."""
        if self.scale == "log":
            return np.exp(math.log(self.low) + u * (math.log(self.high) - math.log(self.low)))
        return self.low + u * (self.high - self.low)


def default_gains(controller: str):
    """The default gains object of registry controller ``controller`` (``None`` if it takes no gains)."""
    from controllers import controller_record

    gcls = controller_record(controller).gains_type
    return None if gcls is None else gcls()


def build_gains(controller: str, gains: dict):
    """The gains object of ``controller`` with ``gains`` replacing its defaults.

    Parameters
    ----------
    controller : str
        A registry name of :func:`controllers.make_controller`.
    gains : dict
        Field name -> value.

    Returns
    -------
    frozen dataclass or None
        ``None`` when ``gains`` is empty (the controller's defaults).

    Raises
    ------
    ValueError
        Unknown controller, unknown gain name (listing the allowed ones) or a bad value.
    """
    if not gains:
        return None
    from controllers import controller_record

    gcls = controller_record(controller).gains_type
    if gcls is None:
        raise ValueError(f"controller {controller!r} takes no gains")
    allowed = [f.name for f in fields(gcls)]
    unknown = sorted(set(gains) - set(allowed))
    if unknown:
        raise ValueError(f"{gcls.__name__} has no gain {unknown[0]!r}: allowed are {', '.join(allowed)}")
    return gcls(**gains)


@dataclass(frozen=True)
class ControllerSpec:
    """How a study builds a controller for a scenario.

    Either a registered name (:func:`controllers.controller_names`) with gain overrides and
    options, or a ``factory(scenario) -> Controller`` for a controller the registry does not
    know. A spec with a factory runs in memory only: it has no configuration to store.

    Parameters
    ----------
    name : str
        Registry name (or, with a factory, the name in tables).
    factory : callable, optional
        ``factory(scenario) -> Controller``: a fresh controller designed with
        ``scenario.design_params``, period ``scenario.dt`` and bounds ``scenario.u_min/u_max``.
    label : str
        Name in tables (default: ``name``); two specs of one controller need two labels.
    gains : dict
        Gain overrides (fields of the controller's gains dataclass); registry specs only.
    options : dict
        Keyword options of the controller class; registry specs only.

    Examples
    --------
    >>> ControllerSpec("pid", gains={"Kp": 450.0}).label
    'pid'
    """

    name: str
    factory: Callable | None = None
    _: KW_ONLY
    label: str = ""
    gains: dict = dataclasses.field(default_factory=dict)
    options: dict = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"ControllerSpec.name = {self.name!r} is not allowed: must be a controller name")
        if self.factory is not None and not callable(self.factory):
            raise ValueError(f"ControllerSpec.factory = {self.factory!r} is not allowed: must be callable")
        if self.factory is not None and (self.gains or self.options):
            raise ValueError(f"ControllerSpec({self.name!r}) is not allowed: gains and options are for "
                             "registry controllers, a factory sets its own")
        if not self.label:
            object.__setattr__(self, "label", self.name)
        object.__setattr__(self, "gains", dict(self.gains))
        object.__setattr__(self, "options", dict(self.options))

    def build(self, scenario, *, design_params: CraneParams | None = None):
        """A fresh controller for ``scenario`` (period, bounds and design model from it).

        Parameters
        ----------
        scenario : studies.experiment.scenarios.Scenario
        design_params : CraneParams, optional
            Design with these parameters instead of ``scenario.design_params`` (a campaign
            with ``design = "drawn"``).
        """
        if self.factory is not None:
            sc = scenario if design_params is None else scenario.with_(design=design_params)
            return self.factory(sc)
        from controllers import make_controller

        design = scenario.design_params if design_params is None else design_params
        # the scenario's input bounds unless the spec's options set the controller's own
        options = {"u_min": scenario.u_min, "u_max": scenario.u_max, **self.options}
        return make_controller(self.name, design_params=design, dt=scenario.dt,
                               gains=build_gains(self.name, self.gains), **options)

    def to_config(self) -> dict:
        """Plain dict (for hashing and study files); a factory is named by its qualified name."""
        config = {"name": self.name, "label": self.label, "gains": dict(self.gains),
                  "options": dict(self.options)}
        if self.factory is not None:
            config["factory"] = f"{getattr(self.factory, '__module__', '?')}:" \
                                f"{getattr(self.factory, '__qualname__', repr(self.factory))}"
        return config

    def effective_gains(self):
        """The gains the controller runs with, defaults included (``None``: a factory or no gains)."""
        if self.factory is not None:
            return None
        return build_gains(self.name, self.gains) if self.gains else default_gains(self.name)


def controller_spec(controller, *, scenario=None, **options) -> ControllerSpec:
    """A :class:`ControllerSpec` from a registry name, a spec, or ``factory(scenario)``.

    Parameters
    ----------
    controller : str, ControllerSpec or callable
        A registered name (:func:`controllers.controller_names`: built with
        :func:`controllers.make_controller` and ``options``; case-insensitive; ablations and
        installed plug-ins included), a spec, or a factory ``factory(scenario) -> Controller``, named
        by its ``name`` attribute, else by the ``name`` of the controller it builds for
        ``scenario``, else by its function name.
    scenario : Scenario, optional
        Used only to name a factory.

    Raises
    ------
    ValueError
        For an unknown name, listing the available ones.
    """
    if isinstance(controller, ControllerSpec):
        return controller
    if isinstance(controller, str):
        from controllers import controller_names

        allowed = controller_names()
        controller = {a.lower(): a for a in allowed}.get(controller.lower(), controller)
        if controller not in allowed:
            import difflib

            close = difflib.get_close_matches(controller.lower(), allowed, n=1, cutoff=0.6)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise ValueError(f"unknown controller {controller!r}{hint}: allowed are {', '.join(allowed)}")
        return ControllerSpec(controller, options=options)
    if callable(controller):
        name = getattr(controller, "name", None)
        if name is None and scenario is not None:  # the name of the controller it builds (not "<lambda>")
            name = getattr(controller(scenario), "name", None)
        name = name or getattr(controller, "__name__", "controller")
        return ControllerSpec(str(name), controller)
    raise ValueError(f"controller = {controller!r} is not allowed: give a name, a ControllerSpec "
                     "or a factory(scenario) -> Controller")
