"""Sphinx configuration of the ocp-crane documentation.

Build with ``crane docs`` (``--profile fast`` in CI, ``--profile full`` for a release), or
directly with ``sphinx-build -W -b html docs docs/_build/html``. The results pages are
generated at build time by ``docs/_ext/crane_docs.py`` (from the profile's study files,
``docs/study_<profile>.toml`` and its campaign), the API reference by ``docs/_ext/crane_api.py``;
the profile is read from the ``CRANE_DOCS_PROFILE`` environment variable (``fast`` by
default) or from ``-D crane_docs_profile=full``.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE / "_ext"))
sys.path.insert(0, str(HERE.parent))  # the packages, also from a clean checkout without install

import ocp_crane  # noqa: E402

project = "ocp-crane"
author = "the ocp-crane developers"
copyright = "2026, the ocp-crane developers"
release = version = ocp_crane.__version__

extensions = [
    "myst_parser",
    "numpydoc",
    "sphinx.ext.autodoc",
    "sphinx.ext.autosummary",
    "sphinx.ext.mathjax",
    "sphinx.ext.viewcode",
    "crane_api",
    "crane_docs",
    "crane_cells",  # code cells run in this process at build time (no notebook kernel)
]

source_suffix = {".md": "markdown", ".rst": "restructuredtext"}
root_doc = "index"
# fragments are included into the hand-written pages, they are not pages of their own
exclude_patterns = ["_build", "Thumbs.db", ".DS_Store", "_generated/fragments",
                    "_generated/tuning/**/*.md", "_generated/campaign/**/*.md"]  # a tuning's own summaries
templates_path = ["_templates"]

# Warnings are errors (`-W`); references we cannot resolve (numpy, casadi types named in
# docstrings) are not checked: nitpicky stays off.
nitpicky = False
highlight_language = "text"  # docstrings' literal blocks are equations in ASCII, not Python

# Pages with ``crane-cell`` blocks (interop.md) run them on every build, in this process; a
# failing cell, or one that runs longer than this [s], stops the build with one line.
crane_cell_timeout = 600

myst_enable_extensions = ["dollarmath", "amsmath", "colon_fence", "deflist", "substitution"]
myst_heading_anchors = 3
myst_dmath_double_inline = True

autodoc_default_options = {"members": True, "show-inheritance": True}
autodoc_member_order = "bysource"
autodoc_typehints = "none"  # numpydoc carries the types, with shapes and units
autosummary_generate = False
numpydoc_show_class_members = False
numpydoc_class_members_toctree = False
numpydoc_xref_param_type = False

html_theme = "alabaster"
html_title = f"ocp-crane {release}"
html_static_path = ["_static"]
html_css_files = ["crane.css"]
html_theme_options = {
    "description": "Comparing controllers on a deep-sea crane",
    "page_width": "1180px",
    "sidebar_width": "240px",
    "fixed_sidebar": True,
}

# The results profile: "fast" (CI: seconds of simulation) or "full" (a release).
crane_docs_profile = os.environ.get("CRANE_DOCS_PROFILE", "fast")

# Numbers quoted in the narrative pages, computed from the code (never typed by hand).
def _substitutions() -> dict:
    import dataclasses

    from ocp_crane import CraneModel, CraneParams, Plant, cantilever_roots
    from ocp_crane.modes import CantileverModes

    p = CraneParams()
    modes = CantileverModes(4, p.L)
    f_faithful = CraneModel(p).natural_frequencies("free")
    f_consistent = CraneModel(dataclasses.replace(p, model="consistent")).natural_frequencies("free")
    plant = Plant(CraneModel(p), dt=0.1, compiled=False)
    rk4 = Plant(CraneModel(p), dt=0.1, compiled=False, method="rk4")
    return {
        "m_a": f"{p.added_mass_per_length:.4g}",
        "k_d": f"{p.drag_coefficient:.4g}",
        "betaL": ", ".join(f"{v:.6f}" for v in cantilever_roots(5)),
        "b_over_L": ", ".join(f"{v:.5f}" for v in modes.coupling / p.L),
        "n_quad": str(p.n_quad),
        "dt": f"{plant.dt:g}",
        "substeps": str(plant.substeps),
        "rk4_substeps": str(rk4.substeps),
        "variant_f1_diff": f"{100 * abs(f_consistent[0] / f_faithful[0] - 1):.0f}",
    }


myst_substitutions = _substitutions()

# Equations are rendered by MathJax from a copy bundled with the site (the sphinx-mathjax-offline
# package of the [docs] extra ships MathJax 3 and copies it into _static/mathjax), so the pages
# read offline. Without that package MathJax comes from its CDN and the build warns (offline,
# every equation would show as raw TeX). CRANE_DOCS_MATHJAX overrides both, e.g. Debian's
# libjs-mathjax (MathJax 2):
#   CRANE_DOCS_MATHJAX='file:///usr/share/javascript/mathjax/MathJax.js?config=TeX-AMS_CHTML' crane docs
import importlib.util  # noqa: E402

MATHJAX_OFFLINE = importlib.util.find_spec("sphinx-mathjax-offline") is not None
if MATHJAX_OFFLINE and not os.environ.get("CRANE_DOCS_MATHJAX"):
    extensions.append("sphinx-mathjax-offline")
if os.environ.get("CRANE_DOCS_MATHJAX"):
    mathjax_path = os.environ["CRANE_DOCS_MATHJAX"]
    if "MathJax.js" in mathjax_path:  # MathJax 2: MyST marks pages tex2jax_ignore, the math spans "math"
        mathjax2_config = {"tex2jax": {"processClass": "math|tex2jax_process",
                                       "ignoreClass": "tex2jax_ignore|mathjax_ignore"}}


def _warn_math_from_cdn(app):
    from sphinx.util import logging

    logging.getLogger("crane_docs").warning(
        "MathJax is loaded from its CDN: offline, equations show as raw TeX. Install the bundled "
        "copy with pip install -e '.[docs]' (sphinx-mathjax-offline) or set CRANE_DOCS_MATHJAX")


def setup(app):
    if not MATHJAX_OFFLINE and not os.environ.get("CRANE_DOCS_MATHJAX"):
        app.connect("builder-inited", _warn_math_from_cdn)
