"""Moved to :mod:`studies.experiment.disturbances`; this path stays importable for one release."""

from ._moved import warn_moved
from .experiment.disturbances import *  # noqa: F401,F403

_MOVED_TO = "studies.experiment.disturbances"
warn_moved(__name__, _MOVED_TO)
