"""The controller registry: one public record per controller (Gymnasium's ``EnvSpec`` spirit).

A :class:`ControllerRecord` says what a controller is called, where its class lives and to
which group it belongs, and reads from the class, on first use, what the studies need of it:
its gains class (:attr:`ControllerRecord.gains_type`) and its search space
(:attr:`ControllerRecord.search_space`). The built-in records are data (import strings), so
``import controllers`` imports no controller module and no torch; the installed plug-ins'
records come from their entry points (:mod:`controllers.plugins`).

Everything that lists, names or builds controllers (the command line, study, tuning, gains and
robustness files, the docs) reads these records and nothing else.

Examples
--------
>>> rec = controller_record("PID")
>>> rec.name, rec.entry_point, rec.group
('pid', 'controllers.pid:PidController', 'paper')
>>> rec.gains_type.__name__, rec.search_space.names
('PidGains', ('omega', 'zeta', 'pole_ratio', 'anti_windup', 'derivative'))
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass

__all__ = ["ControllerRecord", "CONTROLLER_NAMES", "ABLATION_NAMES", "GROUPS", "controller_record",
           "controller_names", "controller_class"]

#: The groups of records: the paper's comparison, the ablations of the proposed law, installed
#: plug-ins, and a class named by its ``module:Class`` path (not registered: the caller's code).
GROUPS = ("paper", "ablation", "plugin", "path")
#: Registered controller names, in table order (the default set of a comparison).
CONTROLLER_NAMES = ("pid", "lqr", "hsmc", "nnsmc", "proposed", "nmpc", "lq-preview")
#: Registered ablations of the proposed law (:mod:`controllers.ablations`), in table order.
ABLATION_NAMES = ("proposed-nn-off", "proposed-sigma-off", "proposed-theta-fixed", "proposed-theta-projection",
                  "proposed-eta-1e3", "proposed-eta-1e4")


@dataclass(frozen=True)
class ControllerRecord:
    """One registered controller.

    Attributes
    ----------
    name : str
        The name it is registered under (lower case): tables, the command line, study files.
    entry_point : str
        ``"module:Class"`` of its class.
    group : {"paper", "ablation", "plugin", "path"}
        :data:`GROUPS`.
    """

    name: str
    entry_point: str
    group: str

    def load(self) -> type:
        """The controller class (imported on first use; a plug-in is checked against the contract)."""
        if self.group == "plugin":
            from .plugins import load_plugin

            return load_plugin(self.name)
        if self.group == "path":  # imports and runs the code it names: the caller's say-so
            from .plugins import import_controller

            return import_controller(self.entry_point)
        module, _, attr = self.entry_point.partition(":")
        return getattr(importlib.import_module(module), attr)

    @property
    def gains_type(self) -> type | None:
        """The controller's frozen gains class (:attr:`controllers.base.Controller.gains_type`), or None."""
        return self.load().gains_type

    @property
    def search_space(self):
        """The tunable parameters of its gains (:class:`controllers.search.SearchSpace`), or None.

        A space declared for another gains class (an ablation inherits the proposed law's) is
        none of this controller's: its points would not be gains it accepts.
        """
        cls = self.load()
        space = cls.search_space
        return space if space is not None and space.gains_type is cls.gains_type else None


_BUILT_IN = {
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
_RECORDS = {name: ControllerRecord(name, path, "paper" if name in CONTROLLER_NAMES else "ablation")
            for name, path in _BUILT_IN.items()}


def _records() -> dict:
    """Every record: the built-ins, then the installed plug-ins' (a built-in name wins)."""
    from .plugins import plugin_names

    return {**_RECORDS, **{n: ControllerRecord(n, _plugin_entry(n), "plugin")
                           for n in plugin_names() if n not in _RECORDS}}


def _plugin_entry(name: str) -> str:
    from .plugins import plugin_origin

    return plugin_origin(name)


def controller_names(*, ablations: bool = True, plugins: bool = True) -> tuple[str, ...]:
    """Registered names, in table order: :data:`CONTROLLER_NAMES`, :data:`ABLATION_NAMES`, then the
    installed plug-ins' (sorted), without importing any controller."""
    groups = {"paper", *(("ablation",) if ablations else ()), *(("plugin",) if plugins else ())}
    return tuple(n for n, r in _records().items() if r.group in groups)


def controller_record(name: str) -> ControllerRecord:
    """The record of ``name`` (case-insensitive), or of a class at a ``module:Class`` path.

    Raises
    ------
    ValueError
        For an unknown name, with the closest known one and the allowed ones.
    """
    from .plugins import is_import_path

    if not isinstance(name, str):
        raise ValueError(f"controller {name!r} is not allowed: must be a name")
    if is_import_path(name):
        return ControllerRecord(name, name, "path")
    records = _records()
    key = name.strip().lower()
    if key in records:
        return records[key]
    import difflib

    allowed = tuple(records)
    close = difflib.get_close_matches(key, allowed, n=1, cutoff=0.6)
    hint = f" (did you mean {close[0]!r}?)" if close else ""
    raise ValueError(f"controller {name!r} is not known{hint}: must be one of {allowed}")


def controller_class(name: str):
    """The controller class registered as ``name`` (imported on first use), or at a ``module:Class`` path.

    Parameters
    ----------
    name : str
        One of :func:`controller_names` (case-insensitive), or a ``module:Class`` path
        (:func:`controllers.plugins.import_controller`: it imports and runs that code).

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
    return controller_record(name).load()
