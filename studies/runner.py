"""Moved to :mod:`studies.run.study`; this path stays importable for one release."""

from ._moved import warn_moved
from .run.study import *  # noqa: F401,F403
from .experiment.specs import ControllerSpec, available_controllers, controller_spec  # noqa: F401
from .run.store import package_versions  # noqa: F401

_MOVED_TO = "studies.run.study"
warn_moved(__name__, _MOVED_TO)
