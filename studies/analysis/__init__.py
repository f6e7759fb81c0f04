"""What runs say: the judgement of a campaign (statistics, claims), tables, MSE floors, the hindsight
trade-off frontier and every run's distance to it, the paper
audit, the model's validation and the controllers' stability margins.

The paired statistics load ``scipy.stats`` (a second): their names are imported from
:mod:`studies.analysis.statistics` on first use.
"""

from .audit import AuditReport, AuditTolerances, audit_report, measured_from_runs, run_audit
from .floors import Floor, attach_floors, mse_floor
from .frontier import FAST_GRID, FULL_GRID, Frontier, FrontierGrid, FrontierPoint, cached_frontier, hindsight_frontier
from .frontier_distances import attach_frontier, causal_reference, discrimination, frontier_comparison
from .judgement import judge, run_campaign
from .headline import headline_table
from .margins import margins_table
from .paper import PAPER_TABLE, PAPER_TEXT, consistency_checks
from .tables import comparison_table, format_value, summarize, to_latex, to_markdown, write_tables
from .validation import (clamped_frequencies, energy_check, mode_convergence, sign_convention_check,
                         step_convergence, variant_frequencies)

_STATISTICS = ("compare_controllers", "compare_effects", "evaluate_claims", "claims_across_scenarios",
               "paired_comparison", "paired_effect")

__all__ = ["run_audit", "AuditReport", "AuditTolerances", "audit_report", "measured_from_runs", "attach_floors",
           "mse_floor", "Floor", "hindsight_frontier", "cached_frontier", "attach_frontier", "discrimination", "frontier_comparison", "causal_reference", "Frontier",
           "FrontierGrid", "FrontierPoint", "FAST_GRID", "FULL_GRID", "run_campaign", "judge", "headline_table", "margins_table", "PAPER_TABLE", "PAPER_TEXT",
           "consistency_checks", "summarize", "comparison_table", "to_markdown", "to_latex", "write_tables",
           "format_value", "clamped_frequencies", "variant_frequencies", "mode_convergence", "step_convergence",
           "energy_check", "sign_convention_check", *_STATISTICS]


def __getattr__(name):
    if name in _STATISTICS:  # scipy.stats, on first use
        from . import statistics

        return getattr(statistics, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
