"""Moved to :mod:`studies.cli.study`; this path stays importable for one release."""

from ._moved import warn_moved
from .cli.study import *  # noqa: F401,F403
from .cli.study import run_study_file as run_study  # noqa: F401

_MOVED_TO = "studies.cli.study"
warn_moved(__name__, _MOVED_TO)
