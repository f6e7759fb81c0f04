"""The robustness matrix: every controller under model errors, sensor noise, delays and rate limits.

One feature in one folder: what the matrix varies (:mod:`~studies.robustness.conditions`), the
worst-case search over a parameter box (:mod:`~studies.robustness.box`), running the matrix
(:mod:`~studies.robustness.matrix`) and its heat map (:mod:`~studies.robustness.heatmap`); it
reaches the layers below only through their faces.
"""

from .box import box_vertices, search_box
from .conditions import BOX_CANDIDATES, BOX_PARAMETERS, Condition, RobustnessConfig, conditions
from .heatmap import plot_robustness
from .matrix import run_robustness, summarize_matrix, worst_case, worst_points

__all__ = ["plot_robustness", "RobustnessConfig", "Condition", "conditions", "run_robustness", "worst_case",
           "BOX_PARAMETERS", "BOX_CANDIDATES", "summarize_matrix", "worst_points", "box_vertices", "search_box"]
