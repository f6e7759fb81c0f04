"""studies: scenarios, metrics, the study runner, tables, figures, the paper audit, the CLI.

The public API of the comparison::

    from studies import get_scenario, run_study, write_tables, plot_study
    study = run_study(["pid", "lqr", "proposed"], ["none", "random"], n_seeds=3)
    study.write("out/study"); write_tables(study.runs, "out"); plot_study(study, "out/figures")

Importing this package imports neither torch nor matplotlib nor pandas (they load when used).
"""

from .analysis.audit import AuditReport, AuditTolerances, audit_report, consistency_checks, measured_from_runs
from .experiment.disturbances import DISTURBANCES, Disturbance
from .report.figures import plot_runs, plot_study
from .metrics import METRICS, evaluate
from .experiment.references import Quintic, Step, TargetSwitching
from .result import Result
from .run.study import ControllerSpec, StudyResult, available_controllers, load_study, run_study
from .experiment.scenarios import PAPER_CONDITIONS, SCENARIOS, Scenario, get_scenario, plant_for
from .run.simulation import closed_loop
from .analysis.tables import comparison_table, summarize, to_latex, to_markdown, write_tables

__all__ = [
    "Scenario", "SCENARIOS", "PAPER_CONDITIONS", "get_scenario", "plant_for", "Step", "Quintic",
    "TargetSwitching", "Disturbance", "DISTURBANCES", "METRICS", "evaluate", "Result", "closed_loop",
    "ControllerSpec", "StudyResult", "run_study", "load_study", "available_controllers", "summarize",
    "comparison_table", "to_markdown", "to_latex", "write_tables", "plot_runs", "plot_study", "audit_report",
    "AuditReport", "AuditTolerances", "consistency_checks", "measured_from_runs",
]
