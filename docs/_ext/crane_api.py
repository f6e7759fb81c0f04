"""Sphinx extension: the API reference (:func:`studies.report.api_pages.api_pages`) and two autodoc fixes."""

from __future__ import annotations

import importlib
from pathlib import Path

from studies.report.api_pages import PUBLIC_PACKAGES, api_pages, object_home

#: numpydoc section titles; numpydoc leaves them as rST sections in *module* docstrings.
_SECTIONS = ("Parameters", "Returns", "Yields", "Raises", "Warns", "See Also", "Notes", "References",
             "Examples", "Attributes", "Methods")


def write_if_changed(path: Path, text: str) -> None:
    """Write ``text`` unless ``path`` holds it already (keeps Sphinx's rebuilds incremental)."""
    if not path.exists() or path.read_text() != text:
        path.write_text(text)


def _write_api(app):
    api, pages = Path(app.srcdir) / "api", api_pages()
    api.mkdir(exist_ok=True)
    for stale in set(p.name for p in api.glob("*.md")) - set(pages):  # modules that moved or went away
        (api / stale).unlink()
    for name, text in pages.items():
        write_if_changed(api / name, text)


def _module_sections_as_rubrics(app, what, name, obj, options, lines):
    # numpydoc reformats functions and classes, not modules: two modules' "Examples" sections
    # would become one label on two pages, so they become rubrics
    if what != "module":
        return
    for i in range(len(lines) - 1):
        title, rule = lines[i].strip(), lines[i + 1].strip()
        if title in _SECTIONS and rule and set(rule) == {"-"} and len(rule) >= len(title):
            lines[i:i + 2] = [f".. rubric:: {title}", ""]


def _resolve_reexport(app, env, node, contnode):
    # ``ocp_crane.CraneParams`` is documented as ``ocp_crane.params.CraneParams``: retry there.
    # The longest importable prefix is the package (a subpackage too: ocp_crane.ocp), then the
    # re-exported name, then perhaps its attribute (ocp_crane.ocp.OcpSolver.solve).
    parts = node.get("reftarget", "").split(".")
    if node.get("refdomain") != "py" or parts[0] not in PUBLIC_PACKAGES or len(parts) < 2:
        return None
    for i in range(len(parts) - 1, 0, -1):
        try:
            module = importlib.import_module(".".join(parts[:i]))
            break
        except ImportError:
            continue
    else:
        return None
    name, rest = parts[i], "".join("." + p for p in parts[i + 1:])
    if not hasattr(module, "__path__") or not hasattr(module, name):
        return None
    home = object_home(module, name)
    if home == f"{module.__name__}.{name}":
        return None
    return env.get_domain("py").resolve_xref(env, node.get("refdoc"), app.builder, node.get("reftype"),
                                             home + rest, node, contnode)


def setup(app):
    """Register the extension (API pages at ``builder-inited``, the autodoc hooks)."""
    app.connect("builder-inited", _write_api)
    app.connect("autodoc-process-docstring", _module_sections_as_rubrics)
    app.connect("missing-reference", _resolve_reexport)
    return {"version": "2", "parallel_read_safe": True, "parallel_write_safe": True}
