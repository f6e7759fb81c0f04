"""Moved to :mod:`studies.analysis.statistics`; this path stays importable for one release."""

from ._moved import warn_moved
from .analysis.statistics import *  # noqa: F401,F403

_MOVED_TO = "studies.analysis.statistics"
warn_moved(__name__, _MOVED_TO)
