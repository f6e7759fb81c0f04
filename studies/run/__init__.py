"""How runs execute: the closed loop, the batched plant and failure policy, executors, stores, the
one pipeline (:func:`execute_campaign`) and what it returns (:class:`CampaignResult`)."""

from .batch import PLANTS, plant_for
from .campaign_result import CampaignResult, load_result
from .executors import DaskExecutor, Executor, ExecutorError, LocalExecutor, SerialExecutor, make_executor
from .pipeline import execute_campaign
from .provenance import code_version, provenance
from .simulation import closed_loop
from .store import MemoryStore, ResultStore, StoreError
from .study import run_study, study_campaign

__all__ = ["plant_for", "PLANTS", "CampaignResult", "load_result", "make_executor", "Executor", "SerialExecutor",
           "LocalExecutor", "DaskExecutor", "ExecutorError", "execute_campaign", "provenance", "code_version", "closed_loop",
           "ResultStore", "MemoryStore", "StoreError", "run_study", "study_campaign"]
