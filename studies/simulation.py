"""Moved to :mod:`studies.run.simulation`; this path stays importable for one release."""

from ._moved import warn_moved
from .run.simulation import *  # noqa: F401,F403

_MOVED_TO = "studies.run.simulation"
warn_moved(__name__, _MOVED_TO)
