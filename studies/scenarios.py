"""Moved to :mod:`studies.experiment.scenarios`; this path stays importable for one release."""

from ._moved import warn_moved
from .experiment.scenarios import *  # noqa: F401,F403
from .run.batch import plant_for, structural_key  # noqa: F401

_MOVED_TO = "studies.experiment.scenarios"
warn_moved(__name__, _MOVED_TO)
