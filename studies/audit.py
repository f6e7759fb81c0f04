"""Moved to :mod:`studies.analysis.audit`; this path stays importable for one release."""

from ._moved import warn_moved
from .analysis.audit import *  # noqa: F401,F403

_MOVED_TO = "studies.analysis.audit"
warn_moved(__name__, _MOVED_TO)
