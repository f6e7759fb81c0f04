"""The fair comparison: every controller tuned by one optimizer with one budget, judged on held-out draws.

One feature in one folder: what a tuning is (:mod:`~studies.tuning.spec`), its file
(:mod:`~studies.tuning.file`), the trials (:mod:`~studies.tuning.trials`), the whole tuning and
its held-out judgement (:mod:`~studies.tuning.results`) and what it writes
(:mod:`~studies.tuning.report`); it reaches the layers below only through their faces.
"""

from .file import TuningFile, TuningFileError, load_tuning_file
from .report import fair_comparison_page, tuning_markdown, write_tuning
from .results import TuningResult, run_tuning
from .spec import Convergence, DrawSpec, Objective, Tuning
from .trials import evaluate_gains, hypervolume_2d, pareto_front, run_trials, trials_table
from .verify import TrialCheckError

__all__ = ["TuningFile", "TuningFileError", "load_tuning_file", "write_tuning", "tuning_markdown",
           "fair_comparison_page", "TuningResult", "run_tuning", "Tuning", "DrawSpec", "Objective", "Convergence",
           "evaluate_gains", "run_trials", "trials_table", "pareto_front", "hypervolume_2d", "TrialCheckError"]
