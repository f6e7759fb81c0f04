"""Controllers from other packages: the ``ocp_crane.controllers`` entry-point group.

A package makes its controller usable by name everywhere a controller name is accepted
(``crane simulate --controller``, ``crane compare --controllers``, a study file's
``[[controllers]] name``, :func:`controllers.make_controller`) by declaring, in its own
``pyproject.toml``::

    [project.entry-points."ocp_crane.controllers"]
    mypd = "mypkg.pd:PdController"

and being installed (``pip install -e .``). The class must subclass
:class:`controllers.base.Controller` and take the keyword arguments of
:func:`controllers.make_controller` (``gains``, ``design_params``, ``dt``, ``u_min``,
``u_max``). When it is first loaded in a process it is run through
:func:`controllers.check_controller`; a controller that breaks the contract is refused with
that check's message (:class:`PluginError`). Built-in names win over a plug-in of the same
name; names are case-insensitive.

Plug-ins never join a comparison on their own: ``crane compare`` runs the shipped controllers
unless the user names others (``--controllers``, a study file) or asks for every installed
plug-in (``--with-plugins``, :func:`usable_plugins`), which skips a plug-in that fails to load
or to pass the check with one warning line naming it and why.

A ``module:Class`` path (:func:`import_controller`) loads a class without an entry point.
That imports and runs code named by the caller, so a study file (possibly someone else's)
may use it only when the user says so on the command line (``crane study --allow-import``).
"""

from __future__ import annotations

import functools
import importlib
import re

__all__ = ["ENTRY_POINT_GROUP", "PluginError", "plugin_names", "plugin_origin", "load_plugin", "usable_plugins",
           "import_controller", "is_import_path"]

#: The entry-point group read for controller plug-ins.
ENTRY_POINT_GROUP = "ocp_crane.controllers"
_IMPORT_PATH = re.compile(r"^[A-Za-z_][\w.]*:[A-Za-z_]\w*$")


class PluginError(ValueError):
    """A plug-in controller could not be loaded or broke the contract; one line naming it."""


def is_import_path(name: str) -> bool:
    """True for a ``module:Class`` path (rather than a registered name)."""
    return isinstance(name, str) and bool(_IMPORT_PATH.match(name))


@functools.lru_cache(maxsize=1)
def _entry_points() -> dict:
    from importlib.metadata import entry_points

    out = {}
    for ep in entry_points(group=ENTRY_POINT_GROUP):
        out.setdefault(ep.name.lower(), ep)
    return out


def plugin_names() -> tuple[str, ...]:
    """Names (lower case) of the installed controller plug-ins, sorted; nothing is imported."""
    return tuple(sorted(_entry_points()))


def plugin_origin(name: str) -> str:
    """Where the installed plug-in ``name`` comes from, ``"module:Class"`` (its entry point's value)."""
    ep = _entry_points().get(str(name).lower())
    if ep is None:
        raise PluginError(f"no controller plug-in {name!r} is installed (entry-point group {ENTRY_POINT_GROUP!r})")
    return ep.value


def usable_plugins(exclude=()) -> tuple[tuple[str, ...], dict[str, str]]:
    """The installed plug-ins that load and pass the contract check, and why the others do not.

    Parameters
    ----------
    exclude : iterable of str
        Names not to consider (the built-in names, which win over a plug-in of the same name).

    Returns
    -------
    names : tuple of str
        Usable plug-ins (lower case), sorted.
    skipped : dict of str to str
        Every other installed plug-in -> the one-line reason (:class:`PluginError`'s message).
    """
    exclude = {str(n).lower() for n in exclude}
    names, skipped = [], {}
    for name in plugin_names():
        if name in exclude:
            continue
        try:
            load_plugin(name)
        except PluginError as exc:
            skipped[name] = " ".join(str(exc).split("\n"))  # one line, whatever the check said
        else:
            names.append(name)
    return tuple(names), skipped


def refresh() -> None:
    """Forget the cached entry points and checks (after installing a plug-in in this process)."""
    _entry_points.cache_clear()
    _checked.cache_clear()


def load_plugin(name: str):
    """The class of the installed plug-in ``name`` (case-insensitive), checked.

    Raises
    ------
    PluginError
        No such plug-in, it fails to import, it is not a Controller, or it breaks the contract.
    """
    ep = _entry_points().get(str(name).lower())
    if ep is None:
        raise PluginError(f"no controller plug-in {name!r} is installed (entry-point group {ENTRY_POINT_GROUP!r})")
    try:
        cls = ep.load()
    except Exception as exc:  # any import-time failure of someone else's package is reported, not raised raw
        raise PluginError(f"controller plug-in {ep.name!r} ({ep.value}) failed to load: "
                          f"{type(exc).__name__}: {exc}") from None
    return _checked(cls, f"plug-in {ep.name!r} ({ep.value})")


def import_controller(path: str):
    """The controller class at ``path = "module:Class"``, imported and checked.

    This runs the module's code: never call it on a path from an untrusted file without the
    user's consent.

    Raises
    ------
    PluginError
        Bad path, import failure, not a Controller, or a broken contract.
    """
    if not is_import_path(path):
        raise PluginError(f"controller {path!r} is not allowed: a class path must look like 'module:Class'")
    module, _, attr = path.partition(":")
    try:
        cls = getattr(importlib.import_module(module), attr)
    except Exception as exc:  # report any failure of the imported code in one line
        raise PluginError(f"controller {path!r} failed to load: {type(exc).__name__}: {exc}") from None
    return _checked(cls, f"{path!r}")


@functools.lru_cache(maxsize=None)
def _checked(cls, origin: str):
    """``cls`` after the contract check (once per class and process)."""
    from .base import Controller

    if not (isinstance(cls, type) and issubclass(cls, Controller)):
        raise PluginError(f"controller {origin} is refused: {cls!r} is not a subclass of controllers.base.Controller")
    try:
        from .check import check_controller
    except ImportError:  # the contract check is not in this version of the package: the subclass test only
        return cls
    try:
        # a plug-in may use batched (BLAS) products: its batch = single runs to 1e-12, not bits
        check_controller(lambda: cls(dt=0.1), rtol=1e-12, atol=1e-12)
    except Exception as exc:  # the check's message says which property broke
        raise PluginError(f"controller {origin} is refused: {exc}") from None
    return cls
