"""The wheel also carries the files the README and docs name beside the packages.

``pyproject.toml`` holds the project's metadata; this file only adds to the build: the examples
(``examples/**/*.toml``), the golden values (``tests/golden/*.json``) and the documentation's
sources (``docs/``: pages, ``conf.py``, its extensions, static files and study files) are copied
into the built package as ``studies/_shipped/<same path>``, where
:func:`studies.cli.common.shipped_file` finds them when there is no checkout (``crane study``,
``tune`` and ``robustness`` take a shipped example by name, ``crane docs`` builds the site from a
copy of the sources). ``MANIFEST.in`` puts them into the sdist, from which ``python -m build``
builds the wheel.
"""

import shutil
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

#: Globs, relative to the project root, of the files shipped inside the package.
SHIPPED = ("examples/**/*.toml", "tests/golden/*.json",
           "docs/*.md", "docs/*.py", "docs/*.toml", "docs/*.json", "docs/_ext/*.py", "docs/_static/*.*")


def copy_shipped(root: Path, target: Path) -> list[Path]:
    """Copy :data:`SHIPPED` from the project ``root`` to ``target`` (``<build>/studies/_shipped``),
    keeping their paths; returns the copies."""
    copies = []
    for pattern in SHIPPED:
        for src in sorted(root.glob(pattern)):
            dest = target / src.relative_to(root)
            dest.parent.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(src, dest)
            copies.append(dest)
    return copies


class BuildWithShippedFiles(build_py):
    """``build_py`` that also copies :data:`SHIPPED` into ``studies/_shipped``."""

    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):  # an editable install reads the checkout itself
            return
        copy_shipped(Path(__file__).resolve().parent, Path(self.build_lib) / "studies" / "_shipped")


if __name__ == "__main__":  # setuptools runs this file as __main__; tests import copy_shipped
    setup(cmdclass={"build_py": BuildWithShippedFiles})
