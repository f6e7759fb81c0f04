"""Moved to :mod:`studies.cli.docs`; this path stays importable for one release."""

from ._moved import warn_moved
from .cli.docs import *  # noqa: F401,F403

_MOVED_TO = "studies.cli.docs"
warn_moved(__name__, _MOVED_TO)
