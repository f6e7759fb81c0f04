"""Attainment curves across sampler seeds: the empirical attainment function of a controller's fronts.

Each sampler seed gives a controller one held-out front (both objectives minimised). A point
``z`` of the objective plane is *attained* by a seed when a point of its front is no worse in
both objectives. The ``k``-attainment curve is the boundary of the points attained by at least
``k`` of the ``n`` seeds: ``k = 1`` is the best seed's curve (the union of the fronts), ``k = n``
the worst seed's (attained by every seed), ``k = ceil(n / 2)`` the 50 % curve (the median
attainment curve). In two dimensions a front is the step function
``f_i(x) = min {y : (x', y) in front_i, x' <= x}`` and the ``k``-curve is its ``k``-th smallest
value over the seeds at every ``x``; its corners can combine one seed's ``x`` with another's ``y``.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["attainment_curve", "attainment_table", "plot_attainment", "LEVELS"]

#: The curves drawn per controller: name -> the number of seeds ``k(n)`` that attain them.
LEVELS = {"best": lambda n: 1, "50%": lambda n: math.ceil(n / 2), "worst": lambda n: n}


def attainment_curve(fronts, k: int) -> np.ndarray:
    """The corners of the ``k``-attainment curve of ``fronts`` (module docstring).

    Parameters
    ----------
    fronts : sequence of array_like, each shape (m_i, 2)
        One front per seed (an empty front attains nothing).
    k : int
        Seeds that must attain a point, in ``[1, len(fronts)]``.

    Returns
    -------
    ndarray, shape (p, 2)
        The curve's corners, first objective increasing, second decreasing: the points ``z``
        attained by at least ``k`` seeds are exactly those some corner weakly dominates.
    """
    F = [np.asarray(f, dtype=float).reshape(-1, 2) for f in fronts]
    if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or not 1 <= k <= len(F):
        raise ValueError(f"k = {k!r} is not allowed: must be an integer in [1, {len(F)}]")
    xs = np.unique(np.concatenate([f[:, 0] for f in F])) if any(len(f) for f in F) else np.zeros(0)
    corners, last = [], math.inf
    for x in xs:
        steps = sorted(float(f[f[:, 0] <= x, 1].min()) if np.any(f[:, 0] <= x) else math.inf for f in F)
        y = steps[k - 1]
        if y < last:
            corners.append((float(x), y))
            last = y
    return np.array(corners, dtype=float).reshape(-1, 2)


def attainment_table(fronts: dict, columns=("objective_1", "objective_2")) -> object:
    """The best, 50 % and worst attainment curves of every controller over its seeds.

    Parameters
    ----------
    fronts : dict
        ``{(controller, seed): array (m, 2)}`` (:attr:`~studies.tuning.results.TuningResult.fronts`).
    columns : tuple of 2 str
        Names of the two objectives' columns.

    Returns
    -------
    pandas.DataFrame
        One row per corner: ``controller``, ``level`` (:data:`LEVELS`), ``k`` (seeds attaining
        it), ``seeds`` (n), ``corner`` (0, 1, ... along the curve) and the two objectives.
    """
    import pandas as pd

    by = {}
    for (c, _), f in fronts.items():
        by.setdefault(c, []).append(f)
    rows = []
    for c, fs in by.items():
        for level, k_of in LEVELS.items():
            k = k_of(len(fs))
            for i, (x, y) in enumerate(attainment_curve(fs, k)):
                rows.append({"controller": c, "level": level, "k": k, "seeds": len(fs), "corner": i,
                             columns[0]: x, columns[1]: y})
    return pd.DataFrame(rows, columns=["controller", "level", "k", "seeds", "corner", *columns])


def plot_attainment(table, columns, path=None, *, title: str = ""):
    """Per controller the 50 % attainment curve (solid, ``gid = "attainment:<controller>:50%"``)
    between its best- and worst-seed curves (dashed and dotted, ``...:best`` / ``...:worst``),
    as steps on log axes.

    Returns
    -------
    matplotlib.figure.Figure
    """
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    from .report import _finish

    fig, ax = plt.subplots(figsize=(7, 4.6))
    styles = {"50%": dict(lw=1.6, ls="-"), "best": dict(lw=0.8, ls="--"), "worst": dict(lw=0.8, ls=":")}
    for c, sub in table.groupby("controller", sort=False):
        color = None
        for level in ("50%", "best", "worst"):
            cur = sub[sub["level"] == level].sort_values("corner")
            if not len(cur):
                continue
            n, k = int(cur["seeds"].iloc[0]), int(cur["k"].iloc[0])
            line, = ax.plot(cur[columns[0]], cur[columns[1]], drawstyle="steps-post", color=color, marker=".",
                            label=f"{c}: {level} ({k} of {n} seeds)", gid=f"attainment:{c}:{level}",
                            **styles[level])
            color = line.get_color()
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(f"{columns[0]}, held-out mean")
    ax.set_ylabel(f"{columns[1]}, held-out mean")
    ax.set_title(title or "Attainment across sampler seeds: 50 % (solid), best seed (dashed), worst seed (dotted)",
                 fontsize=9)
    return _finish(fig, ax, path)
