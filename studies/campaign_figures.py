"""Moved to :mod:`studies.report.campaign_figures`; this path stays importable for one release."""

from ._moved import warn_moved
from .report.campaign_figures import *  # noqa: F401,F403

_MOVED_TO = "studies.report.campaign_figures"
warn_moved(__name__, _MOVED_TO)
