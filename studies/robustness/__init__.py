"""The robustness matrix: every controller under model errors, sensor noise, delays and rate limits.

One feature in one folder: the matrix (:mod:`~studies.robustness.matrix`) and its heat map
(:mod:`~studies.robustness.heatmap`); it reaches the layers below only through their faces.
"""

from .heatmap import plot_robustness
from .matrix import (BOX_CANDIDATES, BOX_PARAMETERS, Condition, RobustnessConfig, box_vertices, conditions,
                     run_robustness, search_box, summarize_matrix, worst_case, worst_points)

__all__ = ["plot_robustness", "RobustnessConfig", "Condition", "conditions", "run_robustness", "worst_case",
           "BOX_PARAMETERS", "BOX_CANDIDATES", "summarize_matrix", "worst_points", "box_vertices", "search_box"]
