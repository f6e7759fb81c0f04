"""Moved to :mod:`studies.experiment.references`; this path stays importable for one release."""

from ._moved import warn_moved
from .experiment.references import *  # noqa: F401,F403

_MOVED_TO = "studies.experiment.references"
warn_moved(__name__, _MOVED_TO)
