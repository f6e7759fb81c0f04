"""Moved to :mod:`studies.experiment.campaign`; this path stays importable for one release."""

from ._moved import warn_moved
from .experiment.campaign import *  # noqa: F401,F403
from .experiment.specs import (UNCERTAIN_PARAMETERS, ControllerSpec, ParameterRange, build_gains,  # noqa: F401
                               run_seed)
from .run.pipeline import plan_jobs, run_chunk  # noqa: F401
from .analysis.results import run_campaign  # noqa: F401  (new signature: keywords, returns a CampaignResult)

_MOVED_TO = "studies.experiment.campaign"
warn_moved(__name__, _MOVED_TO)
