"""Moved to :mod:`studies.cli.compare`; this path stays importable for one release."""

from ._moved import warn_moved
from .cli.compare import *  # noqa: F401,F403

_MOVED_TO = "studies.cli.compare"
warn_moved(__name__, _MOVED_TO)
