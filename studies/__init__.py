"""studies: scenarios, metrics, the experiment pipeline, statistics, tables, figures, the CLI.

The house, one job per folder (imports flow one way, top to bottom; each folder's face, its
``__init__``, exports its public names)::

    cli/          the ``crane`` command line, one module per subcommand
    interop/      Gymnasium environments, policies, NetCDF and .mat exports
    tuning/       the fair comparison: tuning every controller the same way (one feature, one folder)
    robustness/   the robustness matrix and its heat map (one feature, one folder)
    report/       figures, the documentation's pages
    analysis/     the judgement (statistics, claims), tables, floors, the paper audit, validation
    run/          closed loop, batches and failure policy, executors, stores, the pipeline, CampaignResult
    experiment/   scenarios, references, disturbances, specs, campaigns and their plans, study files
    result.py, metrics.py     a run's time series and outcome, and the pure metrics of it

The public API::

    from studies import run_study, run_campaign, Campaign, ControllerSpec
    study = run_study(["pid", "lqr", "proposed"], ["none", "random"], n_seeds=3)
    result = run_campaign(Campaign(name="c", controllers=(ControllerSpec("pid"), ControllerSpec("lqr")),
                                   scenarios=("random",), draws=20))

Both return a :class:`CampaignResult` (runs, series, provenance, the judgement), which
:meth:`CampaignResult.write` stores and :func:`load_result` reads back. Importing this package
imports neither torch nor matplotlib nor pandas (they load when used).
"""

from .analysis import (AuditReport, AuditTolerances, attach_floors, attach_frontier, audit_report, comparison_table, judge,
                       measured_from_runs, run_audit, run_campaign, summarize, to_latex, to_markdown, write_tables)
from .experiment import (DISTURBANCES, PAPER_CONDITIONS, SCENARIOS, Campaign, ControllerSpec, Disturbance,
                         ParameterRange, Quintic, Scenario, StatisticsSettings, Step, TargetSwitching, ValidityEnvelope,
                         controller_spec, get_scenario, load_study_file)
from .metrics import METRICS, evaluate
from .report import plot_runs, plot_scenarios
from .result import Move, Outcome, Result
from .run import CampaignResult, closed_loop, execute_campaign, load_result, plant_for, run_study

__all__ = [
    "Scenario", "SCENARIOS", "PAPER_CONDITIONS", "get_scenario", "ValidityEnvelope", "plant_for", "Step", "Quintic",
    "TargetSwitching", "Disturbance", "DISTURBANCES", "METRICS", "evaluate", "Result", "Move", "Outcome",
    "closed_loop", "ControllerSpec", "ParameterRange", "controller_spec", "Campaign", "StatisticsSettings",
    "load_study_file", "execute_campaign", "run_campaign", "judge", "run_study", "CampaignResult", "load_result",
    "attach_floors", "attach_frontier", "summarize", "comparison_table", "to_markdown", "to_latex", "write_tables", "plot_runs",
    "plot_scenarios", "run_audit", "audit_report", "AuditReport", "AuditTolerances", "measured_from_runs",
]
