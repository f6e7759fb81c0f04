"""The API reference of the documentation: one page per public module, generated from the docstrings.

:func:`api_pages` returns the pages (MyST Markdown with autodoc inside ``eval-rst``); the docs
extension only writes them into the source tree. A package's page documents what it defines
and lists what its face re-exports (:func:`object_home` says where each name is documented).
"""

from __future__ import annotations

import inspect

__all__ = ["api_pages"]

#: The packages whose API the site documents.
PUBLIC_PACKAGES = ("ocp_crane", "controllers", "studies")


def public_modules(package: str) -> list[str]:
    """Importable public modules of ``package`` (names not starting with ``_``), sorted.

    Parameters
    ----------
    package : str
        A top-level package name, e.g. ``"ocp_crane"``.

    Returns
    -------
    list of str
        Dotted module names, the package itself first.
    """
    import importlib
    import pkgutil

    pkg = importlib.import_module(package)
    names = [info.name for info in pkgutil.walk_packages(pkg.__path__, prefix=package + ".")
             if not any(part.startswith("_") for part in info.name.split("."))]
    return [package] + sorted(names)


def object_home(module, name: str) -> str:
    """Dotted name of the module that defines ``module.name`` (for data: whose ``__all__`` has it)."""
    import importlib

    obj = getattr(module, name, None)
    if inspect.isclass(obj) or inspect.isfunction(obj):
        return f"{obj.__module__}.{name}"
    if hasattr(module, "__path__"):
        for m in public_modules(module.__name__)[1:]:
            if name in getattr(importlib.import_module(m), "__all__", ()):
                return f"{m}.{name}"
    return f"{module.__name__}.{name}"


def api_pages(packages=PUBLIC_PACKAGES) -> dict[str, str]:
    """The API reference: ``{"index.md": ..., "<module>.md": ...}``, one page per public module.

    A package's page documents what it defines itself and lists what it re-exports; a
    module's page has a summary table of its ``__all__``, then the entries (autodoc inside
    ``eval-rst``: autodoc emits reStructuredText).

    Parameters
    ----------
    packages : sequence of str

    Returns
    -------
    dict of str to str
        File name (relative to the ``api`` folder) -> MyST Markdown.
    """
    import importlib

    mods = [m for pkg in packages for m in public_modules(pkg)]
    out = {}
    for m in mods:
        module = importlib.import_module(m)
        exported = getattr(module, "__all__", None)
        if hasattr(module, "__path__"):
            own = [n for n in (exported or ()) if object_home(module, n) == f"{m}.{n}"]
            members = f"   :members: {', '.join(own)}\n" if own else "   :no-members:\n"
            text = f"# `{m}`\n\n```{{eval-rst}}\n.. automodule:: {m}\n{members}```\n"
            reexported = [n for n in (exported or ()) if n not in own]
            if reexported:
                text += "\nRe-exported here, documented in their modules: " + ", ".join(
                    f"{{py:obj}}`~{object_home(module, n)}`" for n in reexported) + "\n"
        else:
            names = exported if exported is not None else sorted(
                n for n, o in vars(module).items() if not n.startswith("_")
                and getattr(o, "__module__", None) == m and (inspect.isclass(o) or inspect.isfunction(o)))
            summary = ""
            if names:  # directive content: placed after the module docstring, before the members
                summary = ("   .. autosummary::\n      :nosignatures:\n\n"
                           + "".join(f"      {n}\n" for n in names) + "\n")
            text = f"# `{m}`\n\n```{{eval-rst}}\n.. automodule:: {m}\n\n{summary}```\n"
        out[f"{m}.md"] = text
    toc = "\n".join(mods)
    out["index.md"] = ("# API reference\n\nGenerated from the docstrings of the public modules (those not "
                       "starting with `_`); each documents its `__all__`.\n\n"
                       f"```{{toctree}}\n:maxdepth: 1\n\n{toc}\n```\n")
    return out
