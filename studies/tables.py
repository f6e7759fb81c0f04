"""Moved to :mod:`studies.analysis.tables`; this path stays importable for one release."""

from ._moved import warn_moved
from .analysis.tables import *  # noqa: F401,F403

_MOVED_TO = "studies.analysis.tables"
warn_moved(__name__, _MOVED_TO)
