"""What is shown: figures of runs and campaigns, the documentation's pages and its API reference."""

from .api_pages import api_pages
from .campaign_figures import comparison_figure, distribution_figure, save_figures
from .frontier import frontier_figure, frontier_page
from .figures import FIGURE_FORMATS, plot_runs, plot_scenarios
from .pages import (audit_page, campaign_page, comparison_page, gains_page, gains_table, margins_page,
                    metric_table, provenance_block, scenario_table, sign_convention_page, validation_page)

__all__ = ["api_pages", "distribution_figure", "comparison_figure", "save_figures", "frontier_figure", "frontier_page", "plot_runs", "plot_scenarios",
           "FIGURE_FORMATS", "provenance_block", "validation_page", "gains_table", "gains_page", "sign_convention_page",
           "scenario_table", "metric_table", "comparison_page", "audit_page", "campaign_page", "margins_page"]
