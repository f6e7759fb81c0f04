"""Moved to :mod:`studies.experiment.studyfile`; this path stays importable for one release."""

from ._moved import warn_moved
from .experiment.studyfile import *  # noqa: F401,F403
from .experiment.studyfile import load_study_file as load_study, parse_study_file as parse_study  # noqa: F401

_MOVED_TO = "studies.experiment.studyfile"
warn_moved(__name__, _MOVED_TO)
