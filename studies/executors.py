"""Moved to :mod:`studies.run.executors`; this path stays importable for one release."""

from ._moved import warn_moved
from .run.executors import *  # noqa: F401,F403

_MOVED_TO = "studies.run.executors"
warn_moved(__name__, _MOVED_TO)
