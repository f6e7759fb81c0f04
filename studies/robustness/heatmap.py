"""The robustness heat map: controllers x conditions, colour = the metric relative to nominal.

Drawn with matplotlib's Agg canvas directly (no ``pyplot``), like :mod:`studies.report.figures`.
Hatching marks what a colour would hide: ``xx`` a condition where some run diverged (or was
invalid), ``//`` one where some run fell into a limit cycle.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["plot_robustness"]


def plot_robustness(table, *, metric: str = "mse", path=None, dpi: int = 120, decades: float = 2.0):
    """Heat map of a robustness table (the runs of :func:`studies.robustness.matrix.run_robustness`).

    Parameters
    ----------
    table : pandas.DataFrame
        The runs, with ``controller, condition, relative, diverged, limit_cycle, valid``.
    metric : str
        Name of the metric ``relative`` is of (for the colour bar).
    path : path, optional
        Save there (format from the suffix).
    dpi : int
        Resolution of the saved file.
    decades : float
        The colour scale spans ``10^-decades .. 10^decades`` (clipped beyond).

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.colors import Normalize
    from matplotlib.figure import Figure
    from matplotlib.patches import Patch, Rectangle

    from .matrix import summarize_matrix

    summary = summarize_matrix(table, metric)
    controllers = list(dict.fromkeys(table["controller"]))
    conds = list(dict.fromkeys(table["condition"]))
    values = np.full((len(controllers), len(conds)), np.nan)
    for i, c in enumerate(controllers):
        for j, k in enumerate(conds):
            if (c, k) in summary.index:
                values[i, j] = summary.loc[(c, k), "relative"]
    fig = Figure(figsize=(max(6.0, 0.45 * len(conds) + 2.5), 0.5 * len(controllers) + 2.8))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    norm = Normalize(-decades, decades)
    with np.errstate(divide="ignore", invalid="ignore"):
        logs = np.log10(values)
    image = ax.imshow(np.clip(logs, -decades, decades), cmap="RdBu_r", norm=norm, aspect="auto")
    for i, c in enumerate(controllers):
        for j, k in enumerate(conds):
            if (c, k) not in summary.index:
                continue
            s = summary.loc[(c, k)]
            hatch = "xx" if s["diverged"] or s["invalid"] else ("//" if s["limit_cycle"] else None)
            if hatch:
                ax.add_patch(Rectangle((j - 0.5, i - 0.5), 1, 1, fill=False, hatch=hatch, edgecolor="0.15",
                                       linewidth=0))
            v = values[i, j]
            if math.isfinite(v):
                ax.text(j, i, f"{v:.2g}", ha="center", va="center", fontsize=6,
                        color="white" if abs(np.log10(v)) > 0.6 * decades else "black")
    ax.set_xticks(range(len(conds)), conds, rotation=60, ha="right", fontsize=7)
    ax.set_yticks(range(len(controllers)), controllers, fontsize=8)
    bar = fig.colorbar(image, ax=ax, fraction=0.04, pad=0.02)
    bar.set_label(f"log10({metric} / nominal)", fontsize=8)
    ax.legend(handles=[Patch(fill=False, hatch="xx", label="diverged / invalid"),
                       Patch(fill=False, hatch="//", label="limit cycle")],
              loc="lower right", bbox_to_anchor=(1.0, 1.0), fontsize=7, ncol=2, frameon=False)
    ax.set_title(f"{metric} relative to each controller's nominal run", fontsize=9, loc="left")
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=dpi)
    return fig
