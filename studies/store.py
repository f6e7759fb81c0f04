"""Moved to :mod:`studies.run.store`; this path stays importable for one release."""

from ._moved import warn_moved
from .run.store import *  # noqa: F401,F403

_MOVED_TO = "studies.run.store"
warn_moved(__name__, _MOVED_TO)
