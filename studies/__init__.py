"""studies: scenarios, metrics, the experiment pipeline, statistics, tables, figures, the CLI.

The house, one job per folder (imports flow one way, top to bottom)::

    cli/          the ``crane`` command line, one module per subcommand
    report/       figures
    analysis/     statistics, the paper audit, tables, CampaignResult
    run/          closed loop, batches and failure policy, executors, result stores, run_study
    experiment/   scenarios, references, disturbances, specs, campaigns, study files
    result.py, metrics.py     a run's time series and the pure metrics of it

The public API::

    from studies import run_study, run_campaign, Campaign, ControllerSpec
    study = run_study(["pid", "lqr", "proposed"], ["none", "random"], n_seeds=3)
    result = run_campaign(Campaign(name="c", controllers=(ControllerSpec("pid"), ControllerSpec("lqr")),
                                   scenarios=("random",), draws=20))

Importing this package imports neither torch nor matplotlib nor pandas (they load when used).
"""

from .analysis.audit import AuditReport, AuditTolerances, audit_report, consistency_checks, measured_from_runs
from .analysis.judgement import judge, run_campaign
from .analysis.tables import comparison_table, summarize, to_latex, to_markdown, write_tables
from .experiment.campaign import Campaign
from .experiment.disturbances import DISTURBANCES, Disturbance
from .experiment.references import Quintic, Step, TargetSwitching
from .experiment.scenarios import PAPER_CONDITIONS, SCENARIOS, Scenario, get_scenario
from .experiment.specs import ControllerSpec, ParameterRange, controller_spec
from .metrics import METRICS, evaluate
from .report.figures import plot_runs, plot_scenarios
from .result import Move, Result
from .run.batch import plant_for
from .run.simulation import closed_loop
from .run.campaign_result import CampaignResult, load_result
from .run.study import run_study

__all__ = [
    "Scenario", "SCENARIOS", "PAPER_CONDITIONS", "get_scenario", "plant_for", "Step", "Quintic",
    "TargetSwitching", "Disturbance", "DISTURBANCES", "METRICS", "evaluate", "Result", "Move", "closed_loop",
    "ControllerSpec", "ParameterRange", "controller_spec", "Campaign", "run_campaign", "CampaignResult",
    "judge", "run_study", "load_result", "summarize",
    "comparison_table", "to_markdown", "to_latex", "write_tables", "plot_runs", "plot_scenarios", "audit_report",
    "AuditReport", "AuditTolerances", "consistency_checks", "measured_from_runs",
]
