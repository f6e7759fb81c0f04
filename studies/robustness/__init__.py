"""The robustness matrix: every controller under model errors, sensor noise, delays and rate limits.

One feature in one folder: the matrix (:mod:`~studies.robustness.matrix`) and its heat map
(:mod:`~studies.robustness.heatmap`); it reaches the layers below only through their faces.
"""

from .heatmap import plot_robustness
from .matrix import (BOX_PARAMETERS, Condition, RobustnessConfig, conditions, run_robustness, summarize_matrix,
                     worst_case)

__all__ = ["plot_robustness", "RobustnessConfig", "Condition", "conditions", "run_robustness", "worst_case",
           "BOX_PARAMETERS", "summarize_matrix"]
