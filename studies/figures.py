"""Moved to :mod:`studies.report.figures`; this path stays importable for one release."""

from ._moved import warn_moved
from .report.figures import *  # noqa: F401,F403

_MOVED_TO = "studies.report.figures"
warn_moved(__name__, _MOVED_TO)
